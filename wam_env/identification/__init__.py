"""System identification and gain selection for the WAM (issue 8): the
thesis's estimation procedures (§2.1.2 gravity, §2.1.3 friction, §3.2.4
dynamic parameters, §2.4 gains) as tools run against an arm through
:class:`ArmInterface` — in process on the simulated arm
(:class:`SimArmInterface`), or on ``wamd`` through a bridge.

Modules: ``interface`` (protocol, simulated arm, safety layer), ``gravity``,
``friction``, ``excitation`` (Fourier-series trajectories), ``dynamics``,
``gains``, ``cli`` (``wam identify ...``).
"""

from .errors import (ControllerFaultError, IdentificationError, InsufficientDataError, ResultFileError,
                     SafetyTripError, UnsafeCommandError)
from .interface import ArmInterface, ArmLog, GuardedArm, SafetyLimits, SimArmInterface, guard

__all__ = ["IdentificationError", "UnsafeCommandError", "ControllerFaultError", "SafetyTripError",
           "InsufficientDataError", "ResultFileError", "ArmInterface", "ArmLog", "GuardedArm", "SafetyLimits",
           "SimArmInterface", "guard"]
