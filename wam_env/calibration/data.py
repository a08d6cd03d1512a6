"""The captured calibration data: per configuration, the joint angles and an
*unordered* set of marker positions in the right-handed camera frame (the
tracker gives no marker identities, thesis §3.2.3.1)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Capture:
    """One configuration's markers (eq. 3.1's p_ij, before they are labelled)."""

    sweep: int  # index into the design's sweeps
    q: np.ndarray  # (dof,) joint angles at which the markers were captured, rad (eq. 3.3)
    points: np.ndarray  # (N, 3) m, right-handed camera frame, any order
    frames: int = 1  # camera frames averaged into these points
    discarded: int = 0  # marker tracks dropped as flicker/spurious while averaging

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", np.asarray(self.q, dtype=float).copy())
        pts = np.asarray(self.points, dtype=float).reshape(-1, 3)
        object.__setattr__(self, "points", pts[np.all(np.isfinite(pts), axis=1)].copy())


@dataclass(frozen=True)
class LabelledData:
    """Observations with marker identities: observation k is marker
    ``marker[k]`` seen at capture ``capture[k]`` at ``points[k]``."""

    captures: tuple[Capture, ...]
    capture: np.ndarray  # (K,) int
    marker: np.ndarray  # (K,) int
    points: np.ndarray  # (K, 3)
    missing: dict[int, list[int]] = field(default_factory=dict)  # capture -> markers not found
    unassigned: dict[int, int] = field(default_factory=dict)  # capture -> points left over

    @property
    def q(self) -> np.ndarray:
        """(K, dof) joint angles of each observation."""
        return np.array([self.captures[c].q for c in self.capture]).reshape(len(self.capture), -1)
