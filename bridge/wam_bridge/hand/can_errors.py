"""Exceptions of the BH8-280 CAN driver.

Each is a :class:`~wam_bridge.hand.errors.HandError` (so "the hand" is caught
as one) and a :class:`~wam_bridge.errors.PuckError` (so a handler of the
bridge's puck faults catches the hand's pucks too).
"""

from __future__ import annotations

from ..errors import FirmwareError, PuckError, PuckTimeoutError
from .errors import HandError, HandStateError, HandTimeoutError


class HandPuckTimeoutError(HandTimeoutError, PuckTimeoutError):
    """A hand puck did not answer in time. ``pucks`` lists the silent ones."""

    def __init__(self, message: str, *, pucks: tuple[int, ...] = (), command: str | None = None,
                 timeout: float | None = None) -> None:
        super().__init__(message, command=command, timeout=timeout)
        self.pucks = tuple(pucks)


class HandPuckResetError(HandStateError, PuckError):
    """A hand puck stays in RESET (STAT 0, the monitor firmware) after wake-up."""

    def __init__(self, message: str, *, puck: int, stat: int) -> None:
        super().__init__(message)
        self.puck = puck
        self.stat = stat


class HandPuckRoleError(HandError, PuckError):
    """A puck at a hand id is not a BarrettHand puck (ROLE low bits ≠ BHAND 5)."""

    def __init__(self, message: str, *, puck: int, role: int) -> None:
        super().__init__(message)
        self.puck = puck
        self.role = role


class HandFirmwareError(HandError, FirmwareError):
    """A hand puck runs firmware this driver does not accept, or the four
    pucks disagree on the ids of P / T (LB "incompatible firmware")."""
