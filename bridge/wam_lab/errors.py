"""Exceptions of the emulators and the emulated lab: one root, flat below it,
so ``except LabError`` catches every emulator failure (a driver's errors are
:class:`wam_bridge.errors.BridgeError`'s and the hand driver's
:class:`wam_bridge.hand.errors.HandError`'s)."""

from __future__ import annotations


class LabError(Exception):
    """Base of every error of :mod:`wam_lab`: the emulated lab could not start,
    was misconfigured, or its physics failed."""


class EmulatorError(LabError):
    """Misuse of a hand emulator or its plant model (bad configuration, start twice)."""


class EmulatorProcessError(LabError):
    """An emulator's child process failed to start, died, or raised."""
