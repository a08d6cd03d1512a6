"""The hand's motions (wam_lab.hand.motion), which both hand emulators run:
the trapezoidal profile from any position and velocity, its follower, the
move until stalled, and how a move ends."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wam_lab.hand.motion import Seek, Trapezoid, TrapezoidProfile, outcome

VMAX, ACCEL = 20000.0, 200000.0


def _sampled(prof: TrapezoidProfile, h: float = 1e-5):
    t = np.arange(0.0, prof.duration + 0.01, h)
    pv = np.array([prof.ref(x) for x in t])
    return t, pv[:, 0], pv[:, 1]


@pytest.mark.parametrize("p0,target", [(0, 17500), (17500, 0), (100, 160), (0, 0.5)])
def test_from_rest_it_is_the_closed_form_trapezoid(p0, target):
    prof = TrapezoidProfile(p0, target, VMAX, ACCEL)
    dist = abs(target - p0)
    expected = (2 * VMAX / ACCEL + (dist - VMAX ** 2 / ACCEL) / VMAX if dist >= VMAX ** 2 / ACCEL
                else 2 * math.sqrt(dist / ACCEL))
    assert prof.duration == pytest.approx(expected, rel=1e-9)
    assert prof.ref(prof.duration / 2)[0] == pytest.approx((p0 + target) / 2, abs=1e-6)
    assert prof.vpeak == pytest.approx(min(VMAX, math.sqrt(ACCEL * dist)), rel=1e-9)


@pytest.mark.parametrize("seed", range(40))
def test_from_any_velocity_it_arrives_at_rest_within_its_limits(seed):
    rng = np.random.default_rng(seed)
    p0, target = rng.uniform(-20000, 20000, 2)
    v0 = rng.uniform(-2.5, 2.5) * VMAX             # toward, away, and faster than vmax
    prof = TrapezoidProfile(p0, target, VMAX, ACCEL, v0)
    t, p, v = _sampled(prof)
    assert (p[0], v[0]) == (p0, v0)
    assert prof.ref(prof.duration + 1.0) == (target, 0.0)
    end = prof.ref(prof.duration - 1e-12)
    assert end[0] == pytest.approx(target, abs=1e-3) and end[1] == pytest.approx(0.0, abs=1e-3)
    assert np.all(np.abs(v) <= max(VMAX, abs(v0)) * (1 + 1e-9))
    assert np.all(np.abs(np.diff(v)) <= ACCEL * 1e-5 * (1 + 1e-6))          # continuous, |a| <= accel
    speed = np.maximum(np.abs(v[:-1]), np.abs(v[1:])) + ACCEL * 1e-5            # a peak may lie between samples
    assert np.all(np.abs(np.diff(p)) <= speed * 1e-5 + 1e-9)


def test_a_follower_on_its_reference_commands_the_reference_velocity():
    move = Trapezoid(0.0, 10000.0, VMAX, ACCEL, gain=30.0)
    for k in range(1, 200):
        t = k * 1e-3
        p_ref, v_ref = move.profile.ref(t)
        assert move.velocity(1e-3, p_ref) == pytest.approx(v_ref)
    assert move.closing


def test_a_blocked_follower_is_limited_to_one_and_a_half_times_its_peak():
    move = Trapezoid(0.0, 10000.0, VMAX, ACCEL, gain=30.0)
    for _ in range(int(move.profile.duration / 1e-3) + 10):
        v = move.velocity(1e-3, 0.0)      # the finger never moves
    assert v == pytest.approx(1.5 * move.profile.vpeak)


def test_a_seek_ramps_to_its_speed():
    s = Seek(-1.0, 1000.0, 1e5)
    assert [s.velocity(0.004, 0.0) for _ in range(3)] == [-400.0, -800.0, -1000.0] and not s.closing


def _end(move, **kw):
    args = dict(dt=1e-3, p=0.0, stalled=False, strain=0, strain_limit=None, tstop_s=0.05, tolerance=1.0,
                spread=False)
    args.update(kw)
    return outcome(move, **args)


def test_a_move_ends_on_strain_only_while_closing_a_finger():
    assert _end(Seek(1.0, 1000.0, 1e5), strain=200, strain_limit=150) == "strain"
    assert _end(Seek(1.0, 1000.0, 1e5), strain=200, strain_limit=150, spread=True) is None
    assert _end(Seek(-1.0, 1000.0, 1e5), strain=200, strain_limit=150) is None
    assert _end(Seek(1.0, 1000.0, 1e5), strain=200, strain_limit=None) is None


def test_a_move_ends_stalled_after_tstop_of_continuous_stall():
    s = Seek(1.0, 1000.0, 1e5)
    ends = [_end(s, stalled=True) for _ in range(49)]
    assert ends == [None] * 49
    assert _end(s, stalled=False) is None and s.stall_t == 0.0          # moving again restarts it
    assert [_end(s, stalled=True) for _ in range(51)][-1] == "stalled"


def test_a_trapezoid_is_reached_only_once_its_profile_is_over_and_else_times_out():
    move = Trapezoid(0.0, 100.0, VMAX, ACCEL, gain=30.0)
    move.t = move.profile.duration / 2
    assert _end(move, p=100.0) is None                                  # there early: not yet
    move.t = move.profile.duration
    assert _end(move, p=99.5) == "reached"
    assert _end(move, p=50.0, settle_timeout_s=1.0) is None
    move.t += 1.0
    assert _end(move, p=50.0, settle_timeout_s=1.0) == "timeout"
    assert _end(move, p=50.0) is None                                   # no timeout: it keeps trying


def test_the_bh280s_move_is_reached_only_once_the_finger_is_nearly_still():
    move = Trapezoid(0.0, 100.0, VMAX, ACCEL, gain=30.0)
    move.t = move.profile.duration
    assert _end(move, p=100.0, speed=2000.0, still_speed=1000.0) is None
    assert _end(move, p=100.0, speed=500.0, still_speed=1000.0) == "reached"


def test_a_close_is_closing_whichever_way_it_has_to_go():
    assert not Trapezoid(100.0, 50.0, VMAX, ACCEL, gain=30.0).closing
    close = Trapezoid(100.0, 50.0, VMAX, ACCEL, gain=30.0, closing=True)
    assert _end(close, strain=200, strain_limit=150) == "strain"
