"""The saved camera-to-robot calibration: the thesis's ``tformData``
(App. B.3: ``Tcamwam``, ``errmean``, ``errmax``, ``residual``) plus what is
needed to use it and to reproduce it (the camera convention, the marker
offsets, the raw captures ``q``/``pcam`` and their labelling).

Stored as JSON, metres and radians, so that the environments load it and the
grasp database records it verbatim with every experiment.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from wam_bridge.tracking.errors import FrameConversionError
from wam_bridge.tracking.frames import CameraConvention, check_transform

from .errors import CalibrationFileError

FORMAT = "wam-camera-calibration"
FORMAT_VERSION = 1


@dataclass
class Calibration:
    """``Tcamwam`` maps right-handed camera-frame coordinates (after the
    stream's ``camera_convention``) to the robot base frame:
    ``p_base = Tcamwam @ [p_camera; 1]`` (the thesis's ``T_base^camera``)."""

    Tcamwam: np.ndarray  # (4, 4)
    errmean: float  # m, mean residual distance (thesis: about 1.3 mm)
    errmax: float  # m, max residual distance (thesis: about 4 mm)
    residual: np.ndarray  # (K, 3) r_ij at the solution, m
    camera_convention: str
    marker_links: tuple[int, ...]
    marker_offsets: np.ndarray  # (M, 3) s_i, m, each in its link's D-H frame
    euler_zyx: np.ndarray  # (3,) Ω of eq. 3.8, rad
    std_position_m: float = float("nan")
    std_rotation_rad: float = float("nan")
    arm: str = "wam4"
    design: str = ""
    source: str = ""
    created: str = field(default_factory=lambda: datetime.now(timezone.utc).isoformat(timespec="seconds"))
    # The data (B.3 calibration struct: q, pcam, trackedMarkers, markerFailures)
    q: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (C, dof)
    sweep: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # (C,)
    pcam: list[np.ndarray] = field(default_factory=list)  # per capture (N_j, 3) camera frame
    observations: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), int))  # (K, [capture, marker, used])
    marker_failures: dict[int, list[int]] = field(default_factory=dict)  # capture -> markers not found
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def T_base_camera(self) -> np.ndarray:
        return self.Tcamwam

    # ---------------------------------------------------------------- JSON

    def to_dict(self) -> dict[str, Any]:
        def f(x: float) -> float | None:
            return None if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)

        return {
            "format": FORMAT, "format_version": FORMAT_VERSION,
            "created": self.created, "arm": self.arm, "design": self.design, "source": self.source,
            "camera_convention": self.camera_convention,
            "Tcamwam": self.Tcamwam.tolist(),
            "errmean": float(self.errmean), "errmax": float(self.errmax),
            "residual": self.residual.tolist(),
            "euler_zyx": self.euler_zyx.tolist(),
            "std_position_m": f(self.std_position_m), "std_rotation_rad": f(self.std_rotation_rad),
            "marker_links": list(self.marker_links), "marker_offsets": self.marker_offsets.tolist(),
            "data": {
                "q": self.q.tolist(), "sweep": self.sweep.tolist(),
                "pcam": [p.tolist() for p in self.pcam],
                "observations": self.observations.tolist(),
                "marker_failures": {str(k): v for k, v in self.marker_failures.items()},
            },
            "extra": self.extra,
        }

    def save(self, path: str | Path) -> Path:
        """Write the calibration as JSON (atomically: temp file then rename)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=1))
        tmp.replace(path)
        return path

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "calibration") -> "Calibration":
        def need(key: str, obj: dict = d, prefix: str = "") -> Any:
            if key not in obj:
                raise CalibrationFileError(f"{where}: field '{prefix}{key}' missing")
            return obj[key]

        def arr(key: str, shape: tuple[int | None, ...], obj: dict = d, prefix: str = "", dtype=float) -> np.ndarray:
            try:
                a = np.asarray(need(key, obj, prefix), dtype=dtype)
            except (TypeError, ValueError) as e:
                raise CalibrationFileError(f"{where}: field '{prefix}{key}': {e}") from None
            if a.size == 0 and None in shape:
                a = a.reshape([0 if s is None else s for s in shape])
            if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
                raise CalibrationFileError(f"{where}: field '{prefix}{key}': expected shape "
                                           f"{tuple('N' if s is None else s for s in shape)}, got {a.shape}")
            return a

        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise CalibrationFileError(f"{where}: not a {FORMAT} file (field 'format')")
        if d.get("format_version") != FORMAT_VERSION:
            raise CalibrationFileError(f"{where}: field 'format_version' is {d.get('format_version')!r}, "
                                       f"this code reads {FORMAT_VERSION}")
        T = arr("Tcamwam", (4, 4))
        try:
            check_transform(T, "Tcamwam")
        except FrameConversionError as e:
            raise CalibrationFileError(f"{where}: field 'Tcamwam': {e}") from None
        try:
            conv = CameraConvention.parse(need("camera_convention")).value
        except FrameConversionError as e:
            raise CalibrationFileError(f"{where}: field 'camera_convention': {e}") from None
        links = tuple(int(x) for x in need("marker_links"))
        data = d.get("data", {})
        errmean, errmax = float(need("errmean")), float(need("errmax"))
        if not (0 <= errmean <= errmax) or not math.isfinite(errmax):
            raise CalibrationFileError(f"{where}: fields 'errmean'/'errmax' must satisfy 0 <= errmean <= errmax")
        nan = lambda v: float("nan") if v is None else float(v)
        return cls(
            Tcamwam=T, errmean=errmean, errmax=errmax, residual=arr("residual", (None, 3)),
            camera_convention=conv, marker_links=links, marker_offsets=arr("marker_offsets", (len(links), 3)),
            euler_zyx=arr("euler_zyx", (3,)), std_position_m=nan(d.get("std_position_m")),
            std_rotation_rad=nan(d.get("std_rotation_rad")), arm=str(d.get("arm", "")),
            design=str(d.get("design", "")), source=str(d.get("source", "")), created=str(d.get("created", "")),
            q=arr("q", (None, None), data, "data.") if "q" in data else np.zeros((0, 0)),
            sweep=arr("sweep", (None,), data, "data.", int) if "sweep" in data else np.zeros(0, int),
            pcam=[np.asarray(p, float).reshape(-1, 3) for p in data.get("pcam", [])],
            observations=arr("observations", (None, 3), data, "data.", int) if "observations" in data
            else np.zeros((0, 3), int),
            marker_failures={int(k): list(v) for k, v in data.get("marker_failures", {}).items()},
            extra=dict(d.get("extra", {})))

    @classmethod
    def load(cls, path: str | Path) -> "Calibration":
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise CalibrationFileError(f"{path}: no such calibration file") from None
        except json.JSONDecodeError as e:
            raise CalibrationFileError(f"{path}: not valid JSON ({e})") from None
        return cls.from_dict(d, str(path))
