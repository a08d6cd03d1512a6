"""Every episode of every world of a vector environment into the grasp
database: :class:`RecordVectorEpisodes`, :class:`~wam_gad.gym_wrapper.RecordEpisodes`
for Gymnasium ``VectorEnv``\\ s (the batched ``gym.make_vec("WAMGrasp-v0",
num_envs=N)``, or Gymnasium's own Sync/AsyncVectorEnv)::

    venv = RecordVectorEpisodes(gym.make_vec("WAMGrasp-v0", num_envs=8, autoreset_mode="Disabled"),
                                db="~/lab.sqlite", policy="sac")

Each world's episodes are recorded as a single environment's are (one
:class:`~wam_gad.gym_wrapper.EpisodeStream` and one database sink per world),
each with its own seed, so that every episode can be re-simulated alone
(:mod:`wam_env.resim`) from its id, kwargs and seed.

A recorded episode must start from a seed the recorder knows, and a vector
environment's own autoreset draws none; so the recorder resets ended worlds
itself: it wraps a vector environment made with ``autoreset_mode``
DISABLED and resets a world that ended in the same step, with a fresh
seed, as Gymnasium's SAME_STEP mode does (the wrapper's metadata says
SAME_STEP; the ended world's last observation and info are
``info["final_obs"]``, ``info["final_info"]``). Such a world's next episode
is opened in the database at its first step, so that closing the recorder
right after episodes ended leaves no empty one.
"""

from __future__ import annotations

import secrets
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from .db import Database
from .errors import RecordError
from .gym_wrapper import (EpisodeStream, OutcomeFn, _env_identity, check_overrides, default_outcome,
                          recorder_fields)
from .recorder import DatabaseSink
from .records import Outcome, Source, _own

# make_vec's keywords and the vector env's own: not the single environment's
_VECTOR_KWARGS = {"num_envs", "vectorization_mode", "vector_kwargs", "autoreset_mode", "threads", "wrappers",
                  "max_episode_steps"}


class RecordVectorEpisodes(gym.vector.VectorWrapper):
    """Record every episode of every world of ``env`` (module docstring);
    the keywords are :class:`~wam_gad.gym_wrapper.RecordEpisodes`'."""

    #: the policy's name when the ``policy`` keyword gives none
    policy_name: str | None = None

    def __init__(self, env: VectorEnv, db: Any = None, *, experiment_type: str = "sim", description: str = "",
                 source: str | Source | None = None, policy: str | None = None, object: str | None = None,
                 info: Mapping[str, Any] | None = None, outcome_fn: OutcomeFn = default_outcome,
                 flush_interval: float = 0.5, on_flush: Callable[[Any], None] | None = None):
        mode = env.metadata.get("autoreset_mode")
        if mode != AutoresetMode.DISABLED:
            raise RecordError(
                f"RecordVectorEpisodes resets ended worlds itself, with seeds it records: make the vector env with "
                f"autoreset_mode DISABLED (it has {getattr(mode, 'value', mode)!r}): gym.make_vec(ID, num_envs=N, "
                f"autoreset_mode='Disabled') for our environments, vector_kwargs={{'autoreset_mode': "
                f"AutoresetMode.DISABLED}} for Gymnasium's SyncVectorEnv and AsyncVectorEnv")
        super().__init__(env)
        self.metadata = {**env.metadata, "autoreset_mode": AutoresetMode.SAME_STEP}
        self._own_db = not isinstance(db, Database)
        self.db = Database(db) if self._own_db else db
        overrides = check_overrides(recorder_fields(experiment_type=experiment_type, description=description,
                                                     source=source, policy=policy, object=object, info=info))
        self.database_sinks = [DatabaseSink(self.db, flush_interval=flush_interval, on_flush=on_flush)
                               for _ in range(self.num_envs)]
        self.streams = [EpisodeStream([sink], overrides=overrides, outcome_fn=outcome_fn, dt=_world_dt(env))
                        for sink in self.database_sinks]
        self._identity = _world_identity(env)
        # a world reset after its episode ended opens its next episode at its first step:
        # closing the recorder between the two records no empty episode
        self._pending: list[tuple | None] = [None] * self.num_envs

    @property
    def experiment_ids(self) -> list[int]:
        """Every recorded episode's id, world by world."""
        return sorted(i for sink in self.database_sinks for i in sink.experiment_ids)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"reset: a list of seeds has one per world ({n}), got {len(seeds)}")
        options = dict(options) if options else None
        mask = np.ones(n, dtype=bool) if options is None or "reset_mask" not in options else \
            np.asarray(options["reset_mask"], dtype=bool)
        seeds = [secrets.randbits(31) if s is None and m else s for s, m in zip(seeds, mask)]
        for i in np.flatnonzero(mask):
            self._pending[i] = None
            if self.streams[i].open:
                self.streams[i].end(Outcome.ABORTED)
        obs, infos = self.env.reset(seed=seeds, options=options)
        world_options = None if options is None else {k: v for k, v in options.items() if k != "reset_mask"} or None
        for i in np.flatnonzero(mask):
            self._begin(int(i), _own(world_obs(obs, int(i))), world_info(infos, int(i)), seeds[i], world_options)
        return obs, infos

    def step(self, actions):
        actions_copy = _own(np.asarray(actions))
        try:
            obs, rewards, terminated, truncated, infos = self.env.step(actions)
        except BaseException:
            for stream in self.streams:
                if stream.open:
                    stream.end(Outcome.ABORTED)
            raise
        # a world reset after its last step opens its episode now that a step of it exists
        for i, pending in enumerate(self._pending):
            if pending is not None:
                self._pending[i] = None
                self._begin(i, *pending)
        ended = np.logical_or(terminated, truncated)
        for i, stream in enumerate(self.streams):
            if stream.open:
                # a copy: the sinks write later, and a vector env may reuse its batch's buffers
                stream.step(actions_copy[i], _own(world_obs(obs, i)), rewards[i], terminated[i], truncated[i],
                            world_info(infos, i))
        if ended.any():
            seeds = [secrets.randbits(31) if e else None for e in ended]
            new_obs, reset_infos = self.env.reset(seed=seeds, options={"reset_mask": ended})
            out_infos: dict[str, Any] = {}
            for i in range(self.num_envs):
                if ended[i]:
                    out_infos = _add_info(self.env, out_infos, {"final_obs": world_obs(obs, i),
                                                               "final_info": world_info(infos, i)}, i)
                    out_infos = _add_info(self.env, out_infos, world_info(reset_infos, i), i)
                    self._pending[i] = (_own(world_obs(new_obs, i)), world_info(reset_infos, i), seeds[i], None)
                else:
                    out_infos = _add_info(self.env, out_infos, world_info(infos, i), i)
            obs = _merge_obs(obs, new_obs, ended)
            infos = out_infos
        return obs, rewards, terminated, truncated, infos

    def close(self) -> None:
        try:
            for stream in self.streams:
                if stream.open:
                    stream.end(Outcome.ABORTED)
        finally:
            try:
                super().close()
            finally:
                if self._own_db:
                    self.db.close()

    # ------------------------------------------------------------------ internals
    def _begin(self, i: int, obs: Any, info: dict, seed: int | None, options: dict | None) -> None:
        """World ``i``'s episode opened with its reset's observation and info (its own, owned)."""
        self.streams[i].begin(obs, info, seed=seed, options=options,
                              identity=self._identity, policy=self.policy_name,
                              env_name=type(self.env.unwrapped).__name__)


