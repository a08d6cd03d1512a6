#!/usr/bin/env python
"""Benchmark of the grasp database website (issue 16).

Fills an SQLite database with 10,000 experiments (short synthetic ones,
inserted as rows, with descriptions, objects, policies, outcomes, ε and
notes) plus a few full 60 s episodes at 500 Hz (30,000 controller ticks of
the 4-DOF arm, hand samples and env steps, through the recorder), starts
the real server (`wam db serve`, uvicorn) and measures it with real HTTP
connections, 8 at a time (threads, keep-alive):

* the experiments list (page 1, newest first), a filtered list (object,
  outcome and free text in description and notes), an experiment page, the
  plot data of a 60 s episode (joints, 800 pixel columns), the statistics page;
* the same plot data and statistics on their first view (sequential), before
  the site remembers them (:class:`wam_gad.web.app.Memo`: until the data
  they were made from changes);
* the time from starting `wam db serve` to its first answer.

Goals: every page p95 under 150 ms, the plot data under 300 ms, start under 2 s.

Run: .venv/bin/python scripts/bench_web.py   (last line: one JSON object)
"""

from __future__ import annotations

import http.client
import json
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import sqlalchemy as sa

import wam_gad
from wam_gad import schema as S
from wam_gad import store
from wam_gad.records import ControllerTicks, EnvSteps, ExperimentInfo, HandSamples, Outcome
from wam_env.cli import OneLineParser

OBJECTS = ("box", "cylinder", "sphere", "mug", "bottle", "can", "bowl", "wrench", "banana", "cup")
POLICIES = ("scripted", "bc", "ppo")
ENVS = ("WAMGrasp-v0", "WAMGraspReal-v0")
WORDS = ("grasp", "lift", "slipped", "tipped", "clean", "retry", "finger", "palm", "edge", "centre")


def fill(db: wam_gad.Database, n: int, full: int, seed: int = 0) -> list[int]:
    """``n`` short experiments as rows, then ``full`` 60 s episodes; returns the full ones' ids."""
    rng = random.Random(seed)
    now = datetime.now(timezone.utc)
    rows = []
    for k in range(n):
        info = ExperimentInfo(experiment_type="grasp", description=" ".join(rng.sample(WORDS, 3)), robot="wam4",
                              dof=4, with_hand=True, controller="pid_torque", control_rate_hz=500.0,
                              env_id=rng.choice(ENVS), seed=k, policy=rng.choice(POLICIES),
                              object=rng.choice(OBJECTS), created_at=now - timedelta(minutes=4 * (n - k)))
        row = store.experiment_row(info)
        outcome = rng.choices(["success", "failure", "aborted"], [0.7, 0.25, 0.05])[0]
        row.update(outcome=outcome, ended_at=info.created_at + timedelta(seconds=8), n_steps=rng.randint(20, 80),
                   n_ticks=4000, grasp_epsilon=rng.random() * 0.4 if outcome == "success" else None)
        rows.append(row)
    with db.writing() as conn:
        conn.execute(S.experiment.insert(), rows)
        ids = list(conn.execute(sa.select(S.experiment.c.id).order_by(S.experiment.c.id)).scalars())
        conn.execute(S.experiment_note.insert(), [{"experiment_id": i, "created_at": now, "text": "slipped at lift"}
                                                 for i in ids[::50]])
    out = []
    for e in range(full):
        rec = db.recorder(background=False)
        eid = rec.begin(ExperimentInfo(experiment_type="grasp", description="a full 60 s episode", robot="wam4",
                                       dof=4, with_hand=True, controller="pid_torque", control_rate_hz=500.0,
                                       env_id="WAMGrasp-v0", policy="scripted", object="box"))
        t = np.arange(30_000) / 500.0
        q = np.column_stack([np.sin(t * (j + 1) * 0.3) for j in range(4)])
        nan = np.full((len(t), 4), np.nan)
        for a in range(0, len(t), 1000):
            s = slice(a, a + 1000)
            rec.write(ControllerTicks(t=t[s], block=np.arange(a, a + len(t[s])), mode=np.zeros(len(t[s]), int),
                                      q=q[s], qd=q[s], qdes=q[s] + 1e-3, qddes=q[s], tau=q[s], wdes=nan[s],
                                      wddes=nan[s]))
            th = t[s][::12]
            rec.write(HandSamples(t=th, position=np.zeros((len(th), 4)), velocity=np.zeros((len(th), 4)),
                                  strain=np.zeros((len(th), 3)), command=(None,) * len(th)))
            for ts in t[s][::50]:
                rec.write(EnvSteps.single(float(ts), np.zeros(4), 0.0, False, False, np.zeros(8)))
        rec.end(Outcome.SUCCESS)
        out.append(eid)
    return out


