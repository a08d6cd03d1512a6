"""The database: where it is, opening it safely, and the queries researchers ask.

Where: an embedded SQLite file needs no server and is the default, at
``<user data dir>/wam-testbed/gad.sqlite`` (platformdirs); the environment
variable ``WAM_GAD_URL`` or an explicit URL/path overrides it. A shared lab
database is PostgreSQL by URL, ``postgresql://user@host/db`` (driven by
psycopg 3). Both go through the same SQLAlchemy layer and schema.

SQLite is opened in WAL mode (a reader — the CLI, Rerun replay — never
blocks the recorder), with ``synchronous=FULL`` (a commit survives power
loss, not only a killed process; commits happen about once a second, so the
fsync costs nothing measurable), foreign keys on, and write transactions
taken with ``BEGIN IMMEDIATE`` so two writers queue on the busy timeout
instead of failing on a lock upgrade.

Damaged files (issue 12, item 8): opening an SQLite file for writing first
runs ``PRAGMA quick_check(1)`` on a separate ``mode=ro`` connection and
refuses a damaged one with :class:`CorruptDatabaseError` before anything is
written. The check reads every page: measured 2.3-3.6 ms/MB from the page
cache (30-45 ms for five 10 s, 500 Hz, 7-joint episodes, 11 MB; 110 ms for
twenty, 46 MB), so seconds for a multi-GB lab file and more from a cold
disk. It therefore runs once per open, not per episode, and
``check_integrity=False`` skips it. Each
:meth:`Recorder.begin` runs the cheap part again (``quick_check`` of the
schema table and freelist, and of the ``experiment`` table; well under
1 ms), and any later write that meets a damaged page fails with the same
error.

Read-only media: ``read_only=True`` opens with ``mode=ro`` (nothing can be
written, the schema is only checked); where the directory is not writable
and no ``-shm`` file exists (a DVD, a read-only mount, an archive), WAL
readers cannot make their shared-memory file, so the file is opened
``immutable=1`` (no locks, no ``-shm``), which is sound because nothing can
write there. Opening for writing on read-only storage is refused with
:class:`ReadOnlyDatabaseError`.
"""

from __future__ import annotations

import contextlib
import errno
import os
import sqlite3
import urllib.parse
import uuid as uuid_mod
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa

from . import codec, store
from . import schema as S
from .errors import (CorruptDatabaseError, DatabaseBusyError, DatabaseError, DatabaseUnavailableError,
                     ExperimentNotFoundError, GADError, NotAGraspDatabaseError, ReadOnlyDatabaseError,
                     StorageFullError, CurationError, FilterError, RecordError, StudyNotFoundError)
from .migrations import ensure_schema
from .recorder import Recorder, write_episode
from .records import ControllerTicks, EnvSteps, GraspContacts, HandSamples, Outcome, Source, TrackingFrames
from .store import ExperimentRecord

ENV_VAR = "WAM_GAD_URL"
APP_NAME = "wam-testbed"
DEFAULT_FILENAME = "gad.sqlite"


def default_path() -> Path:
    """``<user data dir>/wam-testbed/gad.sqlite``."""
    import platformdirs

    return platformdirs.user_data_path(APP_NAME) / DEFAULT_FILENAME


def resolve_url(url: str | os.PathLike | None = None) -> str:
    """A SQLAlchemy URL from an explicit URL or path, else ``$WAM_GAD_URL``,
    else the default SQLite file. Plain paths mean SQLite files;
    ``postgresql://`` URLs are pinned to the psycopg 3 driver."""
    if url is None:
        url = os.environ.get(ENV_VAR) or default_path()
    if isinstance(url, os.PathLike) or "://" not in str(url):
        return "sqlite:///" + str(Path(url).expanduser().absolute())
    url = str(url)
    for prefix in ("postgresql://", "postgres://"):
        if url.startswith(prefix):
            return "postgresql+psycopg://" + url[len(prefix):]
    return url


def _message(orig: BaseException) -> str:
    return str(orig).strip().splitlines()[0] if str(orig).strip() else type(orig).__name__


def translate(e: BaseException, url: str) -> GADError:
    """Map a driver error onto the package's error tree."""
    orig = getattr(e, "orig", None) or e
    msg = _message(orig)
    low = msg.lower()
    sqlstate = getattr(orig, "sqlstate", None)
    if ("database or disk is full" in low or sqlstate == "53100" or "no space left" in low
            or getattr(orig, "errno", None) == errno.ENOSPC):
        return StorageFullError(f"storage full, transaction rolled back ({msg})", url=url)
    if "file is not a database" in low or "malformed" in low:
        return CorruptDatabaseError(f"corrupt database file ({msg})", url=url)
    if "database is locked" in low or "database table is locked" in low:
        return DatabaseBusyError(f"database busy: another process holds the write lock ({msg})", url=url)
    if "unable to open database file" in low:
        return DatabaseUnavailableError(f"cannot open the database file ({msg})", url=url)
    operational = isinstance(e, sa.exc.OperationalError) or type(orig).__name__ == "OperationalError"
    if operational and (sqlstate is None or sqlstate.startswith("08")):
        return DatabaseUnavailableError(f"cannot reach the database ({msg})", url=url)
    return DatabaseError(f"{type(orig).__name__}: {msg}", url=url)


