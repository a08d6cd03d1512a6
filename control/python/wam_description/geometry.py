"""Frames and inertials derived from the description, shared by the URDF and
MJCF generators so that both carry exactly the same numbers.

URDF/MJCF link frames: link i's frame is frame i-1 of the D-H chain turned by
q_i about its z axis (the joint frame). The constant part of D-H row i,
C_i = Tz(d_i) Tx(a_i) Rx(alpha_i) (eq. 2.2 with theta = 0), is the origin of
joint i+1 in link i's frame, so that frame i = joint frame i · C_i.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import Link, Robot


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def dh_constant(a: float, d: float, alpha: float) -> np.ndarray:
    """C = Tz(d) Tx(a) Rx(alpha), the joint-independent part of eq. 2.2."""
    T = np.eye(4)
    T[:3, :3] = rot_x(alpha)
    T[:3, 3] = (a, 0.0, d)
    return T


def link_inertial(link: Link) -> tuple[np.ndarray, np.ndarray]:
    """Link COM and inertia tensor about the COM, both in the link's joint
    frame (the D-H numbers are in frame i = joint frame · C_i)."""
    C = dh_constant(link.a, link.d, link.alpha)
    R = C[:3, :3]
    com = C[:3, :3] @ link.com + C[:3, 3]
    return com, R @ link.inertia_com @ R.T


def box_inertia(m: float, half: np.ndarray) -> np.ndarray:
    x, y, z = 2 * np.asarray(half)
    return m / 12.0 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])


def shift_inertia(I_com: np.ndarray, m: float, r: np.ndarray) -> np.ndarray:
    """Parallel-axis theorem for the inertia TENSOR: about a point at -r from the COM."""
    r = np.asarray(r)
    return I_com + m * (r @ r * np.eye(3) - np.outer(r, r))


def quat_xyzw_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of unit quaternion(s) ``(e1, e2, e3, e4) = (x, y, z, w)``
    (eq. 3.12), vectorised over leading axes; callers check the norm."""
    e1, e2, e3, e4 = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    R = np.empty(np.shape(e1) + (3, 3))
    R[..., 0, 0] = 1 - 2 * e2 * e2 - 2 * e3 * e3
    R[..., 0, 1] = 2 * (e1 * e2 - e3 * e4)
    R[..., 0, 2] = 2 * (e1 * e3 + e2 * e4)
    R[..., 1, 0] = 2 * (e1 * e2 + e3 * e4)
    R[..., 1, 1] = 1 - 2 * e1 * e1 - 2 * e3 * e3
    R[..., 1, 2] = 2 * (e2 * e3 - e1 * e4)
    R[..., 2, 0] = 2 * (e1 * e3 - e2 * e4)
    R[..., 2, 1] = 2 * (e2 * e3 + e1 * e4)
    R[..., 2, 2] = 1 - 2 * e1 * e1 - 2 * e2 * e2
    return R


def mat_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Rotation matrix to a unit quaternion (w, x, y, z), Shepperd's method."""
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0] * 4
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.array(q)
    return q if q[0] >= 0 else -q


