"""Simulated motion capture: the OptiTrack path of thesis §3.1.2–§3.3 from
marker to robot base frame, for the simulated test bed.

What the real test bed does, and what this module reproduces step by step:

1. Retro-reflective markers fixed on each object (three or more, not
   collinear; §3.1.2) are seen by the overhead cameras at about 100 Hz.
2. The tracking software returns marker positions and each trackable's pose
   in its LEFT-handed camera frame (§3.2.1); here a camera frame is placed in
   the scene (``TrackerConfig.camera_*``), positions get Gaussian noise, and
   markers drop out at random (occlusion), whole frames too.
3. The trackable's pose is the rigid-body fit of its marker base positions
   to the seen markers (Horn's closed-form quaternion fit, the least-squares
   optimum the tracking software computes; needs at least three markers).
4. Left- to right-handed: positions by eq. 3.14, the quaternion by the z
   reflection of §3.3.2 (``rotations.quat_left_to_right``; see its docstring
   for how that relates to eq. 3.11 as printed), R(ε) by eq. 3.12, giving
   T_camera^object (eq. 3.15).
5. T_base^object = T_base^camera T_camera^object (eq. 3.16), with
   T_base^camera the *calibrated* estimate (§3.2.3), which differs from the
   truth by a small calibration error drawn once per session.
6. Accuracy bookkeeping: expected markers m_e = H T_base^object m_b (eq. 3.17),
   each correlated with the nearest raw marker m_a, and m_err = ‖m_e − m_a‖
   (eq. 3.18), unmatched (NaN) when no raw marker is within ``match_radius``.
7. Per frame a flag says whether camera data arrived; a trackable that could
   not be fitted keeps its last pose ("copied from the last available
   update", §3.4.2) and its ``tracked`` flag is False.

Another part of the project (``wam_bridge.tracking``) implements the real
NatNet client; this module is self-contained so that the simulation does not
depend on it (the two share the conventions: positions in metres, quaternions
x, y, z, w as NatNet streams them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import wamctl

from .errors import MotionCaptureError
from .rotations import Z_FLIP, matrix_from_rotation_vector


@dataclass(frozen=True)
class TrackerConfig:
    """The simulated tracking system. Defaults: the thesis's 100 Hz cameras
    (§3.1.2) and sub-millimetre accuracy (§3.2)."""

    rate_hz: float = 100.0
    marker_noise: float = 0.0003        # m, standard deviation per axis
    marker_dropout: float = 0.02        # probability that one marker is missing in one frame
    frame_dropout: float = 0.0          # probability that a whole camera frame is missing
    calibration_error: tuple[float, float] = (0.001, 0.001)  # (m, rad) std of the T_base^camera estimate
    match_radius: float = 0.01          # m: an expected marker further than this from every raw marker is unmatched
    # True camera frame (right-handed version), in the base frame: origin and
    # a rotation vector. Default: origin above and beside the table, camera y
    # axis pointing up (Motive's Y-up convention), x along the table's -y.
    camera_origin: tuple[float, float, float] = (0.5, 1.2, 1.4)
    camera_rotvec: tuple[float, float, float] = (1.2091995761561452, 1.2091995761561452, 1.2091995761561452)

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise MotionCaptureError(f"tracking rate_hz must be positive, got {self.rate_hz}")
        if self.marker_noise < 0:
            raise MotionCaptureError(f"marker_noise must be >= 0, got {self.marker_noise}")
        for name in ("marker_dropout", "frame_dropout"):
            p = getattr(self, name)
            if not 0.0 <= p < 1.0:
                raise MotionCaptureError(f"{name} must be in [0, 1), got {p}")
        if len(self.calibration_error) != 2 or min(self.calibration_error) < 0:
            raise MotionCaptureError(f"calibration_error must be (metres, radians) >= 0, got {self.calibration_error}")

    def true_base_to_camera(self) -> np.ndarray:
        """T_base^camera (4x4) of the right-handed camera frame, the truth."""
        T = np.eye(4)
        T[:3, :3] = matrix_from_rotation_vector(np.asarray(self.camera_rotvec, dtype=float))
        T[:3, 3] = self.camera_origin
        return T


def check_marker_layout(name: str, markers: np.ndarray) -> np.ndarray:
    """A trackable needs three or more markers, no three of them collinear
    (§3.1.2: otherwise the orientation is ill-defined when only three are seen)."""
    m = np.asarray(markers, dtype=float)
    if m.ndim != 2 or m.shape[1] != 3 or m.shape[0] < 3:
        raise MotionCaptureError(f"trackable {name!r}: need at least 3 markers of 3 coordinates, got shape {m.shape}")
    k = m.shape[0]
    for i in range(k):
        for j in range(i + 1, k):
            for l in range(j + 1, k):
                area = np.linalg.norm(np.cross(m[j] - m[i], m[l] - m[i]))
                if area < 1e-5:  # m²: a triangle this thin gives no orientation
                    raise MotionCaptureError(f"trackable {name!r}: markers {i}, {j}, {l} are collinear")
    return m


@dataclass
class TrackedFrames:
    """The frames of one environment step, as the test bed records them
    (§3.4.2). Arrays have one row per camera frame."""

    t: np.ndarray                  # (F,) s
    frame_updated: np.ndarray      # (F,) bool: camera data arrived in this frame
    markers: np.ndarray            # (F, k, 3) raw markers in the base frame, NaN where dropped
    position: dict[str, np.ndarray]     # name -> (F, 3) trackable position in the base frame
    quaternion: dict[str, np.ndarray]   # name -> (F, 4) x, y, z, w in the base frame
    marker_error: dict[str, np.ndarray]  # name -> (F, k_name) eq. 3.18, NaN where a marker was not seen
    tracked: dict[str, np.ndarray]      # name -> (F,) bool: pose fitted in this frame (else held)
    # eqs. 3.17-3.18 as the database records them (B.3 mepos, mapos, merr):
    marker_expected: dict[str, np.ndarray]  # name -> (F, k_name, 3) m_e = T_base^object m_b (held pose)
    marker_actual: dict[str, np.ndarray]    # name -> (F, k_name, 3) the raw marker matched to m_e, NaN if none
    marker_match_error: dict[str, np.ndarray]  # name -> (F, k_name) ‖m_e − m_a‖, NaN where unmatched


class MarkerTracker:
    """Simulated cameras + tracking software + the test bed's transformation
    into the robot base frame. One instance per environment; ``start`` begins
    a session (a new calibration estimate, no pose yet).

    The per-frame arithmetic runs in C++ (``wamctl.mocap_observe``, see
    control/include/wamctl/mocap_sim.hpp): an environment step has ten
    frames and the numpy version spent more time in array overhead than
    MuJoCo spent stepping. The random draws stay here, from the caller's
    generator, in the order the numpy reference (tests/env/mocap_reference.py)
    draws them, and the tests check that both give the same frames."""

    def __init__(self, config: TrackerConfig, trackables: dict[str, np.ndarray]):
        self.config = config
        self.names = list(trackables)
        self.base = {n: np.ascontiguousarray(check_marker_layout(n, m)) for n, m in trackables.items()}
        for n, m in self.base.items():
            if len(m) > wamctl.MOCAP_MAX_MARKERS:
                raise MotionCaptureError(f"trackable {n!r}: {len(m)} markers, at most {wamctl.MOCAP_MAX_MARKERS}")
        self.T_base_camera_true = config.true_base_to_camera()
        self._t_cb = self.T_base_camera_true[:3, 3]
        self._A_left = (Z_FLIP @ self.T_base_camera_true[:3, :3].T).T   # row vectors: x @ A = S R_bcᵀ x
        self._set_calibration(self.T_base_camera_true.copy())
        self._held = {n: wamctl.MocapHeld() for n in self.names}
        #: a saved calibration's T_base^camera: when set, every session uses it
        #: as the estimate instead of drawing a calibration error
        self.fixed_estimate: np.ndarray | None = None

    # ------------------------------------------------------------------
    def start(self, rng: np.random.Generator) -> None:
        """New session: calibrate (§3.2.3), i.e. draw this session's error of
        the estimated T_base^camera (or take ``fixed_estimate``, a saved
        calibration), and forget the last poses."""
        et, er = self.config.calibration_error
        T = self.T_base_camera_true.copy()
        if self.fixed_estimate is not None:
            T = np.array(self.fixed_estimate, dtype=float)
        elif et > 0 or er > 0:
            dR = matrix_from_rotation_vector(rng.normal(0.0, er, 3)) if er > 0 else np.eye(3)
            T[:3, :3] = dR @ T[:3, :3]
            T[:3, 3] += rng.normal(0.0, et, 3) if et > 0 else 0.0
        self._set_calibration(T)
        self._held = {n: wamctl.MocapHeld() for n in self.names}

    def _set_calibration(self, T: np.ndarray) -> None:
        self.T_base_camera = T
        self._camera = wamctl.MocapCamera(self.T_base_camera_true, T, self.config.match_radius)

    def seed_pose(self, name: str, position: np.ndarray, quaternion: np.ndarray) -> None:
        """Set the held pose of a trackable (used before its first fit);
        quaternion (x, y, z, w)."""
        self._held[name].set(np.asarray(position, float), np.asarray(quaternion, float))

    # ------------------------------------------------------------------
    def camera_view(self, name: str, R: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The trackable's marker positions as the tracking software reports
        them: in the LEFT-handed camera frame, noise free. R (F, 3, 3), p (F, 3)
        are the object's true poses in the base frame."""
        world = np.matmul(R, self.base[name].T).transpose(0, 2, 1) + p[:, None, :]
        return (world - self._t_cb) @ self._A_left        # S R_bcᵀ (x - t): reverse z (§3.2.1)

    def draw_frames(self, frames: int, rng: np.random.Generator) -> np.ndarray | None:
        """Which of the next camera frames arrive (None: all of them)."""
        p = self.config.frame_dropout
        return rng.random(frames) >= p if p > 0 else None

    def observe_trackable(self, name: str, pose: np.ndarray, rng: np.random.Generator,
                          frame_ok: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """One trackable over F frames (``pose`` (F, 12): position, then R
        row-major; ``frame_ok`` from :meth:`draw_frames`): the arrays of
        ``wamctl.mocap_observe`` (raw, fit, position, quaternion x y z w and
        w x y z, expected, actual, dist, fit_error). The environments' hot
        path; :meth:`observe` is the general form."""
        if name not in self.base:
            raise MotionCaptureError(f"{name!r} is not a trackable (known: {self.names})")
        F = len(pose)
        if pose.shape != (F, 12):
            raise MotionCaptureError(f"pose of {name!r}: expected (F, 12) rows of position + R, got {pose.shape}")
        cfg = self.config
        k = len(self.base[name])
        noise = rng.normal(0.0, cfg.marker_noise, (F, k, 3)) if cfg.marker_noise > 0 else None
        u = rng.random((F, k)) if cfg.marker_dropout > 0 else None
        return wamctl.mocap_observe(self._camera, self._held[name], self.base[name], np.ascontiguousarray(pose),
                                    noise, u, cfg.marker_dropout, frame_ok)

    def observe(self, t: np.ndarray, poses: dict[str, "tuple[np.ndarray, np.ndarray] | np.ndarray"],
                rng: np.random.Generator) -> TrackedFrames:
        """Camera frames at times ``t`` (F,) of the trackables in view, at
        their true poses in the base frame: ``poses[name]`` is either
        ``(R (F, 3, 3), p (F, 3))`` or an (F, 12) array of position then R
        row-major (what ``wamctl.sim.run_frames`` records). The frames' raw
        markers are those of the trackables in view, in the order of
        ``poses``."""
        F = len(t)
        frame_ok = self.draw_frames(F, rng)
        raw = []
        out_p, out_q, out_e, out_tr, out_me, out_ma, out_md = {}, {}, {}, {}, {}, {}, {}
        for name, pose in poses.items():
            if isinstance(pose, tuple):
                R, p = pose
                pose = np.concatenate([np.asarray(p, float).reshape(F, 3), np.asarray(R, float).reshape(F, 9)], axis=1)
            r = self.observe_trackable(name, pose, rng, frame_ok)
            raw.append(r["raw"])
            out_p[name], out_q[name], out_e[name], out_tr[name] = r["position"], r["quaternion"], r["fit_error"], r["fit"]
            out_me[name], out_ma[name], out_md[name] = r["expected"], r["actual"], r["dist"]
        markers = np.concatenate(raw, axis=1) if len(raw) > 1 else raw[0] if raw else np.zeros((F, 0, 3))
        return TrackedFrames(np.asarray(t, float), np.ones(F, bool) if frame_ok is None else frame_ok, markers,
                             out_p, out_q, out_e, out_tr, out_me, out_ma, out_md)
