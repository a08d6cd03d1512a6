"""Faults injected at the emulated arm (issue 15, :mod:`wam_lab.faults`), each
through wamd on the real path (UDP -> wamd -> CAN over cannelloni -> the
emulated pucks and safety module): what the fault's ``expect`` promises,
checked. The arm is first moved out of its folded pose and settled there, so
that a fault that moved it would show."""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from wam_bridge import udp_protocol as up
from wam_lab import faults as F
from wam_lab.puck_emulator import SafetyMode

from wamd_support import HOME, OUT, move_out, wait

HOLD_MOVED_RAD = 0.002      # a holding arm stays within this of where it was


def _stats_after(rig) -> dict:
    """wamd's next periodic statistics line (cumulative counters)."""
    n = len(rig.wamd.stats)
    assert wait(lambda: len(rig.wamd.stats) > n, 5.0), rig.wamd.stderr_lines[-3:]
    return rig.wamd.stats[-1]


def _watch(rig, seconds: float, *, feedback: bool = True) -> tuple[float, float]:
    """Over ``seconds``: how far the emulated arm moved from where it was
    (rad, the physics' own joints) and the largest joint speed, as wamd
    estimated it in its feedback (rad/s), or with ``feedback=False`` (wamd
    sends none while it has no positions) as the physics has it."""
    q0 = rig.emu.snapshot().q
    rig.client.drain()
    moved, speed, end = 0.0, 0.0, time.monotonic() + seconds
    while time.monotonic() < end:
        snap = rig.emu.snapshot()
        moved = max(moved, float(np.abs(snap.q - q0).max()))
        speed = max(speed, float(np.abs(snap.qd).max()))
        time.sleep(0.02)
    if not feedback:
        return moved, speed
    fb = [r.packet for r in rig.client.drain() if isinstance(r.packet, up.ArmFeedback)]
    assert len(fb) > 0.3 * seconds * 500, len(fb)
    return moved, max(float(np.abs(p.qd).max()) for p in fb)


def _settled(rig) -> None:
    """Caught from its sinking on the brakes and at rest (a move starts at rest)."""
    assert wait(lambda: np.abs(rig.emu.snapshot().qd).max() < 1e-3, 10.0), rig.emu.snapshot().qd


def _holds_through(rig, fault, seconds: float = 2.0) -> dict:
    """Inject ``fault`` at a settled hold, watch, clear it: the arm held with no
    fault and no speed spike; wamd's counters over the window."""
    move_out(rig)
    before = _stats_after(rig)
    fid = rig.emu.inject(fault)
    moved, speed = _watch(rig, seconds)
    rig.emu.clear_fault(fid)
    after = _stats_after(rig)
    assert moved < HOLD_MOVED_RAD, moved
    assert speed < 0.05, speed                                   # no spike: nothing stale read as a jump
    assert after["controller_faults"] == 0 and after["daemon_faults"] == 0, rig.wamd.stderr_lines[-5:]
    return {k: after[k] - before[k] for k in ("can_misses", "can_misses_late_ask", "ticks", "implausible_samples")}


def _idled(rig, why: str) -> None:
    """wamd said ``why`` and stopped its torque; the safety module idled (or
    E-stopped) the arm: every motor unpowered and braking."""
    assert wait(lambda: any(why in ln for ln in rig.wamd.stderr_lines), 10.0), rig.wamd.stderr_lines[-5:]
    assert wait(lambda: rig.emu.snapshot().safety_mode != SafetyMode.ACTIVE, 5.0), rig.emu.snapshot().events[-5:]
    snap = rig.emu.snapshot()
    assert all(snap.braked) and not np.any(snap.puck_torque), (snap.braked, snap.puck_torque)


def test_every_fault_names_its_expected_behaviour_and_the_test_that_checks_it():
    module = sys.modules[__name__]
    for kind in F.FAULTS:
        assert len(kind.expect) > 40, kind
        assert callable(getattr(module, kind.test, None)), f"{kind.__name__}.test names no test here: {kind.test}"


