"""Exceptions of `wam_env.identification`: one base class, one subclass per
kind of failure. A procedure that stops on a fault or a safety trip raises
with the data it had recorded so far attached (``partial``), so nothing
already measured is lost."""

from __future__ import annotations

from typing import Any

from wam_bridge.errors import ArmFaultError, CommandRefusedError

from ..errors import WamEnvError


class IdentificationError(WamEnvError):
    """Base of every error raised by the identification procedures.

    ``partial`` holds whatever the procedure had already recorded (samples,
    logs) when it stopped, or None.
    """

    def __init__(self, message: str, *, partial: Any = None):
        super().__init__(message)
        self.partial = partial


class UnsafeCommandError(IdentificationError, CommandRefusedError):
    """A procedure's safety layer refused a command before it reached the arm:
    a target outside the joint limits (less the margin), a speed above the
    speed limit, a torque above the joint's torque limit, or a malformed
    array. (A refusal by the arm itself is its CommandRefusedError.)"""


class ControllerFaultError(IdentificationError, ArmFaultError):
    """The controller latched a safety fault during a procedure; the arm has
    been put in hold. ``faults`` is the controller's fault bit field."""

    def __init__(self, message: str, faults: int, *, partial: Any = None):
        ArmFaultError.__init__(self, message, faults)
        self.partial = partial


class SafetyTripError(IdentificationError):
    """The procedure's own monitor stopped the arm (hold): a measured joint
    speed above the trip speed, or a measured position inside the margin of a
    joint limit."""


class InsufficientDataError(IdentificationError):
    """The data cannot determine the parameters: too few samples, a
    rank-deficient or ill-conditioned regressor, no equilibrium reached."""


class ResultFileError(IdentificationError):
    """An identification result file is malformed; the message names the
    file and the field."""
