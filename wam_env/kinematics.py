"""Kinematics and rigid-body dynamics of the WAM on Pinocchio.

The model is Pinocchio's, built from the URDF that the robot description
generates (``to_urdf(load(arm))``, hand lumped into one body as the thesis's
link 5), so this module holds no robot numbers of its own.

Frames (thesis App. B.1.1, Fig. B.1): frame 0 is the base (= world, fn. 5);
frame i (1..n) is the D-H frame i of Table B.1, which joint i+1 turns about
its z axis; frame n+1 is the tool frame, the centre of the palm (frame 5 on
the 4-DOF arm). Each exists in the URDF by name: ``base``, ``frame1`` ..
``frameN``, ``tool``.

Sign of the gravity torque: :meth:`Kinematics.gravity` is Pinocchio's
generalized gravity, the joint torque that HOLDS the arm against gravity
(∂V/∂q). The thesis's G(q) (eq. 2.13, App. B.1.3) is the same torque, with
the same sign: scripts/check_model.py and tests/control/test_dynamics.py compare them
and they agree to 1e-12 N·m.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

import numpy as np
import pinocchio as pin

from wam_description import Robot, load
from wam_description.urdf import to_urdf
from .rotations import u_from_transform


class Kinematics:
    """Forward kinematics, the Jacobian of eq. 2.12, the tool configuration
    vector u (eq. 2.7), gravity and the joint-space inertia of one arm.

    One Pinocchio ``Model`` and one ``Data`` per instance: an instance is not
    thread-safe; make one per thread.

    Parameters
    ----------
    robot:
        A loaded description; default ``load(arm, with_hand=with_hand)``.
    hand_inertia:
        Replace the hand's inertia about its COM (3x3 tensor, kg·m², frame n+1
        axes) while keeping its mass and COM, e.g. the thesis's sphere
        estimate ``0.006·I`` (App. C.2). ``None`` (default) keeps the
        description's composite of the hand's bodies (wam.toml D4).
    """

    def __init__(self, robot: Robot | None = None, *, arm: str = "wam4", with_hand: bool = True,
                 hand_inertia: np.ndarray | None = None):
        self.robot = robot if robot is not None else load(arm, with_hand=with_hand)
        if hand_inertia is None:
            self.model = pin.buildModelFromXML(to_urdf(self.robot))
        else:
            self.model = self._model_with_hand_inertia(np.asarray(hand_inertia, dtype=float))
        self.data = self.model.createData()
        self.n = self.robot.dof
        if self.model.nq != self.n:
            raise RuntimeError(f"URDF model has nq = {self.model.nq}, description has {self.n} joints")
        names = ["base", *(f"frame{i}" for i in range(1, self.n + 1)), "tool"]
        self._frame_ids = []
        for name in names:
            fid = self.model.getFrameId(name)
            if fid >= len(self.model.frames):
                raise RuntimeError(f"URDF has no frame {name!r}")
            self._frame_ids.append(fid)
        self.tool_frame_id = self._frame_ids[-1]

    def _model_with_hand_inertia(self, inertia: np.ndarray) -> pin.Model:
        """The arm's URDF without the lumped hand, plus a hand of the
        description's mass and COM with ``inertia`` about that COM, rigidly
        attached to frame n+1 (so to the last joint's body)."""
        if inertia.shape != (3, 3) or not np.allclose(inertia, inertia.T):
            raise ValueError(f"hand_inertia must be a symmetric 3x3 tensor, got {inertia!r}")
        model = pin.buildModelFromXML(to_urdf(dataclasses.replace(self.robot, with_hand=False)))
        if self.robot.with_hand:
            frame = model.frames[model.getFrameId("tool")]
            hand = pin.Inertia(self.robot.hand.mass, np.asarray(self.robot.hand.com, dtype=float), inertia)
            j = frame.parentJoint
            model.inertias[j] = model.inertias[j] + frame.placement.act(hand)
        return model

    # ------------------------------------------------------------------
    def _q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n,):
            raise ValueError(f"q must have shape ({self.n},) for {self.robot.arm}, got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"q has non-finite entries: {q}")
        return q

    def in_limits(self, q, tol: float = 0.0) -> bool:
        """Whether q lies within the description's joint limits (± tol)."""
        q = self._q(q)
        return bool(np.all(q >= self.robot.lower - tol) and np.all(q <= self.robot.upper + tol))

    # ------------------------------------------------------------------
    # Kinematics (§2.1.1)

    def frame_transforms(self, q) -> np.ndarray:
        """(n+2, 4, 4): T_0^i for i = 0 (base, the identity) .. n+1 (tool),
        the products of eq. 2.2 along the chain."""
        q = self._q(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.array([self.data.oMf[f].homogeneous for f in self._frame_ids])

    def frame_transform(self, q, i: int) -> np.ndarray:
        """T_0^i (4x4) of D-H frame i, 0 <= i <= n+1 (n+1 = tool)."""
        if not 0 <= i <= self.n + 1:
            raise ValueError(f"frame index must be in 0..{self.n + 1}, got {i}")
        q = self._q(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self._frame_ids[i]].homogeneous.copy()

    def tool_transform(self, q) -> np.ndarray:
        """T_base^tool (4x4): the palm centre's pose in the base frame."""
        return self.frame_transform(q, self.n + 1)

    def tool_position(self, q) -> np.ndarray:
        return self.tool_transform(q)[:3, 3]

    def tool_u(self, q) -> np.ndarray:
        """u^0 = [x, y, z, θk_x, θk_y, θk_z] of the tool in the base frame (eq. 2.7)."""
        return u_from_transform(self.tool_transform(q))

    def jacobian(self, q) -> np.ndarray:
        """The 6xn Jacobian of eq. 2.12: rows 0-2 are ∂(tool position)/∂q in
        the base frame, rows 3-5 the z axes of frames 0..n-1 in the base frame
        (the joint axes), so that ν = J q̇ (eq. 2.8 with ω = K̂θ̇).

        This is Pinocchio's frame Jacobian of the tool in LOCAL_WORLD_ALIGNED:
        the tool origin's linear velocity and the angular velocity, both in
        base axes; tests/control/test_kinematics.py checks it against eq. 2.12's
        construction (``wam_env.thesis.jacobian_eq212``) and finite differences.
        """
        q = self._q(q)
        return pin.computeFrameJacobian(self.model, self.data, q, self.tool_frame_id,
                                        pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).copy()

    # ------------------------------------------------------------------
    # Dynamics

    def gravity(self, q) -> np.ndarray:
        """G(q) (N·m): the joint torques that hold the arm still against
        gravity (∂V/∂q), the thesis's gravity compensation torque
        (eq. 2.13 / B.1)."""
        q = self._q(q)
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def mass_matrix(self, q) -> np.ndarray:
        """The joint-space inertia matrix M(q) (kg·m²), symmetric."""
        q = self._q(q)
        M = pin.crba(self.model, self.data, q)
        # crba fills the upper triangle (the lower one too in recent versions):
        # mirror it so the result does not depend on the version
        return np.triu(M) + np.triu(M, 1).T

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """τ = M(q) q̈ + C(q, q̇) q̇ + G(q) (recursive Newton-Euler), no friction."""
        q = self._q(q)
        qd, qdd = self._q(qd), self._q(qdd)
        return pin.rnea(self.model, self.data, q, qd, qdd).copy()

    def max_joint_inertia(self, configs: Iterable) -> tuple[np.ndarray, np.ndarray]:
        """The largest diagonal entry M_jj(q) of the joint-space inertia over
        a set of configurations, per joint: the generalisation of App. C.2's
        maximum inertia (eq. 2.36 at hand-picked configurations) to every
        coupling the model has.

        Returns (max_j, argmax_configs) of shapes (n,) and (n, n): row j of
        the second is the configuration that maximises M_jj.
        """
        best = np.full(self.n, -np.inf)
        arg = np.zeros((self.n, self.n))
        count = 0
        for q in configs:
            q = self._q(q)
            d = np.diag(self.mass_matrix(q))
            better = d > best
            best[better] = d[better]
            arg[better] = q
            count += 1
        if count == 0:
            raise ValueError("max_joint_inertia needs at least one configuration")
        return best, arg

    def random_configurations(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """(count, n) configurations uniform within the joint limits."""
        return rng.uniform(self.robot.lower, self.robot.upper, size=(count, self.n))


__all__ = ["Kinematics"]
