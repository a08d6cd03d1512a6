"""Rotations as the thesis writes them: axis-angle (the tool configuration
vector u, eqs. 2.3-2.11), unit quaternions (eqs. 3.10-3.13) and the
left-to-right-handed conversions of the tracking data (eqs. 3.11, 3.14).

Pure NumPy functions; no robot model here (see ``wam_env.kinematics``).

Quaternion order
----------------
Every quaternion in this module is in the thesis's order
(ε1, ε2, ε3, ε4) = (x, y, z, w): the vector part first, the scalar last
(eq. 3.10). That is also SciPy's and Rerun's order. MuJoCo uses (w, x, y, z);
convert at that boundary with :func:`xyzw_to_wxyz` / :func:`wxyz_to_xyzw`.
Quaternions are Hamilton quaternions: ``matrix_from_quat(quat_multiply(a, b))
== matrix_from_quat(a) @ matrix_from_quat(b)``.

Why own code rather than ``scipy.spatial.transform.Rotation``: these functions
are the thesis's equations, named and cited so the controller, the bridge and
the database can be checked line by line against the text, and the two
singular cases of the axis-angle extraction (θ = 0 and θ = π, "the axis-angle
method has singularities at 0 and 180 degrees", §2.1.1) need a documented,
deterministic choice of axis. The tests check every function against SciPy.
"""

from __future__ import annotations

import math

import numpy as np
from wam_description.geometry import quat_xyzw_to_mat

#: The z flip S = diag(1, 1, -1) that turns the left-handed camera frame into
#: a right-handed one (§3.2.1: "we choose to reverse the z-axis").
Z_FLIP = np.diag([1.0, 1.0, -1.0])

# Below this angle the axis-angle extraction uses the series of θ/sin θ
# instead of dividing by sin θ (eq. 2.6); the series error at 1e-4 rad is
# θ⁴·7/360 ≈ 2e-18, below double precision.
_SMALL_ANGLE = 1e-4
# sin θ below this is rounding noise of a rotation matrix (4 ulp of 1): at
# θ = π the sign of K̂ is then a convention, not information in R.
_PI_NOISE = 4.0 * np.finfo(float).eps


def _as_matrix(R, name: str = "R") -> np.ndarray:
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"{name} must be a 3x3 rotation matrix, got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise ValueError(f"{name} has non-finite entries")
    return R


def _as_vector(v, n: int, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} has non-finite entries")
    return v


def _as_quat(q, name: str = "q") -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f"{name} must be a quaternion (x, y, z, w) of shape (..., 4), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{name} has non-finite entries")
    return q


def skew(v) -> np.ndarray:
    """[v]×, the matrix of the cross product v × (·)."""
    x, y, z = _as_vector(v, 3, "v")
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vee(R) -> np.ndarray:
    """(r32 - r23, r13 - r31, r21 - r12): the vector of eq. 2.6's bracket,
    equal to 2 sin θ K̂ for a rotation matrix."""
    R = _as_matrix(R)
    return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


# --------------------------------------------------------------------------
# Axis-angle and the tool configuration vector (§2.1.1)


def matrix_from_axis_angle(axis, theta: float) -> np.ndarray:
    """R from a unit axis K̂ and an angle θ (eq. 2.11, Rodrigues' formula).

    ``axis`` must be a unit vector; v_θ = 1 - cos θ is evaluated as
    2 sin²(θ/2), which keeps its precision for small θ.
    """
    k = _as_vector(axis, 3, "axis")
    n = np.linalg.norm(k)
    if abs(n - 1.0) > 1e-9:
        raise ValueError(f"axis must be a unit vector, got norm {n!r}")
    kx, ky, kz = k
    c, s = math.cos(theta), math.sin(theta)
    v = 2.0 * math.sin(0.5 * theta) ** 2
    return np.array([
        [kx * kx * v + c, kx * ky * v - kz * s, kx * kz * v + ky * s],
        [kx * ky * v + kz * s, ky * ky * v + c, ky * kz * v - kx * s],
        [kx * kz * v - ky * s, ky * kz * v + kx * s, kz * kz * v + c],
    ])


def axis_angle_from_rotation_vector(phi) -> tuple[np.ndarray, float]:
    """(K̂, θ) from the orientation part φ = θ K̂ of u (eqs. 2.9, 2.10).

    Eq. 2.9 allows either root; this takes θ = +|φ| ≥ 0, so K̂ = φ/θ.
    For φ = 0 the axis is arbitrary and (0, 0, 1) is returned.
    """
    phi = _as_vector(phi, 3, "phi")
    theta = float(np.linalg.norm(phi))
    if theta == 0.0:
        return np.array([0.0, 0.0, 1.0]), 0.0
    return phi / theta, theta


