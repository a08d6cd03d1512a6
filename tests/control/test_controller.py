"""The compiled controller, as specified by the thesis (ch. 2) and issue 3."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

import wamctl
from wam_description import load
from wam_description.urdf import to_urdf
from wam_env.sim import Disturbances, SimArm, SimConfig

Q_BENT = np.array([0.0, 0.4, 0.0, 1.6])


# ---------------------------------------------------------------- trapezoid (App. A.2)

def trapezoid(x0: float, xf: float, v: float, a: float) -> wamctl.SCurve:
    """App. A.2's trapezoid: the S-curve with an unbounded jerk."""
    return wamctl.SCurve(x0, xf, v, a, np.inf)


def app_a2(x0: float, xf: float, v: float, a: float, t: float) -> tuple[float, float, float]:
    """App. A.2 term by term: (x, v, a) at t (t1 = v/a, or the triangle's sqrt(|dx|/a))."""
    dx, sg = xf - x0, np.sign(xf - x0)
    t1 = v / a if v * v / a < abs(dx) else np.sqrt(abs(dx) / a)
    vm, tm = a * t1, max(abs(dx) / (a * t1) - t1, 0.0)
    tf = 2 * t1 + tm
    if t >= tf:
        return xf, 0.0, 0.0
    if t <= t1:
        return x0 + sg * a * t * t / 2, sg * a * t, sg * a
    if t < t1 + tm:
        return x0 + sg * (a * t1 * t1 / 2 + vm * (t - t1)), sg * vm, 0.0
    s = tf - t
    return xf - sg * a * s * s / 2, sg * a * s, -sg * a


def test_trapezoid_has_a_constant_velocity_section_when_v_is_reached():
    tr = trapezoid(0.0, 1.0, 0.5, 1.0)  # Fig. 2.10: v = 0.5 rad/s, a = 1 rad/s²
    assert tr.cruise_time > 0
    assert tr.accel_time == pytest.approx(0.5)
    assert tr.duration == pytest.approx(2 * 0.5 + (1.0 - 0.25) / 0.5)  # 2 t1 + t_mid
    assert tr.at(1.0)[:3] == pytest.approx((0.125 + 0.5 * 0.5, 0.5, 0.0))
    assert tr.at(tr.duration)[:3] == (1.0, 0.0, 0.0)


def test_trapezoid_becomes_a_triangle_when_v_is_not_reached():
    tr = trapezoid(0.0, 1.0, 1.0, 1.0)  # Fig. 2.11: reaches 1 rad/s exactly at the middle
    assert tr.cruise_time == 0
    assert tr.accel_time == pytest.approx(1.0)
    assert tr.peak_velocity == pytest.approx(1.0)
    assert tr.duration == pytest.approx(2.0)
    tr2 = trapezoid(0.0, 0.5, 1.0, 1.0)
    assert tr2.cruise_time == 0 and tr2.peak_velocity == pytest.approx(np.sqrt(0.5))


def test_trapezoid_negative_moves_mirror_positive_ones():
    up, down = trapezoid(0.3, 1.3, 0.5, 1.0), trapezoid(0.3, -0.7, 0.5, 1.0)
    for t in np.linspace(0, up.duration, 37):
        x_up, v_up, a_up, _ = up.at(t)
        x_dn, v_dn, a_dn, _ = down.at(t)
        assert x_dn - 0.3 == pytest.approx(-(x_up - 0.3))
        assert (v_dn, a_dn) == pytest.approx((-v_up, -a_up))


@pytest.mark.parametrize("v,a,dist", [(0.5, 1.0, 1.0), (1.0, 1.0, 1.0), (0.2, 3.0, -0.4), (2.0, 0.5, 0.01)])
def test_trapezoid_is_continuous_and_respects_its_limits(v, a, dist):
    tr = trapezoid(0.0, dist, v, a)
    ts = np.linspace(0, tr.duration, 4001)
    s = np.array([tr.at(t) for t in ts])
    dt = ts[1] - ts[0]
    assert np.max(np.abs(np.diff(s[:, 0]))) <= v * dt * 1.0001   # position continuous
    assert np.max(np.abs(np.diff(s[:, 1]))) <= a * dt * 1.0001   # velocity continuous
    assert np.max(np.abs(s[:, 1])) <= v + 1e-12
    assert np.max(np.abs(s[:, 2])) <= a + 1e-12
    assert s[-1, 0] == pytest.approx(dist) and s[-1, 1] == pytest.approx(0.0, abs=1e-12)
    # the velocity integrates to the position
    assert np.trapezoid(s[:, 1], ts) == pytest.approx(dist, rel=1e-4, abs=1e-9)


def test_joint_trajectory_synchronises_joints_so_they_arrive_together():
    q0 = np.zeros(4)
    tgt = np.array([[1.0, -0.2, 0.5, 0.05]])
    tr = wamctl.JointTrajectory(q0, tgt, np.full(4, 0.5), np.full(4, 1.0), blend=False)
    # joint 1 (the longest move) sets the time; the others scale with it
    assert tr.duration == pytest.approx(trapezoid(0, 1, 0.5, 1).duration)
    for t in np.linspace(0, tr.duration, 50):
        q, qd, _ = tr.sample(t)
        frac = q / tgt[0]
        assert np.allclose(frac, frac[0])       # all joints at the same fraction of their move
        assert np.all(np.abs(qd) <= 0.5 + 1e-12)
    q, qd, _ = tr.sample(tr.duration)
    assert np.allclose(q, tgt[0]) and np.allclose(qd, 0)


