"""RecordEpisodes on a real Gymnasium environment, and replay (issue 5,
items 3 and 5)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import gad_testenv
import wam_gad
from gad_support import CALIBRATION, assert_ticks_equal, record_episodes
from wam_gad import ControllerTicks, Outcome
from wam_gad.records import cartesian_width
from wam_gad.codec import values_equal
from wam_env.resim import make_env, resimulate
from wam_gad.replay import ReplayCommands, commands, trajectory_distance


def test_the_test_environment_is_a_valid_gymnasium_env():
    # Cartesian mode: gymnasium's determinism check compares infos with ==,
    # and the joint-mode ticks carry NaN wdes/wddes (B.4.2), never == NaN.
    check_env(gad_testenv.TickArmEnv(cartesian=True), skip_render_check=True)


def test_every_episode_is_recorded_with_what_replay_needs(url):
    with wam_gad.Database(url) as db:
        ids = record_episodes(db, 3, make_kwargs={"n_joints": 7, "cartesian": True}, experiment_type="grasp",
                              description="power grasp", policy="goal-follower",
                              info={"calibration": CALIBRATION})
        assert len(ids) == 3 and len(set(ids)) == 3
        recs = db.experiments()
        assert [r.id for r in recs] == ids
        for r in recs:
            i = r.info
            # from the wrapper's keywords, the env's reset info["experiment"] and env.spec
            assert (i.experiment_type, i.description, i.policy, i.source.value) == ("grasp", "power grasp",
                                                                                     "goal-follower", "sim")
            assert (i.robot, i.dof, i.controller, i.control_rate_hz, i.object) == ("wam7", 7, "pd-test", 1000.0, "mug")
            assert i.gains == {"kp": [400.0] * 7, "kd": [40.0] * 7}
            assert (i.env_id, i.env_module) == (gad_testenv.ENV_ID, "gad_testenv")
            assert i.env_kwargs == {"n_joints": 7, "cartesian": True}
            assert i.extra == {"max_episode_steps": 40} and isinstance(i.seed, int)
            assert i.calibration.uuid == CALIBRATION.uuid
            assert (r.n_steps, r.n_ticks, r.n_tracking, r.n_hand) == (40, 400, 40, 40)
            assert r.outcome is Outcome.FAILURE  # truncated at 40 steps without reaching the goal
        ep = db.load_episode(ids[0])
        # the ticks are the ones the env put in info (block numbers 1..400, Cartesian mode 9)
        assert np.array_equal(ep.ticks.block, np.arange(1, 401)) and set(ep.ticks.mode) == {9}
        assert np.isfinite(ep.ticks.wdes).all()
        assert ep.hand.command[4] == "GC" and ep.tracking.trackables[0].name == "object"
        assert ep.initial_observation.shape == (14,)
        # the stored step rows: t = last tick of the step, action = the goal
        assert np.allclose(ep.steps.t, ep.ticks.t[9::10])
        assert all(values_equal(a, ep.steps.action[0]) for a in ep.steps.action)


def test_outcomes_success_failure_and_aborted(url):
    with wam_gad.Database(url) as db:
        env = wam_gad.RecordEpisodes(gym.make(gad_testenv.ENV_ID, goal_tolerance=100.0), db=db, policy="goal")
        env.reset(seed=1)
        *_, term, _trunc, info = env.step(env.unwrapped.goal)
        assert term and info["is_success"]
        ok = env.experiment_id
        env.reset(seed=2)  # an episode begun ...
        env.close()  # ... and the env closed before it ended: aborted
        aborted_by_close = env.experiment_id
        env = wam_gad.RecordEpisodes(gym.make(gad_testenv.ENV_ID, goal_tolerance=-1.0), db=db, policy="goal")
        env.reset(seed=3)
        env.step(np.zeros(4))
        first = env.experiment_id
        env.reset(seed=4)  # a reset mid-episode aborts the open one
        second = env.experiment_id
        env.close()
        outcomes = {r.id: r.outcome for r in db.experiments()}
        assert outcomes == {ok: Outcome.SUCCESS, aborted_by_close: Outcome.ABORTED, first: Outcome.ABORTED,
                            second: Outcome.ABORTED}
        assert db.experiment(first).info.seed == 3 and db.experiment(first).n_steps == 1


class _Explodes(gad_testenv.TickArmEnv):
    def step(self, action):
        if self.steps == 2:
            raise RuntimeError("motor fault")
        return super().step(action)


def test_an_exception_in_step_aborts_the_episode_and_keeps_its_samples(url):
    with wam_gad.Database(url) as db:
        env = wam_gad.RecordEpisodes(_Explodes(), db=db, policy="zeros")
        env.reset(seed=0)
        env.step(np.zeros(4))
        env.step(np.zeros(4))
        with pytest.raises(RuntimeError, match="motor fault"):
            env.step(np.zeros(4))
        r = db.experiment(env.experiment_id)
        assert (r.outcome, r.n_steps, r.n_ticks) == (Outcome.ABORTED, 2, 20)
        assert r.info.env_id is None and r.info.env_module == __name__  # no spec: not made by gym.make


class _BadInfo(gad_testenv.TickArmEnv):
    def step(self, action):
        obs, r, te, tr, info = super().step(action)
        info["controller_ticks"]["q"] = info["controller_ticks"]["q"][:, :2]
        return obs, r, te, tr, info


def test_a_malformed_info_contract_is_a_clear_error(url):
    with wam_gad.Database(url) as db:
        env = wam_gad.RecordEpisodes(_BadInfo(), db=db, policy="zeros")
        env.reset(seed=0)
        with pytest.raises(wam_gad.RecordError, match=r"ControllerTicks.qd: 4 columns, expected 2"):
            env.step(np.zeros(4))
        env.close()


def test_recorded_commands_replay_exactly_and_a_changed_controller_is_measured(url):
    with wam_gad.Database(url) as db:
        (eid,) = record_episodes(db, 1, policy_action=lambda e: e.unwrapped.goal * np.sin(e.unwrapped.steps / 5))
        cmds = commands(eid, db)
        ep = db.load_episode(eid)
        assert cmds.env_id == gad_testenv.ENV_ID and cmds.seed == ep.info.seed and len(cmds.actions) == 40
        assert all(values_equal(a, b) for a, b in zip(cmds.actions, ep.steps.action))
        # the same env, seed and actions reproduce the recorded trajectory exactly
        same = resimulate(eid, db)
        assert (same.steps_run, same.ended_early) == (40, False)
        assert same.distance.rms == 0.0 and same.distance.max == 0.0 and same.distance.n_aligned == 400
        # a softer controller (kp 400 -> 100) tracks worse: a positive, bounded distance
        soft = resimulate(eid, db, env_overrides={"kp": 100.0}, record=True)
        assert 0 < soft.distance.rms <= soft.distance.max < 1.0
        rep = db.experiment(soft.replay_experiment_id)
        assert (rep.info.experiment_type, rep.info.replay_of, rep.info.seed) == ("replay", eid, ep.info.seed)
        assert rep.info.env_kwargs == {"kp": 100.0}
        env = make_env(cmds)
        assert env.spec.id == gad_testenv.ENV_ID and env.spec.max_episode_steps == 40
        env.close()


def test_an_episode_recorded_before_blended_steps_replays_rest_to_rest():
    """A WAM episode's record says whether its steps blended (robot_config); one recorded before
    issue 15 says nothing and ran each step rest to rest, so it replays that way."""
    base = dict(experiment_id=1, env_id="WAMReach-v0", env_module="wam_env", env_kwargs={}, max_episode_steps=None,
                seed=0, reset_options=None, actions=())
    for config, blended in (({"description": "wam4"}, False), ({"description": "wam4", "blend_steps": True}, True),
                            ({"description": "wam4", "blend_steps": False}, False)):
        env = make_env(ReplayCommands(**base, robot_config=config))
        assert env.unwrapped.cfg.blend_steps is blended
        env.close()


def test_a_real_robot_recording_cannot_be_resimulated(url):
    with wam_gad.Database(url) as db:
        rec = db.recorder(background=False)
        eid = rec.begin(wam_gad.ExperimentInfo(source="real", robot="wam4"))
        rec.end()
        with pytest.raises(wam_gad.ReplayError, match="no environment id"):
            resimulate(eid, db)


def _line(t: np.ndarray, n: int = 3, offset: float = 0.0, clock: float = 0.0) -> ControllerTicks:
    """q_j = j t + offset, stamped with times t + clock."""
    q = np.outer(t, np.arange(1, n + 1)) + offset
    z = np.zeros_like(q)
    w = np.full((len(t), cartesian_width(n)), np.nan)
    return ControllerTicks(t=t + clock, block=np.arange(len(t)), mode=np.zeros(len(t)), q=q, qd=z, qdes=q, qddes=z,
                           wdes=w, wddes=w, tau=z)


def test_trajectory_distance_rms_and_max_over_time_aligned_ticks():
    t = np.arange(1000) / 1000.0
    rec = _line(t)
    assert trajectory_distance(rec, _line(t)).max == 0.0
    # a constant offset on every joint: RMS = max = offset
    d = trajectory_distance(rec, _line(t, offset=0.01, clock=5.0))  # also: another clock origin
    assert np.isclose(d.rms, 0.01) and np.isclose(d.max, 0.01) and np.allclose(d.per_joint_rms, 0.01)
    # a 500 Hz replay of a 1 kHz recording: interpolation of a straight line is exact
    d = trajectory_distance(rec, _line(t[::2]))
    assert d.max < 1e-12 and d.n_aligned == 999  # the common span ends at the last 500 Hz tick
    # an error on one joint only
    other = _line(t)
    q = other.q.copy()
    q[:, 1] += np.where(t > 0.5, 0.02, 0.0)
    bumped = ControllerTicks(**{**other.as_mapping(), "q": q})
    d = trajectory_distance(rec, bumped)
    assert np.isclose(d.max, 0.02) and d.per_joint_max[0] == d.per_joint_max[2] == 0.0
    assert np.isclose(d.rms, np.sqrt(0.02 ** 2 * (t > 0.5).sum() / (3 * len(t))))
    with pytest.raises(wam_gad.ReplayError, match="3-joint .* 4-joint"):
        trajectory_distance(rec, _line(t, n=4))


def test_the_wrapper_ticks_are_exactly_the_env_info(url):
    """What the database holds is bit-for-bit what the env put in info."""
    env = gym.make(gad_testenv.ENV_ID)
    env.reset(seed=11)
    seen = [ControllerTicks.from_mapping(env.step(np.ones(4) * 0.3)[4]["controller_ticks"]) for _ in range(40)]
    env.close()
    with wam_gad.Database(url) as db:
        wrapped = wam_gad.RecordEpisodes(gym.make(gad_testenv.ENV_ID), db=db, policy="constant")
        wrapped.reset(seed=11)
        for _ in range(40):
            wrapped.step(np.ones(4) * 0.3)
        wrapped.close()
        assert_ticks_equal(db.load_episode(wrapped.experiment_id).ticks, ControllerTicks.concat(seen))