def matrix_from_rotation_vector(phi) -> np.ndarray:
    """R from φ = θ K̂ (eqs. 2.9-2.11). φ = 0 gives the identity."""
    k, theta = axis_angle_from_rotation_vector(phi)
    return matrix_from_axis_angle(k, theta)


def axis_angle_from_matrix(R) -> tuple[np.ndarray, float]:
    """(K̂, θ) with θ in [0, π] from a rotation matrix (eqs. 2.5, 2.6), robustly.

    - θ = atan2(|vee(R)|/2, (tr R - 1)/2): the same angle as eq. 2.5's acos,
      but accurate near 0 and π where acos loses half the digits.
    - K̂ as eq. 2.6 (vee(R) / 2 sin θ) while θ ≤ π/2. Beyond that sin θ → 0
      makes eq. 2.6 divide noise by noise, so K̂ comes from the symmetric part,
      (R + Rᵀ)/2 - cos θ·I = (1 - cos θ) K̂ K̂ᵀ (its largest column), signed so
      that K̂ · vee(R) ≥ 0 (i.e. θ ≥ 0).
    - θ = 0: the axis is undefined; (0, 0, 1) is returned.
    - θ = π (sin θ within rounding of 0, below 4 ulp): K̂ and -K̂ are the same
      rotation and vee(R) is only rounding noise, so the sign is chosen
      deterministically: the largest-magnitude component of K̂ is positive.
    """
    R = _as_matrix(R)
    w = vee(R)
    s = 0.5 * float(np.linalg.norm(w))  # sin θ
    c = 0.5 * (float(np.trace(R)) - 1.0)  # cos θ
    theta = math.atan2(s, c)
    if theta == 0.0:
        return np.array([0.0, 0.0, 1.0]), 0.0
    if c >= 0.0:  # θ ≤ π/2: eq. 2.6 is well conditioned
        return w / (2.0 * s), theta
    B = 0.5 * (R + R.T) - c * np.eye(3)  # (1 - c) K̂ K̂ᵀ
    j = int(np.argmax(np.diag(B)))
    k = B[:, j] / math.sqrt(B[j, j] * (1.0 - c))  # component j is positive
    k /= np.linalg.norm(k)
    if s > _PI_NOISE and float(k @ w) < 0.0:
        k = -k
    return k, theta


def rotation_vector_from_matrix(R) -> np.ndarray:
    """φ = θ K̂ (the last three entries of u, eq. 2.7), robust at 0 and π.

    Near θ = 0 it returns vee(R)/2 · θ/sin θ with the series of θ/sin θ, so it
    is continuous and exact through the identity.
    """
    R = _as_matrix(R)
    w = vee(R)
    s = 0.5 * float(np.linalg.norm(w))
    c = 0.5 * (float(np.trace(R)) - 1.0)
    theta = math.atan2(s, c)
    if theta < _SMALL_ANGLE:
        return 0.5 * w * (1.0 + theta * theta / 6.0)
    k, theta = axis_angle_from_matrix(R)
    return theta * k


def u_from_transform(T) -> np.ndarray:
    """The tool configuration vector u = [p_x, p_y, p_z, θk_x, θk_y, θk_z]
    (eqs. 2.3-2.7) of a homogeneous transform T (eq. 2.4)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"T must be a 4x4 homogeneous transform, got shape {T.shape}")
    return np.concatenate([T[:3, 3], rotation_vector_from_matrix(T[:3, :3])])


def transform_from_u(u) -> np.ndarray:
    """The homogeneous transform of a tool configuration vector u (inverse of
    eq. 2.7, through eqs. 2.9-2.11)."""
    u = _as_vector(u, 6, "u")
    T = np.eye(4)
    T[:3, :3] = matrix_from_rotation_vector(u[3:])
    T[:3, 3] = u[:3]
    return T


# --------------------------------------------------------------------------
# Quaternions (§3.3.2), order (x, y, z, w) = (ε1, ε2, ε3, ε4)


def xyzw_to_wxyz(q) -> np.ndarray:
    """Thesis/SciPy/Rerun order (x, y, z, w) to MuJoCo's (w, x, y, z)."""
    q = _as_quat(q)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def wxyz_to_xyzw(q) -> np.ndarray:
    """MuJoCo's (w, x, y, z) to the thesis/SciPy/Rerun order (x, y, z, w)."""
    q = _as_quat(q)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def quat_from_axis_angle(axis, theta: float) -> np.ndarray:
    """ε = (K̂ sin(θ/2), cos(θ/2)) (eq. 3.10), order (x, y, z, w)."""
    k = _as_vector(axis, 3, "axis")
    n = np.linalg.norm(k)
    if abs(n - 1.0) > 1e-9:
        raise ValueError(f"axis must be a unit vector, got norm {n!r}")
    return np.concatenate([k * math.sin(0.5 * theta), [math.cos(0.5 * theta)]])


