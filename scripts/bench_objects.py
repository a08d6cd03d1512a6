#!/usr/bin/env python
"""The scripted grasp on every object of the library (issue 18, item 3):
success over fresh seeds per object, with its 95 % Wilson interval, the mean
episode length, and the wall time per episode; then the library's figures.

Each object alone in `WAMGrasp-v0` (its mass and friction drawn per episode
from its ranges, placed at random on the table), `ScriptedGrasp` with its
default parameters: one top-down strategy per shape family, nothing tuned per
object. Success is the env's (lifted 0.1 m and held).

Run: .venv/bin/python scripts/bench_objects.py [--seeds 20] [--objects a,b]   (last line: one JSON object)
"""

from __future__ import annotations

import json
import time

import gymnasium as gym

import wam_env  # noqa: F401  (registers the environments)
from wam_description.objects import OBJECTS
from wam_env.cli import OneLineParser
from wam_env.cli_args import object_list
from wam_env.scripted import ScriptedGrasp
from wam_gad.statistics import wilson_interval


def run(name: str, seeds: int) -> dict:
    env = gym.make("WAMGrasp-v0", objects=(name,))
    policy = ScriptedGrasp(env)
    ok, steps, t0 = 0, 0, time.perf_counter()
    for seed in range(seeds):
        obs, info = env.reset(seed=seed)
        policy.reset(info)
        while True:                        # run_episode's loop, counting the steps
            obs, _, term, trunc, info = env.step(policy(obs, info))
            steps += 1
            if term or trunc:
                break
        ok += bool(info.get("is_success"))
    env.close()
    return {"successes": ok, "episodes": seeds, "mean_steps": steps / seeds,
            "wall_s_per_episode": (time.perf_counter() - t0) / seeds}


def main() -> None:
    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=20, help="fresh episodes per object (seeds 0..N-1)")
    ap.add_argument("--objects", type=object_list, default=tuple(OBJECTS),
                    help="comma-separated objects (default: the whole library)")
    args = ap.parse_args()
    if args.seeds < 1:
        ap.error(f"--seeds must be at least 1, got {args.seeds}")
    print(f"scripted grasp, {args.seeds} seeds per object, {len(args.objects)} objects")
    print(f"{'object':14s} {'family':6s} {'success':>8s} {'95 % CI':>13s} {'steps':>6s} {'s/episode':>9s}")
    rows = {}
    for i, name in enumerate(args.objects, 1):
        r = rows[name] = run(name, args.seeds)
        lo, hi = wilson_interval(r["successes"], r["episodes"])
        print(f"{name:14s} {OBJECTS[name].family:6s} {r['successes']:3d}/{r['episodes']:<4d} "
              f"[{lo:5.2f}, {hi:5.2f}] {r['mean_steps']:6.1f} {r['wall_s_per_episode']:9.2f}   ({i}/{len(args.objects)})",
              flush=True)
    rate = {n: r["successes"] / r["episodes"] for n, r in rows.items()}
    total = sum(r["successes"] for r in rows.values()) / sum(r["episodes"] for r in rows.values())
    at90 = sorted(n for n, x in rate.items() if x >= 0.9)
    print(f"\n{len(at90)} of {len(rows)} objects at 90 % or more; all episodes {100 * total:.1f} %; failing most: "
          + ", ".join(f"{n} {100 * x:.0f} %" for n, x in sorted(rate.items(), key=lambda kv: kv[1])[:5]))
    print(json.dumps({"objects": len(OBJECTS), "seeds": args.seeds, "scripted_success": rate,
                      "scripted_success_all": round(total, 4), "objects_at_90pct": len(at90)}))


if __name__ == "__main__":
    main()
