"""Rows in and out: the record batches of :mod:`wam_gad.records` to and from
the tables of :mod:`wam_gad.schema`, inside a caller's transaction.

Sample rows take a fast path (:func:`bulk_insert`): on SQLite one DB-API
``executemany`` of plain tuples, skipping SQLAlchemy's per-row parameter
processing (4x faster, measured); on PostgreSQL a binary ``COPY`` through
psycopg 3 (2-3x faster than ``executemany``). Metadata rows (experiments,
calibrations, trackables) go through SQLAlchemy Core.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

import numpy as np
import sqlalchemy as sa

from . import codec
from . import schema as S
from .errors import RecordError
from .analysis.grasp import GraspSummary
from .records import (Calibration, ControllerTicks, EnvSteps, ExperimentInfo, GraspContacts,
                      HandSamples, Outcome, Source, TrackableTrack, TrackingFrames, cartesian_width)

_F8 = np.dtype("<f8")


def _raw(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=_F8).tobytes()


def _rows(a: np.ndarray) -> list[bytes]:
    """Each row (first axis) of ``a`` as raw little-endian float64 bytes."""
    a = np.ascontiguousarray(a, dtype=_F8).reshape(a.shape[0], -1)
    return [r.tobytes() for r in a]


def _unraw(b: bytes | memoryview, shape: tuple[int, ...]) -> np.ndarray:
    return np.frombuffer(bytes(b), dtype=_F8).reshape(shape).copy()


def as_utc(dt: datetime | None) -> datetime | None:
    """SQLite returns naive datetimes; everything we store is UTC."""
    if dt is None:
        return None
    return dt.replace(tzinfo=timezone.utc) if dt.tzinfo is None else dt.astimezone(timezone.utc)


# --------------------------------------------------------------------------- experiment

def insert_calibration(conn: sa.Connection, cal: Calibration, created_at: datetime) -> int:
    """Insert ``cal`` unless a calibration with its uuid exists; return its id."""
    found = conn.execute(sa.select(S.calibration.c.id).where(S.calibration.c.uuid == cal.uuid)).scalar()
    if found is not None:
        return int(found)
    row = dict(uuid=cal.uuid, created_at=cal.created_at or created_at,
               t_cam_base=codec.encode_array(cal.T_cam_base), err_mean=cal.err_mean, err_max=cal.err_max,
               residual=codec.encode_array(cal.residual), q=codec.encode_array(cal.q),
               p_cam=codec.encode_array(cal.p_cam), tracked_markers=codec.encode_array(cal.tracked_markers),
               marker3=codec.encode_array(cal.marker3), marker_failures=cal.marker_failures,
               procedure=codec.json_safe(cal.procedure, "Calibration.procedure"))
    return int(conn.execute(S.calibration.insert().returning(S.calibration.c.id), row).scalar_one())


def load_calibration(conn: sa.Connection, cal_id: int) -> Calibration:
    r = conn.execute(sa.select(S.calibration).where(S.calibration.c.id == cal_id)).mappings().one()
    return Calibration(T_cam_base=codec.decode_array(r["t_cam_base"]), err_mean=r["err_mean"],
                       err_max=r["err_max"], residual=codec.decode_array(r["residual"]),
                       q=codec.decode_array(r["q"]), p_cam=codec.decode_array(r["p_cam"]),
                       tracked_markers=codec.decode_array(r["tracked_markers"]),
                       marker3=codec.decode_array(r["marker3"]), marker_failures=r["marker_failures"],
                       procedure=dict(r["procedure"]), uuid=r["uuid"], created_at=as_utc(r["created_at"]))


def experiment_row(info: ExperimentInfo) -> dict[str, Any]:
    """The experiment table's columns for ``info`` (JSON fields checked)."""
    return dict(
        uuid=info.uuid, created_at=info.created_at, experiment_type=info.experiment_type,
        description=info.description, source=info.source.value, robot=info.robot, dof=info.dof,
        with_hand=info.with_hand, robot_config=codec.json_safe(info.robot_config, "robot_config"),
        controller=info.controller, gains=codec.json_safe(info.gains, "gains"),
        control_rate_hz=info.control_rate_hz, env_id=info.env_id, env_module=info.env_module,
        env_kwargs=codec.json_safe(info.env_kwargs, "env_kwargs"), seed=info.seed,
        reset_options=None if info.reset_options is None else codec.json_safe(info.reset_options, "reset_options"),
        policy=info.policy, object=info.object, handedness=info.handedness,
        extra=codec.json_safe(info.extra, "extra"), replay_of=info.replay_of, study=info.study,
        study_cell=None if info.study_cell is None else codec.json_safe(info.study_cell, "study_cell"),
        outcome=Outcome.INCOMPLETE.value)