def test_blended_via_points_do_not_stop_and_end_on_the_last_target():
    q0 = np.zeros(4)
    tgts = np.array([[0.5, 0, 0, 0], [1.0, 0.3, 0, 0]])
    v, a = np.full(4, 0.5), np.full(4, 1.0)
    stop = wamctl.JointTrajectory(q0, tgts, v, a, blend=False)
    blend = wamctl.JointTrajectory(q0, tgts, v, a, blend=True)
    assert blend.duration < stop.duration
    speeds = [np.linalg.norm(blend.sample(t)[1]) for t in np.linspace(0.1, blend.duration - 0.1, 200)]
    assert min(speeds) > 0.05                   # it never stops at the via point
    assert np.allclose(blend.sample(blend.duration)[0], tgts[-1])
    assert np.allclose(stop.sample(stop.duration)[0], tgts[-1])


# ---------------------------------------------------------------- jerk-bounded profiles (issue 12)

def test_an_s_curve_with_unbounded_jerk_is_app_a2s_trapezoid():
    for x0, xf, v, a in [(0.0, 1.0, 0.5, 1.0), (0.0, 1.0, 1.0, 1.0), (0.3, -0.7, 0.5, 2.0)]:
        sc = wamctl.SCurve(x0, xf, v, a, np.inf)
        assert sc.jerk_time == 0.0
        assert sc.duration == pytest.approx(2 * sc.accel_time + sc.cruise_time)
        # App. A.2 ends at the same time: at rest on the target just before it
        assert app_a2(x0, xf, v, a, sc.duration * (1 - 1e-12))[:2] == pytest.approx((xf, 0), abs=1e-9)
        for t in (np.arange(100) + 0.5) * sc.duration / 100:   # (off the phase boundaries, where a steps)
            assert sc.at(t)[:3] == pytest.approx(app_a2(x0, xf, v, a, t), abs=1e-12)


@pytest.mark.parametrize("h,v,a,j,Tj,Ta,Tv,peak_v,peak_a", [
    # v and a reached (v·j = 5 >= a² = 1): Tj = a/j = 0.1, Ta = Tj + v/a = 0.6, Tv = h/v - Ta = 1.4
    (1.0, 0.5, 1.0, 10.0, 0.1, 0.6, 1.4, 0.5, 1.0),
    # a reached, v not (Tv = 0.2 - 1.1 < 0, h >= 2a³/j² = 0.02): Ta = Tj/2 + sqrt(Tj²/4 + h/a) = 0.5,
    # peak v = a (Ta - Tj) = 0.4, and the two phases cover h: 2 · 0.4 · 0.5 / 2 = 0.2
    (0.2, 1.0, 1.0, 10.0, 0.1, 0.5, 0.0, 0.4, 1.0),
    # neither (h < 0.02): Tj = (h / 2j)^(1/3) = 0.1^(4/3), Ta = 2 Tj, peak a = j Tj, peak v = j Tj²
    (0.002, 1.0, 1.0, 10.0, 1e-4 ** (1 / 3), 2 * 1e-4 ** (1 / 3), 0.0, 10 * 1e-4 ** (2 / 3), 10 * 1e-4 ** (1 / 3)),
    # v reached before a (v·j = 0.5 < a²): the jerk ramps meet, Tj = sqrt(v/j), peak a = sqrt(v·j)
    (1.0, 0.05, 1.0, 10.0, np.sqrt(0.005), 2 * np.sqrt(0.005), 20 - 2 * np.sqrt(0.005), 0.05, np.sqrt(0.5)),
])
def test_an_s_curve_has_the_phases_derived_by_hand(h, v, a, j, Tj, Ta, Tv, peak_v, peak_a):
    """Biagiotti & Melchiorri §3.4, rest to rest; the cases' numbers are worked out in the comments."""
    sc = wamctl.SCurve(0.0, h, v, a, j)
    assert (sc.jerk_time, sc.accel_time, sc.cruise_time) == pytest.approx((Tj, Ta, Tv))
    assert sc.duration == pytest.approx(2 * Ta + Tv)
    assert (sc.peak_velocity, sc.peak_acceleration) == pytest.approx((peak_v, peak_a))


@pytest.mark.parametrize("h,v,a,j", [(1.0, 0.5, 1.0, 10.0), (0.2, 1.0, 1.0, 10.0), (-0.002, 1.0, 1.0, 10.0),
                                     (1.0, 0.05, 1.0, 10.0), (0.03, 0.45, 13.5, 20000.0)])
def test_an_s_curve_is_smooth_and_keeps_its_speed_acceleration_and_jerk(h, v, a, j):
    sc = wamctl.SCurve(0.0, h, v, a, j)
    ts = np.linspace(0, sc.duration, 20001)
    s = np.array([sc.at(t) for t in ts])
    dt = ts[1] - ts[0]
    assert np.max(np.abs(s[:, 1])) <= v * (1 + 1e-12)
    assert np.max(np.abs(s[:, 2])) <= a * (1 + 1e-12)
    assert np.max(np.abs(s[:, 3])) <= j * (1 + 1e-12)
    assert np.max(np.abs(np.diff(s[:, 2]))) <= j * dt * (1 + 1e-9)   # acceleration continuous: jerk bounded
    assert s[-1, 0] == pytest.approx(h) and s[-1, 1] == 0.0 and s[-1, 2] == 0.0
    # each derivative integrates to the one below it
    assert np.trapezoid(s[:, 1], ts) == pytest.approx(h, rel=1e-6, abs=1e-12)
    assert np.allclose(np.cumsum((s[1:, 2] + s[:-1, 2]) / 2) * dt, s[1:, 1], atol=10 * j * dt * dt)


def _peaks(tr, n=20001):
    ts = np.linspace(0, tr.duration, n)
    qd, qdd = np.array([tr.sample(t)[1] for t in ts]), np.array([tr.sample(t)[2] for t in ts])
    jerk = np.diff(qdd, axis=0) / (ts[1] - ts[0])     # a continuous: the mean jerk over each step
    return np.abs(qd).max(0), np.abs(qdd).max(0), np.abs(jerk).max(0)


