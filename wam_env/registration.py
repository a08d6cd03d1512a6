"""Gymnasium registration of the environments (done on ``import wam_env``).

Entry points are strings, so registering imports neither MuJoCo nor the
compiled controller; ``gym.make`` does, in the process that makes the
environment (which is what ``AsyncVectorEnv`` and SB3's ``SubprocVecEnv``
need).

In a process that has not imported ``wam_env`` (SB3's ``SubprocVecEnv``
workers start fresh interpreters with forkserver/spawn), use Gymnasium's
module form of the id, ``gym.make("wam_env:WAMReach-v0")``: it imports
``wam_env`` first. ``gym.make_vec(..., vectorization_mode="async")`` needs no
prefix (its workers receive the registered entry point).

``gym.make_vec("WAMGrasp-v0", num_envs=N)`` (and WAMReach-v0) gives the
batched environment, :class:`wam_env.envs.vector.WAMVectorEnv`: N worlds in
one process, their physics on C++ threads (``vectorization_mode="sync"`` or
``"async"`` still give Gymnasium's own vector envs).
"""

from __future__ import annotations

import gymnasium as gym

ENVS = {
    # id: (entry point, vector entry point, max_episode_steps at the default 10 Hz)
    "WAMReach-v0": ("wam_env.envs.reach:WAMReachEnv", "wam_env.envs.vector:make_reach", 50),
    "WAMGrasp-v0": ("wam_env.envs.grasp:WAMGraspEnv", "wam_env.envs.vector:make_grasp", 100),
    # the grasp task over the real backend: the test bed / the emulated lab (wam_env.envs.real)
    "WAMGraspReal-v0": ("wam_env.envs.grasp:WAMGraspRealEnv", None, 100),
}


def register_envs() -> None:
    for env_id, (entry, vector_entry, steps) in ENVS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry, vector_entry_point=vector_entry, max_episode_steps=steps)
