"""``wamd`` driving the puck emulator on this machine: the whole real path
(UDP -> wamd -> CAN over cannelloni -> pucks -> MuJoCo arm) without hardware.

For trying a host program (an identification procedure, an experiment)
against wamd before the lab, and for end-to-end tests::

    with EmulatedWamd() as rig:
        client = WamUdpClient(ClientConfig(controller=rig.address))

Every socket is on 127.0.0.1 with ports picked free at start.

By default the emulator is the compiled one, ``wamemu``
(:mod:`wam_lab.compiled_emulator`, ``EmulatedWamdConfig.emulator="compiled"``):
a process of its own with the emulator's methods (``snapshot()``,
``pendant_estop()``, ``inject()``, ``reply_timing()``) on ``rig.emulator``.
``emulator="python"`` runs the Python emulator instead, in a child process
(:mod:`wam_lab.process_proxy`; ``emulator_process``) so no thread of the
caller's competes with it for the GIL, or with ``emulator_process=False`` as a
thread here (what a debugger wants).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import Literal

from wam_bridge.can_transport import open_bus
from wam_bridge.wamd import Wamd, WamdConfig, free_udp_port

from .compiled_emulator import CompiledPuckEmulator
from .process_proxy import ProcessOptions, ProcessProxy
from .puck_emulator import HOST_PACE_PERIODS, EmulatorConfig, PuckEmulator


class PuckEmulatorServer:
    """A puck emulator that opens its own bus at ``start()`` and shuts it at
    ``stop()`` (what runs in the child process); every other attribute is the
    emulator's."""

    def __init__(self, can_spec: str, config: EmulatorConfig):
        self.can_spec, self.config = can_spec, config
        self.bus = None
        self.emulator: PuckEmulator | None = None

    def start(self) -> "PuckEmulatorServer":
        self.bus = open_bus(self.can_spec)
        self.emulator = PuckEmulator(self.bus, self.config).start()
        return self

    def stop(self) -> None:
        try:
            if self.emulator is not None:
                self.emulator.stop()
        finally:
            if self.bus is not None:
                self.bus.shutdown()
                self.bus = None

    def __getattr__(self, name: str):
        emu = self.__dict__.get("emulator")
        if emu is None:
            raise AttributeError(name)
        return getattr(emu, name)


def _puck_server(can_spec: str, config: EmulatorConfig) -> PuckEmulatorServer:
    return PuckEmulatorServer(can_spec, config)


def puck_emulator_process(can_spec: str, config: EmulatorConfig,
                          options: ProcessOptions | None = None) -> ProcessProxy:
    """A :class:`ProcessProxy` of a :class:`PuckEmulatorServer` on ``can_spec``
    (not yet started)."""
    return ProcessProxy(functools.partial(_puck_server, can_spec, config), options, name="puck-emulator")


@dataclass
class EmulatedWamdConfig:
    """The emulated arm and how wamd is told to run it.

    The emulator shares a busy machine with its host and the tests (the Python
    one stalls for tens of ms there); the heartbeat, CAN-lost and command
    (watchdog) timeouts are therefore 0.5 s here (wamd's defaults are 25
    ticks and 0.1 s) so only a real loss trips them.
    """

    emulator: EmulatorConfig = field(default_factory=lambda: EmulatorConfig(
        auto_activate=True, held_until_active=True, heartbeat_timeout_s=0.5, timestep=0.001))
    wamd: WamdConfig = field(default_factory=lambda: WamdConfig(wait_active_s=10.0, can_timeout_ticks=250,
                                                                command_timeout_s=0.5))
    start_timeout_s: float = 40.0
    # the arm's physics waits for a wamd that misses ticks (EmulatorConfig.host_paced_s: 1.5
    # periods), as the emulated lab's; False leaves the emulator's own setting
    host_paced: bool = True
    # the compiled emulator (wamemu) or the Python one (module docstring)
    emulator_kind: Literal["compiled", "python"] = "compiled"
    emulator_process: bool = True          # the Python emulator in a child process (module docstring)
    process: ProcessOptions = field(default_factory=ProcessOptions)


class EmulatedWamd:
    """A running puck emulator and a wamd driving it (a context manager)."""

    def __init__(self, config: EmulatedWamdConfig | None = None):
        self.config = config or EmulatedWamdConfig()
        # a reply later than wamd's period could be read as the next tick's
        rate = self.config.wamd.rate_hz
        paced = HOST_PACE_PERIODS / rate if self.config.host_paced else self.config.emulator.host_paced_s
        self.config.emulator = dataclasses.replace(self.config.emulator, reply_deadline_s=0.8 / rate,
                                                   host_paced_s=paced)
        p_emu, p_wamd = free_udp_port(), free_udp_port()
        spec = f"cannelloni:127.0.0.1:{p_emu}:127.0.0.1:{p_wamd}"
        if self.config.emulator_kind not in ("compiled", "python"):
            raise ValueError(f"emulator_kind must be 'compiled' or 'python', got {self.config.emulator_kind!r}")
        if self.config.emulator_kind == "compiled":
            self.bus = None
            prio = self.config.process.realtime_priority
            self.emulator = CompiledPuckEmulator(spec, self.config.emulator, realtime=prio is not None,
                                                 priority=prio or 0)
        elif self.config.emulator_process:
            self.bus = None
            self.emulator = puck_emulator_process(spec, self.config.emulator, self.config.process)
        else:
            self.bus = open_bus(spec)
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
            if self.bus is not None:
                self.bus.shutdown()
        return self.wamd.final_stats

    def __enter__(self) -> "EmulatedWamd":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        self.wamd.__exit__()  # removes its temporary directory

