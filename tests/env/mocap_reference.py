"""The numpy reference of the simulated motion capture (thesis §3.1.2-§3.4.2),
kept for the tests: this is the implementation wam_env.tracking had before
its per-frame arithmetic moved to C++ (wamctl.mocap_observe), unchanged
but for the names, plus the environment's eq. 3.17-3.18 record. The tests
check that the C++ path gives the same frames from the same random draws.
"""

from __future__ import annotations

import numpy as np

from wam_env.errors import MotionCaptureError
from wam_env.rotations import Z_FLIP, matrix_from_rotation_vector, quat_from_matrix
from wam_env.tracking import TrackerConfig, check_marker_layout

def _rotation_from_quat(q: np.ndarray) -> np.ndarray:
    """R(ε) of eq. 3.12 for a batch of unit quaternions (F, 4), (x, y, z, w);
    ``rotations.matrix_from_quat`` without its input checks (hot path)."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                     2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                     2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=1).reshape(-1, 3, 3)


def _left_product_matrix(a: np.ndarray) -> np.ndarray:
    """L(a) with L(a) b = a ⊗ b (Hamilton product, (x, y, z, w) order)."""
    x, y, z, w = a
    return np.array([[w, -z, y, x], [z, w, -x, y], [-y, x, w, z], [-x, -y, -z, w]])


def horn_fit(base: np.ndarray, seen: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transform ``seen ≈ R base + p`` per frame (Horn
    1987, closed form with unit quaternions).

    base (k, 3); seen (F, k, 3) with arbitrary values where weight is 0;
    weight (F, k) in {0, 1}. Returns quaternions (F, 4) as (x, y, z, w) with
    w ≥ 0 and positions (F, 3). Frames need at least three weighted markers
    (the caller checks)."""
    w = weight[..., None]
    n = np.maximum(weight.sum(axis=1), 1.0)[:, None]
    cb = (w * base).sum(axis=1) / n                 # (F, 3) weighted centroids
    cs = (w * seen).sum(axis=1) / n
    a = (base - cb[:, None]) * w
    b = seen - cs[:, None]
    S = np.matmul(a.transpose(0, 2, 1), b).reshape(-1, 9)   # S_ij = Σ a_i b_j
    Sxx, Sxy, Sxz, Syx, Syy, Syz, Szx, Szy, Szz = S.T
    N = np.stack([Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx,
                  Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz,
                  Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy,
                  Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz], axis=1).reshape(-1, 4, 4)
    _, vec = np.linalg.eigh(N)
    wxyz = vec[:, :, -1]                            # eigenvector of the largest eigenvalue
    q = wxyz[:, [1, 2, 3, 0]]
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    R = _rotation_from_quat(q)
    p = cs - np.matmul(R, cb[:, :, None])[:, :, 0]
    return q, p


