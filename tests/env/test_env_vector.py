"""Vectorised use: Gymnasium's make_vec / AsyncVectorEnv (subprocesses),
SB3's SubprocVecEnv, and a short SB3 training run (SAC + HER)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import wam_env  # noqa: F401


def test_make_vec_sync_and_async_give_the_same_seeded_steps():
    outs = []
    for mode in ("sync", "async"):
        venv = gym.make_vec("WAMReach-v0", num_envs=2, vectorization_mode=mode)
        obs, info = venv.reset(seed=[3, 4])
        assert obs["observation"].shape == (2, 21)
        a = np.zeros((2, 6))
        a[:, 0] = [1.0, -1.0]
        obs, r, term, trunc, info = venv.step(a)
        assert r.shape == (2,) and info["is_success"].shape == (2,)
        # records stay whole per environment (an object array, one record each)
        assert info["controller_ticks"].shape == (2,) and info["controller_ticks"][0]["q"].shape == (50, 4)
        outs.append(obs["observation"])
        venv.close()
    np.testing.assert_array_equal(outs[0], outs[1])


def test_async_vector_env_runs_grasp_episodes_with_autoreset():
    venv = gym.vector.AsyncVectorEnv([lambda: gym.make("WAMGrasp-v0", objects="box", max_episode_steps=3)] * 2)
    venv.reset(seed=0)
    for _ in range(7):   # across two episode boundaries
        obs, r, term, trunc, info = venv.step(venv.action_space.sample())
        assert np.all(np.isfinite(obs["observation"]))
    venv.close()


def test_sb3_subprocvecenv_and_a_short_sac_her_run_learn_without_errors(tmp_path):
    from stable_baselines3 import SAC, HerReplayBuffer
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # SB3's workers start fresh interpreters (forkserver/spawn): the "module:id"
    # form makes gym.make import wam_env there, which registers the ids
    venv = make_vec_env("wam_env:WAMReach-v0", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    obs = venv.reset()
    assert obs["desired_goal"].shape == (2, 3)
    # HER relabels through the vectorised compute_reward in the worker processes
    r = venv.env_method("compute_reward", obs["achieved_goal"], obs["desired_goal"], [{}, {}], indices=[0])[0]
    assert r.shape == (2,)
    model = SAC("MultiInputPolicy", venv, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
                learning_starts=100, batch_size=64, policy_kwargs=dict(net_arch=[32, 32]), seed=0, device="cpu")
    model.learn(total_timesteps=300)
    assert model.num_timesteps >= 300
    model.save(tmp_path / "m")
    loaded = SAC.load(tmp_path / "m", env=venv, device="cpu")
    action, _ = loaded.predict(venv.reset(), deterministic=True)
    assert action.shape == (2, 6) and np.all(np.abs(action) <= 1)
    venv.close()


def test_ppo_runs_on_the_grasp_task():
    from stable_baselines3 import PPO
    env = gym.make("WAMGrasp-v0", objects="box", reward_type="dense", max_episode_steps=20)
    model = PPO("MultiInputPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu",
                policy_kwargs=dict(net_arch=[32, 32]))
    model.learn(total_timesteps=128)
    assert model.num_timesteps >= 128
    env.close()


def test_scripted_demonstrations_fill_a_her_replay_buffer_with_successful_episodes():
    from stable_baselines3 import SAC, HerReplayBuffer

    from wam_env.demonstrations import add_scripted_demonstrations
    env = gym.make("WAMGrasp-v0", objects="box")
    model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
                learning_starts=10, batch_size=32, policy_kwargs=dict(net_arch=[32, 32]), seed=0, device="cpu")
    stats = add_scripted_demonstrations(model, gym.make("WAMGrasp-v0", objects="box"), 2, seed=0, progress=False)
    assert stats.episodes == 2 and stats.successes == 2          # seeds 0 and 1 are scripted successes
    assert model.replay_buffer.size() == stats.transitions > 20
    # the last transition of a demonstration is the success (sparse reward 0, episode over)
    last = (model.replay_buffer.pos - 1) % model.replay_buffer.buffer_size
    assert model.replay_buffer.rewards[last, 0] == 0.0 and model.replay_buffer.dones[last, 0] == 1.0
    model.learn(total_timesteps=50)   # HER samples from the demonstrations and the agent's own steps
    assert model.num_timesteps >= 50
