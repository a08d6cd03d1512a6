"""Fixtures of the hand tests: a driver connected to the module's ``emulator``
(each module starts the emulator its tests need)."""

from __future__ import annotations

import pytest

from hand_support import connect


@pytest.fixture
def hand(emulator):
    """The serial driver on the emulator's pseudo-terminal, disconnected after the test."""
    h = connect(emulator)
    yield h
    h.disconnect()