class ReferenceMarkerTracker:
    """Simulated cameras + tracking software + the test bed's transformation
    into the robot base frame. One instance per environment; ``start`` begins
    a session (a new calibration estimate, no pose yet)."""

    def __init__(self, config: TrackerConfig, trackables: dict[str, np.ndarray]):
        self.config = config
        self.names = list(trackables)
        self.base = {n: check_marker_layout(n, m) for n, m in trackables.items()}
        self.T_base_camera_true = config.true_base_to_camera()
        self.T_base_camera = self.T_base_camera_true.copy()
        self._t_cb = self.T_base_camera_true[:3, 3]
        self._A_left = (Z_FLIP @ self.T_base_camera_true[:3, :3].T).T   # row vectors: x @ A = S R_bcᵀ x
        self._set_calibration(self.T_base_camera)
        self._last: dict[str, tuple[np.ndarray, np.ndarray] | None] = {n: None for n in self.names}

    # ------------------------------------------------------------------
    def start(self, rng: np.random.Generator) -> None:
        """New session: calibrate (§3.2.3), i.e. draw this session's error of
        the estimated T_base^camera, and forget the last poses."""
        et, er = self.config.calibration_error
        T = self.T_base_camera_true.copy()
        if et > 0 or er > 0:
            dR = matrix_from_rotation_vector(rng.normal(0.0, er, 3)) if er > 0 else np.eye(3)
            T[:3, :3] = dR @ T[:3, :3]
            T[:3, 3] += rng.normal(0.0, et, 3) if et > 0 else 0.0
        self._set_calibration(T)
        self._last = {n: None for n in self.names}

    def _set_calibration(self, T: np.ndarray) -> None:
        self.T_base_camera = T
        # left-handed API quaternion -> base frame in one product:
        # q_bo = q_bc ⊗ q_r and q_r = (-x, -y, z, w) of q_l (§3.3.2)
        self._M_quat = _left_product_matrix(quat_from_matrix(T[:3, :3])) @ np.diag([-1.0, -1.0, 1.0, 1.0])
        # left-handed API position -> base frame: p_b = R_bc S p_l + t_bc (eqs. 3.14, 3.16)
        self._A_pos = (T[:3, :3] @ Z_FLIP).T

    def seed_pose(self, name: str, position: np.ndarray, quaternion: np.ndarray) -> None:
        """Set the held pose of a trackable (used before its first fit)."""
        self._last[name] = (np.asarray(position, float).copy(), np.asarray(quaternion, float).copy())

    # ------------------------------------------------------------------
    def camera_view(self, name: str, R: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The trackable's marker positions as the tracking software reports
        them: in the LEFT-handed camera frame, noise free. R (F, 3, 3), p (F, 3)
        are the object's true poses in the base frame."""
        world = np.matmul(R, self.base[name].T).transpose(0, 2, 1) + p[:, None, :]
        return (world - self._t_cb) @ self._A_left        # S R_bcᵀ (x - t): reverse z (§3.2.1)

    def observe(self, t: np.ndarray, poses: dict[str, tuple[np.ndarray, np.ndarray]],
                rng: np.random.Generator) -> TrackedFrames:
        """Camera frames at times ``t`` (F,) of the trackables in view, at
        their true poses ``poses[name] = (R (F,3,3), p (F,3))`` in the base
        frame. The frames' raw markers are those of the trackables in view,
        in the order of ``poses``."""
        cfg = self.config
        F = len(t)
        frame_ok = rng.random(F) >= cfg.frame_dropout if cfg.frame_dropout > 0 else np.ones(F, bool)
        raw = []
        out_p, out_q, out_e, out_tr = {}, {}, {}, {}
        tbc = self.T_base_camera[:3, 3]
        for name, (R, p) in poses.items():
            if name not in self.base:
                raise MotionCaptureError(f"{name!r} is not a trackable (known: {self.names})")
            left = self.camera_view(name, R, p)
            k = left.shape[1]
            if cfg.marker_noise > 0:
                left = left + rng.normal(0.0, cfg.marker_noise, left.shape)
            seen = rng.random((F, k)) >= cfg.marker_dropout if cfg.marker_dropout > 0 else np.ones((F, k), bool)
            seen &= frame_ok[:, None]
            # eq. 3.14 (right-handed camera frame) and the calibrated T_base^camera:
            # the raw markers in the base frame, as the grasp code hands them on
            mb = left @ self._A_pos + tbc
            mb[~seen] = np.nan
            raw.append(mb)
            fit = seen.sum(axis=1) >= 3
            pos = np.full((F, 3), np.nan)
            quat = np.full((F, 4), np.nan)
            if fit.any():
                # the tracking software's rigid-body fit, in its left-handed
                # frame: marker base positions and observations both z-reversed
                q_l, p_l = horn_fit(self.base[name] @ Z_FLIP, np.where(seen[..., None], left, 0.0),
                                    seen.astype(float))
                # §3.3.2 + eqs. 3.14-3.16: T_base^object = T_base^camera T_camera^object
                q_bo = q_l @ self._M_quat.T
                q_bo *= np.where(q_bo[:, 3:4] < 0, -1.0, 1.0)
                pos[fit] = (p_l @ self._A_pos + tbc)[fit]
                quat[fit] = q_bo[fit]
            # frames without a fit hold the last available pose (§3.4.2)
            src = np.maximum.accumulate(np.where(fit, np.arange(F), -1))
            held = src >= 0
            pos[held], quat[held] = pos[src[held]], quat[src[held]]
            last = self._last[name]
            if last is not None:
                pos[~held], quat[~held] = last
            if held.any():
                self._last[name] = (pos[-1].copy(), quat[-1].copy())
            # eqs. 3.17-3.18: expected markers, each correlated with the nearest
            # raw marker within match_radius (else unmatched: NaN)
            Rq = _rotation_from_quat(np.where(np.isnan(quat), [0.0, 0.0, 0.0, 1.0], quat))
            me = np.matmul(Rq, self.base[name].T).transpose(0, 2, 1) + pos[:, None, :]
            d = np.linalg.norm(me[:, :, None, :] - mb[:, None, :, :], axis=-1)   # (F, k, k)
            d[np.isnan(d)] = np.inf
            err = d.min(axis=2)
            err[(err > cfg.match_radius) | ~fit[:, None]] = np.nan
            out_p[name], out_q[name], out_e[name], out_tr[name] = pos, quat, err, fit
        markers = np.concatenate(raw, axis=1) if raw else np.zeros((F, 0, 3))
        return dict(t=np.asarray(t, float), frame_updated=frame_ok, markers=markers, position=out_p, quaternion=out_q,
                    marker_error=out_e, tracked=out_tr)


def reference_record(base: np.ndarray, fr: dict, name: str, match_radius: float) -> dict:
    """The environment's trackable record (eqs. 3.17-3.18) as it was computed
    in numpy: expected markers from the held pose, each matched to its
    nearest raw marker within ``match_radius``."""
    q_xyzw = fr["quaternion"][name]
    R = _rotation_from_quat(q_xyzw)
    expected = np.einsum("fij,kj->fki", R, base) + fr["position"][name][:, None, :]
    raw = fr["markers"]
    d = np.linalg.norm(expected[:, :, None, :] - raw[:, None, :, :], axis=-1)
    d = np.where(np.isnan(d), np.inf, d)
    nearest = d.argmin(axis=2)
    dist = np.take_along_axis(d, nearest[..., None], axis=2)[..., 0]
    actual = np.take_along_axis(raw, nearest[..., None].repeat(3, -1), axis=1)
    unmatched = dist > match_radius
    return {"expected": expected, "actual": np.where(unmatched[..., None], np.nan, actual),
            "dist": np.where(unmatched, np.nan, dist)}
