"""Full dynamic parameter identification (thesis §3.2.4): Pinocchio's
joint-torque regressor with friction columns, the base-parameter reduction,
finite-Fourier-series excitations inside the usable workspace, and the
whole procedure on the simulated arm (friction, quantisation, latency on)
validated on a held-out trajectory."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from wam_description import load
from wam_env.identification import ResultFileError
from wam_env.identification import dynamics as dy
from wam_env.identification import excitation as ex
from wam_env.identification.workspace import Workspace
from wam_env.simulated_arm import SimulatedArm
from wam_env.sim import SimArm, SimConfig

ROBOT = load("wam4")


@pytest.fixture(scope="module")
def reg() -> dy.RegressorModel:
    return dy.RegressorModel(ROBOT)


def _states(n, seed=0):
    r = np.random.default_rng(seed)
    return (r.uniform(ROBOT.lower, ROBOT.upper, (n, 4)), r.uniform(-1.5, 1.5, (n, 4)), r.uniform(-4, 4, (n, 4)))


def test_the_regressor_times_the_true_parameters_is_rnea_plus_friction(reg):
    theta = reg.true_parameters()
    fc = np.array([l.coulomb for l in ROBOT.links])
    fv = np.array([l.viscous for l in ROBOT.links])
    for q, v, a in zip(*_states(40)):
        tau = pin.rnea(reg.model, reg.data, q, v, a) + fc * np.sign(v) + fv * v
        assert np.allclose(reg.regressor(q, v, a) @ theta, tau, atol=1e-10)


def test_the_base_parameters_predict_exactly_what_the_full_set_does(reg):
    assert reg.rank == 30 and reg.p == 48   # 22 inertial combinations + 8 friction terms
    theta = reg.true_parameters()
    beta = reg.base_parameters(theta)
    Q, V, A = _states(60, seed=5)
    assert np.allclose(reg.base_stack(Q, V, A) @ beta, reg.stack(Q, V, A) @ theta, atol=1e-9)
    # link 1's mass and first moments never move a joint: not identifiable, so not a base parameter
    assert not any(n.startswith("link1.m") for n in reg.base_names())
    names = reg.base_names()
    assert "link4.Izz" in names and "j3.fv" in names


def test_each_dependent_parameter_is_a_combination_of_independent_ones_before_it(reg):
    """The reduction keeps the description's order (link 1 to 4, Pinocchio's
    parameter order, friction last), so the base parameters and their names
    are the same on every machine, whatever the BLAS rounds."""
    for k, d in enumerate(reg.dep_idx):
        uses = reg.base_idx[np.abs(reg.K[:, k]) > 1e-9]
        assert np.all(uses < d), reg.names[d]
    names = reg.base_names()
    assert names[:3] == ["link1.Izz +1·link2.Iyy", "link2.mcx", "link2.mcy -1·link3.mcz -0.55·link4.m"]
    assert "link2.Izz +1·link3.Iyy +0.3045·link4.m" in names


def test_the_base_model_gives_the_descriptions_inertia_and_gravity(reg):
    beta = reg.base_parameters(reg.true_parameters())
    m = dy.DynamicModel(names=reg.base_names(), beta=beta, stderr=np.zeros_like(beta), beta_model=beta,
                        base_idx=reg.base_idx, dep_idx=reg.dep_idx, K=reg.K, condition_number=1.0,
                        residual_rms=np.zeros(4))
    for q in _states(20, seed=2)[0]:
        assert np.allclose(m.mass_matrix(reg, q), reg.kin.mass_matrix(q), atol=1e-9)
        assert np.allclose(m.gravity(reg, q), reg.kin.gravity(q), atol=1e-9)


def test_a_fourier_trajectory_is_periodic_starts_at_rest_and_its_derivatives_agree():
    r = np.random.default_rng(0)
    a = r.normal(size=(4, 3))
    b = r.normal(size=(4, 3))
    a -= a.mean(axis=1, keepdims=True)                       # Σ a = 0: q̇(0) = 0
    b -= (b @ np.arange(1, 4))[:, None] * np.arange(1, 4) / 14.0  # Σ l b_l = 0: q̈(0) = 0
    tr = ex.FourierTrajectory(np.zeros(4), a, b, 2 * np.pi / 5.0)
    q, qd, qdd = tr.sample(np.array([0.0, 5.0]))
    assert np.allclose(qd, 0, atol=1e-12) and np.allclose(qdd, 0, atol=1e-12) and np.allclose(q[0], q[1])
    t = np.linspace(0, 5, 5001)
    q, qd, qdd = tr.sample(t)
    assert np.allclose(np.gradient(q, t, axis=0)[5:-5], qd[5:-5], atol=1e-4)
    assert np.allclose(np.gradient(qd, t, axis=0)[5:-5], qdd[5:-5], atol=1e-3)


def test_the_designed_excitation_respects_every_limit_and_beats_its_start(reg):
    ws = Workspace()
    lo, hi = ex.WAM4_EXCITATION_BOX
    ex.check_box(ws, lo, hi, samples=300)
    obj = lambda Q, V, A: reg.base_stack(Q, V, A)  # noqa: E731
    tr = ex.design(obj, ws, box=ex.WAM4_EXCITATION_BOX, speed_limit=0.8, accel_limit=3.0, harmonics=4,
                   period=6.0, maxiter=8, rng=1)
    q, qd, qdd = tr.sample(np.linspace(0, tr.period, 2000))
    assert np.all(q >= lo - 1e-3) and np.all(q <= hi + 1e-3)
    assert np.max(np.abs(qd)) <= 0.8 + 1e-9 and np.max(np.abs(qdd)) <= 3.0 + 1e-9
    assert np.max(ex.point_speeds(ws, q[::40], qd[::40])) <= 1.2 * 1.02
    assert np.allclose(tr.sample([0.0])[1], 0, atol=1e-9)    # starts (and ends) at rest
    with pytest.raises(ValueError, match="unusable"):
        ex.check_box(ws, [-2.4, -1.9, -2.5, 0.0], [2.4, 1.9, 2.5, 3.0], samples=300)


@pytest.fixture(scope="module")
def identified():
    arm = SimulatedArm(SimArm(SimConfig(physics_hz=1000.0)))      # the environments' physics rate
    s = dy.ExcitationSettings(harmonics=4, period=6.0, periods=1.5, validation_periods=1.0, maxiter=8)
    return dy.identify(arm, ROBOT, settings=s, rng=0)


def test_dynamics_identification_predicts_held_out_torques(identified):
    model, val, extra = identified
    assert val.rmse < 0.5, val                     # the bar, N·m
    assert val.samples > 100
    # within 0.15 N·m of the description's own parameters on the same data
    assert val.rmse < val.rmse_model + 0.15
    assert model.condition_number < 1e3
    # the clearly excited parameters come out near the plant's (the first
    # moments that carry gravity, the large inertias, the Coulomb terms of
    # joints 1-2; a 9 s run leaves the small ones and the viscous terms loose,
    # the benchmark's longer run tightens them)
    named = dict(zip(model.names, zip(model.beta, model.beta_model)))
    for name in ("link2.mcy -1·link3.mcz -0.55·link4.m", "link4.mcx", "link4.mcy", "link4.Izz",
                 "link2.Izz +1·link3.Iyy +0.3045·link4.m", "j1.fc", "j2.fc"):
        est, true = named[name]
        assert est == pytest.approx(true, rel=0.15, abs=0.02), name
    logs = extra["logs"]
    assert len(logs) == 2 and all(np.max(np.abs(l.qd)) < 1.25 for l in logs)


def test_dynamic_parameters_round_trip(identified, tmp_path):
    model = identified[0]
    path = model.save(tmp_path / "dyn.json")
    back = dy.DynamicModel.load(path)
    assert back.names == model.names and np.allclose(back.beta, model.beta) and np.allclose(back.K, model.K)
    d = json.loads(path.read_text())
    d["version"] = 99
    path.write_text(json.dumps(d))
    with pytest.raises(ResultFileError, match="version"):
        dy.DynamicModel.load(path)
