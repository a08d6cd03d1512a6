"""`wam collect`: recorded episodes of a policy, on this machine or as Ray
tasks across a cluster (issue 17, item 2)::

    wam collect --episodes 200 --policy scripted --db postgresql://lab-db/gad          # here, one after another
    wam collect --ray --workers 2 --episodes 200 --db postgresql://lab-db/gad          # a local Ray instance
    wam collect --ray ray://head:10001 --episodes 2000 --db postgresql://lab-db/gad    # a cluster

A collection is a named row of the grasp database, like a grasp study
(``wam experiment list`` shows it): its spec (environment, kwargs, policy,
episode count, first seed) and, per episode k, one recorded episode with
seed ``seed + k`` whose study cell is ``{"episode": k}``. Episode k is
idempotent: its attempt takes episode k's lock (a PostgreSQL advisory lock,
or a file lock beside a SQLite database; it dies with its process), then
asks the database whether a finished episode k is there, and does nothing
if it is. So a worker killed mid-episode, whose
task Ray runs again, leaves one finished record of that episode and the
killed one's incomplete record (marked ``interrupted`` and excluded from
analyses, as a study marks it, once no live attempt holds its lock), never
two finished ones, even with two collectors on the same collection; and
running the same collection again resumes it. Every worker records into the one
database named by ``--db``: across machines, a PostgreSQL URL they all
reach.

Ray's own servers (Ray 2.60) listen on every interface of the machine,
whatever node address is given; its token authentication, on by default,
guards them. A local instance is started with ``--workers`` CPUs and no
dashboard, and stopped at the end.
"""

from __future__ import annotations

import argparse
import fcntl
import hashlib
import json
import logging
import os
import socket
import tempfile
import time
from collections.abc import Callable, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import sqlalchemy as sa
from tqdm import tqdm

from wam_gad import Database, ExperimentFilter, Outcome, RecordEpisodes, StudyRecord
from wam_gad.db import resolve_url

from .cli_args import json_object, missing_extra
from .errors import EnvConfigError
from .policies import load_policy
from .studies.runner import finished_cells, mark_interrupted, open_study
from .studies.spec import cell_key

say = logging.getLogger("wam").info
EXPERIMENT_TYPE = "collect"


@dataclass(frozen=True)
class CollectSpec:
    """What a collection runs: ``episodes`` episodes of ``policy`` on
    ``env`` (made with ``env_kwargs``), episode k with seed ``seed + k``."""

    env: str = "WAMGrasp-v0"
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    policy: str = "scripted"
    episodes: int = 10
    seed: int = 0
    name: str = ""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise EnvConfigError(f"episodes must be >= 1, got {self.episodes}")
        if not self.name:
            object.__setattr__(self, "name", f"collect-{self.env}-{os.path.basename(self.policy)}-{self.seed}")

    def to_json(self) -> dict[str, Any]:
        return {"kind": "collection", **asdict(self), "env_kwargs": dict(self.env_kwargs)}

    @property
    def text(self) -> str:
        """The spec as the database keeps it written."""
        return json.dumps(self.to_json(), indent=2)


@dataclass(frozen=True)
class EpisodeResult:
    episode: int
    skipped: bool                     # a finished episode k was in the database already
    success: bool = False
    experiment_id: int | None = None
    host: str = ""
    pid: int = 0
    wall_s: float = 0.0


@dataclass
class CollectSummary:
    collection: StudyRecord
    episodes: int
    already: int                      # finished before this run
    run: int
    successes: int
    interrupted_marked: int           # unfinished records of dead attempts, marked
    wall_s: float
    results: list[EpisodeResult]

    @property
    def episodes_per_minute(self) -> float:
        return 60.0 * self.run / self.wall_s if self.wall_s > 0 else 0.0


def open_collection(db: Database, spec: CollectSpec) -> StudyRecord:
    """The collection of ``spec``'s name (checked to be the same spec), or a new one."""
    return open_study(db, spec, kind="collection")


