"""Python binding of the compiled WAM controller core (control/).

The names are the C++ ones (see control/include/wamctl/*.hpp). This module
adds only argument conversion: anything array-like is accepted where the core
takes float64 arrays.
"""

from __future__ import annotations

import numpy as np

from . import _wamctl
from ._wamctl import *  # noqa: F401,F403
from ._wamctl import CommandRefused  # noqa: F401


def _f1(x) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64).reshape(-1)


def _f2(x) -> np.ndarray:
    a = np.ascontiguousarray(x, dtype=np.float64)
    return a.reshape(1, -1) if a.ndim == 1 else a


class ControllerConfig(_wamctl.ControllerConfig):
    """Controller configuration (see controller.hpp); vector fields accept any array-like."""

    _LISTS = frozenset({"capsules", "obstacles"})  # lists of LinkCapsule / Obstacle, not vectors

    def __setattr__(self, name, value):
        if isinstance(value, (list, tuple)) and name not in self._LISTS:
            value = _f1(value)
        super().__setattr__(name, value)


class EstimatorConfig(_wamctl.EstimatorConfig):
    def __setattr__(self, name, value):
        if isinstance(value, (list, tuple)):
            value = _f1(value)
        super().__setattr__(name, value)


class Controller(_wamctl.Controller):
    __doc__ = _wamctl.Controller.__doc__

    def tick(self, q):
        return super().tick(_f1(q))

    def reset(self, q):
        return super().reset(_f1(q))

    def move_joints(self, targets, v_max, a_max, blend: bool = True):
        """Joint move through the rows of `targets` (rad); v (rad/s), a (rad/s²) per joint; an S-curve at the config's j_max."""
        return super().move_joints(_f2(targets), _f1(v_max), _f1(a_max), blend)

    def move_cartesian(self, position, axis_angle, axis, v_lin, a_lin, v_rot, a_rot):
        """Straight-line Cartesian move (§2.3.3); axis 0/1/2 = controlled x/y/z, -1 = all (6+ joints)."""
        return super().move_cartesian(_f1(position), _f1(axis_angle), int(axis), float(v_lin), float(a_lin),
                                      float(v_rot), float(a_rot))

    def move_impedance(self, position, axis_angle, v_lin, a_lin, v_rot, a_rot):
        """Impedance control (eq. 2.27) along a straight Cartesian path."""
        return super().move_impedance(_f1(position), _f1(axis_angle), float(v_lin), float(a_lin), float(v_rot),
                                      float(a_rot))

    def set_torque(self, tau):
        return super().set_torque(_f1(tau))

    def set_joint_impedance(self, q0, K, D):
        """Joint impedance (UDP mode 2): tau = G(q) + K (q0 - q) - D qdot about ``q0`` (rad),
        stiffness ``K`` (N·m/rad) and damping ``D`` (N·m·s/rad) per joint."""
        return super().set_joint_impedance(_f1(q0), _f1(K), _f1(D))

    def clearance(self, q) -> float:
        """Smallest signed distance (m) from the arm's capsules to an obstacle or the table at ``q``."""
        return super().clearance(_f1(q))

    def set_gains(self, kp, ki, kd):
        """Joint PID gains of eq. 2.24, in effect from the next tick (refused above kp_max/ki_max/kd_max)."""
        return super().set_gains(_f1(kp), _f1(ki), _f1(kd))


class Obstacle(_wamctl.Obstacle):
    __doc__ = _wamctl.Obstacle.__doc__

    def __init__(self, name: str, center, half, rotation=None, grasp_target: bool = False):
        R = None if rotation is None else np.ascontiguousarray(rotation, dtype=np.float64)
        super().__init__(name, _f1(center), _f1(half), R, bool(grasp_target))


class LinkCapsule(_wamctl.LinkCapsule):
    __doc__ = _wamctl.LinkCapsule.__doc__

    def __init__(self, link: str, a, b, radius: float, hand: bool = False):
        super().__init__(link, _f1(a), _f1(b), float(radius), bool(hand))


def capsule_box_distance(a, b, radius: float, box) -> float:
    """Signed distance (m) between a capsule (segment a-b, radius; base frame) and an oriented box."""
    return _wamctl.capsule_box_distance(_f1(a), _f1(b), float(radius), box)


def gravity(model, data, q):
    """G(q) (N·m): the torques that hold the arm against gravity."""
    return _wamctl.gravity(model, data, _f1(q))


def tool_kinematics(model, data, q):
    """Tool (frame N+1) position (m), rotation and 6×n Jacobian (eq. 2.12) in the base frame."""
    return _wamctl.tool_kinematics(model, data, _f1(q))


def tool_pose(model, data, q):
    """Tool (frame N+1) position (m) and rotation in the base frame (no Jacobian)."""
    return _wamctl.tool_pose(model, data, _f1(q))


def mass_matrix(model, data, q):
    return _wamctl.mass_matrix(model, data, _f1(q))


def inverse_dynamics(model, data, q, v, a):
    return _wamctl.inverse_dynamics(model, data, _f1(q), _f1(v), _f1(a))