def mat_to_rpy(R: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (R = Rz(y) Ry(p) Rx(r))."""
    p = np.arcsin(-np.clip(R[2, 0], -1, 1))
    if abs(np.cos(p)) > 1e-9:
        r = np.arctan2(R[2, 1], R[2, 2])
        y = np.arctan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything in yaw
        r = 0.0
        y = np.arctan2(-R[0, 1], R[1, 1])
    return np.array([r, p, y])


# --------------------------------------------------------------------------
# The hand as bodies


@dataclass(frozen=True)
class HandBody:
    """One rigid body of the hand: its pose in its parent body, the joint at
    its origin (if any), its inertial in its own frame and its box geometry."""

    name: str
    parent: str  # "palm" or another HandBody name
    pos: np.ndarray
    rot: np.ndarray
    joint: str | None
    axis: np.ndarray | None
    joint_range: tuple[float, float] | None
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    box_center: np.ndarray
    box_half: np.ndarray
    is_tip: bool = False


def hand_bodies(robot: Robot) -> list[HandBody]:
    """Finger bodies (knuckles, inner and outer links) in the palm frame
    (= frame 5). Finger link frames: x along the link (radially out when
    open), z the palm normal at zero; closing turns about -y, toward +z."""
    h = robot.hand
    bodies: list[HandBody] = []
    hz = h.finger_axis_z - h.knuckle_z
    width, thick, tipt = h.link_width, h.link_thickness, h.tip_thickness
    Li, Lo = h.inner_length, h.outer_length
    closing = np.array([0.0, -1.0, 0.0])
    inner_range = tuple(h.inner_range)
    outer_range = (inner_range[0] * h.outer_ratio, inner_range[1] * h.outer_ratio)

    def finger(prefix: str, parent: str, pos: np.ndarray, yaw: float) -> None:
        inner_half = np.array([Li / 2, width / 2, thick / 2])
        bodies.append(HandBody(
            f"{prefix}_inner", parent, pos, rot_z(yaw), f"{prefix}_inner", closing, inner_range,
            h.inner_mass, np.array([Li / 2, 0, 0]), box_inertia(h.inner_mass, inner_half),
            np.array([Li / 2, 0, 0]), inner_half))
        outer_half = np.array([Lo / 2, width / 2, tipt / 2])
        bodies.append(HandBody(
            f"{prefix}_outer", f"{prefix}_inner", np.array([Li, 0, 0]), rot_y(-h.outer_bend),
            f"{prefix}_outer", closing, outer_range,
            h.outer_mass, np.array([Lo / 2, 0, 0]), box_inertia(h.outer_mass, outer_half),
            np.array([Lo / 2, 0, 0]), outer_half, is_tip=True))

    for i, sign in ((1, -1.0), (2, 1.0)):
        kn = f"f{i}_knuckle"
        half = np.array([0.0123, h.knuckle_radius / 2 + 0.0123, hz / 2 + 0.005])
        center = np.array([0.0, -h.knuckle_radius / 2, hz / 2])
        bodies.append(HandBody(
            kn, "palm", np.array([sign * h.spread_offset, 0.0, h.knuckle_z]), np.eye(3),
            f"f{i}_spread", np.array([0.0, 0.0, sign]), tuple(h.spread_range),
            h.knuckle_mass, center, box_inertia(h.knuckle_mass, half), center, half))
        finger(f"f{i}", kn, np.array([0.0, -h.knuckle_radius, hz]), -np.pi / 2)
    finger("f3", "palm", np.array([0.0, h.thumb_offset, h.finger_axis_z]), np.pi / 2)
    return bodies


def hand_body_poses(robot: Robot, spread: float = 0.0, inner: tuple[float, float, float] = (0, 0, 0)
                    ) -> dict[str, np.ndarray]:
    """4x4 pose of every hand body in the palm frame, for spread and inner
    angles (outer = inner · outer_ratio, the BH8-280 coupling)."""
    poses = {"palm": np.eye(4)}
    angles = {"f1_spread": spread, "f2_spread": spread}
    for i, q in enumerate(inner, start=1):
        angles[f"f{i}_inner"] = q
        angles[f"f{i}_outer"] = q * robot.hand.outer_ratio
    for b in hand_bodies(robot):
        T = np.eye(4)
        T[:3, :3] = b.rot
        T[:3, 3] = b.pos
        if b.joint is not None:
            J = np.eye(4)
            ax = b.axis
            th = angles.get(b.joint, 0.0)
            K = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
            J[:3, :3] = np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K
            T = T @ J
        poses[b.name] = poses[b.parent] @ T
    return poses


@dataclass(frozen=True)
class PalmInertial:
    mass: float
    com: np.ndarray
    inertia: np.ndarray


def palm_inertial(robot: Robot) -> PalmInertial:
    """Solve the palm's mass and COM so that the whole hand, fingers open (all
    zero), has the thesis's 1.2 kg at [0, 0, -0.04] m in frame 5; the palm's
    inertia is that of a solid cylinder of its mass and envelope (wam.toml,
    decision D4)."""
    h = robot.hand
    poses = hand_body_poses(robot)
    bodies = hand_bodies(robot)
    m_p = h.mass - sum(b.mass for b in bodies)
    if m_p <= 0:
        raise ValueError("finger masses exceed the hand's mass")
    coms = [poses[b.name][:3, :3] @ b.com + poses[b.name][:3, 3] for b in bodies]
    c = np.asarray(h.com, dtype=float)
    com_p = (h.mass * c - sum(b.mass * p for b, p in zip(bodies, coms))) / m_p
    r, length = h.palm_radius, h.palm_bottom_z - h.mount_z + (0.0 - h.palm_bottom_z)
    Ixx = m_p * (3 * r * r + length * length) / 12.0
    return PalmInertial(m_p, com_p, np.diag([Ixx, Ixx, m_p * r * r / 2.0]))


def hand_composite(robot: Robot) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, COM and inertia tensor about the COM of the whole hand, fingers
    open, in frame 5: what the lumped (controller) model carries."""
    palm = palm_inertial(robot)
    poses = hand_body_poses(robot)
    parts = [(palm.mass, palm.com, palm.inertia)]
    for b in hand_bodies(robot):
        R, t = poses[b.name][:3, :3], poses[b.name][:3, 3]
        parts.append((b.mass, R @ b.com + t, R @ b.inertia @ R.T))
    m = sum(p[0] for p in parts)
    c = sum(p[0] * p[1] for p in parts) / m
    I = sum(shift_inertia(p[2], p[0], p[1] - c) for p in parts)
    return m, c, I