def _driver_errors() -> tuple[type[BaseException], ...]:
    import sqlite3

    errors: list[type[BaseException]] = [sqlite3.Error]
    try:
        import psycopg

        errors.append(psycopg.Error)
    except ImportError:  # pragma: no cover - psycopg is a dependency
        pass
    return tuple(errors)


_DRIVER_ERRORS = _driver_errors()


@contextlib.contextmanager
def translate_errors(url: str) -> Iterator[None]:
    try:
        yield
    except GADError:
        raise
    except (sa.exc.DBAPIError, sa.exc.ArgumentError, sa.exc.NoSuchModuleError) as e:
        raise translate(e, url) from e
    except _DRIVER_ERRORS as e:  # raised by the fast paths that use the DB-API cursor directly
        raise translate(e, url) from e
    except OSError as e:
        if e.errno == errno.ENOSPC:
            raise StorageFullError(f"storage full ({e})", url=url) from e
        raise


def create_postgresql_database(url: str | os.PathLike | None, error: Exception) -> bool:
    """Where ``error`` says a PostgreSQL database does not exist, create it
    on its server (through the server's ``postgres`` database); returns
    whether it did. Used by ``wam db init`` only: recording never creates
    a server database behind the user's back."""
    parsed = sa.engine.make_url(resolve_url(url))
    if parsed.get_backend_name() != "postgresql" or "does not exist" not in str(error) or not parsed.database:
        return False
    display = parsed.render_as_string(hide_password=True)
    engine = sa.create_engine(parsed.set(database="postgres"), isolation_level="AUTOCOMMIT")
    try:
        with translate_errors(display), engine.connect() as conn:
            name = parsed.database.replace('"', '""')
            conn.execute(sa.text(f'CREATE DATABASE "{name}"'))
    finally:
        engine.dispose()
    return True


#: the orders an experiment listing can take (``ExperimentFilter.sort``), each with the id as tie-break
SORT_KEYS = ("created", "id", "type", "source", "outcome", "object", "policy", "env", "steps", "epsilon")
_TEXT_MAX = 200


