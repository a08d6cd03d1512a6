"""Shared by the wamd tests: a fresh wamd + puck-emulator rig per test."""

from __future__ import annotations

import pytest

from wamd_support import Rig


@pytest.fixture
def rig():
    """wamd on cannelloni to the puck emulator (in its own process), closed after the test."""
    r = Rig()
    yield r
    r.close()