def axis_angle_from_quat(q) -> tuple[np.ndarray, float]:
    """(K̂, θ) with θ in [0, π] from a unit quaternion (inverse of eq. 3.10).

    θ = 2 atan2(|ε1..3|, |ε4|) is accurate at every angle; ε and -ε are the
    same rotation, so the sign of ε4 only flips the axis. θ = 0 gives the axis
    (0, 0, 1).
    """
    q = normalize_quat(_as_vector(q, 4, "q"))
    v, w = q[:3], q[3]
    if w < 0.0:
        v, w = -v, -w
    n = float(np.linalg.norm(v))
    if n == 0.0:
        return np.array([0.0, 0.0, 1.0]), 0.0
    return v / n, 2.0 * math.atan2(n, w)


def matrix_from_quat(q) -> np.ndarray:
    """R(ε) of eq. 3.12; ``q`` in (x, y, z, w) order, batches of shape (..., 4)
    give (..., 3, 3). The quaternion must be of unit norm (checked to 1e-6)."""
    q = _as_quat(q)
    n = np.linalg.norm(q, axis=-1)
    if np.any(np.abs(n - 1.0) > 1e-6):
        raise ValueError(f"quaternion must have unit norm, got norm {n!r}")
    return quat_xyzw_to_mat(q)


def quat_from_matrix_eq313(R) -> np.ndarray:
    """Eq. 3.13 exactly as printed: ε4 = ½√(1 + tr R), ε1..3 = vee(R) / 4ε4.

    Divides by ε4, so it is only usable away from θ = π (ε4 = 0); it raises
    there. Use :func:`quat_from_matrix` in code; this is the reference the
    tests compare it with.
    """
    R = _as_matrix(R)
    e4 = 0.5 * math.sqrt(max(0.0, 1.0 + float(np.trace(R))))
    if e4 < 1e-6:
        raise ValueError(f"eq. 3.13 is singular here (ε4 = {e4:.3g}, rotation near 180°)")
    return np.concatenate([vee(R) / (4.0 * e4), [e4]])


