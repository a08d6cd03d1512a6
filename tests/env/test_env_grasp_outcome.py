"""How a grasp episode ended (wam_env.grasp_outcome): the rules on the steps'
info, then episodes of WAMGrasp-v0 that end each way, and evaluate.py's
count of them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import wam_env  # noqa: F401
from wam_env.errors import EnvConfigError
from wam_env.grasp_outcome import GraspEpisodeTrace, GraspOutcome
from wam_env.scripted import ScriptedGrasp

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"


class _Contacts:
    def __init__(self, links: tuple[str, ...]):
        self.link = links


def _outcome(*steps: dict) -> GraspOutcome:
    trace = GraspEpisodeTrace()
    for info in steps:
        trace.observe(info)
    return trace.outcome(steps[-1])


NONE, TOUCH = _Contacts(()), _Contacts(("finger1_tip",))


@pytest.mark.parametrize("steps, expected", [
    (({"contacts": NONE}, {"contacts": TOUCH, "lifted": True, "is_success": True}), GraspOutcome.SUCCESS),
    (({"contacts": TOUCH}, {"contacts": NONE, "object_fell": True}), GraspOutcome.KNOCKED_OFF),
    (({"contacts": TOUCH, "lifted": True}, {"contacts": NONE, "lifted": False}), GraspOutcome.DROPPED),
    (({"contacts": TOUCH, "lifted": True}, {"contacts": NONE, "object_fell": True}), GraspOutcome.DROPPED),
    (({"contacts": TOUCH, "lifted": True}, {"contacts": TOUCH, "lifted": True}), GraspOutcome.HELD_TOO_BRIEFLY),
    (({"contacts": TOUCH}, {"contacts": NONE}), GraspOutcome.TOUCHED_NOT_LIFTED),
    (({"contacts": NONE}, {"contacts": NONE}), GraspOutcome.NEVER_TOUCHED),
    (({}, {}), GraspOutcome.NEVER_TOUCHED),                       # an env that reports no contacts
])
def test_a_failure_is_named_by_the_furthest_the_episode_got(steps, expected):
    assert _outcome(*steps) is expected


def test_the_closest_approach_is_kept():
    trace = GraspEpisodeTrace()
    for d in (0.3, 0.02, 0.1):
        trace.observe({"tool_to_object": d})
    assert trace.closest_m == pytest.approx(0.02)


def _episode(env, act, seed: int, start=lambda info: None) -> GraspOutcome:
    obs, info = env.reset(seed=seed)
    start(info)
    trace = GraspEpisodeTrace()
    trace.observe(info)
    while True:
        obs, _, term, trunc, info = env.step(act(obs, info))
        trace.observe(info)
        if term or trunc:
            return trace.outcome(info)


@pytest.fixture(scope="module")
def env():
    e = gym.make("WAMGrasp-v0", objects="box", max_episode_steps=120)
    yield e
    e.close()


def test_an_arm_that_stays_put_never_touches(env):
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    assert _episode(env, lambda obs, info: zero, seed=0) is GraspOutcome.NEVER_TOUCHED


def test_the_scripted_grasp_succeeds_and_opening_the_hand_once_lifted_drops_the_object(env):
    policy = ScriptedGrasp(env)
    assert _episode(env, policy, seed=0, start=policy.reset) is GraspOutcome.SUCCESS
    lifted = False

    def open_once_lifted(obs, info):
        nonlocal lifted
        a = policy(obs, info)
        lifted |= bool(info.get("lifted"))
        if lifted:
            a[-2] = -1.0                  # the grasp action: open
        return a

    assert _episode(env, open_once_lifted, seed=0, start=policy.reset) is GraspOutcome.DROPPED


def test_evaluate_counts_the_outcomes_per_object():
    out = subprocess.run([sys.executable, str(SCRIPTS / "evaluate.py"), "--scripted", "--objects", "box",
                          "--episodes", "2", "--verbose"], capture_output=True, text=True, timeout=300, check=True)
    lines = out.stdout.strip().splitlines()
    episodes = [json.loads(ln) for ln in lines if ln.startswith('{"seed"')]
    summary = json.loads(lines[-1])
    assert [e["outcome"] for e in episodes] == ["success", "success"]
    assert all(e["closest_mm"] < 100 for e in episodes)        # the tool point is ~65 mm from a held box's centre
    assert summary["outcomes"] == {"success": 2}
    assert summary["by_object"]["box"]["outcomes"] == {"success": 2}
    table = [ln.split() for ln in lines if not ln.startswith("{")]
    assert ["outcome", "box", "all"] in table and ["success", "2", "2"] in table


@pytest.mark.parametrize("terminate_on_fall", [False, True])
def test_a_fallen_object_ends_the_episode_only_when_asked(terminate_on_fall):
    """On (the default), the fall ends the episode; off, it costs the rest of
    the episode at −1 a step, as a failing grasp does (issue 17)."""
    env = gym.make("WAMGrasp-v0", objects="sphere", terminate_on_fall=terminate_on_fall)
    env.reset(seed=0)
    u = env.unwrapped
    a = u.index.object_qpos["sphere"]
    u.data.qpos[a:a + 2] += (1.5, 0.0)            # past the table's edge: it drops to the floor
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for _ in range(5):
        _, r, term, trunc, info = env.step(zero)
        if term:
            break
    env.close()
    assert info["object_fell"] and r == -1.0 and not trunc
    assert term is terminate_on_fall


def test_a_fall_penalty_is_paid_once_at_the_fall_whatever_the_goal():
    """``fall_penalty`` is paid at the fall, which still ends the episode, and
    HER's relabelled goals keep it: the fall belongs to the transition."""
    env = gym.make("WAMGrasp-v0", objects="sphere", fall_penalty=20.0)
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    _, r_before, term_before, _, _ = env.step(zero)
    a = u.index.object_qpos["sphere"]
    u.data.qpos[a:a + 2] += (1.5, 0.0)
    for _ in range(5):
        obs, r, term, _, info = env.step(zero)
        if term:
            break
    assert (r_before, term_before) == (-1.0, False)
    assert info["object_fell"] and term and r == -21.0
    goals = np.stack([obs["achieved_goal"], obs["achieved_goal"]])         # relabelled: reached, as HER's "future"
    batch = u.compute_reward(goals, goals, [{"object_fell": True}, {"object_fell": False}])
    env.close()
    assert batch.tolist() == [-20.0, 0.0]
    with pytest.raises(KeyError, match="copy_info_dict"):
        u.compute_reward(goals, goals, [{}, {}])


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), "20", None, True])
def test_a_fall_penalty_must_be_a_finite_cost(bad):
    with pytest.raises(EnvConfigError, match="fall_penalty must be a finite number ≥ 0"):
        gym.make("WAMGrasp-v0", fall_penalty=bad)


def test_a_fall_penalty_needs_the_fall_to_end_the_episode():
    """Off, the object would lie fallen for the rest of the episode and the
    penalty be paid at each step: refused, with the reason."""
    with pytest.raises(EnvConfigError, match="needs terminate_on_fall=True"):
        gym.make("WAMGrasp-v0", fall_penalty=5.0, terminate_on_fall=False)


@pytest.mark.parametrize("kwargs, reads", [({}, False), ({"reward_type": "dense"}, True),
                                           ({"fall_penalty": 19.0}, True)])
def test_the_task_says_when_its_reward_reads_the_step_info(kwargs, reads):
    """train.py asks HER to keep the step infos (their scalars) exactly then."""
    env = gym.make("WAMGrasp-v0", **kwargs)
    assert env.unwrapped.reward_reads_info is reads
    env.close()
