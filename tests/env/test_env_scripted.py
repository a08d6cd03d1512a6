"""The scripted grasp grasps and lifts (a few seeds here; the 100-seed
figures come from scripts/evaluate.py --scripted), and a greedy Cartesian
reach gets within the 1 cm success radius."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import wam_env  # noqa: F401
from wam_env.errors import EnvConfigError
from wam_env.scripted import ScriptedGrasp, ScriptParameters, _dead


def _run(env, policy, seed: int):
    obs, info = env.reset(seed=seed)
    policy.reset(info)
    lifted_at = None
    for k in range(env.spec.max_episode_steps):
        obs, r, term, trunc, info = env.step(policy(obs, info))
        if info["lifted"] and lifted_at is None:
            lifted_at = k
        if term or trunc:
            break
    return info, r, term, lifted_at, k


@pytest.mark.parametrize("obj", ["box", "cylinder"])
def test_the_scripted_grasp_lifts_the_object_and_holds_it_for_a_second(obj):
    env = gym.make("WAMGrasp-v0", objects=obj)
    policy = ScriptedGrasp(env)
    for seed in (0, 1):
        info, r, term, lifted_at, k = _run(env, policy, seed)
        assert info["is_success"] and term                       # terminate_on_success (default for grasp)
        assert r == 0.0                                          # sparse: lifted
        assert info["hold_time"] >= 1.0 - 1e-9
        assert k - lifted_at >= 10                               # held 1 s = 10 steps at 10 Hz
        assert info["ground_truth"]["object_lowest_point"] >= env.unwrapped.table_z + 0.1
        assert policy.phase == "lift"


def test_the_scripted_grasp_works_on_the_7dof_arm():
    # 95 % of 20 seeds (scripts/evaluate.py --arm wam7); seed 0 is the miss
    env = gym.make("WAMGrasp-v0", objects="box", arm="wam7")
    policy = ScriptedGrasp(env)
    assert sum(_run(env, policy, seed)[0]["is_success"] for seed in (0, 1, 2)) >= 2


def test_an_object_left_on_the_table_is_no_success():
    env = gym.make("WAMGrasp-v0", objects="box", max_episode_steps=15)
    obs, info = env.reset(seed=0)
    for _ in range(15):
        obs, r, term, trunc, info = env.step(np.zeros(6))
    assert trunc and not term and not info["is_success"] and not info["lifted"] and r == -1.0


def test_the_scripted_grasp_refuses_the_joint_action():
    with pytest.raises(EnvConfigError, match="cartesian"):
        ScriptedGrasp(gym.make("WAMGrasp-v0", action_mode="joint"))


@pytest.mark.parametrize("arm", ["wam4", "wam7"])
def test_a_greedy_cartesian_reach_succeeds_within_one_centimetre(arm):
    env = gym.make("WAMReach-v0", arm=arm)
    for seed in (0, 1):
        obs, info = env.reset(seed=seed)
        for _ in range(50):
            a = np.zeros(env.action_space.shape)
            a[:3] = np.clip((obs["desired_goal"] - obs["achieved_goal"]) / env.unwrapped.cfg.max_step, -1, 1)
            obs, r, term, trunc, info = env.step(a)
        assert info["is_success"] and r == 0.0 and info["distance"] <= 0.01


# ---------------------------------------------------------------- smooth motion (issue 15, item 7)

@pytest.mark.parametrize("obj", ["box", "cylinder", "sphere"])
def test_the_scripted_grasps_actions_do_not_flip_sign_every_step(obj):
    """Correcting the whole measured error each step (gain 1) overshot the blended reference, and
    dy and dJ3 alternated nearly every step (seed 0: 29-45 of 42-50 steps); at gain 0.5 with a
    deadband, a few times an episode."""
    env = gym.make("WAMGrasp-v0", objects=obj)
    policy = ScriptedGrasp(env)
    obs, info = env.reset(seed=0)
    policy.reset(info)
    actions = []
    while True:
        a = policy(obs, info)
        actions.append(a[:4])
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    assert info["is_success"]
    A = np.array(actions)
    assert (A[1:] * A[:-1] < 0).sum(0).max() <= 8


def test_the_deadband_shortens_an_error_without_a_jump_at_its_edge():
    np.testing.assert_allclose(_dead(np.array([0.003, 0.004, 0.0]), 0.001), [0.0024, 0.0032, 0.0])
    assert not _dead(np.array([0.0006, -0.0008]), 0.001).any()            # inside the band: nothing
    np.testing.assert_allclose(_dead(np.array([0.001 + 1e-9, 0.0]), 0.001), [1e-9, 0.0], atol=1e-15)


@pytest.mark.parametrize("field,value", [("gain", 0.0), ("gain", 1.5), ("rotation_gain", -0.1), ("deadband", -0.001),
                                         ("grasp_tolerance", -1.0)])
def test_script_parameters_out_of_range_are_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"ScriptParameters.{field} must be"):
        ScriptParameters(**{field: value})


def test_the_squeeze_is_judged_from_two_readings_of_the_hand_not_from_a_step_without_one():
    """The real hand's moves block until they end and are read back then
    (WAMGraspReal-v0: a step without a new reading has no ``info["hand"]``).
    Fingers that read the same because nothing was read are not stopped on
    the object: only a second reading that agrees sets the squeeze (before,
    the cylinder's grasp set its squeeze from the open hand's stale reading
    and opened the hand)."""
    env = gym.make("WAMGrasp-v0", objects="cylinder")
    policy = ScriptedGrasp(env.unwrapped)
    obs, info = env.reset(seed=0)
    policy.reset(info)
    while policy.phase != "close":
        obs, _, _, _, info = env.step(policy(obs, info))
    for _ in range(3):                                   # closing: the fingers on their way
        obs, _, _, _, info = env.step(policy(obs, info))
    fingers = obs["observation"][17:20]
    assert 0.2 < fingers.min() and policy.grasp == 1.0, fingers
    unread = {k: v for k, v in info.items() if k != "hand"}
    for _ in range(6):                                   # the hand still closing, nothing read back
        policy(obs, unread)
    assert policy.grasp == 1.0
    policy(obs, info)                                    # a reading: they moved since the last one
    assert policy.grasp == 1.0
    policy(obs, info)                                    # another, the same: stopped there
    assert policy.grasp == pytest.approx(2 * (fingers.mean() + policy.p.squeeze_margin("cylinder"))
                                         / policy.closed - 1)
    env.close()