@dataclass(frozen=True)
class ExperimentFilter:
    """Which experiments to list or export; every field left None matches all.
    ``since``/``until`` bound ``created_at`` (UTC; ``until`` exclusive).
    ``text`` matches the description and the notes (case-insensitive, as a
    substring). Experiments in the trash are left out unless ``trashed``
    (then only they are listed). ``sort`` is one of :data:`SORT_KEYS`."""

    experiment_type: str | None = None
    source: Source | str | None = None
    outcome: Outcome | str | None = None
    object: str | None = None
    policy: str | None = None
    env_id: str | None = None
    since: datetime | None = None
    until: datetime | None = None
    ids: Sequence[int] | None = None
    min_epsilon: float | None = None      #: the grasp's ε at the hold at least this (an episode never touching: out)
    study: str | None = None              #: a grasp study's uuid: its episodes only
    text: str | None = None
    label: str | None = None
    excluded: bool | None = None          #: True: only those marked excluded; False: only the others
    trashed: bool = False
    limit: int | None = None
    offset: int = 0
    sort: str = "created"
    newest_first: bool = False            #: descending order of ``sort``

    def __post_init__(self) -> None:
        if self.sort not in SORT_KEYS:
            raise FilterError(f"sort: unknown order {self.sort!r} (one of {', '.join(SORT_KEYS)})")
        if self.limit is not None and self.limit < 0 or self.offset < 0:
            raise FilterError(f"limit and offset must be >= 0, got limit={self.limit}, offset={self.offset}")
        if self.text is not None and len(self.text) > _TEXT_MAX:
            raise FilterError(f"text: at most {_TEXT_MAX} characters, got {len(self.text)}")
        for name in ("text", "label", "object", "policy", "env_id", "experiment_type", "study"):
            v = getattr(self, name)
            if isinstance(v, str) and "\x00" in v:
                raise FilterError(f"{name}: may not contain a NUL character")
        for name, enum in (("source", Source), ("outcome", Outcome)):
            v = getattr(self, name)
            if v is not None:
                try:
                    enum.parse(v)
                except (ValueError, RecordError):
                    raise FilterError(f"{name}: {v!r} is not one of {', '.join(m.value for m in enum)}") from None

    def where(self) -> list[sa.ColumnElement[bool]]:
        c = S.experiment.c
        w: list[sa.ColumnElement[bool]] = [c.deleted_at.is_not(None) if self.trashed else c.deleted_at.is_(None)]
        if self.experiment_type is not None:
            w.append(c.experiment_type == self.experiment_type)
        if self.source is not None:
            w.append(c.source == Source.parse(self.source).value)
        if self.outcome is not None:
            w.append(c.outcome == Outcome.parse(self.outcome).value)
        for name in ("object", "policy", "env_id"):
            if getattr(self, name) is not None:
                w.append(c[name] == getattr(self, name))
        if self.since is not None:
            w.append(c.created_at >= _utc(self.since))
        if self.until is not None:
            w.append(c.created_at < _utc(self.until))
        if self.ids is not None:
            w.append(c.id.in_(list(self.ids)))
        if self.min_epsilon is not None:
            w.append(c.grasp_epsilon >= float(self.min_epsilon))
        if self.study is not None:
            w.append(c.study == self.study)
        if self.excluded is not None:
            w.append(c.excluded == bool(self.excluded))
        if self.text:
            needle = self.text.lower()
            n = S.experiment_note.c
            in_notes = sa.exists().where(n.experiment_id == c.id,
                                         sa.func.lower(n.text).contains(needle, autoescape=True))
            w.append(sa.or_(sa.func.lower(c.description).contains(needle, autoescape=True), in_notes))
        if self.label:
            # labels are a JSON list of lower-case words (check_labels); a quoted match finds one exactly
            w.append(sa.cast(c.labels, sa.Text).contains(f'"{self.label.lower()}"', autoescape=True))
        return w

    def order_by(self) -> list[sa.ColumnElement]:
        c = S.experiment.c
        col = {"created": c.created_at, "id": c.id, "type": c.experiment_type, "source": c.source,
               "outcome": c.outcome, "object": c.object, "policy": c.policy, "env": c.env_id, "steps": c.n_steps,
               "epsilon": c.grasp_epsilon}[self.sort]
        # NULLS LAST only where a column can be NULL: SQLite cannot walk an index for it
        nullable = col.nullable and col is not c.id
        key = col.desc() if self.newest_first else col.asc()
        return [key.nulls_last() if nullable else key, c.id.desc() if self.newest_first else c.id.asc()]


@dataclass(frozen=True)
class Note:
    """A person's note on an experiment."""

    id: int
    experiment_id: int
    created_at: datetime
    text: str

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "experiment_id": self.experiment_id, "created_at": self.created_at.isoformat(),
                "text": self.text}


NOTE_MAX = 10_000          #: characters of one note
LABEL_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.:-")
LABELS_MAX = 32


def check_labels(labels: Sequence[str]) -> tuple[str, ...]:
    """Labels as stored: each 1-64 of letters, digits and ``_.:-``, in lower
    case (a label matches whatever its case was typed in, on both backends),
    at most :data:`LABELS_MAX`, duplicates dropped (order kept)."""
    out: dict[str, None] = {}
    for lab in labels:
        if not isinstance(lab, str) or not 1 <= len(lab) <= 64 or not set(lab) <= LABEL_CHARS:
            raise CurationError(f"label {lab!r}: 1 to 64 letters, digits or _ . : - (e.g. 'slipped', 'review:42')")
        out.setdefault(lab.lower())
    if len(out) > LABELS_MAX:
        raise CurationError(f"at most {LABELS_MAX} labels, got {len(out)}")
    return tuple(out)


def _utc(dt: datetime) -> datetime:
    return dt.replace(tzinfo=timezone.utc) if dt.tzinfo is None else dt.astimezone(timezone.utc)


@dataclass(frozen=True)
class StudyRecord:
    """A grasp study (``wam experiment run``): its name, spec as parsed and as written."""

    id: int
    uuid: str
    name: str
    created_at: datetime
    spec: dict
    spec_text: str


def _study_of(r) -> StudyRecord:
    return StudyRecord(int(r["id"]), r["uuid"], r["name"], store.as_utc(r["created_at"]), dict(r["spec"]),
                       r["spec_text"])


@dataclass(frozen=True, eq=False)
class Episode:
    """One stored experiment with all its samples."""

    record: ExperimentRecord
    ticks: ControllerTicks | None
    tracking: TrackingFrames
    hand: HandSamples
    steps: EnvSteps
    initial_observation: Any
    replay_of_uuid: str | None = None  #: set by importers; the stored id is resolved on insert
    contacts: GraspContacts = field(default_factory=GraspContacts.empty)  #: the hand's contacts with the object

    @property
    def id(self) -> int:
        return self.record.id

    @property
    def info(self):
        return self.record.info


