"""The one contract of an arm (as libfranka's ``Robot`` and LeRobot's
``Robot`` are theirs): :class:`ArmInterface`. Two classes implement it, with
the same methods and the same errors: :class:`~wam_bridge.arm.WamdArm`, the
arm behind ``wamd`` over UDP (the real WAM, or the emulated lab), and
:class:`wam_env.simulated_arm.SimulatedArm`, the simulated WAM in process.
The identification procedures, the calibration's moves and the real
environment drive an arm only through it.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .log import ArmLog
from .motion import Arrival


@runtime_checkable
class ArmInterface(Protocol):
    """What a procedure or an environment can do with an arm.

    Commands take effect at the next control tick and return once the arm
    took them; :meth:`run` lets the control loop run (in simulation: advances
    it) for a number of seconds of the arm's clock and returns its feedback;
    :meth:`move_to` commands a joint move and returns once the arm is there
    and still. Arrays are per joint, SI units. A refused command raises
    :class:`~wam_bridge.errors.CommandRefusedError` (the arm holds), a latched
    fault :class:`~wam_bridge.errors.ArmFaultError`.
    """

    @property
    def dof(self) -> int: ...
    @property
    def dt(self) -> float: ...              # s, control period
    @property
    def lower(self) -> np.ndarray: ...      # rad, joint limits
    @property
    def upper(self) -> np.ndarray: ...
    @property
    def velocity_limit(self) -> np.ndarray: ...  # rad/s, the controller's per-joint limit
    @property
    def torque_limit(self) -> np.ndarray: ...    # N·m
    @property
    def faults(self) -> int: ...            # latched fault bits (ArmLog.faults' bits)

    def measure(self) -> np.ndarray: ...     # encoder joint positions (rad)
    def run(self, seconds: float) -> ArmLog: ...
    def move_joints(self, targets, v_max, a_max, blend: bool = True) -> None: ...
    def move_to(self, q, v_max, a_max, arrival: Arrival | None = None) -> ArmLog: ...  # and wait for arrival
    def hold(self) -> None: ...
    def gravity_mode(self) -> None: ...     # gravity (+ friction) compensation only
    def set_torque(self, tau) -> None: ...  # tau + the controller's gravity compensation
    def follow(self, q, qd, qdd) -> ArmLog: ...  # stream a joint reference, one row per tick
    def set_gains(self, kp, ki, kd) -> None: ...  # joint PID gains (eq. 2.24)
    def gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...  # the gains in effect (kp, ki, kd)
    def clear_faults(self) -> None: ...
    def model_gravity(self, q) -> np.ndarray: ...  # the G(q) the controller adds (N·m)
