"""Errors of the emulated lab."""

from __future__ import annotations

from ..errors import BridgeError


class LabError(BridgeError):
    """The emulated lab could not start, was misconfigured, or its physics failed."""