class Database:
    """A grasp database at ``url`` (see :func:`resolve_url`).

    Opening creates the schema in an empty database and upgrades an older
    one (``migrate=False`` refuses instead); a newer schema, a corrupt file,
    a file that is some other database, an unreachable server each raise
    their :class:`~wam_gad.errors.DatabaseError` subclass.
    ``sqlite_pragmas`` are extra ``PRAGMA name=value`` set on every SQLite
    connection (the tests use ``max_page_count`` to emulate a full disk).

    ``read_only=True`` opens for reading only (also on read-only media; see
    the module docstring): never creates, migrates or writes, and
    :meth:`writing` raises :class:`ReadOnlyDatabaseError`. Opened for
    writing, an SQLite file on read-only storage is refused with that error
    and one with damaged pages with :class:`CorruptDatabaseError`
    (``check_integrity=False`` skips the page check).
    """

    def __init__(self, url: str | os.PathLike | None = None, *, create: bool = True, migrate: bool = True,
                 read_only: bool = False, check_integrity: bool = True, busy_timeout_s: float = 30.0,
                 sqlite_pragmas: dict[str, Any] | None = None):
        self.url = resolve_url(url)
        self.read_only = bool(read_only)
        self.check_integrity = bool(check_integrity)
        try:
            parsed = sa.engine.make_url(self.url)
        except sa.exc.ArgumentError as e:
            raise DatabaseUnavailableError(f"not a database URL: {url!r} ({e})") from e
        self.display_url = parsed.render_as_string(hide_password=True)
        self.dialect = parsed.get_backend_name()
        with translate_errors(self.display_url):
            if self.dialect == "sqlite":
                self.path = Path(parsed.database) if parsed.database and parsed.database != ":memory:" else None
                ro_uri = None
                if self.path is not None:
                    if not self.path.exists():
                        if read_only or not create:
                            raise NotAGraspDatabaseError("no database file", url=self.display_url)
                        _refuse_read_only_storage(self.path, self.display_url)
                        self.path.parent.mkdir(parents=True, exist_ok=True)
                    elif self.path.is_dir():
                        raise DatabaseUnavailableError("path is a directory", url=self.display_url)
                    elif read_only:
                        ro_uri = _read_only_uri(self.path, self.display_url)
                    else:
                        _refuse_read_only_storage(self.path, self.display_url)
                        if check_integrity:
                            _refuse_damaged_pages(self.path, self.display_url, busy_timeout_s)
                self.engine = _sqlite_engine(self.url, busy_timeout_s, sqlite_pragmas or {}, read_only=read_only,
                                             uri=ro_uri)
            else:
                self.path = None
                args = {"options": "-c default_transaction_read_only=on"} \
                    if read_only and self.dialect == "postgresql" else {}
                self.engine = sa.create_engine(self.url, pool_pre_ping=True, connect_args=args)
            try:
                self.version = ensure_schema(self.engine, url=self.display_url, create=create, migrate=migrate,
                                             read_only=read_only)
            except BaseException:
                self.engine.dispose()
                raise

    # ------------------------------------------------------------------ plumbing
    def __repr__(self) -> str:
        return f"Database({self.display_url!r}, schema v{self.version}{', read-only' if self.read_only else ''})"

    def __enter__(self) -> Database:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        self.engine.dispose()

    @contextlib.contextmanager
    def reading(self) -> Iterator[sa.Connection]:
        """A connection in a read transaction (one consistent snapshot)."""
        with translate_errors(self.display_url), self.engine.connect() as conn, conn.begin():
            yield conn

    @contextlib.contextmanager
    def writing(self) -> Iterator[sa.Connection]:
        """A connection in a write transaction: committed on exit, rolled
        back entirely if anything inside raises."""
        if self.read_only:
            raise ReadOnlyDatabaseError("opened read-only (read_only=True): nothing can be written; "
                                        "open it without read_only to record", url=self.display_url)
        with translate_errors(self.display_url):
            with self.engine.connect().execution_options(gad_write=True) as conn, conn.begin():
                yield conn

    # ------------------------------------------------------------------ queries
    def experiments(self, flt: ExperimentFilter | None = None, **kw: Any) -> list[ExperimentRecord]:
        """Experiments matching ``flt`` (or the same fields as keywords),
        oldest first unless ``newest_first``."""
        flt = flt or ExperimentFilter(**kw)
        stmt = sa.select(S.experiment).where(*flt.where()).order_by(*flt.order_by())
        if flt.limit is not None:
            stmt = stmt.limit(flt.limit)
        if flt.offset:
            stmt = stmt.offset(flt.offset)
        with self.reading() as conn:
            rows = list(conn.execute(stmt).mappings())
            cals = {cid: store.load_calibration(conn, cid) for cid in {r["calibration_id"] for r in rows} if cid}
            return [store.record_from_row(r, cals.get(r["calibration_id"])) for r in rows]

    def count(self, flt: ExperimentFilter | None = None, **kw: Any) -> int:
        """How many experiments match ``flt`` (its limit and offset aside)."""
        flt = flt or ExperimentFilter(**kw)
        with self.reading() as conn:
            return int(conn.execute(sa.select(sa.func.count()).select_from(S.experiment)
                                    .where(*flt.where())).scalar_one())

    def _resolve_id(self, conn: sa.Connection, experiment: int | str) -> int:
        c = S.experiment.c
        if isinstance(experiment, str) and not experiment.isdigit():
            found = conn.execute(sa.select(c.id).where(c.uuid == experiment)).scalar()
        else:
            try:
                eid = int(experiment)
            except (TypeError, ValueError):
                raise ExperimentNotFoundError(experiment, url=self.display_url) from None
            found = conn.execute(sa.select(c.id).where(c.id == eid)).scalar()
        if found is None:
            raise ExperimentNotFoundError(experiment, url=self.display_url)
        return int(found)

    def experiment(self, experiment: int | str) -> ExperimentRecord:
        """One experiment by id (or uuid), with its calibration."""
        with self.reading() as conn:
            eid = self._resolve_id(conn, experiment)
            row = conn.execute(sa.select(S.experiment).where(S.experiment.c.id == eid)).mappings().one()
            cal = store.load_calibration(conn, row["calibration_id"]) if row["calibration_id"] else None
            return store.record_from_row(row, cal)

    def load_episode(self, experiment: int | str) -> Episode:
        """Everything stored for one experiment, read in one snapshot."""
        with self.reading() as conn:
            eid = self._resolve_id(conn, experiment)
            row = conn.execute(sa.select(S.experiment).where(S.experiment.c.id == eid)).mappings().one()
            cal = store.load_calibration(conn, row["calibration_id"]) if row["calibration_id"] else None
            rec = store.record_from_row(row, cal)
            n = rec.info.dof or _stored_dof(conn, eid)
            ticks = store.load_ticks(conn, eid, n) if n else None

            return Episode(record=rec, ticks=ticks, tracking=store.load_tracking(conn, eid),
                           hand=store.load_hand(conn, eid), steps=store.load_steps(conn, eid),
                           initial_observation=codec.decode(row["initial_observation"]),
                           contacts=store.load_contacts(conn, eid))

    def ticks(self, experiment: int | str, start: int = 0, stop: int | None = None) -> ControllerTicks:
        """Controller ticks ``start:stop`` of one experiment."""
        with self.reading() as conn:
            eid = self._resolve_id(conn, experiment)
            dof = conn.execute(sa.select(S.experiment.c.dof).where(S.experiment.c.id == eid)).scalar()
            n = dof or _stored_dof(conn, eid) or 1
            return store.load_ticks(conn, eid, n, (start, stop if stop is not None else 2 ** 62))

    def delete(self, experiments: Sequence[int | str]) -> int:
        """Delete experiments (ids or uuids) and all their samples, in one
        transaction; unknown ids raise before anything is deleted."""
        with self.writing() as conn:
            ids = [self._resolve_id(conn, e) for e in experiments]
            return store.delete_experiments(conn, ids)

    def replays_of(self, experiment: int | str) -> list[int]:
        """The experiments that replay (re-simulate) this one, oldest first."""
        c = S.experiment.c
        with self.reading() as conn:
            eid = self._resolve_id(conn, experiment)
            return [int(i) for i in conn.execute(sa.select(c.id).where(c.replay_of == eid, c.deleted_at.is_(None))
                                                 .order_by(c.id)).scalars()]

    # ------------------------------------------------------------------ curation
    def add_note(self, experiment: int | str, text: str) -> Note:
        """A note on one experiment (kept with it, searched by ``ExperimentFilter.text``)."""
        text = (text or "").strip()
        if not text or len(text) > NOTE_MAX:
            raise CurationError(f"a note is 1 to {NOTE_MAX} characters of text, got {len(text)}")
        if "\x00" in text:
            raise CurationError("a note may not contain a NUL character")
        now = datetime.now(timezone.utc)
        with self.writing() as conn:
            eid = self._resolve_id(conn, experiment)
            nid = conn.execute(S.experiment_note.insert().returning(S.experiment_note.c.id),
                               {"experiment_id": eid, "created_at": now, "text": text}).scalar_one()
        return Note(int(nid), eid, now, text)

    def notes(self, experiment: int | str) -> list[Note]:
        """One experiment's notes, oldest first."""
        n = S.experiment_note.c
        with self.reading() as conn:
            eid = self._resolve_id(conn, experiment)
            rows = conn.execute(sa.select(S.experiment_note).where(n.experiment_id == eid)
                                .order_by(n.created_at, n.id)).mappings().all()
        return [Note(int(r["id"]), eid, store.as_utc(r["created_at"]), r["text"]) for r in rows]

    def set_labels(self, experiment: int | str, labels: Sequence[str]) -> tuple[str, ...]:
        """Replace one experiment's labels (see :func:`check_labels`)."""
        labels = check_labels(labels)
        with self.writing() as conn:
            store.update_experiment(conn, self._resolve_id(conn, experiment), labels=list(labels) or None)
        return labels

    def set_excluded(self, experiment: int | str, excluded: bool) -> None:
        """Mark one experiment as excluded from analyses (or include it again)."""
        with self.writing() as conn:
            store.update_experiment(conn, self._resolve_id(conn, experiment), excluded=bool(excluded))

    def trash(self, experiments: Sequence[int | str]) -> int:
        """Move experiments to the trash: hidden from listings, kept whole
        until :meth:`purge_trash`, back with :meth:`restore`. Unknown ids
        raise before anything changes; returns how many were moved."""
        now = datetime.now(timezone.utc)
        c = S.experiment.c
        with self.writing() as conn:
            ids = [self._resolve_id(conn, e) for e in experiments]
            return int(conn.execute(S.experiment.update().where(c.id.in_(ids), c.deleted_at.is_(None))
                                    .values(deleted_at=now)).rowcount)

    def restore(self, experiments: Sequence[int | str]) -> int:
        """Take experiments out of the trash; returns how many were in it."""
        c = S.experiment.c
        with self.writing() as conn:
            ids = [self._resolve_id(conn, e) for e in experiments]
            return int(conn.execute(S.experiment.update().where(c.id.in_(ids), c.deleted_at.is_not(None))
                                    .values(deleted_at=None)).rowcount)

    def purge_trash(self, older_than: timedelta) -> int:
        """Delete for good the experiments in the trash for longer than ``older_than``."""
        cut = datetime.now(timezone.utc) - older_than
        c = S.experiment.c
        with self.writing() as conn:
            ids = list(conn.execute(sa.select(c.id).where(c.deleted_at.is_not(None), c.deleted_at < cut)).scalars())
            return store.delete_experiments(conn, ids)

    def successful_grasps(self, object: str, **kw: Any) -> list[ExperimentRecord]:
        """All successful grasps of ``object`` (index experiment(object, outcome))."""
        return self.experiments(ExperimentFilter(object=object, outcome=Outcome.SUCCESS, **kw))

    def finger_velocity_vs_arm_pose(self, flt: ExperimentFilter | None = None) -> dict[str, np.ndarray]:
        """Every hand sample of the matching experiments next to the arm pose
        at that time — the thesis's example query (§3.4.1: "search for finger
        velocity data and relate it to how the arm was positioned").

        The arm pose is the last controller tick at or before the hand
        sample, found by a correlated subquery on index
        ``controller_tick(experiment_id, t)``. Returns arrays
        ``experiment_id`` (m,), ``t`` (m,), ``finger_velocity`` (m, 4),
        ``finger_position`` (m, 4), ``q`` (m, 7) (NaN past the arm's dof).
        """
        flt = flt or ExperimentFilter()
        h, c, e = S.hand_sample.c, S.controller_tick.alias("ct"), S.experiment.c
        last_tick = (sa.select(c.c.i).where(c.c.experiment_id == h.experiment_id, c.c.t <= h.t)
                     .order_by(c.c.t.desc()).limit(1).correlate(S.hand_sample).scalar_subquery())
        ct = S.controller_tick.alias("pose")
        qcols = [ct.c[x] for x in S.joint_columns("q")]
        stmt = (sa.select(h.experiment_id, h.t, *[h[f"v{j}"] for j in range(1, 5)],
                          *[h[f"p{j}"] for j in range(1, 5)], *qcols)
                .select_from(S.hand_sample.join(S.experiment, e.id == h.experiment_id)
                             .join(ct, sa.and_(ct.c.experiment_id == h.experiment_id, ct.c.i == last_tick)))
                .where(*flt.where()).order_by(h.experiment_id, h.i))
        with self.reading() as conn:
            rows = conn.execute(stmt).all()
        A = np.array(rows, dtype=np.float64).reshape(len(rows), 2 + 4 + 4 + 7)
        return {"experiment_id": A[:, 0].astype(np.int64), "t": A[:, 1], "finger_velocity": A[:, 2:6],
                "finger_position": A[:, 6:10], "q": A[:, 10:17]}

    def sql(self, query: str, params: dict[str, Any] | None = None) -> tuple[list[str], list[tuple]]:
        """Run one read-only SQL query (SQLite ``query_only``; PostgreSQL a
        READ ONLY transaction); returns (column names, rows)."""
        with translate_errors(self.display_url), self.engine.connect() as conn:
            # the pragma goes straight to the driver: through SQLAlchemy it
            # would open the transaction before we could begin it ourselves
            raw = conn.connection.driver_connection
            toggle = self.dialect == "sqlite" and not self.read_only  # read-only connections stay query_only
            if toggle:
                raw.execute("PRAGMA query_only = ON")
            try:
                with conn.begin():
                    if self.dialect == "postgresql":
                        conn.exec_driver_sql("SET TRANSACTION READ ONLY")
                    res = conn.execute(sa.text(query), params or {})
                    cols = list(res.keys())
                    rows = [tuple(r) for r in res.all()] if res.returns_rows else []
            finally:
                if toggle:
                    raw.execute("PRAGMA query_only = OFF")
        return cols, rows

    # ---------------------------------------------------------------- grasp studies
    def add_study(self, name: str, spec: dict, spec_text: str) -> StudyRecord:
        """Record a new grasp study (its spec as parsed, and as written)."""
        if not name or len(name) > 128 or "\x00" in name or name.isdigit():
            raise CurationError(f"a study's name is 1 to 128 characters, not only digits, without NUL; got {name!r}")
        row = {"uuid": uuid_mod.uuid4().hex, "name": name, "created_at": datetime.now(timezone.utc),
               "spec": codec.json_safe(spec, "study spec"), "spec_text": spec_text}
        with self.writing() as conn:
            row["id"] = conn.execute(S.study.insert().returning(S.study.c.id), row).scalar_one()
        return _study_of(row)

    def study(self, key: int | str) -> StudyRecord:
        """A study by id, uuid or name (the newest of that name)."""
        c = S.study.c
        with self.reading() as conn:
            q = sa.select(S.study)
            if isinstance(key, int) or (isinstance(key, str) and key.isdigit()):
                q = q.where(c.id == int(key))
            else:
                q = q.where(sa.or_(c.uuid == key, c.name == key)).order_by(c.id.desc()).limit(1)
            r = conn.execute(q).mappings().first()
        if r is None:
            raise StudyNotFoundError(key, url=self.display_url)
        return _study_of(r)

    def studies(self) -> list[StudyRecord]:
        """Every study, oldest first."""
        with self.reading() as conn:
            rows = conn.execute(sa.select(S.study).order_by(S.study.c.id)).mappings().all()
        return [_study_of(r) for r in rows]

    def counts(self) -> dict[str, int]:
        """Row counts of every table (for `wam db info`)."""
        with self.reading() as conn:
            return {name: int(conn.execute(sa.select(sa.func.count()).select_from(t)).scalar_one())
                    for name, t in S.metadata.tables.items()}

    # ------------------------------------------------------------------ writing
    def check_before_recording(self, conn: sa.Connection) -> None:
        """The cheap page check a recorder runs in its first transaction:
        ``quick_check`` of the schema table and freelist (where new pages
        come from) and of the ``experiment`` table. Raises
        :class:`CorruptDatabaseError`; a no-op on PostgreSQL or with
        ``check_integrity=False``."""
        if self.dialect != "sqlite" or not self.check_integrity:
            return
        for target in ("sqlite_master", "experiment"):
            problem = _first_problem(conn.exec_driver_sql(f"PRAGMA quick_check({target})").all())
            if problem is not None:
                raise _damaged(problem, self.path, "refusing to begin an experiment", self.display_url)

    def recorder(self, **kw: Any):
        """A :class:`~wam_gad.recorder.Recorder` writing to this database."""

        return Recorder(self, **kw)

    def insert_episode(self, ep: Episode) -> int:
        """Insert a whole episode (import) in one transaction; returns the new id."""

        return write_episode(self, ep)