@pytest.mark.parametrize("jerk", [None, np.full(4, 40.0)])
def test_a_blended_path_that_reverses_keeps_every_joints_bounds(jerk):
    """At a via point where J1 reverses, the braking segment and the next one's start add up (with
    App. A.2's trapezoids fully overlapped, J1's acceleration doubled): each via point's overlap
    is the largest whose sum keeps every joint's bounds (down to none: a stop at the via point)."""
    q0, tgts = np.zeros(4), np.array([[0.6, 0.2, 0, 0], [0.0, 0.4, 0, 0], [0.5, 0.5, 0.1, 0]])
    v, a = np.full(4, 0.8), np.full(4, 2.0)
    tr = wamctl.JointTrajectory(q0, tgts, v, a, jerk, blend=True)
    pv, pa, pj = _peaks(tr)
    assert np.all(pv <= v * (1 + 1e-6)) and np.all(pa <= a * (1 + 1e-6))
    if jerk is not None:
        assert np.all(pj <= jerk * (1 + 1e-6))
    assert np.allclose(tr.sample(tr.duration)[0], tgts[-1])
    stopping = wamctl.JointTrajectory(q0, tgts, v, a, jerk, blend=False).duration
    assert tr.duration <= stopping                       # a blend is never slower than stopping
    if jerk is not None:                                 # the jerk ramps may still overlap
        assert tr.duration < stopping


# ---------------------------------------------------------------- a move given while one runs (issue 15, item 7)

J4 = np.array([4000.0, 4000.0, 12000.0, 10000.0])      # wam.toml's jerk_max (wam4)


def _thirds(delta, T=0.15, j=J4):
    """An environment step's (v, a): 'thirds' of T, shortened by the jerk ramps (fit_step)."""
    d = np.abs(np.asarray(delta, float))
    Tp = wamctl.fit_step(T, float(np.max(d / j)))
    return np.maximum(1.5 * d / Tp, 1e-3), np.maximum(4.5 * d / Tp ** 2, 1e-2)


def _step_trajectory(q0, delta, T=0.15):
    v, a = _thirds(delta, T)
    return wamctl.JointTrajectory(q0, np.array([q0 + delta]), v, a, J4), v, a


def test_a_continued_trajectory_keeps_its_state_and_ends_on_the_new_target():
    q0, d = np.zeros(4), np.array([0.05, -0.02, 0.01, 0.03])
    tr, v, a = _step_trajectory(q0, d)
    t = 0.1                                              # the next step, in this one's deceleration
    before = tr.sample(t)
    tr.extend(t, np.array([q0 + 2 * d]), v, a, J4, True)
    for got, want in zip(tr.sample(0.0), before):        # re-timed: t is now 0, and nothing jumps
        np.testing.assert_allclose(got, want, atol=1e-12)
    q, qd, qdd = tr.sample(tr.duration)
    np.testing.assert_allclose(q, q0 + 2 * d, atol=1e-12)
    assert np.abs(qd).max() == 0 and np.abs(qdd).max() == 0


def test_equal_steps_each_given_as_the_last_decelerates_flow_at_one_speed():
    """Two steps of 1.5 step each, the second given a step after the first: the first's deceleration
    and the second's acceleration overlap wholly, so the speed holds between them (no stop, no 10 Hz)."""
    q0, d = np.zeros(4), np.array([0.03, 0.0, 0.0, 0.0])
    tr, v, a = _step_trajectory(q0, d)
    tr.extend(0.1, np.array([q0 + 2 * d]), v, a, J4, True)
    assert tr.duration == pytest.approx(0.15, abs=1e-9)  # the second ends 1.5 steps after it began
    cruise = [tr.sample(t)[1][0] for t in np.linspace(0.0, 0.05 - 0.002, 50)]
    assert min(cruise) == pytest.approx(v[0], rel=0.03) and max(cruise) <= v[0] * (1 + 1e-9)


def test_a_reversing_step_keeps_both_moves_speed_their_summed_acceleration_and_the_jerk():
    q0, d = np.zeros(4), np.array([0.03, 0.01, -0.02, 0.0])
    tr, v1, a1 = _step_trajectory(q0, d)
    back = np.array([q0 + d - 1.5 * d])
    v2, a2 = _thirds(1.5 * d)
    tr.extend(0.1, back, v2, a2, J4, True)
    pv, pa, pj = _peaks(tr)
    assert np.all(pv <= np.maximum(v1, v2) * (1 + 1e-6)) and np.all(pa <= (a1 + a2) * (1 + 1e-6))
    assert np.all(pj <= J4 * (1 + 1e-6))
    np.testing.assert_allclose(tr.sample(tr.duration)[0], back[0], atol=1e-12)
    # it still begins within a jerk ramp or so of the other's deceleration, not after its end
    assert tr.duration < 0.05 + 0.15 - 0.02
    # the controller caps the sum at its a_max: the overlap shrinks to keep it
    capped, _, _ = _step_trajectory(q0, d)
    capped.extend(0.1, back, v2, a2, J4, True, a_cap=np.maximum(a1, a2))
    assert np.all(_peaks(capped)[1] <= np.maximum(a1, a2) * (1 + 1e-6))
    assert capped.duration > tr.duration


def test_without_blending_a_continued_move_starts_when_the_running_one_arrives():
    q0, d = np.zeros(4), np.array([0.03, 0.0, 0.0, 0.0])
    tr, v, a = _step_trajectory(q0, d)
    alone = wamctl.JointTrajectory(q0 + d, np.array([q0 + 2 * d]), v, a, J4).duration
    tr.extend(0.1, np.array([q0 + 2 * d]), v, a, J4, False)
    assert tr.duration == pytest.approx(0.05 + alone, abs=1e-9)
    np.testing.assert_allclose(tr.sample(0.05)[0], q0 + d, atol=1e-12)   # at rest on the first target
    np.testing.assert_allclose(tr.sample(0.05)[1], 0, atol=1e-12)


