"""The BarrettHand of the lab's MuJoCo scene behind the emulated firmware:
:class:`~wam_lab.hand.model.HandModel` implemented on the scene's hand
servos.

The BH8 moves each motor at a velocity set by its firmware and the fingers are
not back-drivable (thesis §2.6). Here the four motor positions are integrated
from the firmware's velocity setpoints and written as the targets of the
scene's position servos (the ``f1``, ``f2``, ``f3``, ``spread`` actuators the
simulated environments drive the same way, :mod:`wam_env.envs.simulated`); the
fingers themselves are MuJoCo bodies that stop on whatever they touch.

Stall (the firmware ends a blocked move, §2.6): a closing finger whose motor
position leads the finger's measured inner joint by more than
``stall_lag_rad`` × the motor's torque limit (fraction of full torque) is
blocked: its motor stops there and holds, so the squeeze is at most
kp · lag — the same rule as the simulated environments' hand loop
(``finger_stall_lag``). Strain rises with that lead (the load on the drive).

:meth:`MujocoHandModel.step` does not step the physics (the lab's physics
thread does); it only reads the joints and writes the servo targets, under
the scene's lock.
"""

from __future__ import annotations

from typing import Sequence

import mujoco
import numpy as np

from wam_bridge.hand.units import HandUnits
from wam_description import load

from ..errors import LabError
from ..physics import ScenePhysics
from ..scene_index import HAND_JOINTS
from .model import HandModel, PlantState

MOTORS = ("f1", "f2", "f3", "spread")
JOINTS = HAND_JOINTS
OUTER = ("f1_outer", "f2_outer", "f3_outer")


class MujocoHandModel(HandModel):
    """The scene's hand as the firmware's plant (see module docstring)."""

    def __init__(self, physics: ScenePhysics, units: HandUnits, *, stall_lag_rad: float = 0.15,
                 strain_offset: float | None = None, strain_full_scale: float | None = None):
        m = physics.model
        self.physics = physics
        self.units = units
        self.stall_lag_rad = float(stall_lag_rad)
        hand = load().hand       # the gauges' numbers: the description's (None), or a test's
        self._strain = (hand.strain_offset if strain_offset is None else strain_offset,
                        hand.strain_full_scale if strain_full_scale is None else strain_full_scale)
        act = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in MOTORS]
        jnt = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in JOINTS + OUTER]
        if min(act) < 0 or min(jnt) < 0:
            raise LabError(f"the scene has no full BarrettHand (actuators {MOTORS}, joints {JOINTS + OUTER})")
        self._act = np.array(act)
        self._qadr = np.array([m.jnt_qposadr[j] for j in jnt])
        self._max = np.array([units.max_counts(k) for k in (1, 2, 3, 4)], dtype=float)
        self._per_rad = np.array([units.counts_per_rad(k) for k in (1, 2, 3, 4)])
        # the servos' own ranges (rad) bound the motor positions too
        hi = m.actuator_ctrlrange[self._act, 1]
        self._max = np.minimum(self._max, hi * self._per_rad)
        self._p = np.zeros(4)
        self._v = np.zeros(4)
        self._stalled = np.zeros(4, bool)
        self._lead = np.zeros(4)
        with physics.lock:
            self._p = np.clip(physics.data.ctrl[self._act] * self._per_rad, 0.0, self._max)

    def _joints(self) -> np.ndarray:
        return self.physics.data.qpos[self._qadr].copy()

    def step(self, dt: float, velocity: Sequence[float], torque_limit: Sequence[float],
             time_constant: Sequence[float] | None = None) -> None:
        if dt <= 0:
            return
        v = np.asarray(velocity, dtype=float)
        limit = np.clip(np.asarray(torque_limit, dtype=float), 0.0, 1.0)
        with self.physics.lock:
            q = self._joints()
            p_new = np.clip(self._p + v * dt, 0.0, self._max)
            lead = p_new / self._per_rad - q[:4]
            self._lead = lead
            stalled = np.zeros(4, bool)
            for k in range(3):
                if v[k] > 0 and lead[k] > self.stall_lag_rad * max(limit[k], 0.05):
                    p_new[k] = max(self._p[k], min(p_new[k], (q[k] + self.stall_lag_rad * limit[k]) * self._per_rad[k]))
                    stalled[k] = True
            at_end = ((v > 0) & (p_new >= self._max)) | ((v < 0) & (p_new <= 0.0))
            stalled |= at_end
            self._v = np.where(stalled, 0.0, v)
            self._stalled = stalled
            self._p = p_new
            self.physics.data.ctrl[self._act] = p_new / self._per_rad

    def state(self) -> PlantState:
        with self.physics.lock:
            q = self._joints()
        load = np.clip(self._lead[:3] / max(self.stall_lag_rad, 1e-9), 0.0, 1.0)
        off, full = self._strain
        strain = [int(round(min(255.0, off + full * t))) for t in load] + [int(round(off))]
        return PlantState(
            counts=tuple(float(c) for c in self._p), velocity=tuple(float(x) for x in self._v),
            torque=(*(float(t) for t in load), 1.0 if self._stalled[3] else 0.0),
            stalled=tuple(bool(s) for s in self._stalled), strain=tuple(strain),
            inner_rad=tuple(float(x) for x in q[:3]), outer_rad=tuple(float(x) for x in q[4:7]),
            spread_rad=float(q[3]), breakaway_counts=(None, None, None))

    def set_counts(self, counts: Sequence[float]) -> None:
        if len(counts) != 4:
            raise LabError("set_counts takes four motor positions")
        with self.physics.lock:
            self._p = np.clip(np.asarray(counts, dtype=float), 0.0, self._max)
            self._v = np.zeros(4)
            self.physics.data.ctrl[self._act] = self._p / self._per_rad

    def at_rest(self) -> bool:
        return not bool(np.any(self._v != 0.0))

    def joint_angles(self) -> np.ndarray:
        """Inner f1, f2, f3 and spread (rad), the scene's truth."""
        with self.physics.lock:
            return self._joints()[:4]
