"""The arm half of the real calibration (§3.2.3): `WamdArmMover` moves the
arm through wamd (B.4.1 joint moves) and returns once the feedback (B.4.2)
says it is there and still. A move the host slows down (wamd advances its
plan only on ticks with every position reply) still arrives; a move that
makes no progress (a refused command) fails, naming where the arm and its
plan are."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from wam_bridge import udp_protocol as up
from wam_env.calibration import CalibrationSourceError
from wam_env.calibration.wamd_arm import ArmMoveConfig, WamdArmMover
from wam_bridge.client import ClientConfig, WamUdpClient
from wam_lab.emulated_wamd import EmulatedWamd

HOME = np.array([0.0, -2.0, 0.0, 3.13])


def _now(client) -> up.ArmFeedback:
    """The next feedback packet (the mover drains what it has read)."""
    assert client.wait_for(client.received_count() + 1, 2.0), "no feedback from wamd"
    return client.latest().packet


@pytest.fixture(scope="module")
def rig():
    with EmulatedWamd() as r:
        client = WamUdpClient(ClientConfig(controller=r.address)).start()
        client.send_arm_command(up.ArmCommand.hold())   # tells wamd where feedback goes
        assert client.wait_for(50, 10.0)
        r.client = client
        yield r
        client.close()


def test_a_move_arrives_and_the_mover_returns_at_the_end_of_the_plan(rig):
    target = HOME + np.array([0.3, 0.4, 0.0, -0.4])
    WamdArmMover(rig.client, ArmMoveConfig(timeout_s=5.0))(target)
    fb = _now(rig.client)
    assert np.abs(np.asarray(fb.q) - target).max() < 0.003
    assert np.asarray(fb.qdes) == pytest.approx(target)    # the plan is over, not passing by


def test_a_move_slowed_by_missed_ticks_still_arrives(rig):
    """The emulator stopped for 25 ms of every 40 (most of wamd's ticks miss
    a position reply, never 0.5 s in a row, so no CAN-lost fault): the plan
    advances a fraction as fast, and the whole move takes longer than the
    mover's no-progress timeout, yet it arrives."""
    start = np.asarray(_now(rig.client).q)
    target = start + np.array([-0.3, -0.3, 0.2, 0.3])
    stop = threading.Event()

    def stall():
        while not stop.is_set():
            os.kill(rig.emulator.pid, signal.SIGSTOP)
            time.sleep(0.025)
            os.kill(rig.emulator.pid, signal.SIGCONT)
            time.sleep(0.015)
    t = threading.Thread(target=stall, daemon=True)
    t0 = time.monotonic()
    t.start()
    try:
        WamdArmMover(rig.client, ArmMoveConfig(speed=0.6, timeout_s=1.0))(target)
    finally:
        stop.set()
        t.join()
        os.kill(rig.emulator.pid, signal.SIGCONT)
    assert time.monotonic() - t0 > 1.0            # longer than the timeout: only progress kept it going
    assert np.abs(np.asarray(_now(rig.client).q) - target).max() < 0.003
    assert rig.wamd.stats[-1]["can_misses"] > 0


def test_a_refused_move_fails_naming_where_the_arm_and_its_plan_are(rig):
    here = np.asarray(_now(rig.client).q)
    beyond = here + np.array([0.0, 0.0, 0.0, 10.0])     # J4 far past its limit: wamd refuses and holds
    with pytest.raises(CalibrationSourceError, match=r"no progress for 1 s.*desired"):
        WamdArmMover(rig.client, ArmMoveConfig(timeout_s=1.0))(beyond)
    assert np.abs(np.asarray(_now(rig.client).q) - here).max() < 0.01   # the arm held
    assert any("refus" in line for line in rig.wamd.stderr_lines)