def _stored_dof(conn: sa.Connection, eid: int) -> int | None:
    """The number of joints of stored ticks when the experiment has no dof:
    the highest q column that is not NULL in its first tick."""
    c = S.controller_tick.c
    row = conn.execute(sa.select(*[c[x] for x in S.joint_columns("q")])
                       .where(c.experiment_id == eid).order_by(c.i).limit(1)).first()
    if row is None:
        return None
    filled = [j for j, v in enumerate(row) if v is not None]
    return (max(filled) + 1) if filled else None


def _file_uri(path: Path) -> str:
    return "file:" + urllib.parse.quote(str(path.absolute()))


def _not_writable(p: Path) -> str | None:
    """Why nothing can be written at ``p`` (a file or directory), or None."""
    if os.access(p, os.W_OK):  # also False for root on a read-only mount (EROFS)
        return None
    try:
        read_only_fs = bool(os.statvfs(p).f_flag & os.ST_RDONLY)
    except OSError:
        read_only_fs = False
    return "on a read-only file system" if read_only_fs else "read-only (no write permission)"


def _refuse_read_only_storage(path: Path, url: str) -> None:
    """Opening for writing needs the file and its directory (SQLite makes
    its -wal and -shm files there) writable."""
    directory = next(d for d in path.parents if d.exists())
    for p in ([path] if path.exists() else []) + [directory]:
        reason = _not_writable(p)
        if reason is not None:
            what = f"{path}" if p == path else f"{path}: its directory {p}"
            raise ReadOnlyDatabaseError(
                f"cannot open for writing, {what} is {reason}; open it with read_only=True (as `wam db list`, "
                f"`show`, `export` do) to read it, or copy it to writable storage to record", url=url)