def world_obs(obs: Any, i: int) -> Any:
    """World ``i``'s observation out of a batch (a dict of arrays or an array)."""
    if isinstance(obs, Mapping):
        return {k: world_obs(v, i) for k, v in obs.items()}
    return obs[i]


def world_info(infos: Mapping[str, Any], i: int) -> dict[str, Any]:
    """World ``i``'s info out of a Gymnasium-batched one (each key's array and
    its ``_key`` mask; nested dicts batched alike); numpy scalars back to
    Python's, objects as they were."""
    out: dict[str, Any] = {}
    for k, v in infos.items():
        if k.startswith("_"):
            continue
        mask = infos.get(f"_{k}")
        if mask is not None and not mask[i]:
            continue
        x = world_info(v, i) if isinstance(v, Mapping) else v[i]
        out[k] = x.item() if isinstance(x, np.generic) else x
    return out


def _merge_obs(obs: Any, new: Any, take: np.ndarray) -> Any:
    if isinstance(obs, Mapping):
        return {k: _merge_obs(v, new[k], take) for k, v in obs.items()}
    out = np.array(obs, copy=True)
    out[take] = new[take]
    return out


def _add_info(env: VectorEnv, infos: dict, info: dict, i: int) -> dict:
    return VectorEnv._add_info(env.unwrapped, infos, info, i)


def _world_dt(env: VectorEnv) -> float | None:
    try:
        return float(env.unwrapped.get_attr("dt")[0])
    except Exception:
        return None


def _world_identity(env: VectorEnv) -> dict[str, Any]:
    """What rebuilds one world alone: the id and the single environment's
    kwargs (make_vec's own removed), the episode length as ``extra``."""
    ident = _env_identity(env.unwrapped)
    spec = env.unwrapped.spec
    steps = (spec.kwargs or {}).get("max_episode_steps", spec.max_episode_steps) if spec is not None else None
    ident["env_kwargs"] = {k: v for k, v in ident["env_kwargs"].items() if k not in _VECTOR_KWARGS}
    if steps is not None:
        ident["extra"]["max_episode_steps"] = int(steps)
    return ident