def insert_experiment(conn: sa.Connection, info: ExperimentInfo) -> int:
    if info.created_at is None:
        raise RecordError("ExperimentInfo.created_at must be set before insertion")
    row = experiment_row(info)
    if info.calibration is not None:
        row["calibration_id"] = insert_calibration(conn, info.calibration, info.created_at)
    return int(conn.execute(S.experiment.insert().returning(S.experiment.c.id), row).scalar_one())


@dataclass(frozen=True)
class ExperimentRecord:
    """An experiment row: its metadata, outcome and stored sample counts."""

    id: int
    info: ExperimentInfo
    outcome: Outcome
    ended_at: datetime | None
    last_flush_at: datetime | None
    n_ticks: int
    n_tracking: int
    n_hand: int
    n_steps: int
    calibration_id: int | None = None
    n_contacts: int = 0
    grasp: GraspSummary | None = None   #: the grasp at the hold; None: the hand never touched the object
    labels: tuple[str, ...] = ()        #: a person's labels (the website, ``Database.set_labels``)
    excluded: bool = False              #: marked as excluded from analyses
    deleted_at: datetime | None = None  #: in the trash since (restorable until purged)

    @property
    def uuid(self) -> str:
        return self.info.uuid

    @property
    def created_at(self) -> datetime:
        return self.info.created_at

    def summary(self) -> dict[str, Any]:
        """A JSON-ready dict for listings."""
        i = self.info
        return {"id": self.id, "uuid": i.uuid, "created_at": i.created_at.isoformat(),
                "ended_at": self.ended_at.isoformat() if self.ended_at else None,
                "type": i.experiment_type, "source": i.source.value, "outcome": self.outcome.value,
                "robot": i.robot, "object": i.object, "policy": i.policy, "env_id": i.env_id,
                "n_ticks": self.n_ticks, "n_tracking": self.n_tracking, "n_hand": self.n_hand,
                "n_steps": self.n_steps, "n_contacts": self.n_contacts,
                "epsilon": None if self.grasp is None else self.grasp.epsilon, "description": i.description,
                "labels": list(self.labels), "excluded": self.excluded,
                "deleted_at": self.deleted_at.isoformat() if self.deleted_at else None}


def record_from_row(r: sa.RowMapping, calibration: Calibration | None = None) -> ExperimentRecord:
    info = ExperimentInfo(
        experiment_type=r["experiment_type"], description=r["description"], source=Source(r["source"]),
        robot=r["robot"], dof=r["dof"], with_hand=r["with_hand"], robot_config=dict(r["robot_config"]),
        controller=r["controller"], gains=dict(r["gains"]), control_rate_hz=r["control_rate_hz"],
        env_id=r["env_id"], env_module=r["env_module"], env_kwargs=dict(r["env_kwargs"]), seed=r["seed"],
        reset_options=None if r["reset_options"] is None else dict(r["reset_options"]),
        policy=r["policy"], object=r["object"], handedness=r["handedness"], calibration=calibration,
        extra=dict(r["extra"]), replay_of=r["replay_of"], study=r["study"],
        study_cell=None if r["study_cell"] is None else dict(r["study_cell"]), uuid=r["uuid"],
        created_at=as_utc(r["created_at"]))
    return ExperimentRecord(id=int(r["id"]), info=info, outcome=Outcome(r["outcome"]),
                            ended_at=as_utc(r["ended_at"]), last_flush_at=as_utc(r["last_flush_at"]),
                            n_ticks=int(r["n_ticks"]), n_tracking=int(r["n_tracking"]),
                            n_hand=int(r["n_hand"]), n_steps=int(r["n_steps"]),
                            calibration_id=r["calibration_id"], n_contacts=int(r["n_contacts"]),
                            grasp=None if r["grasp_summary"] is None else GraspSummary.from_json(r["grasp_summary"]),
                            labels=tuple(r["labels"] or ()), excluded=bool(r["excluded"]),
                            deleted_at=as_utc(r["deleted_at"]))