def episode_cell(k: int) -> dict[str, int]:
    return {"episode": int(k)}


class EpisodeLock:
    """The one attempt at collection episode k at a time, across processes
    and machines: a PostgreSQL advisory lock held on a connection of its own
    (or, on SQLite, an flock on a file beside the database). Either dies
    with its process, so a killed worker's episode is free again at once,
    and a live one's is never taken over."""

    def __init__(self, db: Database, study_uuid: str, k: int):
        self.db, self.k = db, int(k)
        self.key = int.from_bytes(hashlib.blake2b(f"{study_uuid}/{k}".encode(), digest_size=8).digest(), "big",
                                  signed=True)
        self._conn = None
        self._fd: int | None = None
        if db.dialect == "sqlite":
            base = db.path if db.path is not None else Path(tempfile.gettempdir()) / "wam-collect-memory"
            self._file = base.with_name(f"{base.name}.collect-locks") / f"{study_uuid}-{self.k}"

    def acquire(self, *, wait: bool = True) -> bool:
        """Take the lock (waiting for it with ``wait``); whether it was taken."""
        if self.db.dialect == "sqlite":
            self._file.parent.mkdir(exist_ok=True)
            self._fd = os.open(self._file, os.O_CREAT | os.O_RDWR)
            try:
                fcntl.flock(self._fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
            except BlockingIOError:
                os.close(self._fd)
                self._fd = None
                return False
            return True
        self._conn = self.db.engine.connect()
        sql = "SELECT pg_advisory_lock(:k)" if wait else "SELECT pg_try_advisory_lock(:k)"
        taken = self._conn.execute(sa.text(sql), {"k": self.key}).scalar()
        self._conn.commit()
        if wait or taken:
            return True
        self._conn.close()
        self._conn = None
        return False

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)               # closing the file releases its flock
            self._fd = None
        if self._conn is not None:
            try:                             # a pooled connection's session outlives close(): unlock first
                self._conn.execute(sa.text("SELECT pg_advisory_unlock(:k)"), {"k": self.key})
                self._conn.commit()
            finally:
                self._conn.close()
                self._conn = None

    def __enter__(self) -> "EpisodeLock":
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def mark_abandoned(db: Database, study: StudyRecord, ids: list[int]) -> int:
    """Mark the unfinished records ``ids`` interrupted, those of episodes no
    live attempt holds (a record still being written elsewhere is left
    alone); how many were marked."""
    marked = 0
    for eid in ids:
        cell = db.experiment(eid).info.study_cell or {}
        if "episode" not in cell:
            continue
        lock = EpisodeLock(db, study.uuid, cell["episode"])
        if lock.acquire(wait=False):
            try:
                mark_interrupted(db, [eid])
                marked += 1
            finally:
                lock.release()
    return marked


def run_episode(db_url: str, spec_json: Mapping[str, Any], k: int) -> EpisodeResult:
    """Collection episode ``k``, recorded into ``db_url``; nothing when the
    database holds a finished episode k already (a retried task). What a Ray
    task runs, and the local loop."""
    spec = CollectSpec(**{key: v for key, v in spec_json.items() if key != "kind"})
    t0 = time.monotonic()
    with Database(db_url) as db:
        study = open_collection(db, spec)
        # the lock first, then the question: an attempt that finished while this one waited is seen
        with EpisodeLock(db, study.uuid, k):
            done = finished_episode(db, study, k)
            if done is not None:
                return EpisodeResult(k, skipped=True, success=done.outcome == Outcome.SUCCESS,
                                     experiment_id=done.id)
            return _record_episode(db, study, spec, k, t0)


def finished_episode(db: Database, study: StudyRecord, k: int):
    """The finished record of collection episode ``k``, or None."""
    for r in db.experiments(ExperimentFilter(study=study.uuid)):
        if r.outcome in (Outcome.SUCCESS, Outcome.FAILURE) and (r.info.study_cell or {}).get("episode") == k:
            return r
    return None


