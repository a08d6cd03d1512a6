"""Success rate of a saved policy, or of the scripted grasp, on a WAM environment.

    .venv/bin/python scripts/evaluate.py --scripted --env WAMGrasp-v0 --objects box --episodes 100
    .venv/bin/python scripts/evaluate.py --model runs/WAMReach-v0-sac-her-0/model.zip --env WAMReach-v0

Episodes use seeds --seed, --seed+1, ...; an episode succeeds when
``info["is_success"]`` holds at its last step (the simulator's ground truth:
reach within 1 cm; grasp lifted 0.1 m above the table for 1 s); a grasp's
failure is told by the furthest it got (knocked off, dropped, held too
briefly, touched but not lifted, never touched: wam_env.grasp_outcome), per
object. Prints one line per episode with --verbose, a summary table, then,
last, one JSON line {"success_rate": x, "episodes": n, "outcomes": {...}, ...}.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import wam_env  # noqa: F401  (registers the environments)
from wam_env.cli import OneLineParser
from wam_env.cli_args import json_object, make_env, merge_objects, object_list, quick
from wam_env.envs.grasp import GraspTask
from wam_env.errors import EnvConfigError
from wam_env.grasp_outcome import GraspEpisodeTrace
from wam_env.policies import load_policy


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="WAMGrasp-v0", help="environment id (default: WAMGrasp-v0)")
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--scripted", action="store_true", help="the scripted grasp (wam_env.scripted)")
    src.add_argument("--model", help="a saved stable-baselines3 model (.zip) or behaviour-cloning policy (.pt, "
                                     "scripts/train_bc.py)")
    ap.add_argument("--algo", choices=["sac", "ppo"], default=None, help="model class (default: from the file)")
    ap.add_argument("--objects", type=object_list, default=None,
                    help="comma-separated object set for the grasp task (default: the environment's)")
    ap.add_argument("--arm", default=None, choices=["wam4", "wam7"], help="(default: the environment's, wam4)")
    ap.add_argument("--env-kwargs", type=json_object, default={}, help="JSON object of further gym.make kwargs "
                                                                       "(default: {})")
    ap.add_argument("--episodes", type=int, default=100, help="(default: 100)")
    ap.add_argument("--seed", type=int, default=0, help="first episode's seed (default: 0)")
    ap.add_argument("--verbose", action="store_true")
    args = quick(ap.parse_args(argv), episodes=3)

    kwargs = dict(args.env_kwargs)
    merge_objects(ap, kwargs, args.objects)
    if args.arm:
        kwargs["arm"] = args.arm
    if args.model is not None and not Path(args.model).is_file():
        ap.error(f"--model: no such file {args.model} (a stable-baselines3 .zip or a train_bc.py .pt)")
    env = make_env(ap, args.env, kwargs)
    if args.scripted and not isinstance(env.unwrapped, GraspTask):
        ap.error(f"--scripted is the scripted grasp: it runs on WAMGrasp-v0 (or WAMGraspReal-v0), not {args.env}")

    try:
        policy = load_policy("scripted" if args.scripted else args.model, env, algo=args.algo)
    except EnvConfigError as e:
        ap.error(f"--scripted: {e}" if args.scripted else f"--model: {e}")
    act, start_episode = policy.act, policy.start

    grasp = isinstance(env.unwrapped, GraspTask)
    results = []
    t0 = time.monotonic()
    for k in tqdm(range(args.episodes), desc="episodes", file=sys.stderr, mininterval=2.0):
        obs, info = env.reset(seed=args.seed + k)
        start_episode(info)
        trace = GraspEpisodeTrace()
        trace.observe(info)
        steps, ret = 0, 0.0
        while True:
            obs, r, term, trunc, info = env.step(act(obs, info))
            trace.observe(info)
            steps += 1
            ret += float(r)
            if term or trunc:
                break
        success = bool(info.get("is_success", False))
        rec = {"seed": args.seed + k, "success": success, "steps": steps, "return": ret,
               "object": info.get("object"), "diverged": bool(info.get("diverged", False)),
               "outcome": trace.outcome(info).value if grasp else ("success" if success else "fail")}
        if grasp:
            rec["closest_mm"] = round(1e3 * trace.closest_m, 1)
        results.append(rec)
        if args.verbose:
            print(json.dumps(rec))
    wall = time.monotonic() - t0
    env.close()

    ok = [r["success"] for r in results]
    by_obj: dict = {}
    for name in sorted({r["object"] for r in results if r["object"]}):
        sub = [r for r in results if r["object"] == name]
        by_obj[name] = {"success_rate": float(np.mean([r["success"] for r in sub])), "episodes": len(sub),
                        "outcomes": dict(Counter(r["outcome"] for r in sub))}
    outcomes = Counter(r["outcome"] for r in results)
    print(f"{'env':14s} {args.env}")
    print(f"{'policy':14s} {'scripted' if args.scripted else args.model}")
    print(f"{'episodes':14s} {len(results)}")
    print(f"{'success rate':14s} {np.mean(ok):.3f}")
    for name, v in by_obj.items():
        print(f"{'  ' + name:14s} {v['success_rate']:.3f} of {v['episodes']}")
    if grasp:   # how the failures ended, the furthest each got (wam_env.grasp_outcome)
        names = sorted(by_obj)
        print(f"{'outcome':22s}" + "".join(f"{n:>10s}" for n in names) + f"{'all':>8s}")
        for o in sorted(outcomes, key=lambda o: -outcomes[o]):
            print(f"  {o:20s}" + "".join(f"{by_obj[n]['outcomes'].get(o, 0):10d}" for n in names)
                  + f"{outcomes[o]:8d}")
    print(f"{'mean steps':14s} {np.mean([r['steps'] for r in results]):.1f}")
    print(f"{'diverged':14s} {sum(r['diverged'] for r in results)}")
    print(f"{'wall time':14s} {wall:.1f} s")
    summary = {"success_rate": float(np.mean(ok)), "episodes": len(results), "env": args.env,
               "policy": "scripted" if args.scripted else args.model, "env_kwargs": {k: v for k, v in kwargs.items()},
               "by_object": by_obj, "failed_seeds": [r["seed"] for r in results if not r["success"]],
               "mean_steps": float(np.mean([r["steps"] for r in results])), "wall_s": round(wall, 1),
               "outcomes": dict(outcomes)}
    print(json.dumps(summary, default=list))
    return 0


if __name__ == "__main__":
    sys.exit(main())
