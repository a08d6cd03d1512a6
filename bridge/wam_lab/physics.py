"""The emulated lab's one MuJoCo scene, stepped in real time on one thread
(its own, :meth:`ScenePhysics.start`, or a server's that calls
:meth:`ScenePhysics.step_to`: the lab lets the puck emulator's CAN thread
drive it, so that every position reply is of the physics at that instant).

Every server of the lab (the pucks on CAN, the hand on its pty, the cameras
on NatNet) reads and writes the scene's ``MjData`` only while holding
:attr:`ScenePhysics.lock`; the physics thread holds it while it steps. So the
servers see one consistent world, as the real test bed's devices see one arm,
one hand and one object (thesis Fig. 3.1).

Time: simulated time follows the wall clock (``timestep`` per step, as many
steps as wall time has passed); if the thread falls behind by more than
``max_catch_up_s`` (a stalled process on a loaded machine) it slows down
rather than jumps, and counts the loss in :attr:`ScenePhysics.lag_s`. The
limit is a few control periods (5 ms) for the reason given at
:attr:`wam_lab.puck_emulator.EmulatorConfig.max_catch_up_s`.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

import mujoco
import numpy as np

from .service import BackgroundService
from .errors import LabError


class ScenePhysics(BackgroundService):
    """Owns ``model``/``data`` and steps them in real time (see module docstring).

    ``arm_held``: while True the arm's joints (the first ``arm_dof``) are put
    back where they were and their velocities zeroed after every step — the
    arm resting on its stops before motor power comes on (the puck emulator
    sets it). The rest of the scene (hand, objects) moves normally.
    """

    _thread_name = "lab-physics"

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, arm_dof: int, *,
                 max_catch_up_s: float = 0.002, poll_s: float = 0.001,
                 clock: Callable[[], float] = time.monotonic):
        if not poll_s > 0 or not max_catch_up_s > 0:
            raise LabError("poll_s and max_catch_up_s must be positive")
        self.model, self.data = model, data
        self.lock = threading.RLock()
        self.arm_held = False
        self._dt = float(model.opt.timestep)
        self._qadr = np.array([model.jnt_qposadr[j] for j in range(arm_dof)])
        self._vadr = np.array([model.jnt_dofadr[j] for j in range(arm_dof)])
        self._max_catch_up = max_catch_up_s
        self._poll = poll_s
        self._clock = clock
        self._init_service()
        self._t0: float | None = None
        self._steps = 0
        self._lag_steps = 0
        self.error: BaseException | None = None

    @property
    def lag_s(self) -> float:
        return self._lag_steps * self._dt

    def state_wall_time(self) -> float | None:
        """The wall-clock instant (on this object's clock) the scene's state
        stands for: steps are whole, so it trails the last ``step_to`` by
        less than one step (plus any catch-up loss)."""
        if self._t0 is None:
            return None
        return self._t0 + (self._steps + self._lag_steps) * self._dt

    @property
    def sim_time(self) -> float:
        with self.lock:
            return float(self.data.time)

    def step_to(self, now: float) -> int:
        """Advance to wall-clock ``now``; returns the number of steps taken.
        Called by the one thread that drives the scene (this object's own,
        or the puck emulator's, see :class:`~wam_lab.puck_emulator.PuckEmulator`)."""
        if self._t0 is None:
            self._t0 = now
        target = int((now - self._t0) / self._dt) - self._lag_steps
        n = target - self._steps
        limit = max(1, int(self._max_catch_up / self._dt))
        if n > limit:
            self._lag_steps += n - limit
            n = limit
        if n <= 0:
            return 0
        with self.lock:
            d = self.data
            if self.arm_held:
                q = d.qpos[self._qadr].copy()
                for _ in range(n):   # held: one step at a time so the arm never drifts
                    mujoco.mj_step(self.model, d)
                    d.qpos[self._qadr] = q
                    d.qvel[self._vadr] = 0.0
                mujoco.mj_forward(self.model, d)
            else:
                mujoco.mj_step(self.model, d, nstep=n)
            if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
                raise LabError(f"the lab's MuJoCo scene diverged at t = {d.time:.3f} s")
        self._steps += n
        return n

    def _serve(self) -> None:
        try:
            while not self._stop.is_set():
                self.step_to(self._clock())
                time.sleep(self._poll)   # outside the lock: the servers get their turn
        except BaseException as e:  # kept for EmulatedLab.check(); the servers then see a frozen world
            self.error = e
            raise