def _read_only_uri(path: Path, url: str) -> str:
    """The ``file:`` URI reading ``path`` without writing anything.

    ``mode=ro`` where a WAL reader can use (or make) the -shm file; else
    ``immutable=1``. Immutable skips the -wal, so a -wal that holds
    committed frames but has no -shm in a read-only directory is refused
    rather than read without its newest data."""
    uri = _file_uri(path) + "?mode=ro"
    if Path(f"{path}-shm").exists() or _not_writable(path.parent) is None:
        return uri
    for side in (Path(f"{path}-wal"), Path(f"{path}-journal")):
        if side.exists() and side.stat().st_size > 0:
            raise DatabaseUnavailableError(
                f"cannot read {path} on read-only storage: {side.name} holds committed data but there is no "
                f"{path.name}-shm; copy the database with its {side.name} to writable storage to read it", url=url)
    return uri + "&immutable=1"


def _first_problem(rows: Sequence[Sequence[Any]]) -> str | None:
    """The first message of a ``PRAGMA quick_check`` result, or None if "ok"."""
    lines = [ln for r in rows for ln in str(r[0]).splitlines() if ln.strip() and not ln.startswith("***")]
    return None if lines == ["ok"] or not lines else lines[0]


def _damaged(problem: str, path: Path | None, doing: str, url: str) -> CorruptDatabaseError:
    where = path if path is not None else "the database"
    return CorruptDatabaseError(
        f"corrupt database file (database disk image is malformed: {problem}); {doing}, nothing was written. "
        f"Read intact experiments with `wam db --db {where} list` / `export IDS`, salvage the rest with "
        f"`sqlite3 {where} .recover | sqlite3 recovered.sqlite`, or record into a new file", url=url)


