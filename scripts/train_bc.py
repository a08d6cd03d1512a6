#!/usr/bin/env python
"""Behaviour cloning from the grasp database (issue 14, item 5).

1. Records ``--demos`` scripted grasps (wam_env.scripted) into a grasp
   database (``--db``; default: a new SQLite file in the run directory),
   seeds 100000 + k so they never overlap evaluation seeds;
2. exports the successful ones at the policy level (a LeRobot v3 dataset,
   one frame per env step, without images);
3. trains a small MLP on the dataset's state features, normalised by the
   dataset's own statistics (wam_env.bc), and saves ``model.pt``.

Evaluate it on fresh seeds with
    .venv/bin/python scripts/evaluate.py --model runs/bc-WAMGrasp-v0-0/model.pt --env WAMGrasp-v0

Run: .venv/bin/python scripts/train_bc.py [--demos 200] [--objects box]   (last line: one JSON object)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from tqdm import tqdm

import wam_env  # noqa: F401  (registers the environments)
import wam_gad
from wam_env.cli import OneLineParser
from wam_env.cli_args import make_env, missing_extra, object_list, quick
try:
    from wam_env.bc import BCConfig, train
except ModuleNotFoundError as e:      # torch: the [rl] extra
    raise missing_extra(e) from None
from wam_env.scripted import ScriptedGrasp, run_episode
from wam_gad.lerobot import export_lerobot

DEMO_SEED0 = 100_000


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="WAMGrasp-v0", help="environment id (default: WAMGrasp-v0)")
    ap.add_argument("--objects", type=object_list, default=None,
                    help="comma-separated objects (default: the environment's set)")
    ap.add_argument("--demos", type=int, default=200, help="scripted demonstrations to record (default: 200)")
    ap.add_argument("--db", default=None, help="grasp database URL or path (default: <out>/demos.sqlite)")
    ap.add_argument("--epochs", type=int, default=BCConfig.epochs, help=f"(default: {BCConfig.epochs})")
    ap.add_argument("--hidden", type=int, default=BCConfig.hidden, help=f"(default: {BCConfig.hidden})")
    ap.add_argument("--seed", type=int, default=0, help="training seed (default: 0)")
    ap.add_argument("--out", type=Path, default=None, help="run directory (default: runs/bc-<env>-<seed>)")
    args = quick(ap.parse_args(argv), demos=6, epochs=3)
    out = args.out or Path("runs") / f"bc-{args.env}-{args.seed}"
    out.mkdir(parents=True, exist_ok=True)
    kwargs = {"objects": args.objects} if args.objects else {}
    base_env = make_env(ap, args.env, kwargs)
    t0 = time.monotonic()
    with wam_gad.Database(args.db or out / "demos.sqlite") as db:
        env = wam_gad.RecordEpisodes(base_env, db=db, experiment_type="bc-demonstration")
        policy = ScriptedGrasp(env)
        ids = []
        for k in tqdm(range(args.demos), desc="demonstrations", file=sys.stderr, mininterval=2.0):
            info = run_episode(env, policy, DEMO_SEED0 + k)
            if info.get("is_success"):
                ids.append(env.experiment_id)
        env.close()
        t_demos = time.monotonic() - t0
        dataset = out / "dataset"
        rep = export_lerobot(db, ids, dataset, level="policy", overwrite=True, progress=False)
    print(f"{len(ids)} of {args.demos} demonstrations succeeded; {rep.frames} frames at {rep.fps} Hz in {dataset}")
    t1 = time.monotonic()
    meta = train(dataset, out / "model.pt", BCConfig(epochs=args.epochs, hidden=args.hidden, seed=args.seed))
    t_train = time.monotonic() - t1
    print(f"{'demonstrations':16s} {len(ids)} successful of {args.demos} ({t_demos:.0f} s)")
    print(f"{'frames':16s} {meta['frames']}")
    print(f"{'final mse':16s} {meta['final_mse']:.5f}")
    print(f"{'training':16s} {t_train:.0f} s")
    print(f"{'model':16s} {out / 'model.pt'}")
    print(json.dumps({"model": str(out / "model.pt"), "demos": len(ids), "frames": meta["frames"],
                      "final_mse": round(meta["final_mse"], 6), "demo_s": round(t_demos, 1),
                      "train_s": round(t_train, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