def quat_from_matrix(R) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix, robustly (eq. 3.13
    with Shepperd's branch choice), with ε4 ≥ 0.

    Eq. 3.13 divides by 4ε4, which loses all precision as the rotation nears
    180° (ε4 → 0). Shepperd's method computes whichever of 4ε4², 4ε1², 4ε2²,
    4ε3² is largest from the diagonal (it is at least 1/4 of their sum) and
    divides by that component instead; on the ε4 branch it is eq. 3.13.
    """
    R = _as_matrix(R)
    tr = float(np.trace(R))
    d = np.diag(R)
    # candidates 4ε_i² - 1 + ... : index 3 is ε4, 0..2 are ε1..ε3
    cand = [d[0] - d[1] - d[2], -d[0] + d[1] - d[2], -d[0] - d[1] + d[2], tr]
    i = int(np.argmax(cand))
    q = np.empty(4)
    if i == 3:
        e4 = 0.5 * math.sqrt(1.0 + tr)
        q[:3] = vee(R) / (4.0 * e4)
        q[3] = e4
    else:
        j, k = (i + 1) % 3, (i + 2) % 3
        ei = 0.5 * math.sqrt(1.0 + cand[i])
        q[i] = ei
        q[j] = (R[j, i] + R[i, j]) / (4.0 * ei)
        q[k] = (R[k, i] + R[i, k]) / (4.0 * ei)
        q[3] = (R[k, j] - R[j, k]) / (4.0 * ei)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0.0 else -q


def normalize_quat(q) -> np.ndarray:
    q = _as_quat(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0.0):
        raise ValueError("zero quaternion has no rotation")
    return q / n


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product a ⊗ b, order (x, y, z, w): R(a ⊗ b) = R(a) R(b)."""
    a, b = _as_quat(a, "a"), _as_quat(b, "b")
    av, aw = a[..., :3], a[..., 3:]
    bv, bw = b[..., :3], b[..., 3:]
    v = aw * bv + bw * av + np.cross(av, bv)
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    return np.concatenate([v, w], axis=-1)


def quat_conjugate(q) -> np.ndarray:
    """(-ε1, -ε2, -ε3, ε4)."""
    q = _as_quat(q)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def quat_inverse(q) -> np.ndarray:
    """q⁻¹ = conj(q)/|q|²; for a unit quaternion the conjugate, R(q⁻¹) = R(q)ᵀ."""
    q = _as_quat(q)
    return quat_conjugate(q) / np.sum(q * q, axis=-1, keepdims=True)


def quat_slerp(a, b, t: float) -> np.ndarray:
    """Spherical linear interpolation from a (t = 0) to b (t = 1) along the
    shorter arc (b is negated if a·b < 0, since b and -b are one rotation)."""
    a = normalize_quat(_as_vector(a, 4, "a"))
    b = normalize_quat(_as_vector(b, 4, "b"))
    dot = float(a @ b)
    if dot < 0.0:
        b, dot = -b, -dot
    if dot > 1.0 - 1e-12:  # (nearly) the same rotation: sin Ω → 0, lerp is exact to O(Ω²)
        return normalize_quat(a + t * (b - a))
    omega = math.acos(min(1.0, dot))
    so = math.sin(omega)
    return (math.sin((1.0 - t) * omega) * a + math.sin(t * omega) * b) / so


# --------------------------------------------------------------------------
# Left-handed (tracking camera) to right-handed frames (§3.2.1, §3.3.2)


def position_left_to_right(p) -> np.ndarray:
    """p^r = (p_x, p_y, -p_z) (eq. 3.14): reverse the z axis. (2, 1, 3) -> (2, 1, -3)
    (§3.2.1's example). Batches of shape (..., 3) are accepted."""
    p = np.asarray(p, dtype=float)
    if p.shape[-1:] != (3,):
        raise ValueError(f"p must have shape (..., 3), got {p.shape}")
    return p * np.array([1.0, 1.0, -1.0])


def quat_left_to_right_eq311(q) -> np.ndarray:
    """ε^r = (ε1, ε2, -ε3, ε4), eq. 3.11 exactly as printed.

    What it computes (tests/control/test_kinematics.py proves it):
    R(ε^r) = S R(ε)ᵀ S with S = diag(1, 1, -1). It flips K̂'s z and keeps the
    angle, so it is the z flip of the frames only if the tracker's quaternion,
    put through eq. 3.12, gives the *transpose* of the rotation matrix in its
    left-handed coordinates (i.e. the tracker measures angles by the right-hand
    rule even in its left-handed frame). For a quaternion that eq. 3.12 turns
    into the left-handed matrix R_l itself, use :func:`quat_left_to_right`.
    """
    q = _as_quat(q)
    return q * np.array([1.0, 1.0, -1.0, 1.0])


def quat_left_to_right(q) -> np.ndarray:
    """The quaternion of S R(ε) S, S = diag(1, 1, -1): the rotation between
    the two frames after both have their z axis reversed (§3.3.2's intent),
    = (-ε1, -ε2, ε3, ε4).

    A reflection conjugating a rotation reverses the rotation's sense: the
    axis becomes -S K̂ (equivalently, S K̂ with angle -θ), hence the signs.
    This differs from eq. 3.11 as printed by the sign of the angle; see
    :func:`quat_left_to_right_eq311`.
    """
    q = _as_quat(q)
    return q * np.array([-1.0, -1.0, 1.0, 1.0])


def rotation_left_to_right(R) -> np.ndarray:
    """S R S: a rotation matrix between two left-handed frames expressed
    between the same frames with their z axes reversed."""
    R = _as_matrix(R)
    return Z_FLIP @ R @ Z_FLIP


def transform_left_to_right(T) -> np.ndarray:
    """S₄ T S₄ with S₄ = diag(1, 1, -1, 1): eq. 3.15's T_camera^object from a
    transform between left-handed frames (rotation by S R S, position by
    eq. 3.14)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"T must be a 4x4 homogeneous transform, got shape {T.shape}")
    S4 = np.diag([1.0, 1.0, -1.0, 1.0])
    return S4 @ T @ S4


__all__ = [
    "Z_FLIP", "skew", "vee",
    "matrix_from_axis_angle", "axis_angle_from_rotation_vector", "matrix_from_rotation_vector",
    "axis_angle_from_matrix", "rotation_vector_from_matrix", "u_from_transform", "transform_from_u",
    "xyzw_to_wxyz", "wxyz_to_xyzw", "quat_from_axis_angle", "axis_angle_from_quat",
    "matrix_from_quat", "quat_from_matrix", "quat_from_matrix_eq313", "normalize_quat",
    "quat_multiply", "quat_conjugate", "quat_inverse", "quat_slerp",
    "position_left_to_right", "quat_left_to_right", "quat_left_to_right_eq311",
    "rotation_left_to_right", "transform_left_to_right",
]
