"""Collection speed of the batched environment (issue 17), side by side in one run.

    .venv/bin/python scripts/bench_vector.py [--seconds 4] [--repeats 3] [--env WAMGrasp-v0]

Under uniformly random actions, simulated seconds per wall second of:

* one environment (``gym.make``);
* our batched environment (``gym.make_vec``: :class:`WAMVectorEnv`) with
  N = 1, 2, 4, 8 worlds, their physics on min(N, cores) C++ threads;
* SB3's ``SubprocVecEnv`` with 2 workers of our environment;
* Gymnasium's ``AsyncVectorEnv`` of 2 FetchPickAndPlace-v4 (Gymnasium-
  Robotics in its own venv, ``.venv-fetch``, as scripts/bench_env.py runs
  Fetch; ``--setup-fetch`` creates it).

Each figure is the simulated time of the worlds that stepped over the whole
loop's wall time, resets included (with NEXT_STEP autoreset a world that
ended resets in the next step instead). Within each repeat the
configurations take turns of one second, round robin, so that all see the
same machine load; Fetch (a subprocess) runs its --seconds after each
round. The median of --repeats is reported. ``batched_identical``: the batched environment and
N single ones (SyncVectorEnv) agree value for value over 60 steps of 2
worlds with resets. ``machine_physics_speedup_2_threads``: two worlds'
physics alone (no Python) on two threads against one thread, the most any
batching can give on this machine (2.0 on two free cores; a shared host's
two vCPUs give less).

Goals on 2 cores: batched N=2 ≥ 1.8 × single; batched N=8 ≥ 1.6 ×
SubprocVecEnv(2); batched ≥ 2 × Fetch's AsyncVectorEnv(2). Last line: one
JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np

import wam_env  # noqa: F401
from wam_env.cli import OneLineParser

ROOT = Path(__file__).resolve().parent.parent
FETCH_VENV = ROOT / ".venv-fetch"
FETCH_REQS = ["gymnasium-robotics==1.4.2", "mujoco==3.9.0"]
BATCH_SIZES = (1, 2, 4, 8)


def collect(run, seconds: float, rng: np.random.Generator) -> tuple[float, float]:
    """Step ``run`` for ``seconds``: (simulated seconds of the worlds that
    stepped, wall seconds). One call steps ``run.n`` worlds; with NEXT_STEP
    autoreset a world that ended last call resets in this one instead."""
    worlds = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        worlds += int(run.n - run.ended.sum())
        run.ended = run.step(rng.uniform(-1, 1, run.shape))
    return worlds * run.dt, time.perf_counter() - t0


class Single:
    def __init__(self, env_id: str):
        self.env = gym.make(env_id)
        self.env.reset(seed=0)
        self.n, self.dt, self.shape = 1, self.env.unwrapped.cfg.dt, self.env.action_space.shape
        self.ended = np.zeros(1, bool)

    def step(self, a):
        _, _, te, tr, _ = self.env.step(a)
        if te or tr:
            self.env.reset()
        return np.zeros(1, bool)       # the reset is done here: the next step steps


class Batched:
    def __init__(self, env_id: str, n: int):
        self.env = gym.make_vec(env_id, num_envs=n)
        self.env.reset(seed=0)
        self.n, self.dt, self.shape = n, self.env.envs[0].cfg.dt, self.env.action_space.shape
        self.ended = np.zeros(n, bool)

    def step(self, a):
        _, _, te, tr, _ = self.env.step(a)
        return te | tr


class Subproc:
    def __init__(self, env_id: str, n: int):
        from stable_baselines3.common.env_util import make_vec_env
        from stable_baselines3.common.vec_env import SubprocVecEnv
        self.env = make_vec_env(f"wam_env:{env_id}", n_envs=n, seed=0, vec_env_cls=SubprocVecEnv)
        self.env.reset()
        self.n, self.dt = n, self.env.get_attr("cfg")[0].dt
        self.shape = (n, *self.env.action_space.shape)
        self.ended = np.zeros(n, bool)

    def step(self, a):
        self.env.step(a.astype(np.float32))
        return np.zeros(self.n, bool)  # SB3 resets in the same step


def measure_fetch(seconds: float, seed: int) -> dict | None:
    py = FETCH_VENV / "bin" / "python"
    if not py.exists():
        print(f"(no {FETCH_VENV.name}: run with --setup-fetch to create it; Fetch skipped)", file=sys.stderr)
        return None
    out = subprocess.run([str(py), str(ROOT / "scripts" / "_fetch_bench_worker.py"), "--async-envs", "2",
                          "--seconds", str(seconds), "--repeats", "1", "--seed", str(seed)],
                         capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        print(out.stderr[-2000:], file=sys.stderr)
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def physics_ceiling(env_id: str, steps: int = 150) -> float:
    """What two cores give the physics alone here: two worlds' run_frames
    (random actions, commanded outside the timing) on two threads against
    one after the other; 2.0 on two free cores. A shared host's cores give
    less, and no batching can beat it."""
    import wamctl.sim
    envs = [gym.make(env_id).unwrapped for _ in range(2)]
    for k, e in enumerate(envs):
        e.reset(seed=k)
    rng = np.random.default_rng(5)
    pools = {"serial": wamctl.sim.StepPool(0), "parallel": wamctl.sim.StepPool(2)}
    spent = {k: 0.0 for k in pools}
    for t in range(steps):
        for name, pool in pools.items():          # alternating, so both see the same load
            pending = [e._begin_step(rng.uniform(-1, 1, e.action_space.shape)) for e in envs]
            t0 = time.perf_counter()
            runs = [pool.start(e.controller, e.arm.plant, p.ticks_per_frame, p.frames, p.frame_dt, e.hand_servo,
                               p.object_qpos) for e, p in zip(envs, pending)]
            results = [r.result() for r in runs]
            spent[name] += time.perf_counter() - t0
            for e, p, r in zip(envs, pending, results):
                _, _, terminated, truncated, _ = e._end_step(p, r)
                if terminated or truncated or t % 100 == 99:
                    e.reset()
    for e in envs:
        e.close()
    return spent["serial"] / spent["parallel"]


def identical(env_id: str) -> bool:
    """The batched environment against SyncVectorEnv over single ones: 60
    random steps of 2 worlds, episodes of 20 steps."""
    batched = gym.make_vec(env_id, num_envs=2, max_episode_steps=20)
    sync = gym.make_vec(env_id, num_envs=2, vectorization_mode="sync", max_episode_steps=20)
    rng = np.random.default_rng(7)
    same = all(np.array_equal(a, b) for a, b in zip(batched.reset(seed=3)[0].values(), sync.reset(seed=3)[0].values()))
    for _ in range(60):
        act = rng.uniform(-1, 1, batched.action_space.shape)
        (oa, ra, ta, ua, _), (ob, rb, tb, ub, _) = batched.step(act), sync.step(act)
        same &= all(np.array_equal(oa[k], ob[k]) for k in ob) and np.array_equal(ra, rb) \
            and np.array_equal(ta, tb) and np.array_equal(ua, ub)
    batched.close()
    sync.close()
    return bool(same)


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=4.0, help="wall seconds per measurement (default: 4)")
    ap.add_argument("--repeats", type=int, default=3, help="(default: 3)")
    ap.add_argument("--env", default="WAMGrasp-v0", choices=["WAMGrasp-v0", "WAMReach-v0"],
                    help="(default: WAMGrasp-v0)")
    ap.add_argument("--setup-fetch", action="store_true", help=f"create {FETCH_VENV.name} ({', '.join(FETCH_REQS)})")
    ap.add_argument("--no-fetch", action="store_true", help="leave Fetch out")
    args = ap.parse_args(argv)
    if args.setup_fetch:
        if not (FETCH_VENV / "bin" / "python").exists():
            subprocess.run([sys.executable, "-m", "venv", str(FETCH_VENV)], check=True)
        subprocess.run([str(FETCH_VENV / "bin" / "python"), "-m", "pip", "install", "-q",
                        "--disable-pip-version-check", *FETCH_REQS], check=True)
    warnings.simplefilter("ignore", RuntimeWarning)           # random actions diverge a world now and then

    print(f"{args.env}, {os.cpu_count()} cores, {args.repeats} × {args.seconds:g} s each, interleaved", flush=True)
    same = identical(args.env)
    ceiling = physics_ceiling(args.env)
    runners: dict[str, object] = {"single": Single(args.env)}
    runners.update({f"batched{n}": Batched(args.env, n) for n in BATCH_SIZES})
    runners["subproc2"] = Subproc(args.env, 2)
    figures: dict[str, list[float]] = {k: [] for k in [*runners, "fetch_async2"]}
    rng = np.random.default_rng(0)
    chunks = max(1, int(round(args.seconds)))      # 1 s turns, round robin: load changes reach every figure alike
    for r in range(args.repeats):
        sim = {k: 0.0 for k in runners}
        wall = {k: 0.0 for k in runners}
        for _ in range(chunks):
            for name, run in runners.items():
                s_, w_ = collect(run, args.seconds / chunks, rng)
                sim[name] += s_
                wall[name] += w_
        for name in runners:
            figures[name].append(sim[name] / wall[name])
        if not args.no_fetch:
            f = measure_fetch(args.seconds, seed=r)
            if f is not None:
                figures["fetch_async2"].append(f["sim_s_per_wall_s"])
        print(f"  repeat {r + 1}/{args.repeats}: " + ", ".join(f"{k} {v[-1]:.1f}" for k, v in figures.items() if v),
              flush=True)
    for run in runners.values():
        run.env.close()
    med = {k: float(np.median(v)) if v else None for k, v in figures.items()}

    labels = {"single": "one environment (gym.make)", **{f"batched{n}": f"batched, N = {n}" for n in BATCH_SIZES},
              "subproc2": "SB3 SubprocVecEnv, 2 workers", "fetch_async2": "Fetch AsyncVectorEnv, 2 workers"}
    print(f"\n{'configuration':34s} {'sim s/wall s':>13s} {'× single':>9s}")
    for k, label in labels.items():
        if med[k] is not None:
            print(f"{label:34s} {med[k]:13.1f} {med[k] / med['single']:9.2f}")
    best = max(med[f"batched{n}"] for n in BATCH_SIZES)
    goals = [("batched N=2 ≥ 1.8 × single", med["batched2"] / med["single"], 1.8),
             ("batched N=8 ≥ 1.6 × SubprocVecEnv(2)", med["batched8"] / med["subproc2"], 1.6)]
    if med["fetch_async2"]:
        goals.append(("batched (best N) ≥ 2 × Fetch AsyncVectorEnv(2)", best / med["fetch_async2"], 2.0))
    print()
    for text, ratio, goal in goals:
        print(f"{text:48s} {ratio:5.2f}  {'met' if ratio >= goal else 'not met'}")
    print(f"batched and single environments identical step by step: {same}")
    print(f"this machine's two cores on the physics alone (two worlds on two threads against one): {ceiling:.2f}x "
          f"(2.00 on two free cores); batched N=2 reaches {med['batched2'] / med['single'] / ceiling:.0%} of it")

    r3 = lambda x: None if x is None else round(x, 2)  # noqa: E731
    print(json.dumps({"env": args.env, "single_sim_s_per_wall_s": r3(med["single"]),
                      "batched_sim_s_per_wall_s": {str(n): r3(med[f"batched{n}"]) for n in BATCH_SIZES},
                      "subproc2_sim_s_per_wall_s": r3(med["subproc2"]),
                      "fetch_async2_sim_s_per_wall_s": r3(med["fetch_async2"]),
                      "batched_identical": same, "machine_physics_speedup_2_threads": round(ceiling, 2),
                      "cores": os.cpu_count()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
