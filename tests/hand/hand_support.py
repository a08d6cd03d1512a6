"""Shared set-up for the BarrettHand tests: an emulated hand on a real pty and
driver timeouts short enough for tests (the defaults are BHAPI's 15 s)."""

from __future__ import annotations

import serial

from wam_bridge.hand import BarrettHand, SerialHandConfig
from wam_lab.hand.emulator import EmulatorConfig, HandEmulator
from wam_lab.hand.firmware import FirmwareConfig
from wam_lab.hand.model import KinematicHandConfig

# Timeouts long enough that a loaded, shared machine does not trip them where
# an answer is expected; tests that expect a timeout shorten the one they need.
FAST = SerialHandConfig(
    move_timeout_s=10.0, init_timeout_s=10.0, query_timeout_s=2.0, per_byte_timeout_s=0.01,
    resync_timeout_s=1.0, resync_attempts=2, quiet_s=0.03, baud_settle_s=0.05, reset_timeout_s=5.0)


def make_emulator(*, time_scale: float = 20.0, initialized: bool = False, model: KinematicHandConfig | None = None,
                  **firmware) -> HandEmulator:
    """An emulator whose moves run ``time_scale`` times faster than real time."""
    # The reboot after RESET lasts 0.3 s of wall time whatever the time scale, so the
    # driver has switched back to 9600 baud before the banner, as with a real hand.
    fw = FirmwareConfig(initialized=initialized, reset_duration_s=0.3 * time_scale, **firmware)
    return HandEmulator(EmulatorConfig(time_scale=time_scale, firmware=fw,
                                       model=model or KinematicHandConfig.from_description()))


def connect(emu: HandEmulator, config: SerialHandConfig = FAST) -> BarrettHand:
    return BarrettHand(emu.port, config)


def raw_port(emu: HandEmulator, baud: int = 9600) -> serial.Serial:
    """The pty opened with plain pyserial, to look at the bytes themselves."""
    return serial.Serial(emu.port, baud, timeout=1.0)


def read_until(port: serial.Serial, terminator: bytes) -> bytes:
    data = port.read_until(terminator)
    assert data.endswith(terminator), f"no {terminator!r} in {data!r}"
    return data
