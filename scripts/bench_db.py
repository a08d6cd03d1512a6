#!/usr/bin/env python
"""Benchmark of the Grasp Acquisition Database (issue 5).

1. Sustained insert rate, in controller frames (ticks) per second, of a
   7-DOF episode streamed through the real recording path — a
   ``wam_gad.Recorder`` with its background flusher (0.5 s), fed 10-tick
   batches as a 1 kHz controller with a 100 Hz policy produces them, plus a
   tracking frame, a hand sample and an env step per batch — on SQLite (a
   file in a temporary directory) and on PostgreSQL (an embedded server,
   durable default configuration). The clock runs from the first write to
   the return of ``end()``, i.e. until everything is committed.
2. Time to load one episode back (10 s at 1 kHz, 7 DOF, with its 1000
   tracking frames, hand samples and env steps) with ``Database.load_episode``.
3. For the schema decision: the raw SQLite insert rate of three layouts of
   the same ticks (one row per tick with a DOUBLE column per joint — the
   one used —, one row per tick with float64 BLOBs, one row per 20-tick
   chunk).

Goal: >= 20,000 frames/s on SQLite. The thesis's MATLAB suite captured about
100 frames/s (§3.1.2: ~20 % of the 500 Hz feedback packets).

Run: .venv/bin/python scripts/bench_db.py   (last line: one JSON object)
"""

from __future__ import annotations

import json
import os
import sqlite3
import tempfile
import time
from pathlib import Path

import numpy as np

import wam_gad
from wam_gad import ControllerTicks, EnvSteps, ExperimentInfo, HandSamples, Outcome, TrackableTrack, TrackingFrames
from wam_gad.pg_embedded import EmbeddedPostgres
from wam_gad.records import cartesian_width
from wam_env.cli import OneLineParser

N = 7
BATCH = 10          # ticks per env step (1 kHz controller, 100 Hz policy)
TOTAL = 200_000     # ticks per insert run (200 s of a 1 kHz episode)
THESIS_FRAMES_PER_S = 100.0
BASE = np.array([[0.03, 0.0, 0.0], [-0.02, 0.025, 0.0], [-0.01, -0.03, 0.02]])


