"""The arm as one contract (issue 13): :class:`ArmInterface`, the feedback
it returns (:class:`ArmLog`), the move-and-arrive every arm shares
(:func:`move_to`, :class:`Arrival`), and the arm behind ``wamd``
(:class:`WamdArm`). The simulated arm with the same methods is
:class:`wam_env.simulated_arm.SimulatedArm`.

Layer: part of the drivers (:mod:`wam_bridge`): it imports the description,
:mod:`wamctl` and the UDP client, never a simulator.
"""

from .interface import ArmInterface
from .log import ArmLog
from .motion import Arrival, move_to
from .wamd_arm import WamdArm, WamdArmConfig

__all__ = ["ArmInterface", "ArmLog", "Arrival", "move_to", "WamdArm", "WamdArmConfig"]
