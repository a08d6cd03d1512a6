"""Environment speed, ours beside Gymnasium-Robotics' Fetch, in one run.

    .venv/bin/python scripts/bench_env.py [--seconds 5] [--repeats 3]

For WAMGrasp-v0 and WAMReach-v0 at their default settings (500 Hz
controller, 1 kHz physics, 10 Hz steps, motion capture at 100 Hz) and for
FetchPickAndPlace-v4 and FetchReach-v4 (25 Hz steps of 20 × 2 ms physics, a
mocap-welded gripper, no controller), under uniformly random actions:

* env steps per second and simulated seconds per wall second (only the time
  inside ``env.step``; resets excluded);
* the share of that time spent inside MuJoCo's own stepping. Fetch: timed
  around its ``mj_step(nstep=20)`` call. Ours: a step's ticks run in C++
  (controller and physics interleaved), so the physics cannot be timed from
  Python inside the step; instead every control segment is replayed open-loop
  with ``mujoco.rollout`` from the same state, warm start and the very
  torques and hand set points the plant applied, and that pure ``mj_step``
  time is divided by the step time. The replay's final states are compared
  with the originals (they match to round-off, so the replay is the same
  physics).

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
import mujoco.rollout
import numpy as np

import wamctl
import wam_env  # noqa: F401
import wam_env.envs.base as env_base

ROOT = Path(__file__).resolve().parent.parent
FETCH_VENV = ROOT / ".venv-fetch"
FETCH_REQS = ["gymnasium-robotics==1.4.2", "mujoco==3.9.0"]
STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


class SegmentRecorder:
    """Wraps ``wamctl.run`` inside the environment module: times it and keeps,
    per call, the start state, warm start, hand set points and the applied
    torques, for the open-loop replay."""

    def __init__(self, env):
        self.u = env.unwrapped
        self.segments: list[tuple] = []
        self.run_time = 0.0
        self.orig = wamctl.run

    def __enter__(self):
        m, d = self.u.model, self.u.data

        def run(ctl, plant, ticks):
            state = np.empty(mujoco.mj_stateSize(m, STATE))
            mujoco.mj_getState(m, d, state, STATE)
            warm = d.qacc_warmstart.copy()
            ctrl = d.ctrl.copy()
            t = time.perf_counter()
            log = self.orig(ctl, plant, ticks)
            self.run_time += time.perf_counter() - t
            end = np.empty_like(state)
            mujoco.mj_getState(m, d, end, STATE)
            self.segments.append((state, warm, ctrl, log["tau"].copy(), end))
            return log

        env_base.wamctl.run = run
        return self

    def __exit__(self, *exc):
        env_base.wamctl.run = self.orig

    def replay(self) -> tuple[float, float, int]:
        """(seconds of pure MuJoCo stepping, max |state difference|, physics
        steps). Segments of equal length go through one ``rollout`` call (a
        batch, one thread), so its Python overhead is spread thin."""
        u = self.u
        m = u.model
        sub = u.cfg.substeps
        n = u.n
        d = mujoco.MjData(m)
        groups: dict[int, list] = {}
        for seg in self.segments:
            if len(seg[3]):
                groups.setdefault(len(seg[3]), []).append(seg)
        total, worst, steps = 0.0, 0.0, 0
        for ticks, segs in groups.items():
            state = np.array([s[0] for s in segs])
            warm = np.array([s[1] for s in segs])
            control = np.repeat(np.array([s[2] for s in segs])[:, None], ticks * sub, axis=1)
            control[:, :, :n] = np.repeat(np.array([s[3] for s in segs]), sub, axis=1)
            end = np.array([s[4] for s in segs])
            mujoco.rollout.rollout(m, d, state[:1], control[:1], initial_warmstart=warm[:1])  # warm-up
            t = time.perf_counter()
            out, _ = mujoco.rollout.rollout(m, d, state, control, initial_warmstart=warm)
            total += time.perf_counter() - t
            worst = max(worst, float(np.abs(out[:, -1] - end).max()))
            steps += len(segs) * ticks * sub
        return total, worst, steps


def measure_ours(env_id: str, seconds: float, seed: int, kwargs: dict | None = None) -> dict:
    env = gym.make(env_id, **(kwargs or {}))
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    for _ in range(30):  # warm up
        _, _, te, tr, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        if te or tr:
            env.reset()
    steps, step_time, diverged = 0, 0.0, 0
    physics, worst, nphys = 0.0, 0.0, 0
    dt = env.unwrapped.cfg.dt
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with SegmentRecorder(env) as rec:
            t_end = time.perf_counter() + seconds
            while time.perf_counter() < t_end:
                a = rng.uniform(-1, 1, env.action_space.shape)
                t = time.perf_counter()
                _, _, te, tr, info = env.step(a)
                step_time += time.perf_counter() - t
                steps += 1
                diverged += bool(info["diverged"])
                if te or tr:
                    # replay before the reset: the next episode re-draws the
                    # object's mass and friction in the model
                    physics_e, worst_e, nphys_e = rec.replay()
                    physics, worst, nphys = physics + physics_e, max(worst, worst_e), nphys + nphys_e
                    rec.segments.clear()
                    env.reset()
    physics_e, worst_e, nphys_e = rec.replay()
    physics, worst, nphys = physics + physics_e, max(worst, worst_e), nphys + nphys_e
    env.close()
    return {"steps_per_s": steps / step_time, "sim_s_per_wall_s": steps * dt / step_time,
            "physics_share": physics / step_time, "controller_plus_physics_share": rec.run_time / step_time,
            "replay_max_state_diff": worst, "mj_step_us": physics / max(nphys, 1) * 1e6, "diverged": diverged,
            "steps": steps}


def setup_fetch() -> None:
    if not (FETCH_VENV / "bin" / "python").exists():
        subprocess.run([sys.executable, "-m", "venv", str(FETCH_VENV)], check=True)
    subprocess.run([str(FETCH_VENV / "bin" / "python"), "-m", "pip", "install", "-q", "--disable-pip-version-check",
                    *FETCH_REQS], check=True)


def measure_fetch(seconds: float, repeats: int) -> dict | None:
    py = FETCH_VENV / "bin" / "python"
    if not py.exists():
        print(f"(no {FETCH_VENV.name}: run with --setup-fetch to create it; Fetch figures skipped)", file=sys.stderr)
        return None
    out = subprocess.run([str(py), str(ROOT / "scripts" / "_fetch_bench_worker.py"), "--seconds", str(seconds),
                          "--repeats", str(repeats)], capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        print(out.stderr, file=sys.stderr)
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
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

    ours = {}
    for env_id in ("WAMGrasp-v0", "WAMReach-v0"):
        runs = [measure_ours(env_id, args.seconds, seed=r, kwargs=ours_kwargs) for r in range(args.repeats)]
        ours[env_id] = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
        ours[env_id]["diverged"] = int(sum(r["diverged"] for r in runs))
    fetch = None if args.no_fetch else measure_fetch(args.seconds, args.repeats)

    rows = [("WAMGrasp-v0 (ours)", ours["WAMGrasp-v0"]), ("WAMReach-v0 (ours)", ours["WAMReach-v0"])]
    if fetch:
        rows += [(f"{k} (Fetch)", fetch[k]) for k in ("FetchPickAndPlace-v4", "FetchReach-v4")]
    if ours_kwargs:
        print(f"ours with {ours_kwargs}")
    print(f"{'environment':28s} {'steps/s':>9s} {'sim s/wall s':>13s} {'in mj_step':>11s}")
    for name, r in rows:
        print(f"{name:28s} {r['steps_per_s']:9.0f} {r['sim_s_per_wall_s']:13.1f} {100 * r['physics_share']:10.1f}%")
    g = ours["WAMGrasp-v0"]
    print(f"\nours: controller + physics in C++ = {100 * g['controller_plus_physics_share']:.1f}% of a grasp step; "
          f"mj_step {g['mj_step_us']:.1f} µs; replay matches the run to {g['replay_max_state_diff']:.1e}; "
          f"{g['diverged']} diverged steps under random actions")
    if fetch:
        print(f"Fetch: {FETCH_VENV.name} (gymnasium-robotics {fetch['versions']['gymnasium_robotics']}, mujoco "
              f"{fetch['versions']['mujoco']}) in a subprocess; time inside mj_step timed around the call")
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
