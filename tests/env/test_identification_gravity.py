"""Gravity parameter estimation (thesis §2.1.2, eq. 2.14, App. B.1.3) on the
simulated arm with friction, encoder and torque quantisation and latency on.

The plant carries 0.3 kg more in the hand than the controller's model, so the
holding torques are NOT the model's gravity: the procedure has to find the
plant's coefficients, and the adjusted URDF has to make the controller's
gravity compensation hold the real (heavier) arm."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import wamctl
from wam_env import thesis
from wam_description import load
from wam_description.mjcf import to_mjcf
from wam_env.identification import ResultFileError
from wam_env.identification import gravity as gv
from wam_env.kinematics import Kinematics
from wam_env.simulated_arm import SimulatedArm
from wam_env.sim import SimArm, SimConfig

PAYLOAD = 0.3  # kg
ROBOT = load("wam4")
PLANT = dataclasses.replace(ROBOT, hand=dataclasses.replace(ROBOT.hand, mass=ROBOT.hand.mass + PAYLOAD))
C_MODEL = thesis.gravity_coefficients(ROBOT)
C_PLANT = thesis.gravity_coefficients(PLANT)
LARGE = np.abs(C_PLANT) > 0.1   # C1, C2, C4, C5; C3 (7e-4 N·m) and C6 (0.01 N·m) sit below the torque quantum


def _sim(robot_of_plant=PLANT) -> SimulatedArm:
    """The plant at the environments' 1 kHz physics."""
    return SimulatedArm(SimArm(SimConfig(physics_hz=1000.0), mjcf=to_mjcf(robot_of_plant, timestep=1 / 1000.0)))


def test_eq_2_14_regressor_times_the_model_coefficients_is_the_model_gravity():
    kin = Kinematics(ROBOT)
    for q in np.random.default_rng(1).uniform(ROBOT.lower, ROBOT.upper, (50, 4)):
        assert np.allclose(gv.regressor(q) @ C_MODEL, kin.gravity(q)[1:], atol=1e-10)


def test_designed_configurations_are_usable_and_well_conditioned():
    configs = gv.design_configurations(6, rng=3)
    assert configs.shape == (6, 4)
    cond = np.linalg.cond(gv.stacked_regressor(configs))
    random = np.random.default_rng(3).uniform([0, -1.5, -2.5, 0.7], [0, 1.5, 2.5, 2.6], (6, 4))
    assert cond < 3.0 < np.linalg.cond(gv.stacked_regressor(random))
    from wam_env.identification.workspace import Workspace
    ws = Workspace()
    for q in configs:  # both approaches (q ± 0.1 rad) stay usable too
        assert ws.usable(q) and ws.usable(q - 0.1) and ws.usable(q + 0.1)
    with pytest.raises(ValueError, match="at least two"):
        gv.design_configurations(1)


@pytest.fixture(scope="module")
def estimate() -> gv.GravityEstimate:
    configs = gv.design_configurations(6, rng=0)
    samples = gv.measure_holding_torques(_sim(), configs, settle=1.5, window=1.0)
    return gv.estimate(samples, ROBOT)


def test_gravity_estimate_recovers_the_plant_not_the_model(estimate):
    rel = np.abs(estimate.C - C_PLANT) / np.abs(C_PLANT)
    assert np.all(rel[LARGE] < 0.01), rel
    # the payload moved the large coefficients by 9-19 %: ten times the error and more
    assert np.all(np.abs(C_PLANT - C_MODEL)[LARGE] > 10 * np.abs(estimate.C - C_PLANT)[LARGE])
    # the two tiny ones are statistically consistent with the plant
    assert np.all(np.abs(estimate.C - C_PLANT)[~LARGE] < 4 * estimate.stderr[~LARGE])
    assert np.all(estimate.stderr > 0) and estimate.condition_number < 3.0
    assert np.allclose(estimate.C_model, C_MODEL)
    # each single approach is biased by the friction reaction; the average is the estimate
    assert np.allclose(0.5 * (estimate.C_from_below + estimate.C_from_above), estimate.C, atol=0.02)
    assert estimate.friction_reaction.shape == (4,)


def test_the_adjusted_urdf_reproduces_the_identified_coefficients_exactly(estimate):
    adjusted = gv.adjusted_robot(ROBOT, estimate.C)
    assert np.allclose(thesis.gravity_coefficients(adjusted), estimate.C, atol=1e-12)
    model = wamctl.ArmModel.from_urdf_xml(gv.adjusted_urdf(ROBOT, estimate))
    data = wamctl.ArmData(model)
    for q in np.random.default_rng(2).uniform(ROBOT.lower, ROBOT.upper, (50, 4)):
        assert np.allclose(wamctl.gravity(model, data, q), estimate.gravity(q), atol=1e-9)
    # only the centres of mass of links 2-4 moved; masses are the description's
    assert [l.mass for l in adjusted.links] == [l.mass for l in ROBOT.links]


def test_the_identified_gravity_model_holds_the_heavier_arm_in_gravity_mode(estimate):
    q = np.array([0.0, 0.7, 0.3, 1.4])
    nominal = gv.drift_in_gravity_mode(_sim(), q, seconds=1.0)
    arm = _sim()
    arm.use_model_urdf(gv.adjusted_urdf(ROBOT, estimate))
    identified = gv.drift_in_gravity_mode(arm, q, seconds=1.0)
    assert np.max(nominal) > 0.2          # the model's compensation lets the heavier arm fall
    assert np.max(identified) < 0.01      # the identified one holds it (friction does the rest)


def test_results_round_trip_and_malformed_files_are_named(estimate, tmp_path):
    path = estimate.save(tmp_path / "gravity.json")
    back = gv.GravityEstimate.load(path)
    assert np.allclose(back.C, estimate.C) and np.allclose(back.stderr, estimate.stderr)
    d = json.loads(path.read_text())
    del d["coefficients"]["C4"]
    path.write_text(json.dumps(d))
    with pytest.raises(ResultFileError, match="coefficients"):
        gv.GravityEstimate.load(path)
    path.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ResultFileError, match="format"):
        gv.GravityEstimate.load(path)


def test_too_few_holds_give_a_clear_error():
    s = gv.HoldingSamples(np.zeros((2, 4)), np.zeros((2, 2, 4)), np.full((2, 2, 4), np.nan),
                          np.zeros((2, 2, 4)), 10)
    with pytest.raises(gv.InsufficientDataError, match="3 configurations"):
        gv.estimate(s, ROBOT)
