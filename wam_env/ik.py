"""Inverse kinematics for the environments' Cartesian actions: damped least
squares on the compiled model's Jacobian (eq. 2.12), the Jacobian
approximation of thesis §2.3.3 iterated to a target instead of integrated
along a path.

Why an IK here, when the controller has a Cartesian mode: the thesis's
Cartesian controller on the 4-DOF WAM controls the three orientation
parameters plus ONE selected position axis (§2.3.3, the position mask of
B.4.1); it cannot move the tool to an arbitrary (x, y, z). A policy that
moves the tool in 3-D therefore needs the arm's fourth degree of freedom
spent on position, leaving one degree of freedom for orientation. This
module solves that task-priority problem:

* primary task: the tool position (3 rows of the Jacobian), DLS;
* secondary task, in the primary task's null space (one dimension on the
  4-DOF arm): either a value of one joint (:meth:`ArmIK.position_joint`;
  the environments' Cartesian action sets J3, the upper arm's rotation,
  which swivels the elbow and turns the hand about the tool point), or the
  approach vector (tool z, thesis fn. 1) as close as the arm allows to a
  direction (:meth:`ArmIK.position_approach`, used for start poses).

What the 4-DOF arm cannot do: tilt the approach within the vertical plane
through the base axis and the tool independently of the tool position. With
J3 = 0 the arm is planar and J1, J2, J4 fix position and in-plane pitch
together; J3 tilts the approach sideways. Keeping J3 at 0 gives the approach
closest to vertical.

On the 7-DOF arm, :meth:`ArmIK.pose` solves the full 6-D pose (used for
start configurations; its Cartesian actions go to the controller's 6-D
Cartesian mode directly).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import wamctl


@dataclass(frozen=True)
class IKConfig:
    damping: float = 1e-4            # λ² of the primary task (m²)
    secondary_damping: float = 1e-3  # λ² of the secondary task
    limit_margin: float = 0.03       # rad kept from every joint limit
    tolerance: float = 1e-5          # m: stop iterating below this position error


def approach_direction(position: np.ndarray, pitch: float) -> np.ndarray:
    """Unit approach vector for a tool at ``position`` (base frame): tilted by
    ``pitch`` from straight down (−z) towards the horizontal direction away
    from the base axis."""
    r = np.array([position[0], position[1], 0.0])
    n = np.linalg.norm(r)
    r = r / n if n > 1e-6 else np.array([1.0, 0.0, 0.0])
    return np.sin(pitch) * r - np.cos(pitch) * np.array([0.0, 0.0, 1.0])


def approach_pitch(position: np.ndarray, approach: np.ndarray) -> float:
    """Inverse of :func:`approach_direction` for the in-plane part of
    ``approach``: the pitch (rad) of the approach vector's projection on the
    vertical plane through the base axis and ``position``."""
    r = np.array([position[0], position[1], 0.0])
    n = np.linalg.norm(r)
    r = r / n if n > 1e-6 else np.array([1.0, 0.0, 0.0])
    return float(np.arctan2(approach @ r, -approach[2]))


class ArmIK:
    """DLS IK on the controller's own model (``wamctl.ArmModel``), so that
    the targets it produces are the ones the controller will track."""

    def __init__(self, arm_model: "wamctl.ArmModel", config: IKConfig | None = None):
        self.model = arm_model
        self.data = wamctl.ArmData(arm_model)
        self.config = config or IKConfig()
        m = self.config.limit_margin
        self.lower = np.asarray(arm_model.q_min) + m
        self.upper = np.asarray(arm_model.q_max) - m
        self.n = int(arm_model.dof)

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tool position, rotation and 6×n Jacobian (eq. 2.12)."""
        return wamctl.tool_kinematics(self.model, self.data, q)

    def tool_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool position and rotation (forward kinematics without the Jacobian)."""
        return wamctl.tool_pose(self.model, self.data, q)

    def position_approach(self, q0: np.ndarray, position: np.ndarray, approach: np.ndarray,
                          iterations: int = 3) -> tuple[np.ndarray, float]:
        """Joint target reaching ``position`` (primary) with the approach
        vector near ``approach`` (secondary), from ``q0``; joint limits kept
        with a margin. Returns (q, remaining position error in m)."""
        cfg = self.config
        q = np.clip(np.asarray(q0, dtype=float), self.lower, self.upper)
        I3 = np.eye(3)
        In = np.eye(self.n)
        err = np.inf
        for _ in range(iterations):
            p, R, J = self.fk(q)
            e1 = position - p
            err = float(np.linalg.norm(e1))
            a = R[:, 2]
            J1 = J[:3]
            # d(approach)/dq_j = ω_j × a, ω_j = the joint axis (rows 3-5 of eq. 2.12)
            Ja = np.cross(J[3:].T, a).T
            J1p = J1.T @ np.linalg.inv(J1 @ J1.T + cfg.damping * I3)
            dq1 = J1p @ e1
            N = In - J1p @ J1
            JN = Ja @ N
            dq2 = JN.T @ np.linalg.solve(JN @ JN.T + cfg.secondary_damping * I3, (approach - a) - Ja @ dq1)
            q = np.clip(q + dq1 + N @ dq2, self.lower, self.upper)
            if err < cfg.tolerance:
                break
        p, _, _ = self.fk(q)
        return q, float(np.linalg.norm(position - p))

    def position_joint(self, q0: np.ndarray, position: np.ndarray, joint: int, value: float,
                       iterations: int = 2) -> tuple[np.ndarray, float]:
        """Joint target reaching ``position`` (primary task) with joint
        ``joint`` as close to ``value`` as the primary task allows (secondary,
        in its null space): on the 4-DOF arm, J3 (the upper arm's rotation,
        ``joint=2``) is the one freedom left once the tool position is set.
        Returns (q, remaining position error in m)."""
        cfg = self.config
        # the iteration runs in C++ (wamctl.ik_position_joint, control/src/ik.cpp):
        # it is on every Cartesian environment step; in numpy it cost more
        # than the step's physics. tests/control/test_kinematics.py keeps the numpy
        # form as its reference.
        q, err = wamctl.ik_position_joint(self.model, self.data, np.asarray(q0, dtype=float),
                                          np.asarray(position, dtype=float), joint, float(value), iterations,
                                          cfg.damping, cfg.secondary_damping, self.lower, self.upper)
        return q, float(err)

    def pose(self, q0: np.ndarray, position: np.ndarray, rotation: np.ndarray,
             iterations: int = 100) -> tuple[np.ndarray, float, float]:
        """Full 6-D DLS (arms with ≥ 6 joints): returns (q, position error m,
        orientation error rad)."""
        cfg = self.config
        q = np.clip(np.asarray(q0, dtype=float), self.lower, self.upper)
        for _ in range(iterations):
            p, R, J = self.fk(q)
            e = np.concatenate([position - p, _rotation_error(rotation, R)])
            if np.linalg.norm(e[:3]) < cfg.tolerance and np.linalg.norm(e[3:]) < 1e-4:
                break
            dq = J.T @ np.linalg.solve(J @ J.T + cfg.damping * np.eye(6), e)
            q = np.clip(q + dq, self.lower, self.upper)
        p, R, _ = self.fk(q)
        return q, float(np.linalg.norm(position - p)), float(np.linalg.norm(_rotation_error(rotation, R)))


def _rotation_error(R_des: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rotation vector of R_des Rᵀ (base frame), small-angle safe."""
    E = R_des @ R.T
    v = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    s = np.linalg.norm(v)
    c = 0.5 * (np.trace(E) - 1.0)
    th = np.arctan2(s, c)
    return v * (th / s) if s > 1e-12 else v
