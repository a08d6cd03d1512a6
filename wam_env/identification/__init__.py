"""System identification and gain selection for the WAM (issue 8): the
thesis's estimation procedures (§2.1.2 gravity, §2.1.3 friction, §3.2.4
dynamic parameters, §2.4 gains) as tools run against any arm of the one arm
contract (:class:`wam_bridge.arm.ArmInterface`): in process on the simulated
arm (:class:`wam_env.simulated_arm.SimulatedArm`), or on ``wamd``
(:class:`wam_bridge.arm.WamdArm`).

Modules: ``safety`` (the limits every procedure keeps, :class:`GuardedArm`),
``gravity``, ``friction``, ``excitation`` (Fourier-series trajectories),
``dynamics``, ``gains``, ``cli`` (``wam identify ...``).
"""

from .errors import (ControllerFaultError, IdentificationError, InsufficientDataError, ResultFileError,
                     SafetyTripError, UnsafeCommandError)
from .safety import GuardedArm, SafetyLimits, guard

__all__ = ["IdentificationError", "UnsafeCommandError", "ControllerFaultError", "SafetyTripError",
           "InsufficientDataError", "ResultFileError", "GuardedArm", "SafetyLimits", "guard"]
