"""Exceptions of `wam_env.identification`: one base class, one subclass per
kind of failure. A procedure that stops on a fault or a safety trip raises
with the data it had recorded so far attached (``partial``), so nothing
already measured is lost."""

from __future__ import annotations

from typing import Any

from ..errors import WamEnvError


class IdentificationError(WamEnvError):
    """Base of every error raised by the identification procedures.

    ``partial`` holds whatever the procedure had already recorded (samples,
    logs) when it stopped, or None.
    """

    def __init__(self, message: str, *, partial: Any = None):
        super().__init__(message)
        self.partial = partial


class UnsafeCommandError(IdentificationError):
    """A command was refused before it reached the arm: a target outside the
    joint limits (less the margin), a speed above the speed limit, a torque
    above the joint's torque limit, or a malformed array."""


class ControllerFaultError(IdentificationError):
    """The controller latched a safety fault during a procedure; the arm has
    been put in hold. ``faults`` is the controller's fault bit field."""

    def __init__(self, message: str, faults: int, *, partial: Any = None):
        super().__init__(message, partial=partial)
        self.faults = faults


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


#: names of the controller's fault bits (control/include/wamctl/controller.hpp),
#: then wamd's (bits 8+, mapped from the rich feedback by udp_protocol.CONTROLLER_FAULTS)
FAULT_NAMES = {1: "bad measurement", 2: "joint limit", 4: "velocity", 8: "table", 16: "trajectory",
               1 << 8: "E-stop (safety module)", 1 << 9: "CAN position traffic lost",
               1 << 10: "command stream lost (holding)", 1 << 11: "safety module heartbeat",
               1 << 12: "safety module torque", 1 << 13: "bus voltage", 1 << 14: "puck firmware",
               1 << 15: "not at home"}


def describe_faults(faults: int) -> str:
    names = [name for bit, name in FAULT_NAMES.items() if faults & bit]
    return ", ".join(names) if names else f"0x{faults:x}"