@dataclass(frozen=True)
class Capsule:
    """A link's envelope for object avoidance (thesis §4.1): the segment a–b
    (m, in the URDF link frame) swept by a sphere of ``radius`` (m)."""

    link: str
    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float
    hand: bool = False  # the hand may reach a grasp target; the arm may not


def _enclosing(center: np.ndarray, axis: np.ndarray, half: float, cross: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The capsule around a solid of half length ``half`` along the unit
    ``axis`` whose cross-section fits in a disc of radius ``cross``: its
    segment stops short of the solid's ends by cross/2, so the rim corners
    (half, cross) lie on the capsule (radius √(cross² + (cross/2)²) ≈ 1.12
    cross); a flat solid (half < cross/2) gets a sphere."""
    s = max(half - cross / 2.0, 0.0)
    radius = float(np.hypot(cross, half - s))
    return center - s * axis, center + s * axis, radius


def collision_capsules(robot: Robot) -> list[Capsule]:
    """The capsules enclosing every moving link's collision geoms (the base is
    fixed to the table and left out) and, with the hand, its palm in the tool
    frame (mounting face to palm centre). The fingers are left out: their
    joints are the hand's, unknown to the arm's controller."""
    out: list[Capsule] = []
    for g in robot.geoms:
        if g.link == "base":
            continue
        if g.type in ("capsule", "cylinder"):
            p0, p1 = np.asarray(g.fromto[:3], float), np.asarray(g.fromto[3:], float)
            if g.type == "capsule":
                a, b, r = p0, p1, g.radius
            else:
                length = float(np.linalg.norm(p1 - p0))
                axis = (p1 - p0) / length if length > 0 else np.array([0.0, 0.0, 1.0])
                a, b, r = _enclosing((p0 + p1) / 2, axis, length / 2, g.radius)
        elif g.type == "box":
            half = np.asarray(g.size, float)
            k = int(np.argmax(half))
            cross = float(np.hypot(*np.delete(half, k)))
            a, b, r = _enclosing(np.asarray(g.pos, float), np.eye(3)[k], float(half[k]), cross)
        else:  # sphere
            a = b = np.asarray(g.pos, float)
            r = g.radius or g.size[0]
        out.append(Capsule(g.link, tuple(map(float, a)), tuple(map(float, b)), float(r)))
    if robot.with_hand:
        h = robot.hand
        half = -h.mount_z / 2.0
        a, b, r = _enclosing(np.array([0.0, 0.0, h.mount_z / 2.0]), np.array([0.0, 0.0, 1.0]), half, h.palm_radius)
        out.append(Capsule("tool", tuple(map(float, a)), tuple(map(float, b)), float(r), hand=True))
    return out