def _refuse_damaged_pages(path: Path, url: str, busy_timeout_s: float) -> None:
    """``PRAGMA quick_check(1)`` on a separate ``mode=ro`` connection, so a
    refusal cannot write (a file that is not a database raises here too)."""
    con = sqlite3.connect(_file_uri(path) + "?mode=ro", uri=True, timeout=busy_timeout_s)
    try:
        problem = _first_problem(con.execute("PRAGMA quick_check(1)").fetchall())
    except sqlite3.DatabaseError as e:
        if "malformed" not in str(e):
            raise
        problem = str(e)          # the damage is in the schema's own pages: the check cannot even start
    finally:
        con.close()
    if problem is not None:
        raise _damaged(problem, path, "refusing to open it for writing", url)


def _sqlite_engine(url: str, busy_timeout_s: float, pragmas: dict[str, Any], *, read_only: bool = False,
                   uri: str | None = None) -> sa.Engine:
    # check_same_thread=False: the pool hands a connection to one thread at
    # a time, and the recorder's flusher thread is not the one that opened it.
    if uri is None:
        engine = sa.create_engine(url, connect_args={"timeout": busy_timeout_s, "check_same_thread": False})
    else:  # a file: URI with mode=ro / immutable=1, opened as given
        engine = sa.create_engine("sqlite://", poolclass=sa.pool.QueuePool, creator=lambda: sqlite3.connect(
            uri, uri=True, timeout=busy_timeout_s, check_same_thread=False))

    @sa.event.listens_for(engine, "connect")
    def _connect(dbapi_conn, _record) -> None:
        # SQLAlchemy's documented pysqlite recipe: the driver's own implicit
        # BEGIN handling is switched off and we emit BEGIN ourselves (below).
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        cur.execute(f"PRAGMA busy_timeout = {int(busy_timeout_s * 1000)}")
        cur.execute("PRAGMA foreign_keys = ON")
        if read_only:
            cur.execute("PRAGMA query_only = ON")
        else:
            cur.execute("PRAGMA journal_mode = WAL")
            cur.execute("PRAGMA synchronous = FULL")
        for k, v in pragmas.items():
            cur.execute(f"PRAGMA {k} = {int(v) if isinstance(v, (int, bool)) else v}")
        cur.close()

    @sa.event.listens_for(engine, "begin")
    def _begin(conn: sa.Connection) -> None:
        conn.exec_driver_sql("BEGIN IMMEDIATE" if conn.get_execution_options().get("gad_write") else "BEGIN")

    return engine
