"""RecordVectorEpisodes (issue 17): every episode of every world of the
batched environment recorded, each with its own seed, each re-simulated alone
to the same trajectory; Gymnasium's SAME_STEP semantics on the way."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import wam_env  # noqa: F401
import wam_gad
from wam_env.resim import resimulate
from wam_gad import Outcome
from wam_gad.vector_recording import RecordVectorEpisodes


def test_every_world_s_episodes_are_recorded_and_each_replays_alone(url):
    with wam_gad.Database(url) as db:
        venv = RecordVectorEpisodes(gym.make_vec("WAMReach-v0", num_envs=2, max_episode_steps=5,
                                                 autoreset_mode="Disabled"), db=db, policy="random")
        assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
        obs, _ = venv.reset(seed=0)
        rng = np.random.default_rng(0)
        for t in range(12):
            obs, _, term, trunc, info = venv.step(rng.uniform(-1, 1, venv.action_space.shape))
            if t == 4:    # both episodes ended at their 5th step and the worlds started new ones
                assert trunc.all() and info["_final_obs"].all()
                assert not np.array_equal(obs["observation"][0], info["final_obs"][0]["observation"])
        venv.close()
        ids = venv.experiment_ids
        assert len(ids) == 6                                   # per world: 2 whole episodes and 1 cut at close
        rows = [db.experiment(i) for i in ids]
        assert [r.outcome for r in rows].count(Outcome.ABORTED) == 2
        whole = [r.id for r in rows if r.outcome != Outcome.ABORTED]
        seeds = [r.info.seed for r in rows]
        assert len(set(seeds)) == 6 and {0, 1} <= set(seeds)        # the reset's seeds, then fresh ones
        for eid in whole:
            ep = db.load_episode(eid)
            assert ep.info.env_id == "WAMReach-v0" and ep.info.env_kwargs == {} and len(ep.steps.action) == 5
            assert ep.info.extra["max_episode_steps"] == 5 and ep.info.policy == "random"
            again = resimulate(eid, db)                        # one world's episode, alone, from its seed
            assert (again.steps_run, again.ended_early) == (5, False)
            assert again.distance.rms == 0.0 and again.distance.max == 0.0


def test_a_vector_env_that_resets_its_worlds_itself_is_refused_with_the_way_out():
    venv = gym.make_vec("WAMReach-v0", num_envs=2)
    with pytest.raises(wam_gad.RecordError, match=r"autoreset_mode DISABLED \(it has 'NextStep'\).*'Disabled'"):
        RecordVectorEpisodes(venv, db="sqlite://")
    venv.close()


def test_closing_right_after_episodes_ended_records_no_empty_episode(tmp_path):
    with wam_gad.Database(tmp_path / "gad.sqlite") as db:
        venv = RecordVectorEpisodes(gym.make_vec("WAMReach-v0", num_envs=2, max_episode_steps=5,
                                                 autoreset_mode="Disabled"), db=db, policy="zeros")
        venv.reset(seed=7)
        for _ in range(10):                                    # two whole episodes per world, then close
            venv.step(np.zeros(venv.action_space.shape))
        venv.close()
        rows = [db.experiment(i) for i in venv.experiment_ids]
        assert len(rows) == 4 and all(r.outcome != Outcome.ABORTED and r.n_steps == 5 for r in rows)
