"""The one arm contract's move-and-arrive (issue 13, item 3), on the arm
behind wamd (B.4.1 joint moves, B.4.2 feedback) and, for the calibration
(§3.2.3), through its mover: a move returns once the feedback says the arm
is there and still, at the end of its plan. A move the host slows down
(wamd advances its plan only on ticks with every position reply) still
arrives; a move wamd refuses fails at once with the refusal, the arm holding
where it was; the simulated arm arrives by the same rule."""

from __future__ import annotations

import dataclasses
import os
import signal
import threading
import time

import numpy as np
import pytest

from wam_bridge.arm import Arrival, WamdArm, WamdArmConfig
from wam_bridge.can_protocol import SafetyMode
from wam_bridge.errors import CommandRefusedError
from wam_env.calibration import ArmMoveConfig, ArmMover, CalibrationSourceError
from wam_lab.emulated_wamd import EmulatedWamd, EmulatedWamdConfig

HOME = np.array([0.0, -2.0, 0.0, 3.13])
V, A = [1.0] * 4, [3.0] * 4


@pytest.fixture(scope="module")
def rig():
    with EmulatedWamd() as r, WamdArm(WamdArmConfig(address=r.address)) as arm:
        r.arm = arm
        yield r


def test_a_move_arrives_and_returns_at_the_end_of_the_plan(rig):
    target = HOME + np.array([0.3, 0.4, 0.0, -0.4])
    log = rig.arm.move_to(target, V, A, Arrival(stall_s=5.0))
    assert np.abs(log.q[-1] - target).max() < 0.003 and np.abs(log.qd[-1]).max() < 0.02
    assert log.q_des[-1] == pytest.approx(target)      # the plan is over, not passing by
    assert np.all(np.diff(log.block) > 0)               # the move's ticks in order, each once


def test_the_calibration_mover_moves_through_the_arm(rig):
    target = HOME + np.array([0.2, 0.3, 0.1, -0.3])
    ArmMover(rig.arm, ArmMoveConfig())(target)
    assert np.abs(rig.arm.measure() - target).max() < 0.003


def test_a_move_slowed_by_missed_ticks_still_arrives(rig):
    """The emulator stopped for 25 ms of every 40 (most of wamd's ticks miss
    a position reply, never 0.5 s in a row, so no CAN-lost fault): the plan
    advances a fraction as fast, and the whole move takes longer than the
    no-progress stall time, yet it arrives."""
    start = rig.arm.measure()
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
        rig.arm.move_to(target, [0.6] * 4, A, Arrival(stall_s=1.0))
    finally:
        stop.set()
        t.join()
        os.kill(rig.emulator.pid, signal.SIGCONT)
    assert time.monotonic() - t0 > 1.0            # longer than the stall time: only progress kept it going
    assert np.abs(rig.arm.measure() - target).max() < 0.003
    assert rig.wamd.stats[-1]["can_misses"] > 0


def test_a_move_given_mid_move_continues_it_through_wamd(rig):
    """Issue 15, item 7: a joint move (B.4.1 mode 0) given while one cruises continues it, its
    reference's speed changing at most by the two moves' accelerations per tick, and ends on the
    new target; before, wamd restarted the plan from its reference at rest (a jump of 1 rad/s)."""
    start = rig.arm.measure()
    first, second = start + np.array([0.5, 0.3, 0.0, 0.0]), start + np.array([0.5, 0.6, 0.2, 0.0])
    rig.arm.move_joints(first[None], V, A)
    cruising = rig.arm.run(0.5)                         # by wamd's clock: accelerated (1/3 s), cruising
    assert np.abs(cruising.qd_des[-1]).max() > 0.9 * V[0]
    rig.arm.move_joints(second[None], V, A)
    log = rig.arm.run(1.5)
    qd = np.vstack([cruising.qd_des, log.qd_des])
    ticks = np.diff(np.concatenate([cruising.block, log.block]))      # (a tick wamd skipped advances no plan)
    assert np.all(ticks >= 1)
    assert (np.abs(np.diff(qd, axis=0)).max(1) / ticks).max() <= 2 * A[0] * rig.arm.dt * 1.001
    assert log.q_des[-1] == pytest.approx(second)
    assert np.abs(log.q[-1] - second).max() < 0.01


def test_a_refused_move_fails_at_once_and_the_arm_holds(rig):
    here = rig.arm.measure()
    beyond = here + np.array([0.0, 0.0, 0.0, 10.0])     # J4 far past its limit: wamd refuses and holds
    t0 = time.monotonic()
    with pytest.raises(CommandRefusedError, match="refused"):
        rig.arm.move_to(beyond, V, A)
    with pytest.raises(CalibrationSourceError, match="refused"):
        ArmMover(rig.arm)(beyond)
    assert time.monotonic() - t0 < 10.0                  # no waiting for a stall
    assert np.abs(rig.arm.run(0.2).q - here).max() < 0.01   # the arm held
    assert any("refus" in line for line in rig.wamd.stderr_lines)


def test_a_second_client_cannot_take_the_arm(rig):
    with pytest.raises(CommandRefusedError, match="another client"):
        WamdArm(WamdArmConfig(address=rig.address, session_timeout_s=0.5))


def test_an_emulator_stalled_past_its_heartbeat_timeout_does_not_stop_the_arm():
    """The emulator's process stopped four times for twice its heartbeat timeout while
    wamd goes on asking for positions every tick: the requests waited in its
    socket, on time, so the safety module sees no silent host (it judges the
    heartbeat by when frames reached the bus, not by when the stalled
    emulator read them) and stays ACTIVE; the arm then moves."""
    cfg = EmulatedWamdConfig()
    cfg.emulator = dataclasses.replace(cfg.emulator, heartbeat_timeout_s=0.3)
    cfg.wamd = dataclasses.replace(cfg.wamd, can_timeout_ticks=1500)       # 3 s: wamd rides the stall out
    with EmulatedWamd(cfg) as r, WamdArm(WamdArmConfig(address=r.address)) as arm:
        start = arm.measure()
        # four stalls, each landing anywhere in wamd's tick: between a position request and the torques
        # that follow it, the old emulator read the torques first and counted the stall as silence
        for _ in range(4):
            os.kill(r.emulator.pid, signal.SIGSTOP)
            try:
                time.sleep(0.6)
            finally:
                os.kill(r.emulator.pid, signal.SIGCONT)
            time.sleep(0.2)
        target = start + np.array([0.2, 0.2, 0.0, -0.2])
        arm.move_to(target, V, A, Arrival(stall_s=5.0))
        snap = r.emulator.snapshot()
        assert snap.safety_mode == SafetyMode.ACTIVE, snap.events[-5:]
        assert not any("HEARTBEAT" in e for e in snap.events), snap.events[-5:]
        assert np.abs(arm.measure() - target).max() < 0.003
