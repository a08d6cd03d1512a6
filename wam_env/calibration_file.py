"""Loading a saved camera-to-robot calibration (``wam calibrate``, thesis
§3.2.3) for the environments: the estimate of T_base^camera they convert
tracked poses with (eq. 3.16), and the record the Grasp Acquisition Database
stores with every experiment (B.3 ``tformData``, its ``calibration`` table).

The record's uuid is a hash of the file's bytes, so every episode run with one
calibration file references ONE row of the database's calibration table.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from .calibration.errors import CalibrationError
from .calibration.record import Calibration
from .errors import EnvConfigError


def load_saved_calibration(path: str | Path) -> tuple[Calibration, dict[str, Any]]:
    """The saved calibration at ``path`` and the fields of the database's
    calibration record (:class:`wam_gad.records.Calibration`, which an
    experiment's ``info["experiment"]["calibration"]`` mapping becomes);
    :class:`EnvConfigError` naming the file if it is unusable."""
    path = Path(path)
    try:
        raw = path.read_bytes()
        cal = Calibration.load(path)
    except FileNotFoundError:
        raise EnvConfigError(f"calibration={str(path)!r}: no such file (make one with `wam calibrate`)") from None
    except CalibrationError as e:
        raise EnvConfigError(f"calibration={str(path)!r}: {e}") from e
    links = np.asarray(cal.marker_links)
    pcam = np.concatenate(cal.pcam) if cal.pcam else np.zeros((0, 3))
    record = dict(
        T_cam_base=cal.Tcamwam, err_mean=cal.errmean, err_max=cal.errmax, residual=cal.residual.ravel(),
        q=cal.q, p_cam=pcam, tracked_markers=cal.observations.astype(float).reshape(-1, 3),
        marker3=cal.marker_offsets[links == links.max()] if len(links) else np.zeros((0, 3)),
        marker_failures=sum(len(v) for v in cal.marker_failures.values()),
        procedure={"file": str(path), "design": cal.design, "source": cal.source, "arm": cal.arm,
                   "camera_convention": cal.camera_convention, "marker_links": list(cal.marker_links),
                   "marker_offsets": cal.marker_offsets.tolist(), "created": cal.created},
        uuid=hashlib.sha256(raw).hexdigest()[:32])
    return cal, record
