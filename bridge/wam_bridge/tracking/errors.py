"""Exceptions of the tracking package (NatNet client, frame conversions).

One base class, :class:`TrackingError`, so a caller can catch everything the
camera side raises; one subclass per failure domain below it. Decoding errors
carry the section and byte offset so a malformed packet can be diagnosed from
the message alone.
"""

from __future__ import annotations

from ..errors import BridgeError


class TrackingError(BridgeError):
    """Base of every error raised by :mod:`wam_bridge.tracking`."""


# --------------------------------------------------------------------------
# NatNet wire format


class NatNetDecodeError(TrackingError):
    """A NatNet packet could not be decoded. ``section`` names the part of the
    message (e.g. ``"rigid bodies"``) and ``offset`` the byte offset in the
    datagram where decoding stopped."""

    def __init__(self, message: str, *, section: str = "", offset: int = -1):
        self.section = section
        self.offset = offset
        where = f" [{section}" + (f" @ byte {offset}" if offset >= 0 else "") + "]" if section else ""
        super().__init__(message + where)


class TruncatedPacketError(NatNetDecodeError):
    """The datagram ended before a field the protocol requires."""


class NatNetPacketSizeError(NatNetDecodeError):
    """The header's packet size, or a NatNet 4.1+ per-section / per-dataset
    byte count, disagrees with the bytes actually present or parsed."""


class InvalidCountError(NatNetDecodeError):
    """A count field is negative or larger than the remaining bytes could hold
    (an absurd count: corrupt packet or wrong protocol version)."""


class UnknownMessageError(NatNetDecodeError):
    """The message id is not one of NatNet's."""


class UnsupportedVersionError(TrackingError):
    """The NatNet stream version is outside what this decoder/encoder supports
    (3.0 to 4.2)."""


# --------------------------------------------------------------------------
# Client / data


class NatNetConnectionError(TrackingError):
    """The NatNet server did not answer (no SERVERINFO / MODELDEF in time) or a
    socket could not be opened/joined."""


class UnknownRigidBodyError(TrackingError, KeyError):
    """A rigid body id or name that the server's model definitions (MODELDEF)
    do not contain. The message lists the known ones."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""


class FrameConversionError(TrackingError, ValueError):
    """Bad input to a frame conversion (wrong shape, non-unit quaternion,
    non-rigid transform, unknown convention)."""