class Client:
    """One keep-alive connection per thread."""

    def __init__(self, host: str, port: int):
        self.host, self.port = host, port
        self.local = threading.local()

    def get(self, path: str) -> float:
        conn = getattr(self.local, "conn", None)
        if conn is None:
            conn = self.local.conn = http.client.HTTPConnection(self.host, self.port, timeout=60)
        t0 = time.perf_counter()
        conn.request("GET", path)
        r = conn.getresponse()
        body = r.read()
        dt = time.perf_counter() - t0
        if r.status != 200:
            raise RuntimeError(f"GET {path}: {r.status} {body[:200]!r}")
        return dt


def measure(client: Client, paths: list[str], concurrency: int = 8) -> np.ndarray:
    with ThreadPoolExecutor(concurrency) as pool:
        return np.array(list(pool.map(client.get, paths))) * 1e3


def main() -> None:
    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--experiments", type=int, default=10_000, help="short experiments (default: 10000)")
    ap.add_argument("--full", type=int, default=3, help="full 60 s episodes (default: 3)")
    ap.add_argument("--requests", type=int, default=200, help="requests per page (default: 200)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "gad.sqlite"
        t0 = time.perf_counter()
        with wam_gad.Database(path) as db:
            full = fill(db, a.experiments, a.full)
            total = db.count()
        print(f"filled {total} experiments ({a.full} of them 60 s at 500 Hz) in {time.perf_counter() - t0:.1f} s")
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "wam_env.cli", "-q", "db", "--db", str(path), "serve",
                                 "--port", "0", "--token", "bench"], stdout=subprocess.PIPE, text=True,
                                env={**os.environ, "RERUN_ANALYTICS": "0"})
        try:
            line = proc.stdout.readline()
            port = int(line.split()[1].rstrip("/").rsplit(":", 1)[1])
            client = Client("127.0.0.1", port)
            client.get("/api/health")
            startup = time.perf_counter() - t0
            rng = random.Random(1)
            pages = {
                "list": ["/experiments"] * a.requests,
                "filtered list": [f"/experiments?object={rng.choice(OBJECTS)}&outcome=success&q=slipped"
                                  for _ in range(a.requests)],
                "experiment page": [f"/experiments/{rng.randint(1, total)}" for _ in range(a.requests)],
                "plot data (60 s)": [f"/api/experiments/{rng.choice(full)}/series?signals=joints&width=800"
                                     for _ in range(max(8, a.requests // 5))],
                "stats page": ["/stats"] * max(8, a.requests // 5),
            }
            # a first view of each 60 s episode's plot data, and of the statistics: made, not yet remembered
            first = {"plot data, first view": np.array([client.get(f"/api/experiments/{e}/series?signals=joints"
                                                                   f"&width=800") for e in full]) * 1e3,
                     "stats, first view": np.array([client.get("/stats")]) * 1e3}
            for paths in pages.values():      # warm: the first request of each kind compiles templates, etc.
                client.get(paths[0])
            results = {name: measure(client, paths) for name, paths in pages.items()}
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    print(f"\nwam db serve answered its first request {startup:.2f} s after it was started (goal < 2 s)\n")
    print(f"{'page':<22} {'requests':>8} {'p50 ms':>8} {'p95 ms':>8} {'max ms':>8}   goal p95")
    for name, ms in {**results, **first}.items():
        goal = "300" if name.startswith("plot") else "150"
        print(f"{name:<22} {len(ms):>8} {np.percentile(ms, 50):>8.1f} {np.percentile(ms, 95):>8.1f} "
              f"{ms.max():>8.1f}   < {goal} ms")
    p95 = {name: round(float(np.percentile(ms, 95)), 1) for name, ms in results.items()}
    print(json.dumps({"experiments": total, "list_p95_ms": p95["list"], "filtered_list_p95_ms": p95["filtered list"],
                      "experiment_page_p95_ms": p95["experiment page"], "plot_data_p95_ms": p95["plot data (60 s)"],
                      "stats_page_p95_ms": p95["stats page"],
                      "plot_data_first_view_max_ms": round(float(first["plot data, first view"].max()), 1),
                      "stats_first_view_ms": round(float(first["stats, first view"][0]), 1),
                      "startup_s": round(startup, 2)}))


if __name__ == "__main__":
    main()
