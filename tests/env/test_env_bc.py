"""Behaviour cloning from a policy-level export (issue 14, item 5): the
trained policy sees what the dataset's frames hold and acts in the env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import wam_env  # noqa: F401  (registers the environments)
import wam_gad
from wam_env.bc import BCConfig, BCPolicy, load_frames, train
from wam_env.scripted import ScriptedGrasp, run_episode
from wam_gad.lerobot import export_lerobot


def test_a_cloned_policy_reproduces_its_training_frames_and_drives_the_env(tmp_path):
    with wam_gad.Database(tmp_path / "demos.sqlite") as db:
        env = wam_gad.RecordEpisodes(gym.make("WAMGrasp-v0", objects="box"), db=db)
        run_episode(env, ScriptedGrasp(env), seed=0)
        eid = env.experiment_id
        env.close()
        export_lerobot(db, [eid], tmp_path / "ds", level="policy", progress=False)
    meta = train(tmp_path / "ds", tmp_path / "model.pt", BCConfig(epochs=150, hidden=64, layers=2), log=lambda _: None)
    assert meta["features"] == ["observation.state", "observation.environment_state", "observation.goal"]
    assert meta["final_mse"] < 0.05                       # one episode, memorised
    bc = BCPolicy(tmp_path / "model.pt")
    # what the policy computes from a live (obs, info) is the dataset's frame: replay the same seed
    cols, _, _ = load_frames(tmp_path / "ds")
    env = gym.make("WAMGrasp-v0", objects="box")
    obs, info = env.reset(seed=0)
    bc.reset(info)
    a = bc(obs, info)
    assert a.shape == (6,) and np.all(np.abs(a) <= 1)
    np.testing.assert_allclose(bc._pose, cols["observation.environment_state"][0])
    for _ in range(3):
        obs, _, _, _, info = env.step(bc(obs, info))
    env.close()
