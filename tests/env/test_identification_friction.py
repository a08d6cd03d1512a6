"""Friction identification (thesis §2.1.3, eq. 2.15, Figs. 2.1, 2.2) on the
simulated arm with friction, quantisation and latency on. The plant's true
friction is the description's (MuJoCo frictionloss = f_c, damping = f_v)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wam_description import load
from wam_env.identification import ResultFileError
from wam_env.identification import friction as fr
from wam_env.identification.workspace import Workspace
from wam_env.simulated_arm import SimulatedArm
from wam_env.sim import SimArm, SimConfig

ROBOT = load("wam4")
QUICK = fr.FrictionSettings(ramp_rate=0.4, speeds=(0.4, 0.8), steady_window=0.4)


def test_the_break_away_knee_is_found_under_a_creeping_start():
    """v = creep ∝ τ before the knee, quadratic growth after it (MuJoCo's soft
    frictionloss, then sliding under a ramp)."""
    t = np.arange(0, 6, 0.002)
    rate, fc, M, creep = 0.2, 0.9, 0.4, 0.01
    tau = rate * t
    t0 = fc / rate
    v = creep * tau + np.where(t > t0, rate * (t - t0) ** 2 / (2 * M), 0.0)
    v += np.random.default_rng(0).normal(0, 2e-4, len(t))
    t_knee, fc_est = fr.breakaway_from_ramp(t, tau, v)
    assert t_knee == pytest.approx(t0, abs=0.1)
    assert fc_est == pytest.approx(fc, rel=0.03)


def test_the_equilibrium_fit_recovers_a_known_line_in_both_directions():
    data = fr.JointFrictionData(0, np.zeros(4), (-1.0, 1.0), breakaway={"+": 1.0, "-": 0.9})
    for v in (0.2, 0.5, 0.8, -0.3, -0.6, -0.9):
        data.points.append((v, 0.95 * np.sign(v) + 0.4 * v + 0.02))
    f = fr.fit_joint(data)
    assert f.fv == pytest.approx(0.4) and f.fc_dynamic == pytest.approx(0.95) and f.offset == pytest.approx(0.02)
    assert f.fc == pytest.approx(0.95)  # the mean of the two break-away torques
    assert f.slope_pos == pytest.approx(0.4) and f.slope_neg == pytest.approx(0.4)
    data.points = data.points[:3]
    with pytest.raises(fr.InsufficientDataError, match="each way"):
        fr.fit_joint(data)


def test_the_controller_model_has_fig_2_2s_dead_zone_and_blend():
    m = fr.FrictionModel(fc=[0.9], fv=[0.8], dead_zone=0.1, blend=0.5)
    B = lambda v: m.torque(np.array([v]))[0]  # noqa: E731
    assert B(0.05) == 0.0 and B(-0.09) == 0.0
    assert B(0.3) == pytest.approx((0.9 + 0.8 * 0.5) * (0.3 - 0.1) / 0.4)   # the linear blend
    assert B(0.5) == pytest.approx(0.9 + 0.8 * 0.5)                          # continuous at the blend
    assert B(-1.2) == pytest.approx(-(0.9 + 0.8 * 1.2))                      # eq. 2.15 beyond it
    with pytest.raises(ValueError, match="dead_zone"):
        fr.FrictionModel(fc=[0.9], fv=[0.8], dead_zone=0.5, blend=0.5)


def test_every_joint_has_a_usable_travel_without_gravity_where_the_thesis_asks():
    ws = Workspace()
    from wam_env.kinematics import Kinematics
    kin = Kinematics()
    for j, cfg in enumerate(fr.WAM4_FRICTION_CONFIGS):
        lo, hi = fr.joint_travel(ws, cfg, j)
        assert hi - lo > 2.0, (j, lo, hi)
        if j != 1:  # joints 1, 3 and 4 carry no gravity along their travel (§2.1.3)
            for x in np.linspace(lo, hi, 7):
                q = cfg.copy()
                q[j] = x
                assert abs(kin.gravity(q)[j]) < 1e-9


@pytest.fixture(scope="module")
def identified():
    arm = SimulatedArm(SimArm(SimConfig(physics_hz=1000.0)))      # the environments' physics rate
    model, datas = fr.identify(arm, ROBOT, joints=[0, 3], settings=QUICK)
    return arm, model, datas


def test_friction_identification_recovers_the_plants_coefficients(identified):
    _, model, datas = identified
    for f in model.joints:
        L = ROBOT.links[f.joint]
        assert f.fv == pytest.approx(L.viscous, rel=0.05), f
        assert f.fc == pytest.approx(L.coulomb, rel=0.15), f            # break-away (the f_c)
        assert f.fc_dynamic == pytest.approx(L.coulomb, rel=0.05), f    # the equilibrium line's intercept
        assert f.points >= 4
    for d in datas:
        assert set(d.breakaway) == {"+", "-"}
        v = np.array(d.points)[:, 0]
        assert np.any(v > 0) and np.any(v < 0)
        assert np.max(np.abs(v)) <= 1.0 + 1e-9     # nothing above the speed limit was used
        assert d.other_joint_drift < 0.1            # the others stayed in gravity compensation
    # joints not measured keep the description's values
    assert model.fc[1] == ROBOT.links[1].coulomb and model.fv[2] == ROBOT.links[2].viscous


def test_the_friction_model_loads_into_the_controller_and_round_trips(identified, tmp_path):
    arm, model, datas = identified
    arm.configure(**model.config_fields(), friction_comp=True)
    assert len(arm.run(0.1)) == 50
    path = model.save(tmp_path / "friction.json")
    back = fr.FrictionModel.load(path)
    assert np.allclose(back.fc, model.fc) and np.allclose(back.fv, model.fv)
    assert back.dead_zone == ROBOT.friction_dead_zone and back.blend == ROBOT.friction_blend
    assert [j.fv for j in back.joints] == [j.fv for j in model.joints]
    assert fr.plot(datas, model, tmp_path / "friction.png").stat().st_size > 10_000
    d = json.loads(path.read_text())
    del d["fv"]
    path.write_text(json.dumps(d))
    with pytest.raises(ResultFileError, match="'fv' missing"):
        fr.FrictionModel.load(path)
