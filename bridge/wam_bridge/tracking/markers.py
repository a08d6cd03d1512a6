"""Marker geometry of a trackable (thesis §3.3.3): expected marker positions
(eq. 3.17), their correlation with the measured markers, the marker error
(eq. 3.18), and the rigid-body fit that turns markers into a pose.

The thesis correlates expected and measured markers "by their minimum
distance apart"; done marker by marker (greedy) that can hand one measured
marker to two expected ones or pair them crosswise when markers are close.
:func:`correlate_markers` solves the assignment optimally instead
(Hungarian, ``scipy.optimize.linear_sum_assignment``), with a gate beyond
which a marker counts as not seen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation

from .errors import FrameConversionError
from .frames import apply_transform, make_transform

DEFAULT_GATE_M = 0.02  # farther than this, a measured marker is not the expected one


def expected_markers(T_base_object: np.ndarray, marker_base: np.ndarray) -> np.ndarray:
    """Eq. 3.17: ``m_e = H T_base^object m_b`` for the (n, 3) marker base
    positions ``m_b`` (right-handed object frame)."""
    return apply_transform(T_base_object, marker_base)


def correlate_markers(expected: np.ndarray, measured: np.ndarray, gate: float = DEFAULT_GATE_M) -> np.ndarray:
    """Index into ``measured`` for each expected marker, ``-1`` when none lies
    within ``gate`` metres. Minimises the total distance over one-to-one
    pairings (optimal assignment), not each marker's nearest neighbour."""
    e = np.asarray(expected, dtype=float).reshape(-1, 3)
    m = np.asarray(measured, dtype=float).reshape(-1, 3)
    out = np.full(len(e), -1, dtype=int)
    if len(e) == 0 or len(m) == 0:
        return out
    d = np.linalg.norm(e[:, None, :] - m[None, :, :], axis=-1)
    # Pairs beyond the gate get a cost no in-gate pairing can reach, so the
    # solver never trades a good pair for a gated one; they are dropped after.
    big = gate * (len(e) + len(m) + 1) + 1.0
    cost = np.where(d <= gate, d, big)
    rows, cols = linear_sum_assignment(cost)
    keep = d[rows, cols] <= gate
    out[rows[keep]] = cols[keep]
    return out


def marker_errors(expected: np.ndarray, measured: np.ndarray, assignment: np.ndarray | None = None) -> np.ndarray:
    """Eq. 3.18: Euclidean distance between each expected marker and its
    correlated measured one; NaN where none was correlated. Without an
    ``assignment`` the rows of ``measured`` are taken as already paired."""
    e = np.asarray(expected, dtype=float).reshape(-1, 3)
    m = np.asarray(measured, dtype=float).reshape(-1, 3)
    if assignment is None:
        if m.shape != e.shape:
            raise FrameConversionError(f"marker_errors: {len(e)} expected vs {len(m)} measured and no assignment")
        return np.linalg.norm(e - m, axis=1)
    a = np.asarray(assignment, dtype=int)
    err = np.full(len(e), np.nan)
    ok = a >= 0
    err[ok] = np.linalg.norm(e[ok] - m[a[ok]], axis=1)
    return err


def matched_markers(measured: np.ndarray, assignment: np.ndarray) -> np.ndarray:
    """(n, 3) measured marker per expected one (NaN rows where unmatched)."""
    m = np.asarray(measured, dtype=float).reshape(-1, 3)
    a = np.asarray(assignment, dtype=int)
    out = np.full((len(a), 3), np.nan)
    out[a >= 0] = m[a[a >= 0]]
    return out


@dataclass(frozen=True)
class RigidFit:
    """``observed ≈ T model`` in the least-squares sense."""

    T: np.ndarray  # 4x4
    residuals: np.ndarray  # (n,) distance of each used point after the fit, m
    rms: float

    @property
    def mean_error(self) -> float:
        return float(np.mean(self.residuals)) if len(self.residuals) else float("nan")


def fit_rigid_transform(model: np.ndarray, observed: np.ndarray, weights: np.ndarray | None = None,
                        min_spread: float = 1e-4) -> RigidFit:
    """Least-squares rigid transform taking ``model`` points onto
    ``observed`` points (same order; rows with NaN in ``observed`` are
    ignored). Kabsch/Umeyama without scale via
    ``scipy.spatial.transform.Rotation.align_vectors`` on the centred sets.

    Raises :class:`FrameConversionError` with fewer than three usable points
    or when they are (nearly) collinear, since rotation about their line is
    then undetermined (the thesis's non-collinear requirement, §3.1.2).
    """
    a = np.asarray(model, dtype=float).reshape(-1, 3)
    b = np.asarray(observed, dtype=float).reshape(-1, 3)
    if a.shape != b.shape:
        raise FrameConversionError(f"rigid fit: {len(a)} model points vs {len(b)} observed")
    ok = np.all(np.isfinite(b), axis=1)
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=float)
    a, b, w = a[ok], b[ok], w[ok]
    if len(a) < 3:
        raise FrameConversionError(f"rigid fit needs at least 3 markers, {len(a)} visible")
    ca = np.average(a, axis=0, weights=w)
    cb = np.average(b, axis=0, weights=w)
    sv = np.linalg.svd(a - ca, compute_uv=False)
    if sv[1] < min_spread:
        raise FrameConversionError(
            f"rigid fit: the {len(a)} markers are collinear (second singular value {sv[1]:.2e} m), "
            f"the rotation about their line is undetermined")
    rot, _ = Rotation.align_vectors(b - cb, a - ca, weights=w)
    R = rot.as_matrix()
    T = make_transform(R, cb - R @ ca)
    res = np.linalg.norm(apply_transform(T, a) - b, axis=1)
    return RigidFit(T, res, float(np.sqrt(np.mean(res ** 2))))
