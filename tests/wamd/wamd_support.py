"""A wamd + puck-emulator rig for the tests that start both (test_wamd*.py)."""

from __future__ import annotations

import time

import numpy as np

from wam_bridge import udp_protocol as up
from wam_bridge.client import ClientConfig, WamUdpClient
from wam_lab.compiled_emulator import CompiledPuckEmulator
from wam_lab.emulated_wamd import puck_emulator_process
from wam_lab.puck_emulator import HOST_PACE_PERIODS, EmulatorConfig
from wam_bridge.wamd import Wamd, WamdConfig, free_udp_port

HOME = np.array([0.0, -2.0, 0.0, 3.13])
OUT = np.array([0.0, -0.9, 0.0, 2.2])     # out of the folded home pose


def wait(pred, timeout: float) -> bool:
    """Poll ``pred`` until it holds or ``timeout`` s pass (a condition, not a fixed sleep)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


#: The emulator these tests drive wamd against: the compiled one (wamemu, issue 15), or "python"
#: (the Python emulator in a child process; tests/lab test it in the emulated lab, which needs it).
EMULATOR = "compiled"


class Rig:
    """wamd + puck emulator over cannelloni on loopback + a UDP client."""

    def __init__(self, emu: EmulatorConfig | None = None, *, kind: str = EMULATOR, **wamd_kw):
        p_emu, p_wamd = free_udp_port(), free_udp_port()
        # The emulator shares 2 cores with the suite in a process of its own,
        # and the CAN-lost fault and the heartbeat are given 0.5 s here (wamd's
        # default is 25 ticks = 50 ms) so only a real loss trips them.
        emu = emu or EmulatorConfig(auto_activate=True, held_until_active=True)
        emu.heartbeat_timeout_s = 0.5
        emu.timestep = 0.001  # 1 kHz physics: half the CPU of the default, still twice the control rate
        # the arm's world waits for a wamd that misses ticks, as the emulated lab's (EmulatorConfig.host_paced_s)
        if emu.host_paced_s is None:
            emu.host_paced_s = HOST_PACE_PERIODS / float(wamd_kw.get("rate_hz", 500))
        spec = f"cannelloni:127.0.0.1:{p_emu}:127.0.0.1:{p_wamd}"
        self.emu = (CompiledPuckEmulator(spec, emu) if kind == "compiled" else puck_emulator_process(spec, emu)).start()
        wamd_kw.setdefault("wait_active_s", 10.0)
        wamd_kw.setdefault("can_timeout_ticks", 250)
        wamd_kw.setdefault("command_timeout_s", 0.5)

        self.wamd = Wamd(WamdConfig(can=f"cannelloni:127.0.0.1:{p_wamd}:127.0.0.1:{p_emu}", **wamd_kw)).start()
        self.client: WamUdpClient | None = None

    def connect(self) -> WamUdpClient:
        self.wamd.wait_running(40)
        self.client = WamUdpClient(ClientConfig(controller=self.wamd.config.listen_address)).start()
        self.client.send_arm_command(up.ArmCommand.hold())  # tells wamd where feedback goes
        assert self.client.wait_for(50, 10.0)
        return self.client

    def feedback(self):
        r = self.client.latest()
        return r.packet

    def close(self) -> dict | None:
        if self.client:
            self.client.close()
        self.wamd.stop()
        self.emu.stop()
        return self.wamd.final_stats


def measured_q(rig: Rig) -> np.ndarray:
    """The joints wamd last reported (the thesis packet's 4, or the rich one's first 4)."""
    return np.array(rig.feedback().q)[:4]


def move_out(rig: Rig) -> np.ndarray:
    """Out of the folded pose to OUT, and settled there (the hold's integral has taken up the error)."""
    c = rig.connect()
    c.send_arm_command(up.ArmCommand.joint_move(OUT, [0.8] * 4, [2.0] * 4))
    assert wait(lambda: np.abs(measured_q(rig) - OUT).max() < 0.01, 20.0), \
        (rig.wamd.stderr_lines[-3:], rig.wamd.stats[-1:], measured_q(rig))
    assert wait(lambda: np.abs(measured_q(rig) - OUT).max() < 0.002, 10.0), measured_q(rig) - OUT
    assert wait(lambda: np.abs(rig.emu.snapshot().qd).max() < 1e-3, 10.0)
    return OUT
