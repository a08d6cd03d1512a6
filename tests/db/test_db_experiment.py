"""What every recorded environment episode says about itself (issue 14,
item 1): the environments describe the experiment in their reset info, the
policy names itself, and the recorder refuses an episode that cannot say
what robot, controller or policy made it."""

from __future__ import annotations

import subprocess
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import gad_testenv
import wam_env  # noqa: F401  (registers the environments)
from wam_description import load
from wam_description.objects import OBJECTS
from wam_env.scripted import ScriptedGrasp
from wam_gad import Database, RecordEpisodes, RecordError
from wam_gad.records import REQUIRED_EPISODE_FIELDS

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def readme_episode(tmp_path_factory):
    """The README's first snippet, as written, into a fresh database."""
    url = str(tmp_path_factory.mktemp("gad") / "gad.sqlite")
    env = RecordEpisodes(gym.make("WAMGrasp-v0", objects=("cylinder",)), db=url, experiment_type="scripted-grasp")
    policy = ScriptedGrasp(env)
    obs, info = env.reset(seed=3)
    policy.reset(info)
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        if terminated or truncated:
            break
    eid = env.experiment_id
    env.close()
    with Database(url) as db:
        yield db, db.experiment(eid), db.load_episode(eid)


def test_the_readme_episode_records_the_robot_its_controller_and_the_policy(readme_episode):
    _, rec, _ = readme_episode
    i = rec.info
    robot = load("wam4")
    assert (i.robot, i.dof, i.with_hand, i.controller, i.control_rate_hz) == ("wam4", 4, True, "pid_torque", 500.0)
    assert (i.object, i.policy, i.source.value) == ("cylinder", "scripted", "sim")
    assert i.gains == {k: list(getattr(robot.gains, k)) for k in ("kp", "ki", "kd")}     # Table B.3
    rc = i.robot_config
    assert rc["controller"] == {"law": "pid_torque", "preset": "full", "estimator": "moving_average",
                                "gravity_comp": True, "inertia_ff": True, "friction_comp": True, "coriolis_comp": True}
    assert rc["rates_hz"] == {"control": 500.0, "policy": 10.0, "mocap": 100.0, "physics": 1000.0}
    assert rc["scene"]["objects"] == ["cylinder"] and rc["disturbances"]["latency"] is True
    spec = OBJECTS["cylinder"]
    assert rc["object"]["geom"] == "cylinder" and rc["object"]["size"] == list(spec.size)
    assert spec.mass_range[0] <= rc["object"]["mass"] <= spec.mass_range[1]          # the episode's draw
    assert spec.friction_range[0] <= rc["object"]["friction"] <= spec.friction_range[1]
    sw = i.extra["software"]
    assert sw["package"] == "wam-testbed" and sw["version"]
    if (ROOT / ".git").exists():
        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
        assert sw["git_revision"].startswith(head.strip())


def test_the_readme_episode_is_found_by_its_object_and_has_the_hands_joints(readme_episode):
    db, rec, ep = readme_episode
    assert [r.id for r in db.experiments(object="cylinder")] == [rec.id]
    assert db.experiments(object="box") == []
    assert rec.n_hand == rec.n_steps + 1                       # one sample at reset and at each step's end
    assert ep.hand.position.shape == (rec.n_hand, 4) and ep.hand.position[-1, 0] > 1.0  # fingers closed on it


@pytest.mark.parametrize("env_id,kwargs,n,obj", [("WAMReach-v0", {"arm": "wam7"}, 7, None),
                                                  ("WAMGrasp-v0", {"objects": "sphere", "controller": "thesis"}, 4,
                                                   "sphere")])
def test_every_simulated_environment_describes_its_experiment_at_reset(env_id, kwargs, n, obj):
    env = gym.make(env_id, **kwargs)
    _, info = env.reset(seed=0)
    exp = info["experiment"]
    assert {f for f in REQUIRED_EPISODE_FIELDS if f != "policy"} <= set(exp)
    assert (exp["dof"], exp["object"], len(exp["gains"]["kd"])) == (n, obj, n)
    if kwargs.get("controller") == "thesis":
        assert exp["robot_config"]["controller"]["estimator"] == "backward_euler"
        assert not exp["robot_config"]["controller"]["inertia_ff"]
    env.close()


class _Undescribed(gad_testenv.TickArmEnv):
    """An environment whose reset does not say which controller ran."""

    def reset(self, **kw):
        obs, info = super().reset(**kw)
        del info["experiment"]["controller"], info["experiment"]["gains"]
        return obs, info


def test_an_episode_without_its_controller_or_policy_is_refused_with_the_fields_named(tmp_path):
    url = str(tmp_path / "gad.sqlite")
    with Database(url) as db:
        env = RecordEpisodes(_Undescribed(), db=db, policy="goal")
        with pytest.raises(RecordError, match=r"episode not recorded: _Undescribed.reset gave no controller, gains "
                                              r"in info\[\"experiment\"\]"):
            env.reset(seed=0)
        env = RecordEpisodes(gym.make(gad_testenv.ENV_ID), db=db)
        with pytest.raises(RecordError, match=r"no policy name \(pass RecordEpisodes\(\.\.\., policy=\"NAME\"\)"):
            env.reset(seed=0)
        assert db.experiments() == []                          # nothing half-described was written


def test_a_policy_names_itself_whether_built_before_or_after_the_wrapper(tmp_path):
    url = str(tmp_path / "gad.sqlite")
    inner = gym.make("WAMGrasp-v0", objects="box")
    policy = ScriptedGrasp(inner)                            # before: it names itself on the inner env
    env = RecordEpisodes(inner, db=url)
    obs, info = env.reset(seed=0)
    policy.reset(info)
    env.step(policy(obs, info))
    first = env.experiment_id
    env.close()
    with Database(url) as db:
        assert db.experiment(first).info.policy == "scripted"
        assert np.isfinite(db.load_episode(first).hand.position).all()
