"""Coordinate frames of the tracking data (thesis §3.2.1, §3.3.2, §3.3.3).

Three frames are involved:

* the **stream frame**: the coordinates the tracking server sends. The
  thesis's Tracking Tools API streamed a *left-handed* frame; Motive streams a
  right-handed **Y-up** frame by default and a right-handed Z-up one when its
  "Up Axis" setting is Z (ecosystem.md §5).
* the **camera frame**: the stream frame made right-handed (and, for the
  Y-up default, turned Z-up). All calibration and tracking maths work here.
* the **robot base frame** (D-H frame 0), reached with the calibration
  ``T_base^camera`` (eq. 3.16).

A convention is one fixed orthogonal matrix ``K`` applied to *both* the camera
and the object frame, as the thesis does for the z flip ("reverse the z-axis
on both the camera and object frames", §3.3.2): positions ``p_c = K p_s``
(eq. 3.14 for ``K = diag(1, 1, -1)``), marker base positions
``m_b,c = K m_b,s``, rotations ``R_c = K R_s K^T``. For a quaternion that is
``(det(K) K v, w)``: for the z flip ``(-e1, -e2, e3, e4)``.

.. note:: Eq. 3.11 as printed is ``(e1, e2, -e3, e4)``, the *inverse* of
   ``(-e1, -e2, e3, e4)``. It flips the axis component but keeps the angle,
   while a reflection reverses the sense of rotation too (only footnote 18's
   argument speaks for keeping it). With quaternions that obey eq. 3.12 in the
   stream's own coordinates, only ``(-e1, -e2, e3, e4)`` maps the marker base
   positions onto the measured markers (eqs. 3.17-3.18); the tests check it
   both ways. The printed form would be right only if the tracker reported
   the inverse rotation, which nothing in the thesis says.
"""

from __future__ import annotations

import enum

import numpy as np
from scipy.spatial.transform import Rotation
from wam_description.geometry import quat_xyzw_to_mat

from .errors import FrameConversionError


class CameraConvention(str, enum.Enum):
    """How the streamed coordinates relate to the right-handed camera frame."""

    LEFT_HANDED = "left_handed"
    """The thesis's Tracking Tools frame: left-handed; reverse z (eqs. 3.11, 3.14)."""
    MOTIVE_Y_UP = "y_up"
    """Motive's default: right-handed, Y up; turned to Z up, (x, y, z) -> (x, -z, y)."""
    Z_UP = "z_up"
    """Right-handed Z-up stream (Motive with Up Axis = Z): used as is."""

    @classmethod
    def parse(cls, value: "str | CameraConvention") -> "CameraConvention":
        try:
            return cls(value)
        except ValueError:
            raise FrameConversionError(
                f"camera convention {value!r}: expected one of {', '.join(c.value for c in cls)}") from None


_K = {
    CameraConvention.LEFT_HANDED: np.diag([1.0, 1.0, -1.0]),
    CameraConvention.MOTIVE_Y_UP: np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    CameraConvention.Z_UP: np.eye(3),
}


def convention_matrix(convention: CameraConvention | str) -> np.ndarray:
    """``K`` with ``p_camera = K p_stream`` (a copy)."""
    return _K[CameraConvention.parse(convention)].copy()


def _points(p: np.ndarray | list, what: str) -> np.ndarray:
    a = np.asarray(p, dtype=float)
    if a.shape[-1:] != (3,):
        raise FrameConversionError(f"{what}: expected (..., 3) coordinates, got shape {a.shape}")
    return a


def _quats(q: np.ndarray | list, what: str) -> np.ndarray:
    a = np.asarray(q, dtype=float)
    if a.shape[-1:] != (4,):
        raise FrameConversionError(f"{what}: expected (..., 4) quaternions x, y, z, w, got shape {a.shape}")
    n = np.linalg.norm(a, axis=-1)
    if np.any(~np.isfinite(n)) or np.any(np.abs(n - 1.0) > 1e-3):
        raise FrameConversionError(f"{what}: quaternion(s) not of unit norm (|q| = {n})")
    return a / n[..., None]


# --------------------------------------------------------------------------
# Stream <-> camera


