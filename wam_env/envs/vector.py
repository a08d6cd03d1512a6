"""N simulated worlds behind one Gymnasium ``VectorEnv``, their physics run at
once on C++ worker threads (issue 17).

    venv = gym.make_vec("WAMGrasp-v0", num_envs=8)       # vector_entry_point: this class

Each world is a whole simulated environment (:class:`~.simulated.WAMSimEnv`:
its own MuJoCo model and data, controller, hand servo, motion capture and
random generator). A step runs in three parts:

1. every world's command, in Python (:meth:`WAMSimEnv._begin_step`: the
   action checked, the hand's targets and the arm's move handed to its
   controller; every action, and that no world awaits a reset, is checked
   before any world is commanded or autoreset, so a refused batch moves no
   arm);
2. its physics, queued as soon as it is commanded on a pool of ``threads``
   C++ worker threads (``wamctl.sim.StepPool``: the control ticks, MuJoCo
   and the hand loop of ``run_frames``, without the GIL), so that world k's
   physics runs while Python commands world k + 1;
3. every world's motion capture, observation and reward, in Python
   (:meth:`WAMSimEnv._end_step`), each as soon as its physics is done.

Its steps are those of N single environments made with the same keywords and
seeds (``gym.make_vec(..., vectorization_mode="sync")``), value for value:
the worlds share nothing, so running their physics together changes no
number (tests/env/test_env_batched.py compares them step by step).
Semantics are Gymnasium 1.x's: ``autoreset_mode`` NEXT_STEP (default),
SAME_STEP (``final_obs``/``final_info``) or DISABLED (``reset_mask``); an
``int`` seed seeds world i with seed + i; ``info`` is batched as
``SyncVectorEnv`` batches it (a value array and its ``_key`` mask);
``max_episode_steps`` truncates as ``TimeLimit`` does. An error in the
middle of a step (an observation that fails, Ctrl-C) waits for every world's
physics and leaves each world of the step to be reset. Its episodes are
recorded by :class:`wam_gad.vector_recording.RecordVectorEpisodes`.
"""

from __future__ import annotations

import os
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

import wamctl.sim

from ..errors import EnvConfigError, InvalidAction, ResetNeeded
from .grasp import WAMGraspEnv
from .reach import WAMReachEnv
from .simulated import WAMSimEnv

StepResult = tuple[dict, float, bool, bool, dict]


class WAMVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` worlds of ``env_class(**kwargs)`` stepped together (module docstring)."""

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, env_class: type[WAMSimEnv], num_envs: int, *, max_episode_steps: int | None = None,
                 threads: int | None = None, autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None, **kwargs: Any) -> None:
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise EnvConfigError(f"num_envs must be a whole number >= 1, got {num_envs!r}")
        if max_episode_steps is not None and max_episode_steps < 1:
            raise EnvConfigError(f"max_episode_steps must be >= 1 or None, got {max_episode_steps!r}")
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise EnvConfigError(f"autoreset_mode must be one of {[m.value for m in AutoresetMode]}, got "
                                 f"{autoreset_mode!r}") from None
        # one world: no hand-off to a worker, the caller runs its physics (result() helps)
        threads = (min(int(num_envs), os.cpu_count() or 1) if num_envs > 1 else 0) if threads is None else threads
        if not isinstance(threads, (int, np.integer)) or threads < 0:
            raise EnvConfigError(f"threads must be a whole number >= 0 (0: the physics on the calling thread), "
                                 f"got {threads!r}")
        self.num_envs = int(num_envs)
        self.envs: list[WAMSimEnv] = [env_class(render_mode=render_mode, **kwargs) for _ in range(self.num_envs)]
        first = self.envs[0]
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode,
                         "render_modes": first.metadata.get("render_modes", []),
                         "render_fps": first.metadata.get("render_fps")}
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.max_episode_steps = max_episode_steps
        # the caller helps run queued worlds only where the workers leave a core free: on a full pool
        # it had better read the worlds already done (their Python) while the workers run the rest
        self.pool = wamctl.sim.StepPool(int(threads), help=int(threads) < (os.cpu_count() or 1))
        self._elapsed = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._observations = create_empty_array(self.single_observation_space, self.num_envs)
        self._env_obs: list[Any] = [None] * self.num_envs

    @property
    def threads(self) -> int:
        """The pool's worker threads (the calling thread helps them while it waits)."""
        return self.pool.workers

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset: a list of seeds has one per world ({self.num_envs}), got {len(seeds)}")
        options = dict(options) if options else None
        mask = np.ones(self.num_envs, dtype=bool)
        if options is not None and "reset_mask" in options:
            mask = options.pop("reset_mask")
            if not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (self.num_envs,)):
                raise ValueError(f"reset: options['reset_mask'] must be a bool numpy array of shape ({self.num_envs},)")
            if not mask.any():
                raise ValueError("reset: options['reset_mask'] must select at least one world")
        infos: dict[str, Any] = {}
        for i in np.flatnonzero(mask):
            self._env_obs[i], info = self.reset_world(int(i), seed=seeds[i], options=options)
            self._autoreset[i] = False
            infos = self._add_info(infos, info, int(i))
        self._observations = concatenate(self.single_observation_space, self._env_obs, self._observations)
        return _copy_obs(self._observations), infos

    # ------------------------------------------------------------------ step
    def step(self, actions):
        actions = self._check_actions(actions)
        results: list[StepResult | None] = [None] * self.num_envs
        infos: dict[str, Any] = {}
        if self.autoreset_mode == AutoresetMode.DISABLED and self._autoreset.any():
            done = np.flatnonzero(self._autoreset).tolist()
            raise ResetNeeded(f"worlds {done} ended their episodes: reset them first "
                              "(reset(options={'reset_mask': mask}); autoreset_mode is DISABLED)")
        autoreset = self.autoreset_mode == AutoresetMode.NEXT_STEP
        active = [i for i in range(self.num_envs) if not (autoreset and self._autoreset[i])]
        self._check_worlds(actions, active)    # a refused batch resets no world either
        if autoreset:
            for i in np.flatnonzero(self._autoreset):
                obs, info = self.reset_world(int(i))
                results[i] = (obs, 0.0, False, False, info)
        for i, result in zip(active, self._step_checked(actions, active)):
            results[i] = result
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        for i, (obs, reward, term, trunc, info) in enumerate(results):
            if self.autoreset_mode == AutoresetMode.SAME_STEP and (term or trunc):
                infos = self._add_info(infos, {"final_obs": obs, "final_info": info}, i)
                obs, info = self.reset_world(i)
            self._env_obs[i] = obs
            rewards[i], terminated[i], truncated[i] = reward, term, trunc
            infos = self._add_info(infos, info, i)
        self._observations = concatenate(self.single_observation_space, self._env_obs, self._observations)
        self._autoreset = terminated | truncated
        return _copy_obs(self._observations), rewards, terminated, truncated, infos

    def _check_actions(self, actions) -> np.ndarray:
        actions = np.asarray(actions, dtype=float)
        if actions.shape != self.action_space.shape:
            raise ValueError(f"step: actions must have shape {self.action_space.shape} (one action per world), "
                             f"got {actions.shape}")
        return actions

    # ------------------------------------------------------------------ per world (for adapters: wam_env.sb3)
    def reset_world(self, i: int, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset world ``i`` alone (its step count too); its ``(obs, info)``."""
        obs, info = self.envs[i].reset(seed=seed, options=options)
        self._elapsed[i] = 0
        return obs, info

    def step_worlds(self, actions: np.ndarray, worlds: Sequence[int] | None = None) -> list[StepResult]:
        """Step the ``worlds`` (indices; default all) with their rows of
        ``actions``: their commands, then their physics at once, then their
        observations (module docstring); ``max_episode_steps`` truncates. One
        ``(obs, reward, terminated, truncated, info)`` per world, unbatched;
        no world is reset here."""
        if worlds is None:
            actions = self._check_actions(actions)
            worlds = range(self.num_envs)
        self._check_worlds(actions, worlds)
        return self._step_checked(actions, worlds)

    def _step_checked(self, actions: np.ndarray, worlds: Sequence[int]) -> list[StepResult]:
        """:meth:`step_worlds` after its checks (:meth:`_check_worlds`)."""
        # world k's physics runs while Python commands world k + 1 and reads world k - 1
        started, out = [], []
        try:
            for i in worlds:
                env = self.envs[i]
                entry: list[Any] = [i, env, None, None]      # world, env, its PendingStep, its PendingRun
                started.append(entry)
                entry[2] = p = env._begin_step(actions[i])
                entry[3] = self.pool.start(env.controller, env.arm.plant, p.ticks_per_frame, p.frames, p.frame_dt,
                                           env.hand_servo, p.object_qpos, keep=env)
            for entry in started:
                i, env, p, run = entry
                entry[3] = None                           # its result is taken (or its wait raised)
                obs, reward, term, trunc, info = env._end_step(p, run.result())
                self._elapsed[i] += 1
                if self.max_episode_steps is not None and self._elapsed[i] >= self.max_episode_steps:
                    trunc = True
                out.append((obs, float(reward), bool(term), bool(trunc), info))
        except BaseException:
            # no world's physics may outlive the step; and the batch's step failed as a whole (the
            # caller has no observation of it), so every world it touched needs a reset
            for _, env, _, run in started:
                if run is not None:                        # started, its result not taken: wait for it
                    try:
                        run.result()
                    except Exception:  # noqa: BLE001 - the first error is the one raised
                        pass
                env._needs_reset = True
            raise
        return out

    def _check_worlds(self, actions: np.ndarray, worlds: Sequence[int]) -> None:
        """Every world to step can (no reset pending) and its action is valid,
        before any arm is commanded: a refused batch moves no arm."""
        for i in worlds:
            env = self.envs[i]
            if env._needs_reset:
                raise ResetNeeded(f"world {i} needs reset() (first use, or its simulation diverged); "
                                  "no world was stepped")
            try:
                env._check_action(actions[i])
            except InvalidAction as e:
                raise InvalidAction(f"world {i}: {e}; no world was stepped") from None

    # ------------------------------------------------------------------ the rest of the API
    def render(self) -> tuple[Any, ...] | None:
        if self.render_mode is None:
            return None
        return tuple(env.render() for env in self.envs)

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """``name`` of every world: called with the arguments when callable."""
        out = []
        for env in self.envs:
            attr = getattr(env, name)
            out.append(attr(*args, **kwargs) if callable(attr) else attr)
        return tuple(out)

    def get_attr(self, name: str) -> tuple[Any, ...]:
        return tuple(getattr(env, name) for env in self.envs)

    def set_attr(self, name: str, values: Any) -> None:
        values = list(values) if isinstance(values, (list, tuple)) else [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(f"set_attr: one value per world ({self.num_envs}), got {len(values)}")
        for env, v in zip(self.envs, values):
            setattr(env, name, v)

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()


def _copy_obs(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: v.copy() for k, v in obs.items()}


def make_grasp(num_envs: int = 1, **kwargs: Any) -> WAMVectorEnv:
    """``gym.make_vec("WAMGrasp-v0", num_envs=N, ...)``: N grasp worlds."""
    return WAMVectorEnv(WAMGraspEnv, num_envs, **kwargs)


def make_reach(num_envs: int = 1, **kwargs: Any) -> WAMVectorEnv:
    """``gym.make_vec("WAMReach-v0", num_envs=N, ...)``: N reach worlds."""
    return WAMVectorEnv(WAMReachEnv, num_envs, **kwargs)