def test_faults_refuse_nonsense_with_the_accepted_range():
    with pytest.raises(ValueError, match=r"rate must be in \[0, 1\]"):
        F.DropFrames(rate=1.5)
    with pytest.raises(ValueError, match="direction must be one of"):
        F.DropFrames(rate=0.1, direction="sideways")
    with pytest.raises(ValueError, match="puck must be a motor puck 1..7"):
        F.StallPuck(puck=10)


def test_dropped_replies_skip_ticks_and_the_arm_holds(rig):
    d = _holds_through(rig, F.DropFrames(rate=0.02, burst=3, seed=1))
    # about 2 s × 500 Hz × (1 − 0.98^4 per datagram of 4 replies) × 3-frame bursts: skipped, never faulted
    assert d["can_misses"] > 20, d
    assert rig.emu.snapshot().fault_counts["dropped"] > 20


def test_late_replies_skip_ticks_and_the_arm_holds(rig):
    # 1.5 periods late: each misses its tick (at a hold; see DelayFrames.expect for what is not promised)
    d = _holds_through(rig, F.DelayFrames(delay_s=0.003, rate=0.2, seed=2))
    assert d["can_misses"] > 20, d
    # asked in time, answered late: the emulator's misses, not counted as the host's
    assert d["can_misses"] - d["can_misses_late_ask"] > 20, d


def test_corrupt_replies_are_refused_and_the_arm_holds(rig):
    d = _holds_through(rig, F.CorruptFrames(rate=0.02, seed=3))
    assert d["can_misses"] > 20, d
    assert rig.emu.snapshot().fault_counts["corrupted"] > 20


def test_an_encoder_glitch_is_refused_and_the_arm_does_not_move(rig):
    """One reply 30000 counts off on puck 2 (J2/J3's differential: tenths of a
    radian): refused, the tick skipped. Without the check the glitched sample
    passed the limit or speed check, latched a hold there, and the hold drove
    the arm towards it. A glitched reply that reaches wamd after its tick is a
    missed tick, not a sample: then the hold is watched again with a new
    glitch, up to three times."""
    for _ in range(3):
        d = _holds_through(rig, F.EncoderGlitch(puck=2, counts=30000, replies=1))
        if d["implausible_samples"] or not d["can_misses"]:
            break
    assert d["implausible_samples"] == 1, d
    assert any("refused an encoder sample: J" in ln for ln in rig.wamd.stderr_lines), rig.wamd.stderr_lines[-5:]


def test_a_persisting_encoder_offset_idles_the_arm_and_the_pendant_recovers_it(rig):
    """An offset that stays (puck 1's encoder slipped 20000 counts, J1 0.73
    rad): every sample is refused, so the arm has no position to be
    controlled by and is idled (it settles on its brakes, J2 and J4 sinking
    at a few tenths of a rad/s). Re-activated by the operator it holds where
    the offset encoders say: J1, which gravity does not turn, never moves."""
    move_out(rig)
    j1 = rig.emu.snapshot().q[0]
    rig.emu.inject(F.EncoderGlitch(puck=1, counts=20000, replies=10**9))
    _idled(rig, "FAULT implausible encoder samples")
    rig.emu.pendant_idle()
    assert wait(lambda: any("pucks re-initialised" in ln for ln in rig.wamd.stderr_lines), 10.0)
    rig.emu.pendant_activate()
    assert wait(lambda: any("arm active again" in ln for ln in rig.wamd.stderr_lines), 10.0)
    _settled(rig)
    moved, _ = _watch(rig, 1.0)
    assert moved < HOLD_MOVED_RAD, moved
    assert abs(rig.emu.snapshot().q[0] - j1) < HOLD_MOVED_RAD
    assert abs(rig.feedback().q[0] - j1 - 20000 / rig.emu.tx.j2pp[0, 0]) < 1e-3   # believed: the offset


