"""Denavit-Hartenberg forward kinematics of the description's rows (eq. 2.2),
numpy only: the frames the calibration markers ride on (``T_0^1(q)``,
``T_0^3(q)`` of eq. 3.4) for the calibration and the emulated lab's cameras.
The full kinematics and dynamics are Pinocchio's (:mod:`wam_env.kinematics`)
and the compiled core's."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import Robot, load


def dh_transform(a: float, d: float, alpha: float, theta: np.ndarray | float) -> np.ndarray:
    """Eq. 2.2, ``T_{k-1}^k``: rotate ``theta`` about z, translate ``d``
    along z, translate ``a`` along x, rotate ``alpha`` about x. Vectorised over
    ``theta`` (result shape ``theta.shape + (4, 4)``)."""
    th = np.asarray(theta, dtype=float)
    ct, st = np.cos(th), np.sin(th)
    ca, sa = np.cos(alpha), np.sin(alpha)
    T = np.zeros(th.shape + (4, 4))
    T[..., 0, 0] = ct
    T[..., 0, 1] = -ca * st
    T[..., 0, 2] = sa * st
    T[..., 0, 3] = a * ct
    T[..., 1, 0] = st
    T[..., 1, 1] = ca * ct
    T[..., 1, 2] = -sa * ct
    T[..., 1, 3] = a * st
    T[..., 2, 1] = sa
    T[..., 2, 2] = ca
    T[..., 2, 3] = d
    T[..., 3, 3] = 1.0
    return T


@dataclass(frozen=True)
class DHChain:
    """The arm's revolute D-H rows ``(a, d, alpha)``, one per joint."""

    rows: np.ndarray  # (dof, 3)
    name: str = ""
    tool_d: float = 0.0  # m, the tool frame (n+1: the palm) along the last joint's z, no rotation

    @classmethod
    def from_robot(cls, robot: Robot) -> "DHChain":
        """From a :class:`wam_description.Robot` (its ``links`` D-H rows)."""
        return cls(np.array([(l.a, l.d, l.alpha) for l in robot.links], dtype=float), robot.arm, robot.tool_d)

    @classmethod
    def load(cls, arm: str = "wam4") -> "DHChain":
        return cls.from_robot(load(arm))

    @property
    def dof(self) -> int:
        return len(self.rows)

    def transform(self, q: np.ndarray, k: int) -> np.ndarray:
        """``T_0^k(q)`` for joint vector(s) ``q`` of shape (dof,) or (N, dof)."""
        q = np.asarray(q, dtype=float)
        if q.shape[-1] != self.dof:
            raise ValueError(f"joint vector has {q.shape[-1]} entries, the arm has {self.dof} joints")
        if not 0 <= k <= self.dof:
            raise ValueError(f"frame {k} does not exist (0..{self.dof})")
        T = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4)).copy()
        for j in range(k):
            a, d, alpha = self.rows[j]
            T = T @ dh_transform(a, d, alpha, q[..., j])
        return T

    def tool(self, q: np.ndarray) -> np.ndarray:
        """``T_0^{n+1}(q)``: the tool frame (eq. 2.2 with the description's tool row)."""
        T = self.transform(q, self.dof)
        T[..., :3, 3] += self.tool_d * T[..., :3, 2]
        return T
