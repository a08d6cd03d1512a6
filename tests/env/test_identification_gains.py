"""Gain selection (thesis §2.4, App. A.3, App. C.2) and the step-response
report that makes §2.4.1's manual procedure measurable."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wam_env import thesis
from wam_description import load
from wam_env.identification import SafetyLimits
from wam_env.identification import gains as gn
from wam_env.kinematics import Kinematics
from wam_env.simulated_arm import SimulatedArm
from wam_env.sim import SimArm

ROBOT = load("wam4")


def _second_order(zeta: float, wn: float, t: np.ndarray) -> np.ndarray:
    """Unit step response of ωn²/(s² + 2ζωn s + ωn²), underdamped."""
    wd = wn * math.sqrt(1 - zeta ** 2)
    phi = math.acos(zeta)
    return 1 - np.exp(-zeta * wn * t) * np.sin(wd * t + phi) / math.sqrt(1 - zeta ** 2)


def test_step_metrics_of_a_known_second_order_response():
    zeta, wn = 0.5, 20.0
    t = np.arange(0, 3, 1e-4)
    y = 0.3 + 0.1 * _second_order(zeta, wn, t)  # a 0.1 rad step from 0.3 rad
    m = gn.step_metrics(t, y, 0.3, 0.4)
    assert m.overshoot == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2)), rel=1e-3)  # 16.3 %
    assert m.peak_time == pytest.approx(math.pi / (wn * math.sqrt(1 - zeta ** 2)), rel=1e-3)
    # the 10-90 % rise time of ζ = 0.5 is 1.64/ωn (numerically)
    assert m.rise_time == pytest.approx(1.639 / wn, rel=0.01)
    # the 2 % settling time: the last exit from the band, inside the envelope's bound
    # e^(-ζωn t)/√(1-ζ²) = 0.02 (≈ 4/(ζωn))
    outside = np.abs(y - 0.4) > 0.002
    assert m.settling_time == pytest.approx(t[np.nonzero(outside)[0][-1] + 1], abs=2e-4)
    assert 0.3 < m.settling_time <= math.log(1 / (0.02 * math.sqrt(1 - zeta ** 2))) / (zeta * wn)
    assert abs(m.steady_state_error) < 1e-6
    # a response that stops halfway never settles; its steady-state error is the gap at the end
    never = gn.step_metrics(t, 0.3 + 0.05 * (1 - np.exp(-t)), 0.3, 0.4)
    assert never.settling_time == math.inf and never.rise_time == math.inf
    assert never.steady_state_error == pytest.approx(-0.05 * (1 + math.exp(-2.75)), rel=0.01)


def test_the_maximum_inertia_search_finds_at_least_app_c2s_by_inspection_values():
    kin = Kinematics(ROBOT)
    M_thesis, _ = gn.max_inertia(gn.configuration_set(ROBOT, "thesis"), kin.mass_matrix)
    M_grid, arg = gn.max_inertia(gn.configuration_set(ROBOT, "grid", step=0.25), kin.mass_matrix)
    assert np.all(M_grid >= M_thesis - 1e-9)
    for j in range(4):  # each maximum is the inertia at its configuration
        assert kin.mass_matrix(arg[j])[j, j] == pytest.approx(M_grid[j])
    # joint 4's own inertia does not depend on the configuration (its axis is the last)
    assert M_grid[3] == pytest.approx(M_thesis[3])
    # App. C.2's corrected calculation is Pinocchio's M_jj at the same configurations (same hand inertia)
    c2 = thesis.max_inertia_c2(thesis.C2Inputs.from_robot(ROBOT), method="corrected")
    kin_sphere = Kinematics(ROBOT, hand_inertia=ROBOT.hand.inertia_diag * np.eye(3))
    M_sphere, _ = gn.max_inertia(gn.configuration_set(ROBOT, "thesis"), kin_sphere.mass_matrix)
    assert np.allclose(c2, M_sphere, rtol=1e-9)


def test_critically_damped_gains_follow_eqs_2_32_and_2_33():
    M = np.array([2.0, 1.9, 0.3, 0.24])
    g = gn.critically_damped_gains(M, kp1=900.0)
    assert g.kp[0] == pytest.approx(900.0)
    assert np.allclose(g.kp / M, g.wn ** 2)                  # one ω_n for every joint (eq. 2.32)
    assert np.allclose(g.kd, np.sqrt(4 * M * g.kp))          # eq. 2.33
    assert np.allclose(g.kd / M, 2 * g.wn)                   # ζ = 1
    g2 = gn.critically_damped_gains(M, wn=g.wn)
    assert np.allclose(g2.kp, g.kp) and np.allclose(g2.kd, g.kd)
    with pytest.raises(ValueError, match="exactly one"):
        gn.critically_damped_gains(M, kp1=1.0, wn=2.0)


@pytest.fixture(scope="module")
def arm() -> SimulatedArm:
    return SimulatedArm(SimArm())


LIMITS = SafetyLimits(accel_limit=20.0)


def test_the_step_report_measures_table_b3s_gains(arm):
    results, logs = gn.step_report(arm, None, joints=[1, 3], limits=LIMITS, duration=1.5)
    for m, log in zip(results, logs):
        assert m.stable
        assert 0 < m.reference_time < m.rise_time + m.reference_time
        assert 0 < m.rise_time < 0.5 and 0 < m.settling_time < 1.5
        # after the settling time the joint stays within the 2 % band
        t = log.t - (log.t[0] - arm.dt)
        q = log.q[:, m.joint]
        target = q[-1] - m.steady_state_error
        assert np.all(np.abs(q[t >= m.settling_time + 1e-9] - target) <= 0.02 * abs(m.amplitude) + 1e-9)
        assert abs(m.steady_state_error) < 1e-3
    # Table B.3's derivative gains leave the simulated arm underdamped (the thesis: "Kd ... noticeably less")
    assert results[0].overshoot > 0.2


def test_an_unstable_gain_set_is_reported_and_the_arm_gets_its_gains_back(arm):
    before = arm.gains()
    # J3 at the largest stiffness allowed (4 x Table B.3) with no damping
    wild = (np.array([900.0, 2500.0, 2400.0, 500.0]), np.zeros(4), np.array([10.0, 20.0, 0.0, 2.5]))
    m, log = gn.step_response(arm, 2, gains=wild, limits=LIMITS, duration=1.5)
    assert not m.stable and ("trip" in m.note or "fault" in m.note)
    assert math.isnan(m.rise_time)
    after = arm.gains()
    assert all(np.array_equal(a, b) for a, b in zip(before, after))
    assert arm.faults == 0
    held = arm.run(0.5)
    assert np.max(np.abs(held.qd)) < 0.05  # holding still again with the original gains


def test_the_step_plot_is_written(arm, tmp_path):
    results, logs = gn.step_report(arm, None, joints=[3], limits=LIMITS, duration=1.0)
    path = gn.plot_steps({"Table B.3": (results, logs)}, tmp_path / "steps.png")
    assert path.stat().st_size > 10_000
    assert "joint" in gn.format_table(results)