def _record_episode(db: Database, study: StudyRecord, spec: CollectSpec, k: int, t0: float) -> EpisodeResult:
    try:
        env = gym.make(spec.env, **spec.env_kwargs)
    except (gym.error.Error, TypeError) as e:
        raise EnvConfigError(f"env {spec.env!r} with env_kwargs {dict(spec.env_kwargs)}: {e}") from None
    host, pid = socket.gethostname(), os.getpid()
    try:
        rec = RecordEpisodes(env, db, experiment_type=EXPERIMENT_TYPE, description=f"collection {spec.name}",
                             info={"extra": {"collector": {"host": host, "pid": pid}}})
    except BaseException:
        env.close()
        raise
    try:
        policy = load_policy(spec.policy, rec)
        rec.set_episode_info(study=study.uuid, study_cell=episode_cell(k), policy=policy.name)
        obs, info = rec.reset(seed=spec.seed + k)
        policy.start(info)
        while True:
            obs, _, terminated, truncated, info = rec.step(policy.act(obs, info))
            if terminated or truncated:
                break
        eid = rec.experiment_id
    finally:
        rec.close()
    return EpisodeResult(k, skipped=False, success=bool(info.get("is_success")), experiment_id=eid, host=host,
                         pid=pid, wall_s=time.monotonic() - t0)


def collect(spec: CollectSpec, db_url: str | None = None, *, ray_address: str | None = None, use_ray: bool = False,
            workers: int = 2, max_retries: int = 3, runtime_env: Mapping[str, Any] | None = None,
            progress: bool = True, on_result: Callable[[EpisodeResult], None] | None = None) -> CollectSummary:
    """Run ``spec``'s episodes not yet recorded as finished: here one after
    another, or (``use_ray``) as Ray tasks of one CPU each, retried up to
    ``max_retries`` times when their worker dies; on the cluster at
    ``ray_address``, or a local instance of ``workers`` CPUs. The killed
    attempts' incomplete records are marked at the start and at the end."""
    if workers < 1:
        raise EnvConfigError(f"workers (--workers) must be >= 1, got {workers}")
    url = resolve_url(db_url)
    if use_ray and ray_address and url.startswith("sqlite"):
        raise EnvConfigError("a cluster's workers record into one database they all reach: give --db a "
                             "postgresql:// URL (SQLite is a file on this machine)")
    with Database(url) as db:
        study = open_collection(db, spec)
        done, stale = finished_cells(db, study)
        marked = mark_abandoned(db, study, stale)
    todo = [k for k in range(spec.episodes) if cell_key(episode_cell(k)) not in done]
    say(f"collection {spec.name!r} (id {study.id}): {spec.episodes} episodes, {spec.episodes - len(todo)} done; "
        f"running {len(todo)}" + (" on Ray" if use_ray else ""))
    results: list[EpisodeResult] = []
    bar = tqdm(total=len(todo), desc=f"collect {spec.name}", unit="episode", disable=not progress, mininterval=1.0)

    def took(r: EpisodeResult) -> None:
        results.append(r)
        bar.update(1)
        if on_result is not None:
            on_result(r)

    t0 = time.monotonic()
    try:
        if not use_ray:
            for k in todo:
                took(run_episode(url, spec.to_json(), k))
        else:
            _run_on_ray(url, spec, todo, ray_address, workers, max_retries, runtime_env, took)
    finally:
        bar.close()
        wall = time.monotonic() - t0
        with Database(url) as db:
            _, stale_after = finished_cells(db, study)
            marked += mark_abandoned(db, study, stale_after)
    return CollectSummary(study, spec.episodes, spec.episodes - len(todo), sum(not r.skipped for r in results),
                          sum(r.success for r in results), marked, wall, results)