def batches(total: int, seed: int = 0):
    """(ticks, frame, hand, step) per env step; the data comes from one
    pre-drawn random array so that generation costs little."""
    rng = np.random.default_rng(seed)
    pool = rng.normal(size=(4096, 5 * N))
    nanw = np.full((BATCH, cartesian_width(N)), np.nan)   # the 7-DOF arm's Cartesian set point: 6 wide
    for s in range(total // BATCH):
        j = (s * BATCH) % (4096 - BATCH)
        v = pool[j:j + BATCH]
        t = (s * BATCH + np.arange(BATCH) + 1) / 1000.0
        tk = ControllerTicks(t=t, block=s * BATCH + 1 + np.arange(BATCH), mode=np.zeros(BATCH, np.int64),
                             q=v[:, :N], qd=v[:, N:2 * N], qdes=v[:, 2 * N:3 * N], qddes=v[:, 3 * N:4 * N],
                             wdes=nanw, wddes=nanw, tau=v[:, 4 * N:])
        p = v[0, :3]
        tr = TrackableTrack(name="mug", marker_base=BASE, tracked=[True], position=p[None],
                            quaternion=[[1.0, 0, 0, 0]], marker_actual=(BASE + p)[None],
                            marker_expected=(BASE + p)[None],
                            marker_error=np.zeros((1, 3)))
        fr = TrackingFrames(t=t[-1:], frame_updated=[s % 2 == 0], raw_markers=((BASE + p),), trackables=(tr,))
        hand = HandSamples(t=t[-1:], position=v[:1, :4], velocity=v[:1, 4:8], strain=v[:1, 8:11], command=(None,))
        step = EnvSteps.single(float(t[-1]), v[0, :N].copy(), 0.0, False, False, v[0, :2 * N].copy())
        yield tk, fr, hand, step


def sustained_insert(url: str, total: int = TOTAL) -> float:
    with wam_gad.Database(url) as db:
        rec = db.recorder(flush_interval=0.5)
        rec.begin(ExperimentInfo(robot="wam7", dof=N, control_rate_hz=1000.0, description="bench"))
        data = list(batches(total))  # built before the clock starts
        t0 = time.perf_counter()
        for tk, fr, hand, step in data:
            rec.write(tk)
            rec.write(fr)
            rec.write(hand)
            rec.write(step)
        report = rec.end(Outcome.SUCCESS)
        dt = time.perf_counter() - t0
        assert report.n_ticks == total
    return total / dt


def episode_load(url: str, seconds: float = 10.0, repeats: int = 3) -> float:
    with wam_gad.Database(url) as db:
        rec = db.recorder(background=False)
        eid = rec.begin(ExperimentInfo(robot="wam7", dof=N, control_rate_hz=1000.0, description="load"))
        for tk, fr, hand, step in batches(int(seconds * 1000), seed=1):
            rec.write(tk)
            rec.write(fr)
            rec.write(hand)
            rec.write(step)
        rec.end(Outcome.SUCCESS)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            ep = db.load_episode(eid)
            times.append(time.perf_counter() - t0)
            assert len(ep.ticks) == int(seconds * 1000) and len(ep.tracking) == int(seconds * 100)
    return min(times)


def layouts(tmp: Path, k: int = 100_000) -> dict[str, float]:
    """Raw SQLite insert rates (ticks/s) of three layouts, same pragmas as the database."""
    rng = np.random.default_rng(2)
    vec = {v: rng.normal(size=(k, N)) for v in ("q", "qd", "qdes", "qddes", "tau")}
    vec.update(wdes=np.full((k, 4), np.nan), wddes=np.full((k, 4), np.nan))
    t = np.arange(k) / 1000.0
    out = {}

    def conn(name: str) -> sqlite3.Connection:
        c = sqlite3.connect(tmp / name, isolation_level=None)
        c.execute("PRAGMA journal_mode=WAL")
        c.execute("PRAGMA synchronous=FULL")
        return c

    cols = [f"{v}{j + 1}" for v in ("q", "qd", "qdes", "qddes", "tau") for j in range(N)] + \
           [f"{v}{j + 1}" for v in ("wdes", "wddes") for j in range(4)]
    c = conn("wide.sqlite")
    c.execute("CREATE TABLE tick (e INT, i INT, t REAL, block INT, mode INT, "
              + ", ".join(f"{x} REAL" for x in cols) + ", PRIMARY KEY (e, i))")
    c.execute("CREATE INDEX ix ON tick (e, t)")
    M = np.concatenate([vec[v] for v in ("q", "qd", "qdes", "qddes", "tau", "wdes", "wddes")], axis=1)
    t0 = time.perf_counter()
    rows = [(1, i, ti, i, 0, *r) for i, (ti, r) in enumerate(zip(t.tolist(), M.tolist()))]
    c.execute("BEGIN")
    c.executemany(f"INSERT INTO tick VALUES ({', '.join('?' * (5 + len(cols)))})", rows)
    c.execute("COMMIT")
    out["row per tick, DOUBLE per joint (used)"] = k / (time.perf_counter() - t0)
    c.close()

    c = conn("blob.sqlite")
    c.execute("CREATE TABLE tick (e INT, i INT, t REAL, block INT, mode INT, q BLOB, qd BLOB, qdes BLOB, "
              "qddes BLOB, tau BLOB, wdes BLOB, wddes BLOB, PRIMARY KEY (e, i))")
    c.execute("CREATE INDEX ix ON tick (e, t)")
    t0 = time.perf_counter()
    blobs = [[r.tobytes() for r in vec[v]] for v in ("q", "qd", "qdes", "qddes", "tau", "wdes", "wddes")]
    rows = [(1, i, ti, i, 0, *b) for i, (ti, *b) in enumerate(zip(t.tolist(), *blobs))]
    c.execute("BEGIN")
    c.executemany("INSERT INTO tick VALUES (?,?,?,?,?,?,?,?,?,?,?,?)", rows)
    c.execute("COMMIT")
    out["row per tick, float64 BLOB per vector"] = k / (time.perf_counter() - t0)
    c.close()

    c = conn("chunk.sqlite")
    c.execute("CREATE TABLE chunk (e INT, i0 INT, n INT, t0 REAL, t1 REAL, t BLOB, q BLOB, qd BLOB, qdes BLOB, "
              "qddes BLOB, tau BLOB, wdes BLOB, wddes BLOB, PRIMARY KEY (e, i0))")
    t0 = time.perf_counter()
    c.execute("BEGIN")
    c.executemany("INSERT INTO chunk VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?)", [
        (1, s, 20, t[s], t[s + 19], t[s:s + 20].tobytes(),
         *[vec[v][s:s + 20].tobytes() for v in ("q", "qd", "qdes", "qddes", "tau", "wdes", "wddes")])
        for s in range(0, k, 20)])
    c.execute("COMMIT")
    out["row per 20-tick chunk (opaque to SQL)"] = k / (time.perf_counter() - t0)
    c.close()
    return out


def main() -> None:
    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ticks", type=int, default=TOTAL, help="controller ticks per insert run")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-db-") as d:
        tmp = Path(d)
        load = os.getloadavg()[0]
        print("Grasp Acquisition Database benchmark (7-DOF ticks, 10 per env step; see the docstring)")
        print(f"machine: {os.cpu_count()} cores, load average {load:.1f} at start (shared machines vary 2-3x)\n")
        sqlite_rate = sustained_insert(str(tmp / "insert.sqlite"), args.ticks)
        sqlite_load = episode_load(str(tmp / "load.sqlite"))
        with EmbeddedPostgres(tmp / "pg") as pg:  # durable: fsync on, as a lab server runs
            pg_rate = sustained_insert(pg.create_database("insert_bench"), args.ticks)
            pg_load = episode_load(pg.create_database("load_bench"))
        lay = layouts(tmp)
    print(f"{'':38s} {'SQLite':>14s} {'PostgreSQL':>14s} {'thesis':>10s}")
    print(f"{'sustained insert (frames/s)':38s} {sqlite_rate:14,.0f} {pg_rate:14,.0f} {THESIS_FRAMES_PER_S:10,.0f}")
    print(f"{'  x the 1 kHz control rate':38s} {sqlite_rate / 1000:14.1f} {pg_rate / 1000:14.1f} {'0.1':>10s}")
    print(f"{'load a 10 s, 1 kHz episode (s)':38s} {sqlite_load:14.3f} {pg_load:14.3f} {'-':>10s}")
    print(f"\ngoal >= 20,000 frames/s on SQLite: {'met' if sqlite_rate >= 20000 else 'NOT met'}")
    print("\nschema layouts, raw SQLite executemany (ticks/s):")
    for name, rate in lay.items():
        print(f"  {name:44s} {rate:12,.0f}")
    print(json.dumps({"sqlite_frames_per_s": {"ours": round(sqlite_rate), "thesis": THESIS_FRAMES_PER_S},
                      "postgres_frames_per_s": {"ours": round(pg_rate), "thesis": THESIS_FRAMES_PER_S},
                      "episode_load_s": round(sqlite_load, 4), "postgres_episode_load_s": round(pg_load, 4)}))


if __name__ == "__main__":
    main()