def test_a_target_not_begun_yet_is_replaced_by_the_new_move():
    q0, v, a = np.zeros(4), np.full(4, 0.5), np.full(4, 2.0)
    tgts = np.array([[0.2, 0, 0, 0], [0.2, 0.3, 0, 0]])
    tr = wamctl.JointTrajectory(q0, tgts, v, a, J4, blend=False)
    first = wamctl.JointTrajectory(q0, tgts[:1], v, a, J4).duration
    tr.extend(0.5 * first, np.array([[0.2, -0.1, 0, 0]]), v, a, J4, False)
    ts = np.linspace(0, tr.duration, 400)
    assert max(tr.sample(t)[0][1] for t in ts) <= 1e-12          # J2 never heads for the dropped 0.3
    np.testing.assert_allclose(tr.sample(tr.duration)[0], [0.2, -0.1, 0, 0], atol=1e-12)


def test_extending_checks_its_arguments():
    tr = wamctl.JointTrajectory(np.zeros(2), np.array([[0.1, 0.0]]), np.ones(2), np.ones(2))
    with pytest.raises(ValueError, match="one column per joint"):
        tr.extend(0.0, np.zeros((1, 3)), np.ones(2), np.ones(2))
    with pytest.raises(ValueError, match="finite and > 0"):
        tr.extend(0.0, np.zeros((1, 2)), np.zeros(2), np.ones(2))
    with pytest.raises(ValueError, match="t must be finite"):
        tr.extend(np.nan, np.zeros((1, 2)), np.ones(2), np.ones(2))


def test_a_whole_path_continues_a_running_move_and_seventeen_targets_are_refused():
    q0, v, a = np.zeros(4), np.full(4, 0.5), np.full(4, 2.0)
    tr = wamctl.JointTrajectory(q0, np.array([[0.1, 0, 0, 0], [0.2, 0.1, 0, 0]]), v, a, J4, blend=True)
    t = 0.5 * tr.duration
    path = np.array([[0.2 + 0.01 * (k + 1), 0.1, 0, 0] for k in range(16)])
    with pytest.raises(ValueError, match="more than 16"):
        tr.extend(t, np.vstack([path, path[-1:]]), v, a, J4)
    T = tr.duration                                      # unchanged by the refusal
    tr.extend(t, path, v, a, J4)                         # 16 targets after the running segments
    np.testing.assert_allclose(tr.sample(tr.duration)[0], path[-1], atol=1e-12)
    assert tr.duration > T - t


def test_a_joint_move_given_mid_move_continues_it_without_a_jump_in_the_reference(model):
    """Before, a move given while one ran restarted from its reference at rest: the reference's speed
    fell from 0.4 rad/s to 0 in one tick. Now the reference's acceleration stays within the moves'."""
    arm = _arm()
    arm.run(0.2)
    v, a = np.full(4, 0.4), np.full(4, 1.0)
    first, second = Q_BENT + [0.3, 0.1, 0, 0], Q_BENT + [0.3, 0.3, 0.2, 0]
    arm.controller.move_joints(first, v, a)
    log = arm.run(0.6)                                   # cruising
    np.testing.assert_allclose(arm.controller.rest_target, first)
    arm.controller.move_joints(second, v, a)
    np.testing.assert_allclose(arm.controller.rest_target, second)
    log2 = arm.run(3.0)
    qd = np.vstack([log["qd_des"], log2["qd_des"]])
    dt = float(np.median(np.diff(log["t"])))
    assert np.abs(np.diff(qd, axis=0)).max() <= 2 * a.max() * dt * (1 + 1e-6)
    np.testing.assert_allclose(log2["q_des"][-1], second, atol=1e-9)
    assert log2["faults"].max() == 0 and np.abs(log2["q"][-1] - second).max() < 0.01


def test_the_rest_target_is_a_moves_last_target_or_a_holds_rest_point(model):
    arm = _arm()
    arm.run(0.1)
    np.testing.assert_allclose(arm.controller.rest_target, arm.controller.output["q_des"])
    arm.controller.move_joints(Q_BENT + 0.2, [0.5] * 4, [1.0] * 4)
    arm.run(0.3)
    np.testing.assert_allclose(arm.controller.rest_target, Q_BENT + 0.2)
    arm.controller.hold()                                # stops along the path, and rests short of the target
    rest = arm.controller.rest_target
    assert np.all(rest < Q_BENT + 0.2) and np.all(rest > arm.controller.output["q_des"])
    arm.run(1.0)
    np.testing.assert_allclose(arm.controller.output["q_des"], rest, atol=1e-9)


def test_an_environment_step_fitted_with_fit_step_lasts_its_period_jerk_ramps_included():
    """The environments cover a step's Δq in 'thirds' (v = 1.5 d/T', a = 4.5 d/T'²); fit_step
    shortens T' by the jerk ramps so the S-curve still ends at the next step (0.1 s)."""
    j = np.array([4000.0, 4000.0, 12000.0, 10000.0])
    for delta in ([0.03, -0.01, 0.05, 0.02], [0.1, 0.1, 0.1, 0.1], [0.002, 0, 0, 0]):
        d = np.abs(delta)
        T = wamctl.fit_step(0.1, float(np.max(d / j)))
        tr = wamctl.JointTrajectory(np.zeros(4), np.array([delta]), np.maximum(1.5 * d / T, 1e-3),
                                    np.maximum(4.5 * d / T ** 2, 1e-2), j)
        assert tr.duration == pytest.approx(0.1, abs=1e-6)
    assert wamctl.fit_step(0.1, 0.0) == 0.1


# ---------------------------------------------------------------- velocity estimation (§2.1.4)

def _estimator(kind, **kw):
    c = wamctl.EstimatorConfig()
    c.kind = kind
    for k, v in kw.items():
        setattr(c, k, v)
    return wamctl.VelocityEstimator(1, 0.002, c)