@contextmanager
def ray_session(address: str | None = None, *, cpus: int = 2, runtime_env: Mapping[str, Any] | None = None):
    """Ray for the block: the cluster at ``address``, or a local instance of
    ``cpus`` CPUs (no dashboard, the workers' logs not on this terminal),
    stopped after it; a Ray already initialised by the caller is used as it
    is. ``wam collect --ray``, ``scripts/train.py --ray-tune`` and
    ``scripts/bench_ray.py`` start theirs here."""
    try:
        import ray
    except ModuleNotFoundError as e:
        raise missing_extra(e, "ray") from None
    if ray.is_initialized():
        yield ray
        return
    kw: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False,
                              runtime_env=dict(runtime_env) if runtime_env else None)
    if address:
        ray.init(address=address, **kw)
    else:
        ray.init(num_cpus=cpus, _node_ip_address="127.0.0.1", **kw)
    try:
        yield ray
    finally:
        ray.shutdown()


def _run_on_ray(url: str, spec: CollectSpec, todo: list[int], address: str | None, workers: int, max_retries: int,
                runtime_env: Mapping[str, Any] | None, took: Callable[[EpisodeResult], None]) -> None:
    with ray_session(address, cpus=workers, runtime_env=runtime_env) as ray:
        pending: list = []
        try:
            task = ray.remote(num_cpus=1, max_retries=max_retries)(run_episode)
            pending = [task.remote(url, spec.to_json(), k) for k in todo]
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                took(ray.get(ready[0]))
        finally:
            # an error or Ctrl-C: no task of this collection goes on writing after it returns
            for ref in pending:
                ray.cancel(ref, force=True)
            if pending:
                ray.wait(pending, num_returns=len(pending), timeout=60)


# ---------------------------------------------------------------------- command line
def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("collect", help="recorded episodes of a policy, here or as Ray tasks across a cluster",
                       description="Episodes of a policy, each recorded to the grasp database with the "
                                   "collection and its index; episode k runs with seed + k. Idempotent per "
                                   "episode: a killed worker's task, run again by Ray, records the episode once "
                                   "(the killed attempt stays, marked interrupted), and running the same "
                                   "collection again resumes it. Across machines, --db is a PostgreSQL URL every "
                                   "worker reaches.")
    p.add_argument("--episodes", type=int, default=10, help="episodes in the collection")
    p.add_argument("--policy", default="scripted",
                   help="scripted, a .zip (SB3) or .pt (behaviour cloning) model, or module:factory "
                        "(factory(env) gives the policy)")
    p.add_argument("--env", default="WAMGrasp-v0", help="environment id")
    p.add_argument("--env-kwargs", type=json_object, default={}, help="JSON object of gym.make kwargs")
    p.add_argument("--seed", type=int, default=0, help="episode k runs with seed + k")
    p.add_argument("--name", default="", help="the collection's name (default: collect-ENV-POLICY-SEED); "
                                              "running a name again resumes it")
    p.add_argument("--db", default=None, help="database URL or path (default: WAM_GAD_URL or the embedded SQLite)")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run the episodes as Ray tasks: on the cluster at ADDRESS, or without one on a local "
                        "instance of --workers CPUs")
    p.add_argument("--workers", type=int, default=2, help="CPUs of a local Ray instance")
    p.add_argument("--retries", type=int, default=3, help="times Ray runs a task again when its worker dies")
    p.set_defaults(func=run_command)


def run_command(args: argparse.Namespace) -> int:
    try:
        spec = CollectSpec(env=args.env, env_kwargs=args.env_kwargs, policy=args.policy, episodes=args.episodes,
                           seed=args.seed, name=args.name)
        summary = collect(spec, args.db, ray_address=args.ray or None, use_ray=args.ray is not None,
                          workers=args.workers, max_retries=args.retries, progress=not args.quiet)
    except EnvConfigError as e:
        raise SystemExit(f"wam collect: error: {e}") from None
    print(json.dumps({"collection": summary.collection.name, "id": summary.collection.id,
                      "episodes": summary.episodes, "already": summary.already, "run": summary.run,
                      "successes": summary.successes, "interrupted_marked": summary.interrupted_marked,
                      "episodes_per_minute": round(summary.episodes_per_minute, 1)}))
    return 0
