"""Q-filtered behaviour cloning beside SAC (wam_env.demo_bc; Nair et al. 2018,
eqs. 4-5): the loss clones only where the critic rates the demonstration
above the actor, and its steps pull the evaluated (mean) action towards the
demonstrations the scripted grasp supplies."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import wam_env  # noqa: F401  (registers the environments)
from wam_env.demo_bc import QFilteredBC, q_filtered_bc_loss
from wam_env.demonstrations import DemoSet, add_scripted_demonstrations

ROOT = Path(__file__).resolve().parents[2]


def test_the_filter_clones_only_rows_whose_demonstration_the_critic_rates_higher():
    pi = th.tensor([[0.5, 0.0], [0.0, 0.5], [1.0, 1.0]], requires_grad=True)
    demo = th.zeros(3, 2)
    q_demo, q_pi = th.tensor([1.0, -1.0, 2.0]), th.tensor([0.0, 0.0, 2.0])   # kept, dropped, a tie is dropped
    loss, keep = q_filtered_bc_loss(pi, demo, q_demo, q_pi, weight=2.0)
    assert keep.tolist() == [1.0, 0.0, 0.0]
    assert loss.item() == pytest.approx(2.0 * 0.25 / 3)                    # λ · mean over the batch
    loss.backward()
    np.testing.assert_allclose(pi.grad.numpy(), [[2.0 * 2 * 0.5 / 3, 0.0], [0.0, 0.0], [0.0, 0.0]], rtol=1e-6)


@pytest.fixture(scope="module")
def model_and_demos():
    from stable_baselines3 import SAC, HerReplayBuffer
    from stable_baselines3.common.logger import configure
    env = gym.make("WAMGrasp-v0", objects="box")
    model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
                learning_starts=10, batch_size=32, policy_kwargs=dict(net_arch=[32, 32]), seed=0, device="cpu")
    model.set_logger(configure(None, []))       # what learn() sets up; the cloning step logs its loss there
    kept = DemoSet()
    demo_env = gym.make("WAMGrasp-v0", objects="box")
    stats = add_scripted_demonstrations(model, demo_env, 2, seed=0, progress=False, keep=kept)
    demo_env.close()
    yield model, kept, stats
    env.close()


def test_the_demo_set_keeps_the_successful_episodes_pairs_as_the_buffer_holds_them(model_and_demos):
    model, kept, stats = model_and_demos
    obs, actions = kept.arrays()
    assert stats.successes == 2 and len(kept) == stats.transitions      # both episodes succeeded, every step kept
    assert actions.shape == (stats.transitions, 6) and np.all(np.abs(actions) <= 1)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"} and obs["observation"].shape[0] == len(kept)
    buf = model.replay_buffer
    np.testing.assert_allclose(buf.actions[:len(kept), 0], actions, atol=1e-6)
    np.testing.assert_allclose(buf.observations["observation"][:len(kept), 0], obs["observation"], atol=1e-5)


def test_an_empty_demo_set_or_a_weight_that_is_no_number_says_so():
    with pytest.raises(ValueError, match="no demonstration succeeded"):
        DemoSet().arrays()
    for w in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="weight must be a finite number > 0"):
            QFilteredBC(DemoSet(), weight=w)


def test_cloning_steps_pull_the_mean_action_towards_the_demonstrations(model_and_demos):
    model, kept, _ = model_and_demos
    bc = QFilteredBC(kept, weight=1.0, batch_size=64, seed=0)
    bc.init_callback(model)
    bc.on_training_start(locals(), globals())
    obs, actions = kept.arrays()

    def mse() -> float:
        pred, _ = model.predict(obs, deterministic=True)
        return float(np.mean(np.sum((pred - actions) ** 2, axis=1)))

    before = mse()
    losses = [bc.step() for _ in range(300)]
    assert bc.steps == 300 and 0.0 < bc.kept_fraction < 1.0
    # the critic (untrained, fixed here) keeps some rows and drops others; the kept ones are cloned
    assert mse() < 0.8 * before
    assert np.mean(losses[-20:]) < np.mean(losses[:20])


def test_sac_and_the_cloning_take_as_many_steps_per_rollout(model_and_demos):
    _, kept, _ = model_and_demos
    from stable_baselines3 import SAC
    env = gym.make("WAMGrasp-v0", objects="box")
    for gradient_steps in (-1, 2):                                  # -1: one per transition collected
        model = SAC("MultiInputPolicy", env, learning_starts=8, batch_size=16, train_freq=4,
                    gradient_steps=gradient_steps, policy_kwargs=dict(net_arch=[16]), seed=0, device="cpu")
        bc = QFilteredBC(kept, batch_size=16)
        model.learn(total_timesteps=24, callback=bc)
        assert model._n_updates > 0 and bc.steps == model._n_updates
    env.close()


@pytest.mark.parametrize("args, message", [
    (["--bc-weight", "1"], "argument --bc-weight: a weight > 0 (1.0) needs --demos N > 0, the demonstrations it clones"),
    (["--demos", "2", "--bc-weight", "nan"], "argument --bc-weight: must be a finite number >= 0, got nan"),
])
def test_train_refuses_a_cloning_weight_it_cannot_use_before_any_work(tmp_path, args, message):
    r = subprocess.run([sys.executable, str(ROOT / "scripts/train.py"), "--env", "WAMGrasp-v0", "--her",
                        "--out", str(tmp_path / "run"), *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].endswith(f"{message} (see train.py --help)")
    assert not (tmp_path / "run").exists()                          # refused before the run directory