def stream_to_camera_points(p_stream: np.ndarray | list, convention: CameraConvention | str) -> np.ndarray:
    """Positions from the stream frame to the right-handed camera frame
    (eq. 3.14 for the thesis's left-handed frame: ``(x, y, -z)``)."""
    return _points(p_stream, "stream positions") @ convention_matrix(convention).T


def camera_to_stream_points(p_camera: np.ndarray | list, convention: CameraConvention | str) -> np.ndarray:
    """Inverse of :func:`stream_to_camera_points` (what a server would stream)."""
    return _points(p_camera, "camera positions") @ convention_matrix(convention)


def _conj_quat(q: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Quaternion of ``K R(q) K^T``: vector part ``det(K) K v``, same ``w``."""
    out = q.copy()
    out[..., :3] = np.linalg.det(K) * (q[..., :3] @ K.T)
    return out


def stream_to_camera_quaternion(q_stream: np.ndarray | list, convention: CameraConvention | str) -> np.ndarray:
    """Orientation (x, y, z, w) from the stream frame to the right-handed camera
    frame, both the camera and the object frame converted (§3.3.2). For the
    left-handed stream this is eq. 3.11 with the sign correction explained in
    the module docstring: ``(-e1, -e2, e3, e4)``."""
    return _conj_quat(_quats(q_stream, "stream orientation"), convention_matrix(convention))


def camera_to_stream_quaternion(q_camera: np.ndarray | list, convention: CameraConvention | str) -> np.ndarray:
    return _conj_quat(_quats(q_camera, "camera orientation"), convention_matrix(convention).T)


# --------------------------------------------------------------------------
# Quaternions and transforms


def quaternion_to_matrix(eps: np.ndarray | list) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(e1, e2, e3, e4) = (x, y, z, w)``,
    eq. 3.12. Vectorised over leading axes."""
    return quat_xyzw_to_mat(_quats(eps, "quaternion"))


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w, with w >= 0) of a rotation matrix.

    Eq. 3.13 divides by ``4 e4`` and breaks down near 180° rotations, so this
    uses SciPy's branch-selecting conversion instead (same result elsewhere).
    """
    R = np.asarray(R, dtype=float)
    check_rotation(R, "rotation")
    q = Rotation.from_matrix(R).as_quat()
    return np.where(q[..., 3:4] < 0, -q, q)


def check_rotation(R: np.ndarray, what: str, tol: float = 1e-6) -> None:
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (3, 3):
        raise FrameConversionError(f"{what}: expected 3x3 rotation(s), got shape {R.shape}")
    RtR = np.swapaxes(R, -1, -2) @ R
    if not np.all(np.isfinite(R)) or np.max(np.abs(RtR - np.eye(3))) > tol or np.any(np.linalg.det(R) < 0):
        raise FrameConversionError(f"{what}: not a proper rotation (orthonormal with det +1)")


def check_transform(T: np.ndarray, what: str = "transform") -> np.ndarray:
    """Validate a 4x4 homogeneous rigid transform; returns it as floats."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise FrameConversionError(f"{what}: expected a 4x4 homogeneous transform, got shape {T.shape}")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]) or not np.all(np.isfinite(T)):
        raise FrameConversionError(f"{what}: last row must be [0 0 0 1] and entries finite")
    check_rotation(T[:3, :3], what)
    return T


def make_transform(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    T = check_transform(T)
    R, p = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ p)


def apply_transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``H T [p; 1]`` for (..., 3) points (the selection matrix H of eq. 3.5)."""
    pts = _points(points, "points")
    return pts @ T[:3, :3].T + T[:3, 3]


def camera_T_object(position_stream: np.ndarray | list, orientation_stream: np.ndarray | list,
                    convention: CameraConvention | str) -> np.ndarray:
    """``T_camera^object`` from a streamed rigid-body pose, eq. 3.15:
    ``[R(e^r) p^r; 0 1]`` with ``e^r``, ``p^r`` from eqs. 3.11/3.14."""
    p = stream_to_camera_points(position_stream, convention)
    q = stream_to_camera_quaternion(orientation_stream, convention)
    return make_transform(quaternion_to_matrix(q), p)


def base_T_object(T_base_camera: np.ndarray, T_camera_object: np.ndarray) -> np.ndarray:
    """Eq. 3.16: ``T_base^object = T_base^camera T_camera^object``."""
    return check_transform(T_base_camera, "T_base^camera") @ check_transform(T_camera_object, "T_camera^object")
