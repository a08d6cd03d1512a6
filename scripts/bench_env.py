"""Environment speed, ours beside Gymnasium-Robotics' Fetch, in one run.

    .venv/bin/python scripts/bench_env.py [--seconds 5] [--repeats 3]

For WAMGrasp-v0 and WAMReach-v0 at their default settings (500 Hz
controller, 1 kHz physics, 10 Hz steps, motion capture at 100 Hz) and for
FetchPickAndPlace-v4 and FetchReach-v4 (25 Hz steps of 20 × 2 ms physics, a
mocap-welded gripper, no controller), under uniformly random actions:

* env steps per second and simulated seconds per wall second (only the time
  inside ``env.step``; resets excluded);
* the share of that time spent inside MuJoCo's own stepping, as MuJoCo's
  profiler measures it (``data.timer[mjTIMER_STEP]``, the time inside every
  ``mj_step``), for both: ours call ``mj_step`` from C++ in the middle of the
  controller's ticks (``wamctl.sim.run_frames``), where Python cannot time it,
  and the same timer serves Fetch (whose figure timed around its
  ``mj_step(nstep=20)`` call is printed beside it as a check).

Ours and Fetch alternate, repeat by repeat, so that both see the same
machine load (this machine is shared; compare the ratios).

Fetch runs in its own virtual environment (``.venv-fetch``: Gymnasium-Robotics
1.4.2 with mujoco 3.9.0, which it needs; ours is 4.0.1) through
scripts/_fetch_bench_worker.py; ``--setup-fetch`` creates that venv with pip.
The median of --repeats runs is reported (the machine's speed varies by about
±20 % between runs). Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np

import wam_env  # noqa: F401
from wam_env.cli import OneLineParser

ROOT = Path(__file__).resolve().parent.parent
FETCH_VENV = ROOT / ".venv-fetch"
FETCH_REQS = ["gymnasium-robotics==1.4.2", "mujoco==3.9.0"]
STEP_TIMER = int(mujoco.mjtTimer.mjTIMER_STEP)


def measure_ours(env_id: str, seconds: float, seed: int, kwargs: dict | None = None) -> dict:
    env = gym.make(env_id, **(kwargs or {}))
    u = env.unwrapped
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    for _ in range(30):  # warm up
        _, _, te, tr, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        if te or tr:
            env.reset()
    steps, step_time, physics, n_phys, diverged = 0, 0.0, 0.0, 0, 0
    dt = u.cfg.dt
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        t_end = time.perf_counter() + seconds
        while time.perf_counter() < t_end:
            a = rng.uniform(-1, 1, env.action_space.shape)
            timer = u.data.timer[STEP_TIMER]
            inside, n0 = timer.duration, timer.number
            t = time.perf_counter()
            _, _, te, tr, info = env.step(a)
            step_time += time.perf_counter() - t
            physics += timer.duration - inside
            n_phys += timer.number - n0
            steps += 1
            diverged += bool(info["diverged"])
            if te or tr:
                env.reset()
    env.close()
    return {"steps_per_s": steps / step_time, "sim_s_per_wall_s": steps * dt / step_time,
            "physics_share": physics / step_time, "mj_step_us": physics / max(n_phys, 1) * 1e6,
            "diverged": diverged, "steps": steps}


def setup_fetch() -> None:
    if not (FETCH_VENV / "bin" / "python").exists():
        subprocess.run([sys.executable, "-m", "venv", str(FETCH_VENV)], check=True)
    subprocess.run([str(FETCH_VENV / "bin" / "python"), "-m", "pip", "install", "-q", "--disable-pip-version-check",
                    *FETCH_REQS], check=True)


def measure_fetch(seconds: float, seed: int) -> dict | None:
    py = FETCH_VENV / "bin" / "python"
    if not py.exists():
        print(f"(no {FETCH_VENV.name}: run with --setup-fetch to create it; Fetch figures skipped)", file=sys.stderr)
        return None
    out = subprocess.run([str(py), str(ROOT / "scripts" / "_fetch_bench_worker.py"), "--seconds", str(seconds),
                          "--repeats", "1", "--seed", str(seed)], capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        print(out.stderr, file=sys.stderr)
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=5.0, help="wall seconds of stepping per measurement")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--setup-fetch", action="store_true", help=f"create {FETCH_VENV.name} ({', '.join(FETCH_REQS)})")
    ap.add_argument("--ours-kwargs", default="{}",
                    help='JSON gym.make kwargs for our environments (default: their defaults), e.g. \'{"physics_hz": 2000}\'')
    ap.add_argument("--no-fetch", action="store_true", help="measure ours only")
    args = ap.parse_args(argv)
    ours_kwargs = json.loads(args.ours_kwargs)
    if args.setup_fetch:
        setup_fetch()

    runs: dict[str, list[dict]] = {"WAMGrasp-v0": [], "WAMReach-v0": []}
    fetch_runs: list[dict] = []
    for r in range(args.repeats):       # interleaved: every repeat measures all four under the same load
        for env_id in runs:
            runs[env_id].append(measure_ours(env_id, args.seconds, seed=r, kwargs=ours_kwargs))
        if not args.no_fetch:
            f = measure_fetch(args.seconds, seed=r)
            if f is not None:
                fetch_runs.append(f)
    ours = {}
    for env_id, rs in runs.items():
        ours[env_id] = {k: float(np.median([x[k] for x in rs])) for k in rs[0]}
        ours[env_id]["diverged"] = int(sum(x["diverged"] for x in rs))
    fetch = None
    if fetch_runs:
        fetch = {"versions": fetch_runs[0]["versions"]}
        for k in ("FetchPickAndPlace-v4", "FetchReach-v4"):
            fetch[k] = {m: float(np.median([x[k][m] for x in fetch_runs])) for m in fetch_runs[0][k]}

    rows = [("WAMGrasp-v0 (ours)", ours["WAMGrasp-v0"]), ("WAMReach-v0 (ours)", ours["WAMReach-v0"])]
    if fetch:
        rows += [(f"{k} (Fetch)", fetch[k]) for k in ("FetchPickAndPlace-v4", "FetchReach-v4")]
    if ours_kwargs:
        print(f"ours with {ours_kwargs}")
    print(f"{'environment':28s} {'steps/s':>9s} {'sim s/wall s':>13s} {'in mj_step':>11s}")
    for name, r in rows:
        print(f"{name:28s} {r['steps_per_s']:9.0f} {r['sim_s_per_wall_s']:13.1f} {100 * r['physics_share']:10.1f}%")
    g = ours["WAMGrasp-v0"]
    print(f"\nours: mj_step {g['mj_step_us']:.1f} µs (grasp scene); {g['diverged']} diverged steps under random actions")
    if fetch:
        pp = fetch["FetchPickAndPlace-v4"]
        print(f"Fetch: {FETCH_VENV.name} (gymnasium-robotics {fetch['versions']['gymnasium_robotics']}, mujoco "
              f"{fetch['versions']['mujoco']}) in a subprocess; mj_step {pp['mj_step_us']:.1f} µs; its share timed "
              f"around the mj_step call: {100 * pp['physics_share_around_call']:.1f}%")
    else:
        print("Fetch: not measured (see above)")

    def pair(key: str, ours_id: str) -> dict:
        d = {"ours": round(ours[ours_id][key], 3)}
        if fetch:
            d["fetch_pick_and_place"] = round(fetch["FetchPickAndPlace-v4"][key], 3)
            d["fetch_reach"] = round(fetch["FetchReach-v4"][key], 3)
        d["ours_reach"] = round(ours["WAMReach-v0"][key], 3)
        return d

    print(json.dumps({"physics_share": pair("physics_share", "WAMGrasp-v0"),
                      "sim_s_per_wall_s": pair("sim_s_per_wall_s", "WAMGrasp-v0"),
                      "steps_per_s": pair("steps_per_s", "WAMGrasp-v0"),
                      "fetch_runner": f"{FETCH_VENV.name} subprocess, mujoco==3.9.0" if fetch else None,
                      "ours_kwargs": ours_kwargs}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
