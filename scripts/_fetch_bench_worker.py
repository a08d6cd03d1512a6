"""Fetch side of scripts/bench_env.py, run with the Fetch virtual environment's
Python (Gymnasium-Robotics 1.4.2 needs mujoco < 3.12; ours is 4.0.1).

    .venv-fetch/bin/python scripts/_fetch_bench_worker.py --seconds 5 --repeats 3

Prints one JSON object: per environment id, the median over repeats of env
steps per second, simulated seconds per wall second, and the share of
``env.step`` wall time spent inside MuJoCo's stepping: MuJoCo's profiler
(``data.timer[mjTIMER_STEP]``, as for ours), and timed around the
``mj_step(nstep=n_substeps)`` call (``physics_share_around_call``) as a check.

With ``--async-envs N`` (scripts/bench_vector.py) it measures instead
Gymnasium's ``AsyncVectorEnv`` of N FetchPickAndPlace-v4 (a subprocess
each, NEXT_STEP autoreset) under random actions: simulated seconds per wall
second over the whole loop, resets included, counting only worlds that
stepped.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np


def measure(env_id: str, seconds: float, seed: int) -> dict:
    env = gym.make(env_id)
    u = env.unwrapped
    inside = [0.0]
    orig = u._mujoco_step

    def timed(*a, **k):
        t = time.perf_counter()
        r = orig(*a, **k)
        inside[0] += time.perf_counter() - t
        return r

    u._mujoco_step = timed
    env.action_space.seed(seed)
    env.reset(seed=seed)
    for _ in range(50):  # warm up
        env.step(env.action_space.sample())
    inside[0] = 0.0
    timer = u.data.timer[int(mujoco.mjtTimer.mjTIMER_STEP)]
    physics, n_phys = 0.0, 0
    actions = [env.action_space.sample() for _ in range(20000)]
    steps, step_time = 0, 0.0
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        d0, n0 = timer.duration, timer.number
        t = time.perf_counter()
        _, _, term, trunc, _ = env.step(actions[steps % len(actions)])
        step_time += time.perf_counter() - t
        physics += timer.duration - d0
        n_phys += timer.number - n0
        steps += 1
        if term or trunc:
            inside_before = inside[0]
            env.reset()
            inside[0] = inside_before  # a reset is not a step
    env.close()
    return {"steps_per_s": steps / step_time, "sim_s_per_wall_s": steps * u.dt / step_time,
            "physics_share": physics / step_time, "physics_share_around_call": inside[0] / step_time,
            "mj_step_us": physics / max(n_phys, 1) * 1e6, "dt": u.dt, "n_substeps": u.n_substeps,
            "timestep": float(u.model.opt.timestep)}


def measure_async(n: int, seconds: float, seed: int) -> dict:
    venv = gym.vector.AsyncVectorEnv([lambda: gym.make("FetchPickAndPlace-v4")] * n)
    dt = venv.get_attr("dt")[0]
    venv.action_space.seed(seed)
    venv.reset(seed=seed)
    for _ in range(20):  # warm up
        venv.step(venv.action_space.sample())
    ended = np.zeros(n, bool)
    worlds, steps = 0, 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        worlds += int(n - ended.sum())       # a world that ended last step resets in this one (NEXT_STEP)
        _, _, term, trunc, _ = venv.step(venv.action_space.sample())
        ended = term | trunc
        steps += 1
    wall = time.perf_counter() - t0
    venv.close()
    return {"sim_s_per_wall_s": worlds * dt / wall, "steps_per_s": steps / wall, "dt": dt, "envs": n}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0, help="seed of the first repeat")
    ap.add_argument("--async-envs", type=int, default=0,
                    help="measure AsyncVectorEnv of this many FetchPickAndPlace-v4 instead (default: 0, off)")
    args = ap.parse_args()
    gym.register_envs(gymnasium_robotics)
    if args.async_envs:
        runs = [measure_async(args.async_envs, args.seconds, seed=args.seed + r) for r in range(args.repeats)]
        print(json.dumps({"versions": {"gymnasium_robotics": gymnasium_robotics.__version__,
                                       "mujoco": mujoco.__version__},
                          **{k: float(np.median([r[k] for r in runs])) for k in runs[0]}}))
        return
    out = {"versions": {"gymnasium_robotics": gymnasium_robotics.__version__, "mujoco": mujoco.__version__,
                        "numpy": np.__version__}}
    for env_id in ("FetchPickAndPlace-v4", "FetchReach-v4"):
        runs = [measure(env_id, args.seconds, seed=args.seed + r) for r in range(args.repeats)]
        out[env_id] = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
