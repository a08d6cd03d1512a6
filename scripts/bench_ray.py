"""Collection on a local Ray cluster (issue 17, item 2): episodes per minute
with 1 and 2 workers, and the kill-and-retry counts.

    .venv/bin/python scripts/bench_ray.py [--episodes 30] [--db URL]

Each configuration starts its own local Ray instance (``num_cpus`` = its
workers, no dashboard), warms its workers up with a short collection (their
first task imports MuJoCo and the environments), then times a collection of
--episodes scripted box grasps into one database (default: a throw-away
embedded PostgreSQL server; SQLite with --db FILE). Then a collection whose
first episode kills its own worker at its 10th step (SIGKILL), which Ray
retries: ``duplicates`` counts episodes recorded finished twice, ``lost``
episodes never recorded finished, ``marked`` the killed attempts' records
marked interrupted. Goal: 2 workers ≥ 1.7 × 1 worker; duplicates 0, lost 0.
This machine's two cores give about 1.3-1.7 × one on the physics alone
(scripts/bench_vector.py measures it). Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import wam_env  # noqa: F401
import wam_gad
from wam_env.cli import OneLineParser
from wam_env.collect import CollectSpec, collect, ray_session
from wam_gad import ExperimentFilter, Outcome
from wam_gad.pg_embedded import EmbeddedPostgres

ROOT = Path(__file__).resolve().parent.parent
KILL_POLICY_DIR = ROOT / "tests" / "db"          # collect_policies.scripted_killed_once, the test's fault


def timed_collection(url: str, workers: int, episodes: int, tag: str) -> float:
    with ray_session(cpus=workers):         # one instance for the warm-up and the timed collection
        collect(CollectSpec(env_kwargs={"objects": "box"}, episodes=2 * workers, name=f"warm-{tag}"), url,
                use_ray=True, progress=False)
        t0 = time.monotonic()
        s = collect(CollectSpec(env_kwargs={"objects": "box"}, episodes=episodes, name=f"timed-{tag}"), url,
                    use_ray=True, progress=False)
        wall = time.monotonic() - t0
    assert s.run == episodes, s
    return 60.0 * episodes / wall


def kill_and_retry(url: str, episodes: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        marker = Path(tmp) / "killed"
        env_vars = {"PYTHONPATH": os.pathsep.join([str(KILL_POLICY_DIR), os.environ.get("PYTHONPATH", "")]),
                    "WAM_TEST_KILL_MARKER": str(marker)}
        spec = CollectSpec(env_kwargs={"objects": "box"}, policy="collect_policies:scripted_killed_once",
                           episodes=episodes, name="kill-and-retry")
        s = collect(spec, url, use_ray=True, workers=2, runtime_env={"env_vars": env_vars}, progress=False)
        killed = marker.exists()
    with wam_gad.Database(url) as db:
        rows = db.experiments(ExperimentFilter(study=db.study("kill-and-retry").uuid))
    finished = Counter(r.info.study_cell["episode"] for r in rows if r.outcome in (Outcome.SUCCESS, Outcome.FAILURE))
    return {"killed": killed, "episodes": episodes, "duplicates": sum(n - 1 for n in finished.values() if n > 1),
            "lost": sum(1 for k in range(episodes) if k not in finished), "marked": s.interrupted_marked}


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=30, help="episodes timed per configuration (default: 30)")
    ap.add_argument("--repeats", type=int, default=2, help="timed runs per configuration, alternating (default: 2)")
    ap.add_argument("--db", default=None, help="database URL or path (default: a throw-away embedded PostgreSQL)")
    args = ap.parse_args(argv)
    server = None
    if args.db is None:
        server = EmbeddedPostgres(durable=False).start()   # the tests' throw-away server, on loopback
        url = server.create_database("bench_ray")
    else:
        url = args.db
    try:
        rates: dict[int, list[float]] = {1: [], 2: []}
        for r in range(args.repeats):
            for workers in (1, 2):
                rates[workers].append(timed_collection(url, workers, args.episodes, f"{workers}w-{r}"))
                print(f"  repeat {r + 1}: {workers} worker(s) {rates[workers][-1]:.1f} episodes/min", flush=True)
        kill = kill_and_retry(url, 6)
    finally:
        if server is not None:
            server.stop()
    one, two = max(rates[1]), max(rates[2])
    print(f"\n{'workers':>8s} {'episodes/min':>13s}")
    print(f"{1:>8d} {one:13.1f}\n{2:>8d} {two:13.1f}")
    print(f"\nscaling 2 / 1 workers: {two / one:.2f}  (goal ≥ 1.7: {'met' if two / one >= 1.7 else 'not met'})")
    print(f"kill and retry: a worker killed mid-episode: {kill['killed']}; duplicates {kill['duplicates']}, "
          f"lost {kill['lost']}, killed attempts marked {kill['marked']}")
    print(json.dumps({"episodes_per_minute": {"1": round(one, 1), "2": round(two, 1)},
                      "scaling": round(two / one, 2), "duplicates": kill["duplicates"], "lost": kill["lost"],
                      "killed": kill["killed"], "marked": kill["marked"], "episodes": args.episodes}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
