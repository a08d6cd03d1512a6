"""One exception tree for the bridge.

Callers catch by domain: ``ProtocolError`` for anything malformed on a wire
(UDP packets, CAN frames, the cannelloni tunnel), ``PuckError`` for a puck or
the safety module misbehaving, ``FirmwareError`` for unexpected firmware.
Every parser in ``wam_bridge`` raises only ``ProtocolError`` subclasses on bad
input, which ``fuzz_targets.py`` checks.
"""

from __future__ import annotations


class BridgeError(Exception):
    """Base of every error raised by ``wam_bridge``."""


# --------------------------------------------------------------------------
# Wire formats


class ProtocolError(BridgeError, ValueError):
    """Bytes on a wire that do not form a valid packet or frame. The message
    names the packet, the field and what was wrong."""


class PacketSizeError(ProtocolError):
    """A packet or frame of the wrong length."""


class NonFiniteValueError(ProtocolError):
    """A NaN or infinite double where the format requires a finite one."""


class UnknownModeError(ProtocolError):
    """An arm-command id with an undefined control mode or reserved bits set."""


class PositionMaskError(ProtocolError):
    """A Cartesian position mask set outside Cartesian mode, or missing in it."""


class FieldValueError(ProtocolError):
    """A field holds a value outside its defined range (e.g. a non-integral
    id, a non-positive velocity limit, a non-ASCII hand command byte)."""


class MagicError(ProtocolError):
    """A versioned packet that does not start with its magic bytes."""


class VersionError(ProtocolError):
    """A versioned packet of a version this code does not speak. Carries both."""

    def __init__(self, packet: str, got: int, expected: int):
        super().__init__(f"{packet}: version {got}, this side speaks version {expected}")
        self.got = got
        self.expected = expected


class CanFrameError(ProtocolError):
    """A CAN frame that is not a valid Barrett puck-protocol frame."""


class CanIdError(CanFrameError):
    """A CAN identifier outside the 11-bit puck-protocol id space."""


class CannelloniError(ProtocolError):
    """A UDP datagram that is not a valid cannelloni (version 2) data packet."""


# --------------------------------------------------------------------------
# Devices


class PuckError(BridgeError):
    """A puck or the safety module did not answer, or answered wrongly."""


class PuckTimeoutError(PuckError, TimeoutError):
    """An expected reply did not arrive in time."""


class FirmwareError(PuckError):
    """A puck reports firmware this code does not accept. Carries both."""

    def __init__(self, node: int, got: int, expected: str):
        super().__init__(f"puck {node}: firmware VERS {got}, expected {expected}")
        self.node = node
        self.got = got
        self.expected = expected


class UnsupportedPropertyError(PuckError, KeyError):
    """A property name that a puck of this type and firmware does not have."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class SafetyFaultError(PuckError):
    """The safety module reports a fault (E-stop, velocity, torque, heartbeat)."""


class TransportError(BridgeError):
    """A transport (UDP socket, CAN bus) could not be opened or used."""


class CommandRefusedError(BridgeError):
    """The arm did not take a command: the controller (wamd's, or the
    simulator's) refused it, or it was malformed; the arm holds where it was.
    The message says why."""


class ArmFaultError(BridgeError):
    """A fault is latched on the arm (it holds); ``faults`` is its fault bit
    field (the controller's bits 0-4, wamd's and the safety module's from bit
    8: ``udp_protocol.CONTROLLER_FAULTS``)."""

    def __init__(self, message: str, faults: int):
        super().__init__(message)
        self.faults = faults


class ArrivalError(BridgeError):
    """A move to a joint target did not arrive: neither its plan nor the arm
    advanced for the stall time, or it ran past its time limit."""