def test_backward_euler_lags_the_true_velocity_by_half_a_sample():
    """Fig. 2.3: under constant acceleration a, (q[k]-q[k-1])/Δt equals the
    true velocity at t - Δt/2."""
    est = _estimator(wamctl.Estimator.BACKWARD_EULER)
    dt, a = 0.002, 3.0
    est.reset(np.array([0.0]))
    for k in range(1, 50):
        t = k * dt
        v = est.update(np.array([0.5 * a * t * t]))[0]
    assert v == pytest.approx(a * (t - dt / 2), rel=1e-9)


def test_exponential_moving_average_follows_eq_2_23():
    est = _estimator(wamctl.Estimator.EXPONENTIAL, alpha=0.6)
    est.reset(np.array([0.0]))
    qs = np.cumsum(np.array([0.001, 0.003, -0.002, 0.004, 0.0]))
    v_prev, q_prev = 0.0, 0.0
    for q in qs:
        be = (q - q_prev) / 0.002
        v_expected = 0.6 * be + 0.4 * v_prev       # eq. 2.23
        assert est.update(np.array([q]))[0] == pytest.approx(v_expected)
        v_prev, q_prev = v_expected, q


def test_exponential_weights_are_those_of_eq_2_21():
    """The recursive form (2.23) weights the sample i steps back by α(1-α)^i (2.21)."""
    alpha, n = 0.6, 15
    est = _estimator(wamctl.Estimator.EXPONENTIAL, alpha=alpha)
    est.reset(np.array([0.0]))
    # one unit impulse of backward-Euler velocity, then nothing
    q = 0.002
    out = [est.update(np.array([q]))[0]]
    for _ in range(n - 1):
        out.append(est.update(np.array([q]))[0])
    assert np.allclose(out, [alpha * (1 - alpha) ** i for i in range(n)])


def test_simple_moving_average_is_the_mean_of_the_last_n_samples():
    est = _estimator(wamctl.Estimator.MOVING_AVERAGE, window=3)
    est.reset(np.array([0.0]))
    be = np.array([1.0, 2.0, 6.0, 3.0, -3.0])
    q = np.cumsum(be * 0.002)
    got = [est.update(np.array([x]))[0] for x in q]
    assert got == pytest.approx([1.0, 1.5, 3.0, 11 / 3, 2.0])


def test_kalman_filter_beats_backward_euler_on_quantised_encoders():
    dt, res = 0.002, 3.65e-5  # joint 1's encoder step through the 42:1 drive
    t = np.arange(0, 2, dt)
    q_true = 0.4 * np.sin(2 * t)
    v_true = 0.8 * np.cos(2 * t)
    q_meas = np.round(q_true / res) * res
    errs = {}
    for kind in (wamctl.Estimator.BACKWARD_EULER, wamctl.Estimator.KALMAN):
        est = _estimator(kind, meas_std=np.array([res / np.sqrt(12)]), jerk_std=100.0)
        est.reset(q_meas[:1])
        v = np.array([est.update(q_meas[i:i + 1])[0] for i in range(1, len(t))])
        errs[kind] = np.abs(v[100:] - v_true[1:][100:]).mean()
    assert errs[wamctl.Estimator.KALMAN] < 0.5 * errs[wamctl.Estimator.BACKWARD_EULER]


@pytest.mark.parametrize("kind", [wamctl.Estimator.BACKWARD_EULER, wamctl.Estimator.MOVING_AVERAGE,
                                  wamctl.Estimator.EXPONENTIAL, wamctl.Estimator.KALMAN])
def test_a_sample_after_an_irregular_interval_is_differenced_over_that_interval(kind):
    """A ramp at 1 rad/s sampled 2, 3, 6 and 4 ms apart: every estimator reads
    1 rad/s (over the nominal 2 ms it would read 1.5 to 3)."""
    est = _estimator(kind, window=2, meas_std=np.array([1e-6]))
    t = 0.0
    est.reset(np.array([0.0]))
    for k in range(200):   # the Kalman filter settles on the ramp
        t += 0.002
        est.update(np.array([t]))
    for h in (0.002, 0.003, 0.006, 0.004, 0.003):
        t += h
        v = est.update_after(np.array([t]), h)[0]
    assert v == pytest.approx(1.0, rel=1e-3)


def test_an_interval_too_long_or_too_short_to_difference_keeps_the_last_estimate():
    """Over 25 ticks a difference is no speed any more; under one tick an
    encoder count would read as one (the sample came early)."""
    est = _estimator(wamctl.Estimator.BACKWARD_EULER)
    est.reset(np.array([0.0]))
    est.update(np.array([0.002]))                                          # 1 rad/s
    assert est.update_after(np.array([0.5]), 0.2)[0] == pytest.approx(1.0)  # 100 ticks: kept
    assert est.update(np.array([0.502]))[0] == pytest.approx(1.0)          # from the new sample on
    assert est.update_after(np.array([0.5025]), 0.0005)[0] == pytest.approx(1.0)   # a quarter tick: kept


# ---------------------------------------------------------------- the controller on the simulated arm

@pytest.fixture(scope="module")
def model():
    return wamctl.ArmModel.from_urdf_xml(to_urdf(load("wam4")))


def test_pid_terms_follow_eqs_2_24_to_2_26(model):
    """With gravity off and ki = 0 the first tick's torque is -(Kp e + Kd ė)."""
    cfg = wamctl.ControllerConfig()
    cfg.kp, cfg.kd, cfg.ki = [900, 2500, 600, 500], [10, 20, 10, 2.5], [0, 0, 0, 0]
    cfg.gravity_comp = False
    cfg.table_guard = False
    cfg.estimator.kind = wamctl.Estimator.BACKWARD_EULER
    c = wamctl.Controller(model, cfg)
    q0 = Q_BENT.copy()
    c.reset(q0)
    c.tick(q0)
    q1 = q0 + np.array([1e-3, -2e-3, 0.5e-3, 1e-3])
    tau = c.tick(q1)
    e = q1 - q0
    ed = e / cfg.dt
    assert tau == pytest.approx(-(np.array(cfg.kp) * e + np.array(cfg.kd) * ed))