def test_a_stalled_puck_idles_the_arm(rig):
    move_out(rig)
    rig.emu.inject(F.StallPuck(puck=2))
    _idled(rig, "FAULT lost CAN position traffic")
    assert rig.emu.snapshot().fault_counts["stalled"] > 0       # it heard none of the torques sent meanwhile
    _, speed = _watch(rig, 1.0, feedback=False)
    assert speed < 0.5, speed                                    # braked: a slow settle, never a fall


def test_a_reset_puck_idles_the_arm_and_the_pendant_recovers_it(rig):
    move_out(rig)
    assert rig.emu.inject(F.ResetPuck(puck=3)) == 0              # happens once: nothing to clear
    _idled(rig, "FAULT lost CAN position traffic")
    rig.emu.pendant_idle()                                       # Shift+Idle: wamd wakes and re-initialises
    assert wait(lambda: any("pucks re-initialised" in ln for ln in rig.wamd.stderr_lines), 10.0), \
        rig.wamd.stderr_lines[-5:]
    rig.emu.pendant_activate()                                   # Shift+Activate: holding where it is
    assert wait(lambda: any("arm active again" in ln for ln in rig.wamd.stderr_lines), 10.0), \
        rig.wamd.stderr_lines[-5:]
    _settled(rig)
    target = HOME + np.array([0.3, 0.6, 0.0, -0.6])
    rig.client.send_arm_command(up.ArmCommand.joint_move(target, [0.5] * 4, [1.0] * 4))
    assert wait(lambda: np.abs(rig.emu.snapshot().q - target).max() < 0.01, 20.0), rig.wamd.stderr_lines[-5:]


def test_a_stuck_brake_trips_the_tracking_fault_and_the_freed_joint_stays(rig):
    """J1's brake does not let go during a 0.8 rad move: once J1 is the
    description's tracking_tolerance (0.2 rad) behind, wamd's controller
    faults and holds where the arm is. Without that, the PID wound up at its
    limit drove J1 at the far reference the moment the brake let go."""
    move_out(rig)
    fid = rig.emu.inject(F.StuckBrake(puck=1))
    j1 = rig.emu.snapshot().q[0]
    rig.client.send_arm_command(up.ArmCommand.joint_move(OUT + [0.8, 0, 0, 0], [0.5] * 4, [1.0] * 4))
    assert wait(lambda: any("FAULT tracking: J1 is -0.2" in ln for ln in rig.wamd.stderr_lines), 10.0), \
        rig.wamd.stderr_lines[-5:]
    assert abs(rig.emu.snapshot().q[0] - j1) < 0.005                    # the brake held it
    assert rig.feedback().qdes[0] == pytest.approx(rig.feedback().q[0], abs=0.005)   # the hold is where it is
    rig.emu.clear_fault(fid)                                             # the brake lets go
    moved, _ = _watch(rig, 1.5)
    assert moved < HOLD_MOVED_RAD, moved


def test_commands_lost_on_the_way_to_the_arm_stop_it(rig):
    """The cable broken one way (every frame to the arm lost): no position
    request reaches the pucks or the safety module, which E-stops the arm on
    its heartbeat; wamd, hearing no replies, stops its torque and says so."""
    move_out(rig)
    rig.emu.inject(F.DropFrames(rate=1.0, direction="commands"))
    _idled(rig, "FAULT lost CAN position traffic")
    assert wait(lambda: rig.emu.snapshot().fault("HEARTBEAT"), 5.0), rig.emu.snapshot().events[-5:]


def test_a_lost_heartbeat_e_stops_the_arm(rig):
    move_out(rig)
    rig.emu.inject(F.HeartbeatLoss())
    _idled(rig, "FAULT safety module in E-STOP")
    snap = rig.emu.snapshot()
    assert snap.safety_mode == SafetyMode.ESTOP and snap.fault("HEARTBEAT"), snap.events[-5:]
