"""``wamd`` driving the puck emulator on this machine: the whole real path
(UDP -> wamd -> CAN over cannelloni -> pucks -> MuJoCo arm) without hardware.

For trying a host program (an identification procedure, an experiment)
against wamd before the lab, and for end-to-end tests::

    with EmulatedWamd() as rig:
        client = WamUdpClient(ClientConfig(controller=rig.address))

Every socket is on 127.0.0.1 with ports picked free at start.

"""

from __future__ import annotations

from dataclasses import dataclass, field

from .can_transport import open_bus
from .puck_emulator import EmulatorConfig, PuckEmulator
from .wamd import Wamd, WamdConfig, free_udp_port


@dataclass
class EmulatedWamdConfig:
    """The emulated arm and how wamd is told to run it.

    The emulator is Python physics that may stall for tens of ms on a busy
    machine; the heartbeat and CAN-lost timeouts are therefore 0.5 s here
    (wamd's default is 25 ticks) so only a real loss trips them.
    """

    emulator: EmulatorConfig = field(default_factory=lambda: EmulatorConfig(
        auto_activate=True, held_until_active=True, heartbeat_timeout_s=0.5, timestep=0.001))
    wamd: WamdConfig = field(default_factory=lambda: WamdConfig(wait_active_s=10.0, can_timeout_ticks=250))
    start_timeout_s: float = 40.0


class EmulatedWamd:
    """A running puck emulator and a wamd driving it (a context manager)."""

    def __init__(self, config: EmulatedWamdConfig | None = None):
        self.config = config or EmulatedWamdConfig()
        p_emu, p_wamd = free_udp_port(), free_udp_port()
        self.bus = open_bus(f"cannelloni:127.0.0.1:{p_emu}:127.0.0.1:{p_wamd}")
        self.emulator = PuckEmulator(self.bus, self.config.emulator)
        self.config.wamd.can = f"cannelloni:127.0.0.1:{p_wamd}:127.0.0.1:{p_emu}"
        self.wamd = Wamd(self.config.wamd)

    @property
    def address(self) -> tuple[str, int]:
        """wamd's UDP command address."""
        return self.wamd.config.listen_address

    def start(self) -> "EmulatedWamd":
        self.emulator.start()
        try:
            self.wamd.start()
            self.wamd.wait_running(self.config.start_timeout_s)
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> dict | None:
        """Stop wamd, then the emulator; wamd's final statistics."""
        try:
            self.wamd.stop()
        finally:
            self.emulator.stop()
            self.bus.shutdown()
        return self.wamd.final_stats

    def __enter__(self) -> "EmulatedWamd":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        self.wamd.__exit__()  # removes its temporary directory

