"""Scripted-grasp demonstrations for off-policy learning.

A sparse-reward grasp-and-lift is a hard exploration problem: random
actions almost never close the hand around the object and lift it, so SAC
(with or without HER) sees no success to learn from. The standard remedy
(Večerík et al. 2017, Nair et al. 2018, "learning from demonstrations") is
to put successful episodes into the replay buffer before and beside the
agent's own. The scripted grasp of :mod:`wam_env.scripted` supplies them,
from the tracked object pose only, as the policy itself will see it.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from .scripted import ScriptedGrasp


@dataclass
class DemoStats:
    episodes: int = 0
    successes: int = 0
    transitions: int = 0


def add_scripted_demonstrations(model, env: gym.Env, episodes: int, seed: int = 1_000_000,
                                successful_only: bool = True, progress: bool = True) -> DemoStats:
    """Run ``episodes`` scripted grasps on ``env`` (a single, non-vectorised
    grasp environment with the training environment's arguments) and add
    their transitions to ``model.replay_buffer`` (an SB3 off-policy model
    with one environment; plain or HER buffer). With ``successful_only``,
    failed episodes are run but not added. Seeds ``seed``, ``seed + 1``, ...
    stay clear of the training and evaluation seeds."""
    if getattr(model, "n_envs", 1) != 1:
        raise ValueError("demonstrations go into a single-environment replay buffer (use --num-envs 1)")
    buf = model.replay_buffer
    policy = ScriptedGrasp(env)
    stats = DemoStats()
    it = range(episodes)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="scripted demonstrations", unit="episode")
    for k in it:
        obs, info = env.reset(seed=seed + k)
        policy.reset(info)
        episode = []
        while True:
            action = np.asarray(policy(obs, info), dtype=np.float32)
            next_obs, reward, terminated, truncated, info = env.step(action)
            episode.append((obs, next_obs, action, reward, terminated, truncated, info))
            obs = next_obs
            if terminated or truncated:
                break
        stats.episodes += 1
        ok = bool(info.get("is_success", False))
        stats.successes += ok
        if successful_only and not ok:
            continue
        for o, no, a, r, term, trunc, inf in episode:
            done = term or trunc
            # SB3's buffers take a batch of one environment; a truncation is
            # flagged so that the buffer bootstraps it (handle_timeout_termination)
            infos = [{"TimeLimit.truncated": bool(trunc and not term), **_light(inf)}]
            buf.add({key: v[None] for key, v in o.items()}, {key: v[None] for key, v in no.items()}, a[None],
                    np.array([r], dtype=np.float32), np.array([done]), infos)
            stats.transitions += 1
    return stats


def _light(info: dict) -> dict:
    """The scalar entries of a step's info (what a HER buffer may copy for
    the dense reward), without the per-tick records."""
    return {k: v for k, v in info.items() if isinstance(v, (bool, int, float, np.floating, np.integer, str))}