def test_pid_output_saturates_per_joint_and_the_integrator_does_not_wind_up(model):
    cfg = wamctl.ControllerConfig()
    cfg.kp, cfg.kd, cfg.ki = [900] * 4, [0] * 4, [1250] * 4
    cfg.pid_limit = [25, 20, 15, 15]
    cfg.integral_limit = [5, 5, 5, 5]
    cfg.gravity_comp = False
    cfg.table_guard = False
    cfg.vl1 = cfg.vl2 = 1e6           # this test jumps the position on purpose
    cfg.joint_speed_factor = 1e6
    cfg.encoder_jump_factor = 1e6
    c = wamctl.Controller(model, cfg)
    c.reset(Q_BENT)
    q = Q_BENT + 0.2                  # a large, constant error
    for _ in range(2000):
        tau = c.tick(q)
    assert np.abs(tau) == pytest.approx([25, 20, 15, 15])
    # the integrator stopped at its clamp instead of growing for 4 s: once the
    # error reverses, the output leaves saturation within a few ticks
    for k in range(20):
        tau = c.tick(Q_BENT - 0.01)
    assert np.all(np.abs(tau) < [25, 20, 15, 15])


def _arm(**kw) -> SimArm:
    return SimArm(SimConfig(**kw), q0=Q_BENT)


@pytest.mark.parametrize("law,kw", [("pid_torque", {}), ("pid_torque", {"inertia_ff": True, "friction_comp": True}),
                                    ("computed_torque", {"friction_comp": True})])
def test_each_controller_holds_and_moves_the_simulated_arm(law, kw):
    arm = _arm(law=law, **kw)
    arm.run(0.5)
    assert np.abs(arm.plant.measure() - Q_BENT).max() < 0.01      # it holds against gravity
    target = Q_BENT + np.array([0.6, -0.3, 0.4, -0.5])
    arm.controller.move_joints(target, [0.4] * 4, [1.0] * 4)
    log = arm.run(3.5)
    assert log["faults"].max() == 0
    assert np.abs(log["q"][-1] - target).max() < 0.01              # and arrives
    assert np.abs(log["q"] - log["q_des"]).max() < 0.05            # tracking the trapezoid


def test_impedance_control_brings_the_tool_to_the_cartesian_target():
    arm = _arm()
    arm.run(0.3)
    p0, R0 = arm.tool_pose(arm.plant.measure())
    from scipy.spatial.transform import Rotation
    target = p0 + np.array([0.05, 0.0, -0.05])
    arm.controller.move_impedance(target, Rotation.from_matrix(R0).as_rotvec(), 0.1, 0.2, 0.3, 0.5)
    log = arm.run(3.0)
    assert log["faults"].max() == 0
    assert np.linalg.norm(log["tool"][-1, :3] - target) < 0.02


def test_cartesian_move_follows_a_straight_line_in_the_selected_axis():
    arm = _arm(inertia_ff=True, friction_comp=True)
    q0 = np.array([0.0, -0.9, 0.0, 2.2])
    arm.reset(q0)
    arm.run(0.3)
    p0, R0 = arm.tool_pose(arm.plant.measure())
    from scipy.spatial.transform import Rotation
    w0 = Rotation.from_matrix(R0).as_rotvec()
    arm.controller.move_cartesian(p0 + [0.2, 0, 0], w0, 0, 0.2, 0.2, 0.5, 0.5)
    log = arm.run(2.5)
    assert log["faults"].max() == 0
    assert log["tool"][-1, 0] == pytest.approx(p0[0] + 0.2, abs=1e-3)
    R_end = Rotation.from_rotvec(log["tool"][-1, 3:]).as_matrix()
    assert Rotation.from_matrix(R_end @ R0.T).magnitude() < 5e-3
    cart = ~np.isnan(log["w_des"][:, 0])
    assert cart.any() and np.all(log["mode"][cart] == wamctl.Mode.CARTESIAN.value)


# ---------------------------------------------------------------- bad input and safety

@pytest.mark.parametrize("target,v,a,why", [
    ([np.nan, 0.4, 0, 1.6], [0.5] * 4, [1] * 4, "NaN"),
    ([np.inf, 0.4, 0, 1.6], [0.5] * 4, [1] * 4, "NaN or infinite"),
    ([3.0, 0.4, 0, 1.6], [0.5] * 4, [1] * 4, "joint limits"),
    ([0.5, 0.4, 0, 1.6], [0.0, 0.5, 0.5, 0.5], [1] * 4, "positive"),
    ([0.5, 0.4, 0, 1.6], [0.5] * 4, [-1, 1, 1, 1], "positive"),
    ([0.5, 0.4, 0, 1.6], [0.5] * 4, [1, 1, 1], "one entry per joint"),
])
def test_malformed_joint_commands_are_refused_and_the_arm_holds(target, v, a, why):
    arm = _arm()
    arm.run(0.2)
    with pytest.raises(wamctl.CommandRefused, match=why):
        arm.controller.move_joints(np.array(target), v, a)
    assert arm.controller.mode == wamctl.Mode.HOLD
    log = arm.run(0.5)
    assert np.abs(log["q"][-1] - Q_BENT).max() < 0.01


def test_cartesian_commands_below_the_table_or_malformed_are_refused():
    arm = _arm()
    arm.run(0.1)
    with pytest.raises(wamctl.CommandRefused, match="table"):
        arm.controller.move_cartesian([0.5, 0, -1.0], [0, 0, 0], 2, 0.1, 0.1, 0.1, 0.1)
    with pytest.raises(wamctl.CommandRefused, match="NaN"):
        arm.controller.move_cartesian([np.nan, 0, 0.5], [0, 0, 0], 0, 0.1, 0.1, 0.1, 0.1)
    with pytest.raises(wamctl.CommandRefused, match="positive"):
        arm.controller.move_cartesian([0.5, 0, 0.5], [0, 0, 0], 0, 0.0, 0.1, 0.1, 0.1)
    with pytest.raises(wamctl.CommandRefused, match="one position axis"):
        arm.controller.move_cartesian([0.5, 0, 0.5], [0, 0, 0], -1, 0.1, 0.1, 0.1, 0.1)
    assert arm.controller.mode == wamctl.Mode.HOLD