# --------------------------------------------------------------------------- bulk insert

def _pg_type(col: sa.Column) -> str:
    t = col.type
    for cls, name in ((sa.Boolean, "bool"), (sa.BigInteger, "int8"), (sa.Integer, "int4"), (sa.Double, "float8"),
                      (sa.LargeBinary, "bytea"), (sa.String, "text")):
        if isinstance(t, cls):
            return name
    raise TypeError(f"no COPY type for {col}")  # pragma: no cover - schema uses only these


def bulk_insert(conn: sa.Connection, table: sa.Table, cols: list[str], rows: list[tuple]) -> None:
    """Insert plain tuples into ``table``: on SQLite one DB-API
    ``executemany`` (SQLAlchemy's per-row parameter processing costs 4x the
    insert itself, measured), on PostgreSQL a binary ``COPY`` (2-3x faster
    than ``executemany``), on anything else SQLAlchemy Core."""
    if not rows:
        return
    dialect = conn.dialect.name
    if dialect == "sqlite":
        conn.exec_driver_sql(f"INSERT INTO {table.name} ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                             rows)
    elif dialect == "postgresql" and conn.dialect.driver == "psycopg":
        raw = conn.connection.driver_connection
        with raw.cursor() as cur:
            with cur.copy(f"COPY {table.name} ({', '.join(cols)}) FROM STDIN (FORMAT BINARY)") as cp:
                cp.set_types([_pg_type(table.c[c]) for c in cols])
                for row in rows:
                    cp.write_row(row)
    else:
        conn.execute(table.insert(), [dict(zip(cols, r)) for r in rows])


# --------------------------------------------------------------------------- controller ticks

def insert_ticks(conn: sa.Connection, eid: int, i0: int, tk: ControllerTicks) -> None:
    """Insert k ticks as rows i0 .. i0+k-1 of experiment ``eid``."""
    if not len(tk):
        return
    n = tk.n_joints
    cols = ["experiment_id", "i", "t", "block", "mode", *S.tick_value_columns(n)]
    k = len(tk)
    values = np.concatenate([tk.q, tk.qd, tk.qdes, tk.qddes, tk.tau, tk.wdes, tk.wddes], axis=1)
    # tuples built by zip in C: a third of the cost of a Python-level comprehension
    rows = list(zip(itertools.repeat(eid, k), range(i0, i0 + k), tk.t.tolist(), tk.block.tolist(),
                    tk.mode.tolist(), *values.T.tolist()))
    bulk_insert(conn, S.controller_tick, cols, rows)


def fetch_floats(conn: sa.Connection, table: str, columns: list[str], where: dict[str, int],
                 order: str = "i", i_range: tuple[int, int] | None = None) -> np.ndarray:
    """``columns`` of ``table``'s rows matching ``where`` (column = integer,
    bound) and with ``i_range[0] <= i < i_range[1]``, in ``order``, as a
    float64 array (NULL -> NaN). Straight through the DB-API cursor: building
    SQLAlchemy Row objects and converting them costs 3x the query itself at
    10^5 rows (measured). Names are the schema's own, never a caller's text."""
    known = S.metadata.tables[table].c
    for name in (*columns, *where, order):
        if name not in known:
            raise KeyError(f"{table} has no column {name!r}")
    ph = "?" if conn.dialect.paramstyle == "qmark" else "%s"
    sql = f"SELECT {', '.join(columns)} FROM {table} WHERE " + " AND ".join(f"{k} = {ph}" for k in where)
    params = [int(v) for v in where.values()]
    if i_range is not None:
        sql += f" AND i >= {ph} AND i < {ph}"
        params += [int(i_range[0]), int(i_range[1])]
    cur = conn.connection.driver_connection.cursor()
    try:
        cur.execute(sql + f" ORDER BY {order}", params)
        rows = cur.fetchall()
    finally:
        cur.close()
    return np.array(rows, dtype=np.float64).reshape(len(rows), len(columns))


def load_ticks(conn: sa.Connection, eid: int, n: int, i_range: tuple[int, int] | None = None) -> ControllerTicks:
    """Ticks of experiment ``eid`` (an n-joint arm), in order; NULL -> NaN."""
    A = fetch_floats(conn, "controller_tick", ["t", "block", "mode", *S.tick_value_columns(n)],
                     {"experiment_id": eid}, i_range=i_range)
    if not len(A):
        return ControllerTicks.empty(n)
    out: dict[str, np.ndarray] = {"t": A[:, 0], "block": A[:, 1].astype(np.int64), "mode": A[:, 2].astype(np.int64)}
    col = 3
    for v in S.JOINT_VECTORS:
        out[v] = A[:, col:col + n]
        col += n
    c = cartesian_width(n)
    for v in S.CARTESIAN_VECTORS:
        out[v] = A[:, col:col + c]
        col += c
    return ControllerTicks(**out)


# --------------------------------------------------------------------------- tracking

@dataclass
class TrackableCache:
    """Trackable ids of one experiment by name, and their marker bases."""

    ids: dict[str, int] = field(default_factory=dict)
    bases: dict[str, np.ndarray] = field(default_factory=dict)


def _trackable_id(conn: sa.Connection, eid: int, tr: TrackableTrack, cache: TrackableCache) -> int:
    if tr.name in cache.ids:
        if not np.array_equal(cache.bases[tr.name], tr.marker_base):
            raise RecordError(f"trackable {tr.name!r}: marker_base changed within the experiment")
        return cache.ids[tr.name]
    tid = int(conn.execute(S.trackable.insert().returning(S.trackable.c.id),
                           dict(experiment_id=eid, name=tr.name, n_markers=tr.n_markers,
                                marker_base=_raw(tr.marker_base))).scalar_one())
    cache.ids[tr.name], cache.bases[tr.name] = tid, tr.marker_base
    return tid


def insert_tracking(conn: sa.Connection, eid: int, i0: int, batches: TrackingFrames | list[TrackingFrames],
                    cache: TrackableCache) -> int:
    """Insert tracking batches as frames i0, i0+1, ...; one statement per
    table for all of them. Returns the number of frames."""
    batches = [batches] if isinstance(batches, TrackingFrames) else batches
    frames: list[tuple] = []
    samples: list[tuple] = []
    i = i0
    # Consecutive batches with the same trackables are handled as one, so that
    # a 100 Hz stream of one-frame batches costs vectorised work, not per-batch work.
    groups: list[list[TrackingFrames]] = []
    for fr in batches:
        names = tuple(tr.name for tr in fr.trackables)
        if groups and tuple(tr.name for tr in groups[-1][-1].trackables) == names:
            groups[-1].append(fr)
        else:
            groups.append([fr])
    for group in groups:
        f = sum(len(fr) for fr in group)
        idx = range(i, i + f)
        raw = [m for fr in group for m in fr.raw_markers]
        frames.extend(zip(itertools.repeat(eid, f), idx, np.concatenate([fr.t for fr in group]).tolist(),
                          np.concatenate([fr.frame_updated for fr in group]).tolist(),
                          [m.shape[0] for m in raw], [_raw(m) for m in raw]))
        for k in range(len(group[0].trackables)):
            trs = [fr.trackables[k] for fr in group]
            for tr in trs:  # every batch's marker base must match the stored one
                tid = _trackable_id(conn, eid, tr, cache)
            cat = {a: np.concatenate([getattr(tr, a) for tr in trs]) for a in
                   ("tracked", "position", "quaternion", "marker_actual", "marker_expected", "marker_error")}
            err = cat["marker_error"]
            ok = np.isfinite(err).all(axis=1) & (err.shape[1] > 0)
            mean = np.where(ok, err.mean(axis=1) if err.shape[1] else 0.0, np.nan).tolist()
            samples.extend(zip(itertools.repeat(eid, f), idx, itertools.repeat(tid, f), cat["tracked"].tolist(),
                               *cat["position"].T.tolist(), *cat["quaternion"].T.tolist(),
                               [None if m != m else m for m in mean],
                               _rows(cat["marker_actual"]), _rows(cat["marker_expected"]), _rows(err)))
        i += f
    bulk_insert(conn, S.tracking_frame, ["experiment_id", "i", "t", "frame_updated", "n_raw", "raw_markers"], frames)
    bulk_insert(conn, S.trackable_sample, ["experiment_id", "frame_i", "trackable_id", "tracked", "x", "y", "z", "qw",
                                           "qx", "qy", "qz", "mean_error", "marker_actual", "marker_expected",
                                           "marker_error"], samples)
    return i - i0


def load_trackable_cache(conn: sa.Connection, eid: int) -> TrackableCache:
    cache = TrackableCache()
    for r in conn.execute(sa.select(S.trackable).where(S.trackable.c.experiment_id == eid)).mappings():
        cache.ids[r["name"]] = int(r["id"])
        cache.bases[r["name"]] = _unraw(r["marker_base"], (r["n_markers"], 3))
    return cache


def load_tracking(conn: sa.Connection, eid: int) -> TrackingFrames:
    """All tracking frames of ``eid`` as one batch. A trackable absent from
    some frames gets tracked=False and NaN values there."""
    tf = S.tracking_frame.c
    frames = conn.execute(sa.select(tf.i, tf.t, tf.frame_updated, tf.n_raw, tf.raw_markers)
                          .where(tf.experiment_id == eid).order_by(tf.i)).all()
    # (positional access: Row.t is SQLAlchemy's tuple accessor, not our column)
    f = len(frames)
    index = {int(r[0]): j for j, r in enumerate(frames)}
    raw = tuple(_unraw(r[4], (r[3], 3)) for r in frames)
    tracks = []
    ts = S.trackable_sample.c
    tb = S.trackable.c
    for tr in conn.execute(sa.select(S.trackable).where(tb.experiment_id == eid).order_by(tb.id)).mappings():
        k = tr["n_markers"]
        tracked = np.zeros(f, bool)
        pos = np.full((f, 3), np.nan)
        quat = np.full((f, 4), np.nan)
        ma = np.full((f, k, 3), np.nan)
        me = np.full((f, k, 3), np.nan)
        err = np.full((f, k), np.nan)
        for s in conn.execute(sa.select(S.trackable_sample).where(ts.trackable_id == tr["id"])
                              .order_by(ts.frame_i)).mappings():
            j = index[int(s["frame_i"])]
            tracked[j] = s["tracked"]
            pos[j] = (s["x"], s["y"], s["z"])
            quat[j] = (s["qw"], s["qx"], s["qy"], s["qz"])
            ma[j] = _unraw(s["marker_actual"], (k, 3))
            me[j] = _unraw(s["marker_expected"], (k, 3))
            err[j] = _unraw(s["marker_error"], (k,))
        tracks.append(TrackableTrack(name=tr["name"], marker_base=_unraw(tr["marker_base"], (k, 3)),
                                     tracked=tracked, position=pos, quaternion=quat, marker_actual=ma,
                                     marker_expected=me, marker_error=err))
    return TrackingFrames(t=np.array([r[1] for r in frames], dtype=np.float64),
                          frame_updated=np.array([bool(r[2]) for r in frames], dtype=bool),
                          raw_markers=raw, trackables=tuple(tracks))


# --------------------------------------------------------------------------- hand, env steps

def insert_hand(conn: sa.Connection, eid: int, i0: int, h: HandSamples) -> None:
    if not len(h):
        return
    vals = np.concatenate([h.position, h.velocity, h.strain], axis=1).tolist()
    bulk_insert(conn, S.hand_sample, ["experiment_id", "i", "t", *S.HAND_COLUMNS, "command"],
                [(eid, i0 + j, t, *v, cmd) for j, (t, v, cmd) in enumerate(zip(h.t.tolist(), vals, h.command))])


def load_hand(conn: sa.Connection, eid: int) -> HandSamples:
    c = S.hand_sample.c
    rows = conn.execute(sa.select(c.t, *[c[x] for x in S.HAND_COLUMNS], c.command)
                        .where(c.experiment_id == eid).order_by(c.i)).all()
    if not rows:
        return HandSamples(t=np.zeros(0), position=np.zeros((0, 4)), velocity=np.zeros((0, 4)),
                           strain=np.zeros((0, 3)), command=())
    A = np.array([r[:-1] for r in rows], dtype=np.float64)
    return HandSamples(t=A[:, 0], position=A[:, 1:5], velocity=A[:, 5:9], strain=A[:, 9:12],
                       command=tuple(r[-1] for r in rows))


def insert_steps(conn: sa.Connection, eid: int, i0: int, s: EnvSteps) -> None:
    if not len(s):
        return
    bulk_insert(conn, S.env_step, ["experiment_id", "i", "t", "action", "reward", "terminated", "truncated",
                                   "observation"],
                [(eid, i0 + j, t, codec.encode(a), r, te, tr, codec.encode(o))
                 for j, (t, a, r, te, tr, o) in enumerate(zip(s.t.tolist(), s.action, s.reward.tolist(),
                                                              s.terminated.tolist(), s.truncated.tolist(),
                                                              s.observation))])


def load_steps(conn: sa.Connection, eid: int) -> EnvSteps:
    c = S.env_step.c
    rows = conn.execute(sa.select(c.t, c.action, c.reward, c.terminated, c.truncated, c.observation)
                        .where(c.experiment_id == eid).order_by(c.i)).all()
    return EnvSteps(t=np.array([r[0] for r in rows], dtype=np.float64),
                    action=tuple(codec.decode(r[1]) for r in rows),
                    reward=np.array([r[2] for r in rows], dtype=np.float64),
                    terminated=np.array([bool(r[3]) for r in rows], dtype=bool),
                    truncated=np.array([bool(r[4]) for r in rows], dtype=bool),
                    observation=tuple(codec.decode(r[5]) for r in rows))


# --------------------------------------------------------------------------- contacts

def insert_contacts(conn: sa.Connection, eid: int, i0: int, gc: GraspContacts) -> None:
    """Insert c contacts as rows i0 .. i0+c-1 of experiment ``eid``."""
    c = len(gc)
    if not c:
        return
    values = np.column_stack([gc.position, gc.normal, gc.force, gc.friction, gc.torsion, gc.center, gc.length])
    sds = np.column_stack([gc.position_sd, gc.normal_sd, gc.force_sd])
    rows = list(zip(itertools.repeat(eid, c), range(i0, i0 + c), gc.t.tolist(), gc.link, *values.T.tolist(),
                    *[[None if v != v else v for v in col] for col in sds.T.tolist()]))   # an sd's NaN: NULL
    bulk_insert(conn, S.grasp_contact,
                ["experiment_id", "i", "t", "link", *S.CONTACT_COLUMNS, *S.CONTACT_SD_COLUMNS], rows)


def load_contacts(conn: sa.Connection, eid: int) -> GraspContacts:
    c = S.grasp_contact.c
    rows = conn.execute(sa.select(c.t, c.link, *[c[x] for x in S.CONTACT_COLUMNS + S.CONTACT_SD_COLUMNS])
                        .where(c.experiment_id == eid).order_by(c.i)).all()
    if not rows:
        return GraspContacts.empty()
    A = np.array([(r[0], *r[2:]) for r in rows], dtype=np.float64)    # NULL reads back as NaN
    return GraspContacts(t=A[:, 0], link=tuple(r[1] for r in rows), position=A[:, 1:4], normal=A[:, 4:7],
                         force=A[:, 7:10], friction=A[:, 10], torsion=A[:, 11], center=A[:, 12:15], length=A[:, 15],
                         position_sd=A[:, 16], normal_sd=A[:, 17], force_sd=A[:, 18])


def grasp_columns(summary: GraspSummary | None) -> dict[str, Any]:
    """The experiment's grasp columns for ``summary`` (all NULL: never touched)."""
    if summary is None:
        return dict(grasp_t=None, grasp_epsilon=None, grasp_volume=None, grasp_summary=None)
    return dict(grasp_t=summary.t_hold, grasp_epsilon=summary.epsilon, grasp_volume=summary.volume,
                grasp_summary=summary.to_json())


def update_experiment(conn: sa.Connection, eid: int, **values: Any) -> None:
    conn.execute(S.experiment.update().where(S.experiment.c.id == eid).values(**values))


def delete_experiments(conn: sa.Connection, ids: Iterable[int]) -> int:
    """Delete experiments and (by cascade) all their samples; calibrations
    that no experiment uses any more go too."""
    ids = list(ids)
    if not ids:
        return 0
    # Explicit child deletes: the cascade would do it, but on SQLite a large
    # cascade runs row by row through the foreign-key machinery.
    for t in (S.trackable_sample, S.tracking_frame, S.trackable, S.controller_tick, S.hand_sample, S.env_step,
              S.grasp_contact, S.experiment_note):
        conn.execute(t.delete().where(t.c.experiment_id.in_(ids)))
    n = conn.execute(S.experiment.delete().where(S.experiment.c.id.in_(ids))).rowcount
    used = sa.select(S.experiment.c.calibration_id).where(S.experiment.c.calibration_id.is_not(None))
    conn.execute(S.calibration.delete().where(S.calibration.c.id.not_in(used)))
    return int(n)
