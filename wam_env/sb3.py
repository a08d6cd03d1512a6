"""Stable-Baselines3 over the batched environment: :class:`BatchedVecEnv`, an
SB3 ``VecEnv`` whose worlds step together on C++ threads
(:class:`~wam_env.envs.vector.WAMVectorEnv`), for ``scripts/train.py
--num-envs N``. Needs the ``[rl]`` extra.

    venv = BatchedVecEnv.make("WAMGrasp-v0", num_envs=8, seed=0)
    model = SAC("MultiInputPolicy", venv, replay_buffer_class=HerReplayBuffer)

Its steps are ``DummyVecEnv``'s over N single environments with the same
seeds (SB3's semantics: a world that ends is reset in the same step; its
last observation is ``info["terminal_observation"]``, a time-limit end is
``info["TimeLimit.truncated"]``), value for value
(tests/env/test_env_batched.py).
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from .envs.vector import WAMVectorEnv


def light_info(info: dict) -> dict:
    """The scalar entries of a step's info (all the grasp's reward needs from
    it: ``tool_to_object``, ``object_fell``; and ``TimeLimit.truncated``),
    without the per-tick records and camera frames."""
    return {k: v for k, v in info.items() if isinstance(v, (bool, int, float, np.floating, np.integer, str))}


class LightInfoHerReplayBuffer(HerReplayBuffer):
    """SB3's ``HerReplayBuffer`` that, when it keeps the step infos
    (``copy_info_dict``, for a reward that reads them), keeps only their
    scalar entries (:func:`light_info`): a grasp step's info carries its
    ticks and camera frames (about 12 KB), which the buffer would hold for
    every transition and deep-copy at every sampled batch."""

    def add(self, obs, next_obs, action, reward, done, infos) -> None:  # noqa: D102 (HerReplayBuffer's)
        super().add(obs, next_obs, action, reward, done,
                    [light_info(i) for i in infos] if self.copy_info_dict else infos)


class BatchedVecEnv(VecEnv):
    """SB3's ``VecEnv`` over a :class:`WAMVectorEnv` (module docstring)."""

    def __init__(self, venv: WAMVectorEnv) -> None:
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self.render_mode = venv.render_mode
        self._actions: np.ndarray | None = None

    @classmethod
    def make(cls, env_id: str, num_envs: int, *, seed: int | None = None, env_kwargs: dict[str, Any] | None = None,
             threads: int | None = None) -> "BatchedVecEnv":
        """``num_envs`` worlds of a registered id (its ``max_episode_steps``
        included), seeded as ``make_vec_env`` seeds: world i with seed + i."""
        kwargs = dict(env_kwargs or {})
        if threads is not None:
            kwargs["threads"] = threads
        venv = cls(gym.make_vec(env_id.split(":")[-1], num_envs=num_envs, vectorization_mode="vector_entry_point",
                                **kwargs))
        if seed is not None:
            venv.seed(seed)
        return venv

    def reset(self) -> VecEnvObs:
        obs = []
        for i in range(self.num_envs):
            options = {"options": self._options[i]} if self._options[i] else {}
            o, self.reset_infos[i] = self.venv.reset_world(i, seed=self._seeds[i], **options)
            obs.append(o)
        self._reset_seeds()          # seeds and options are used once, as SB3's own vec envs use them
        self._reset_options()
        return self._stack(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait before step_async")
        results = self.venv.step_worlds(self._actions)
        self._actions = None
        obs, infos = [], []
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        for i, (o, reward, terminated, truncated, info) in enumerate(results):
            rewards[i], dones[i] = reward, terminated or truncated
            info["TimeLimit.truncated"] = truncated and not terminated
            if dones[i]:
                info["terminal_observation"] = o
                o, self.reset_infos[i] = self.venv.reset_world(i)
            obs.append(o)
            infos.append(info)
        return self._stack(obs), rewards, dones, infos

    def _stack(self, obs: Sequence[dict[str, np.ndarray]]) -> VecEnvObs:
        return {k: np.stack([o[k] for o in obs]).astype(space.dtype, copy=False)
                for k, space in self.observation_space.spaces.items()}

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        return list(self.venv.render() or [None] * self.num_envs)

    def _worlds(self, indices: VecEnvIndices) -> list[gym.Env]:
        return [self.venv.envs[i] for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [env.get_wrapper_attr(attr_name) for env in self._worlds(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for env in self._worlds(indices):
            env.set_wrapper_attr(attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        return [env.get_wrapper_attr(method_name)(*method_args, **method_kwargs) for env in self._worlds(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [isinstance(env, wrapper_class) for env in self._worlds(indices)]   # the worlds are bare