def test_a_nan_encoder_reading_faults_and_holds(model):
    cfg = wamctl.ControllerConfig()
    cfg.kp, cfg.kd, cfg.ki = [900, 2500, 600, 500], [10, 20, 10, 2.5], [0] * 4
    cfg.table_guard = False
    c = wamctl.Controller(model, cfg)
    c.reset(Q_BENT)
    c.tick(Q_BENT)
    tau = c.tick(np.array([np.nan, 0.4, 0, 1.6]))
    assert c.faults & wamctl.FAULT_BAD_MEASUREMENT
    assert c.last_fault == "bad measurement: a joint position is not finite"
    assert c.mode == wamctl.Mode.HOLD
    assert np.all(np.isfinite(tau))
    with pytest.raises(wamctl.CommandRefused, match="fault is latched"):
        c.move_joints(Q_BENT, [0.5] * 4, [1] * 4)
    c.clear_faults()
    c.move_joints(Q_BENT + 0.1, [0.5] * 4, [1] * 4)


def test_an_encoder_sample_no_joint_could_reach_is_refused_and_the_hold_stays(model):
    """A glitched (or bit-flipped) encoder: J3 reads 0.3 rad off for one tick.
    0.3 rad in 2 ms is 150 rad/s; the bound is encoder_jump_factor · v_max · dt
    = 10 · 2 rad/s · 2 ms = 0.04 rad. Latched as a bad measurement at the hold
    of where the arm was meant to be, it never becomes the hold's target (a
    hold latched at the glitched pose would drive the arm 0.3 rad there)."""
    cfg = wamctl.ControllerConfig()
    cfg.table_guard = False
    c = wamctl.Controller(model, cfg)
    c.reset(Q_BENT)
    c.tick(Q_BENT)
    bound = cfg.encoder_jump_factor * model.v_max[2] * cfg.dt
    assert bound == pytest.approx(0.04)
    glitch = Q_BENT + np.array([0, 0, 0.3, 0])
    assert c.implausible_joint(glitch, cfg.dt) == 2
    assert c.implausible_joint(Q_BENT + np.array([0, 0, 0.9 * bound, 0]), cfg.dt) == -1
    assert c.implausible_joint(glitch, 10 * cfg.dt) == -1          # after ten missed ticks it could be so
    c.tick(glitch)
    assert c.faults & wamctl.FAULT_BAD_MEASUREMENT and c.mode == wamctl.Mode.HOLD
    assert c.last_fault == f"bad measurement: J3 moved 0.3000 rad in one tick, at most {bound:.4f} is physical"
    out = c.output
    assert np.allclose(out["q"], Q_BENT) and np.allclose(out["q_des"], Q_BENT)   # never acted on
    c.tick(Q_BENT + 1e-4)                                          # the encoder is back: taken again
    assert np.allclose(c.output["q"], Q_BENT + 1e-4) and np.allclose(c.output["q_des"], Q_BENT)


def test_a_joint_that_cannot_follow_its_move_faults_and_holds_where_it_is(model):
    """A blocked J1 (a stuck brake, a collision): its reference moves on at
    0.5 rad/s while the measurement stays. Once it is tracking_tolerance
    behind, the fault latches with the hold where the joint *is*, so when it
    frees it is not pulled at the reference it fell behind. Streams are
    compliant on purpose (an impedance pushed away) and never trip it."""
    cfg = wamctl.ControllerConfig()
    cfg.table_guard = False
    cfg.tracking_tolerance = 0.2
    c = wamctl.Controller(model, cfg)
    c.reset(Q_BENT)
    c.tick(Q_BENT)
    c.move_joints(Q_BENT + [1.0, 0, 0, 0], [0.5] * 4, [1.0] * 4)
    for ticks in range(2000):
        c.tick(Q_BENT)
        if c.faults:
            break
    assert c.faults == wamctl.FAULT_TRACKING and c.mode == wamctl.Mode.HOLD, c.last_fault
    assert c.last_fault.startswith("tracking: J1 is -0.2") and c.last_fault.endswith("beyond 0.2000 (blocked, "
                                                                                    "or in a collision)")
    assert 0.6 < ticks * cfg.dt < 0.8                        # 0.125 rad accelerating, then 0.15 rad at 0.5 rad/s
    for _ in range(50):
        c.tick(Q_BENT)
    assert np.allclose(c.output["q_des"], Q_BENT)            # freed, it stays where it was
    s = wamctl.Controller(model, cfg)
    s.reset(Q_BENT)
    s.tick(Q_BENT)
    s.set_joint_impedance(Q_BENT, [50.0] * 4, [5.0] * 4)
    for k in range(1, 151):
        s.tick(Q_BENT + [0.3 * k / 150, 0, 0, 0])             # pushed 0.3 rad away at 1 rad/s: compliance
    assert not s.faults


def test_overspeed_trips_the_vl2_velocity_fault(model):
    cfg = wamctl.ControllerConfig()
    cfg.table_guard = False
    cfg.estimator.kind = wamctl.Estimator.BACKWARD_EULER
    c = wamctl.Controller(model, cfg)
    c.reset(Q_BENT)
    c.tick(Q_BENT)
    q = Q_BENT.copy()
    for k in range(cfg.speed_fault_ticks):
        assert not c.faults                      # debounced: one fast sample is not yet a fault
        q[0] += 0.02                             # 10 rad/s on joint 1: metres per second at the tool
        c.tick(q)
    assert c.faults & wamctl.FAULT_VELOCITY and c.mode == wamctl.Mode.HOLD
    # the fault names its cause (wamd prints it), until it is cleared
    v_limit = cfg.joint_speed_factor * model.v_max[0]
    assert c.last_fault == f"velocity: J1 at 10.000 rad/s for {cfg.speed_fault_ticks} ticks, limit {v_limit:.3f}"
    c.clear_faults()
    assert c.last_fault == ""


