"""Exceptions of the BarrettHand drivers.

One base, :class:`HandError`, and one subclass per failure domain, so a caller
can catch "the hand" as a whole or one kind of fault. Where a builtin
exception has the same meaning (``TimeoutError``, ``ConnectionError``,
``ValueError``) the class derives from it as well, so generic handlers work.

:class:`HandError` derives from :class:`wam_bridge.errors.BridgeError`, the
root of every driver error.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..errors import BridgeError

if TYPE_CHECKING:  # pragma: no cover
    from .protocol import HandErrorFlag


class HandError(BridgeError):
    """Base of every BarrettHand error."""


class HandConnectionError(HandError, ConnectionError):
    """The serial link is gone: the port cannot be opened, or it reached
    end-of-file / an I/O error (the hand was unplugged or powered off)."""


class HandTimeoutError(HandError, TimeoutError):
    """The hand did not answer in time (it may be powered off, at another baud
    rate, or blocked). ``received`` holds whatever bytes did arrive."""

    def __init__(self, message: str, *, command: str | None = None, timeout: float | None = None,
                 received: bytes = b"") -> None:
        super().__init__(message)
        self.command = command
        self.timeout = timeout
        self.received = received


class HandProtocolError(HandError):
    """The reply did not have the supervisory or real-time format (garbage on
    the line, a wrong echo, a short real-time block). The driver resynchronises
    with the prompt before raising; ``resynchronized`` says whether it managed."""

    def __init__(self, message: str, *, command: str | None = None, received: bytes = b"",
                 resynchronized: bool = False) -> None:
        super().__init__(message)
        self.command = command
        self.received = received
        self.resynchronized = resynchronized


class HandCommandError(HandError):
    """The hand answered ``ERR <n>`` (barrett_protocol.md §11: a bitmask).

    ``code`` is the raw number, ``flags`` the decoded :class:`HandErrorFlag`
    value; the message names every set bit.
    """

    def __init__(self, message: str, *, command: str, code: int, flags: "HandErrorFlag") -> None:
        super().__init__(message)
        self.command = command
        self.code = code
        self.flags = flags


class HandNotInitializedError(HandCommandError):
    """ERR 4: a motor has not been initialised; send HI first (thesis B.5.3)."""


class HandPositionError(HandCommandError):
    """ERR 16: a motor could not reach the commanded position."""


class HandOverTemperatureError(HandCommandError):
    """ERR 8192: the hand is too hot to move."""


class HandAbortedError(HandCommandError):
    """ERR 16384: the command was aborted with Ctrl-C."""


class HandCommandRefused(HandError, ValueError):
    """The driver refused to send a command: malformed, out of range or unsafe
    (nothing was written to the hand)."""


class HandPacketError(HandCommandRefused):
    """A thesis B.4.3 hand command packet is malformed (wrong length, no final
    carriage return, a non-ASCII or control byte)."""


class HandStateError(HandError, RuntimeError):
    """The call does not fit the driver's state (a supervisory command during
    real-time mode, a closed port, a stopped real-time session)."""
