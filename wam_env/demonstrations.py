"""Scripted-grasp demonstrations for off-policy learning.

A sparse-reward grasp-and-lift is a hard exploration problem: random
actions almost never close the hand around the object and lift it, so SAC
(with or without HER) sees no success to learn from. The standard remedy
(Večerík et al. 2017, Nair et al. 2018, "learning from demonstrations") is
to put successful episodes into the replay buffer before and beside the
agent's own. The scripted grasp of :mod:`wam_env.scripted` supplies them,
from the tracked object pose only, as the policy itself will see it. The
successful episodes' (observation, action) pairs can also be kept apart in a
:class:`DemoSet`, for the actor's behaviour-cloning loss
(:mod:`wam_env.demo_bc`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from .sb3 import light_info
from .scripted import ScriptedGrasp


@dataclass
class DemoSet:
    """The (observation, action) pairs of successful demonstrations, apart
    from the replay buffer (which HER relabels and the agent overwrites)."""

    observations: dict[str, list[np.ndarray]] = field(default_factory=dict)
    actions: list[np.ndarray] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.actions)

    def add_episode(self, pairs: list[tuple[dict[str, np.ndarray], np.ndarray]]) -> None:
        for obs, action in pairs:
            for k, v in obs.items():
                self.observations.setdefault(k, []).append(np.array(v, dtype=np.float32))
            self.actions.append(np.array(action, dtype=np.float32))

    def arrays(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Observations (a dict of ``(n, ...)`` arrays) and actions ``(n, k)``."""
        if not self.actions:
            raise ValueError("the demonstration set is empty: no demonstration succeeded")
        return {k: np.stack(v) for k, v in self.observations.items()}, np.stack(self.actions)


@dataclass
class DemoStats:
    episodes: int = 0
    successes: int = 0
    transitions: int = 0
    failures_kept: int = 0      # failed episodes in the buffer (several worlds at once keep every episode)


def add_scripted_demonstrations(model, env: gym.Env, episodes: int, seed: int = 1_000_000,
                                successful_only: bool = True, progress: bool = True,
                                keep: DemoSet | None = None) -> DemoStats:
    """Run ``episodes`` scripted grasps on ``env`` (a single, non-vectorised
    grasp environment with the training environment's arguments) and add
    their transitions to ``model.replay_buffer`` (an SB3 off-policy model
    with one environment; plain or HER buffer). With ``successful_only``,
    failed episodes are run but not added. Seeds ``seed``, ``seed + 1``, ...
    stay clear of the training and evaluation seeds. ``keep``, if given,
    receives the successful episodes' (observation, action) pairs.

    A model of N environments takes ``env`` as N worlds
    (:class:`wam_env.sb3.BatchedVecEnv`, with the training environment's
    arguments): :func:`add_parallel_demonstrations`, which keeps failed
    episodes too (``successful_only`` does not apply)."""
    if getattr(model, "n_envs", 1) != 1:     # every episode kept: stats.failures_kept counts the failed ones
        return add_parallel_demonstrations(model, env, episodes, seed=seed, progress=progress, keep=keep)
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
        if ok and keep is not None:
            keep.add_episode([(o, a) for o, _, a, *_ in episode])
        if successful_only and not ok:
            continue
        for o, no, a, r, term, trunc, inf in episode:
            done = term or trunc
            # SB3's buffers take a batch of one environment; a truncation is
            # flagged so that the buffer bootstraps it (handle_timeout_termination)
            infos = [{"TimeLimit.truncated": bool(trunc and not term), **light_info(inf)}]
            buf.add({key: v[None] for key, v in o.items()}, {key: v[None] for key, v in no.items()}, a[None],
                    np.array([r], dtype=np.float32), np.array([done]), infos)
            stats.transitions += 1
    return stats


def add_parallel_demonstrations(model, venv: Any, episodes: int, seed: int = 1_000_000,
                                progress: bool = True, keep: DemoSet | None = None) -> DemoStats:
    """Scripted grasps in the N worlds of ``venv`` (an SB3 ``VecEnv`` of
    grasp worlds, as many as ``model`` has environments) into the model's
    replay buffer, one column per world, as SB3 itself stores its
    transitions (a world that ended restarts at once; its stored next
    observation is the terminal one), until ``episodes`` have ended; a
    world's episode still running then is cut there as a time-out (HER's
    ``truncate_last_trajectory``), so that none runs into the agent's first.
    Every episode is kept, failed ones too: the columns advance together, so
    one cannot be taken out (the scripted grasp fails about 1 in 100).
    ``keep`` receives the pairs of the successful episodes only."""
    worlds = getattr(getattr(venv, "venv", None), "envs", None)
    if worlds is None:
        raise ValueError("demonstrations for a model of several environments need as many worlds of the batched "
                         "environment (wam_env.sb3.BatchedVecEnv)")
    n = venv.num_envs
    if n != model.n_envs:
        raise ValueError(f"demonstrations: {n} worlds for a model of {model.n_envs} environments")
    buf = model.replay_buffer
    policies = [ScriptedGrasp(w) for w in worlds]
    venv.seed(seed)
    obs = venv.reset()
    infos = list(venv.reset_infos)
    for p, info in zip(policies, infos):
        p.reset(info)
    stats = DemoStats()
    running: list[list] = [[] for _ in range(n)]     # each world's episode so far, if keep is given
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=episodes, desc="scripted demonstrations", unit="episode")
    while stats.episodes < episodes:
        actions = np.stack([np.asarray(p({k: v[i] for k, v in obs.items()}, infos[i]), dtype=np.float32)
                            for i, p in enumerate(policies)])
        next_obs, rewards, dones, step_infos = venv.step(actions)
        stored_next = {k: v.copy() for k, v in next_obs.items()}
        for i in np.flatnonzero(dones):
            for k in stored_next:
                stored_next[k][i] = step_infos[i]["terminal_observation"][k]
        # SB3's own step info: TimeLimit.truncated is in it, for the buffer to bootstrap a time-out
        buf.add(obs, stored_next, actions, rewards, dones, [light_info(inf) for inf in step_infos])
        stats.transitions += n
        if keep is not None:      # copies, not views into the batch: a vector env may reuse its arrays
            for i in range(n):
                running[i].append(({k: np.array(v[i]) for k, v in obs.items()}, actions[i].copy()))
        infos = list(step_infos)
        for i in np.flatnonzero(dones):
            ok = bool(step_infos[i].get("is_success", False))
            if ok and keep is not None:
                keep.add_episode(running[i])
            running[i] = []
            stats.episodes += 1
            stats.successes += ok
            stats.failures_kept += not ok
            infos[i] = venv.reset_infos[i]
            policies[i].reset(infos[i])
            if bar is not None:
                bar.update(1)
        obs = next_obs
    if hasattr(buf, "truncate_last_trajectory"):
        with warnings.catch_warnings():     # its warning is for a buffer loaded mid-episode: not this
            warnings.simplefilter("ignore", UserWarning)
            buf.truncate_last_trajectory()
    if bar is not None:
        bar.close()
    return stats