def test_torque_commands_above_the_limit_are_refused(model):
    c = wamctl.Controller(model, wamctl.ControllerConfig())
    c.reset(Q_BENT)
    c.tick(Q_BENT)
    with pytest.raises(wamctl.CommandRefused, match="torque limit"):
        c.set_torque([100.0, 0, 0, 0])


def test_disturbances_can_each_be_switched_off():
    quiet = SimArm(SimConfig(disturbances=Disturbances.none()), q0=Q_BENT)
    res = quiet.plant.joint_resolution()
    assert res[0] == pytest.approx(2 * np.pi / 4096 / 42)      # one motor count through the 42:1 drive
    q = quiet.plant.measure()
    assert np.allclose(q, Q_BENT, atol=1e-12)                   # no quantisation
    noisy = SimArm(SimConfig(), q0=Q_BENT + 1.234e-5)
    qm = noisy.plant.measure()
    assert np.abs(qm - (Q_BENT + 1.234e-5)).max() < 2 * res.max()
    assert not np.allclose(qm, Q_BENT + 1.234e-5, atol=1e-9)    # quantised


def test_bad_configuration_is_refused_with_a_clear_error(model):
    cfg = wamctl.ControllerConfig()
    cfg.kp = [1, 2, 3]
    with pytest.raises(ValueError, match="kp must have 4 entries"):
        wamctl.Controller(model, cfg)
    with pytest.raises(ValueError, match="physics_hz"):
        SimConfig(control_hz=500, physics_hz=1234)


@pytest.mark.processes
def test_the_control_tick_never_allocates(tmp_path):
    exe = Path(wamctl.__file__).parent / "bin" / "wamctl-selftest"
    if not exe.exists():  # editable installs keep the package source elsewhere
        import sysconfig
        exe = Path(sysconfig.get_paths()["purelib"]) / "wamctl" / "bin" / "wamctl-selftest"
    urdf = tmp_path / "wam4.urdf"
    urdf.write_text(to_urdf(load("wam4")))
    out = subprocess.run([str(exe), str(urdf), "300"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "total allocations in ticks: 0" in out.stdout
    # 3 laws x 4 estimators x 7 modes (hold, joint, Cartesian, Cartesian impedance, joint impedance,
    # torque, gravity), then a streamed joint-impedance reference with run-time gain changes
    assert out.stdout.count("allocations=0") == 3 * 4 * 7 + 1
    assert "streamed joint impedance + set_gains ticks=300 allocations=0 refused=0" in out.stdout


def test_hold_right_after_reset_holds_the_reset_position(model):
    c = wamctl.Controller(model, wamctl.ControllerConfig())
    c.reset(Q_BENT)
    c.hold()
    c.tick(Q_BENT)
    assert c.output["q_des"] == pytest.approx(Q_BENT)


@pytest.mark.parametrize("control_hz,physics_hz", [(500.0, 2000.0), (1000.0, 4000.0), (2000.0, 4000.0)])
def test_the_controller_runs_at_500_hz_1_khz_and_more(control_hz, physics_hz):
    arm = SimArm(SimConfig(control_hz=control_hz, physics_hz=physics_hz, inertia_ff=True), q0=Q_BENT)
    target = Q_BENT + np.array([0.4, -0.2, 0.3, -0.3])
    arm.controller.move_joints(target, [0.5] * 4, [1.0] * 4)
    log = arm.run(2.5)
    assert len(log["t"]) == int(2.5 * control_hz)
    np.testing.assert_allclose(np.diff(log["t"][:10]), 1.0 / control_hz)    # one log row per control tick
    assert log["faults"].max() == 0
    assert np.abs(log["q"][-1] - target).max() < 2e-3


def test_a_tick_after_a_gap_differences_the_velocity_over_the_time_the_host_measured(model):
    """wamd skips ticks whose replies are late and passes the time between the
    position requests: the damping then acts on the velocity the arm had
    over the gap, here reversed, not on the one before it (which, kept over
    the gaps of a loaded host, shook J4 to 3-7 rad/s, issue 15)."""
    cfg = wamctl.ControllerConfig()
    cfg.estimator.kind = wamctl.Estimator.BACKWARD_EULER
    cfg.table_guard = False
    dt = cfg.dt
    for elapsed, expected in ((3 * dt, -1.0), (0.0, +1.0)):
        c = wamctl.Controller(model, cfg)
        q = Q_BENT.copy()
        c.reset(q)
        c.tick(q)
        q = q + [0.002, 0, 0, 0]            # J1 at +1 rad/s
        c.tick(q)
        assert c.output["qd"][0] == pytest.approx(1.0)
        q = q - [3 * dt, 0, 0, 0]           # two ticks skipped; J1 back at -1 rad/s
        c.tick_after_gap(q, elapsed)
        assert c.output["qd"][0] == pytest.approx(expected)   # unknown interval: the last estimate


def test_the_sample_after_a_refused_one_is_differenced_over_both_ticks(model):
    """A non-finite encoder sample is refused (a latched bad measurement); the
    next good one is two ticks from the last accepted, and the velocity reads
    as the arm's, not twice it."""
    cfg = wamctl.ControllerConfig()
    cfg.estimator.kind = wamctl.Estimator.BACKWARD_EULER
    cfg.table_guard = False
    c = wamctl.Controller(model, cfg)
    q = Q_BENT.copy()
    c.reset(q)
    c.tick(q)
    q = q + [cfg.dt, 0, 0, 0]                        # J1 at 1 rad/s
    c.tick(q)
    c.tick(np.array([np.nan, q[1], q[2], q[3]]))     # refused
    q = q + [2 * cfg.dt, 0, 0, 0]
    c.tick(q)
    assert c.output["qd"][0] == pytest.approx(1.0)
