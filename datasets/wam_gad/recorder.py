"""Recording one experiment into the database, incrementally and safely.

The same :class:`Recorder` serves the simulated environments (through
:class:`wam_gad.RecordEpisodes`) and the real-robot path (the bridge hands
it the record batches it decodes from the thesis UDP feedback, NatNet and
the hand); it has no Gymnasium dependency.

Guarantees (issue 5, item 3):

* The experiment row is committed at :meth:`Recorder.begin` with outcome
  ``incomplete``; only :meth:`Recorder.end` sets the real outcome.
* Batches handed to :meth:`Recorder.write` are buffered in memory and
  committed by a background thread every ``flush_interval`` seconds of wall
  time (default 0.5 s, so data is never more than ~1 s from disk), each
  flush one transaction that also updates the experiment's sample counts.
  A killed process therefore leaves everything up to the last flush
  readable, consistent (counts match rows) and marked ``incomplete``.
* A failed flush (disk full, lost server, a damaged page) rolls back
  whole; nothing committed earlier is touched. The batches stay buffered,
  the error is raised to the producer at its next ``write``/``flush``/``end``
  (at interpreter exit, where nobody is left to raise to, it is printed).
* :meth:`Recorder.begin` first runs the database's cheap page check
  (:meth:`~wam_gad.db.Database.check_before_recording`) in the same
  transaction, so a damaged file is refused before the experiment row is written.
"""

from __future__ import annotations

import atexit
import sys
import threading
import time
import weakref
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from typing import TYPE_CHECKING, Any

from wam_description import DescriptionError
from wam_description.dh import DHChain

from . import codec, store
from . import schema as S
from .analysis.grasp import ObjectInTool, object_in_tool, summarise_grasp
from .errors import DatabaseError, GADError, RecordError, RecorderError
from .records import (ControllerTicks, EnvSteps, ExperimentInfo, GraspContacts, HandSamples, Outcome, Record,
                      TrackingFrames, utc_now)

if TYPE_CHECKING:
    from .db import Database, Episode


@dataclass(frozen=True)
class FlushReport:
    """What is committed for an experiment after a flush (totals)."""

    experiment_id: int
    n_ticks: int
    n_tracking: int
    n_hand: int
    n_steps: int
    at: datetime
    final: bool = False
    n_contacts: int = 0


@dataclass
class _Pending:
    ticks: list[ControllerTicks] = field(default_factory=list)
    tracking: list[TrackingFrames] = field(default_factory=list)
    hand: list[HandSamples] = field(default_factory=list)
    steps: list[EnvSteps] = field(default_factory=list)
    contacts: list[GraspContacts] = field(default_factory=list)
    initial_observation: Any = None
    has_initial_observation: bool = False

    def empty(self) -> bool:
        return not (self.ticks or self.tracking or self.hand or self.steps or self.contacts
                    or self.has_initial_observation)

    def prepend(self, older: _Pending) -> None:
        self.ticks[:0] = older.ticks
        self.tracking[:0] = older.tracking
        self.hand[:0] = older.hand
        self.steps[:0] = older.steps
        self.contacts[:0] = older.contacts
        if older.has_initial_observation and not self.has_initial_observation:
            self.initial_observation, self.has_initial_observation = older.initial_observation, True


class Recorder:
    """Writes one experiment (one episode) to ``db``; an :class:`~wam_gad.records.EpisodeSink`.

    >>> rec = Recorder(db)                                   # doctest: +SKIP
    >>> eid = rec.begin(ExperimentInfo(experiment_type="grasp", source="real", robot="wam4"))
    >>> rec.write(ticks); rec.write(frames)                  # any batches, any order
    >>> rec.end(Outcome.SUCCESS)

    Used as a context manager, an experiment not ended by the time the block
    exits is ended ``aborted`` (with an exception) or ``incomplete``.

    ``background=False`` flushes only when asked (and at ``end``), for
    producers that own their timing; ``on_flush`` is called after every
    commit with a :class:`FlushReport`.
    """

    def __init__(self, db: Database, *, flush_interval: float = 0.5, background: bool = True,
                 on_flush: Callable[[FlushReport], None] | None = None):
        if not flush_interval > 0:
            raise ValueError(f"flush_interval must be > 0 s, got {flush_interval}")
        self.db = db
        self.flush_interval = float(flush_interval)
        self.background = background
        self.on_flush = on_flush
        self.experiment_id: int | None = None
        self.info: ExperimentInfo | None = None
        self._state = "new"  # new -> recording -> ended | failed
        self._lock = threading.Lock()        # guards _pending and _error
        self._flush_lock = threading.Lock()  # one flush at a time
        self._pending = _Pending()
        self._error: GADError | None = None
        self._committed = dict(ticks=0, tracking=0, hand=0, steps=0, contacts=0)
        self._contacts: list[GraspContacts] = []   # the episode's, for its grasp summary at the end
        # the object's pose in the tool frame at each tracking frame, for its slip while held
        self._chain: DHChain | None = None
        self._recent_ticks: deque[ControllerTicks] = deque(maxlen=2)
        self._in_tool: list[ObjectInTool] = []
        self._dof: int | None = None
        self._dof_stored = False
        self._trackables = store.TrackableCache()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def begin(self, info: ExperimentInfo) -> int:
        """Commit the experiment row (outcome ``incomplete``); returns its id."""
        if self._state != "new":
            raise RecorderError(f"begin() called twice (experiment {self.experiment_id})")
        if info.created_at is None:
            info = info.with_updates(created_at=utc_now())
        with self.db.writing() as conn:
            self.db.check_before_recording(conn)
            self.experiment_id = store.insert_experiment(conn, info)
        self.info = info
        try:
            self._chain = DHChain.load(info.robot) if info.robot else None
        except DescriptionError:
            self._chain = None                  # an arm we have no description of: no slip
        self._dof = info.dof
        self._dof_stored = info.dof is not None
        self._state = "recording"
        self._last_flush = time.monotonic()
        if self.background:
            self._thread = threading.Thread(target=self._run, name=f"gad-flush-{self.experiment_id}",
                                            daemon=True)
            self._thread.start()
        _live.add(self)
        return self.experiment_id

    def set_initial_observation(self, observation: Any) -> None:
        """The observation returned by ``reset`` (step rows hold later ones)."""
        self._check_recording()
        codec.encode(observation)  # refuse unstorable values here, at the caller
        with self._lock:
            self._pending.initial_observation = observation
            self._pending.has_initial_observation = True

    def write(self, record: Record) -> None:
        """Buffer one batch for the next flush. Cheap: no database access."""
        self._check_recording()
        with self._lock:
            if self._error is not None:
                raise self._error
            if isinstance(record, ControllerTicks):
                if self._dof is None:
                    self._dof = record.n_joints
                elif record.n_joints != self._dof:
                    raise RecordError(f"ControllerTicks: {record.n_joints} joints, but experiment "
                                      f"{self.experiment_id} has {self._dof}")
                self._pending.ticks.append(record)
                if len(record):
                    self._recent_ticks.append(record)
            elif isinstance(record, TrackingFrames):
                self._pending.tracking.append(record)
                self._track_object(record)
            elif isinstance(record, HandSamples):
                self._pending.hand.append(record)
            elif isinstance(record, GraspContacts):
                if len(record):
                    self._pending.contacts.append(record)
                    self._contacts.append(record)
            elif isinstance(record, EnvSteps):
                for a in record.action + record.observation:
                    codec.encode(a)  # refuse unstorable actions/observations at the caller
                self._pending.steps.append(record)
            else:
                raise RecordError(f"Recorder.write: not a record batch: {type(record).__name__}")

    def flush(self) -> FlushReport:
        """Commit everything buffered, in one transaction."""
        self._check_recording()
        with self._lock:
            if self._error is not None:
                raise self._error
        return self._flush()

    def end(self, outcome: Outcome | str = Outcome.SUCCESS) -> FlushReport:
        """Flush the rest and close the experiment with ``outcome``."""
        outcome = Outcome.parse(outcome)
        self._check_recording()
        self._stop_thread()
        try:
            report = self._flush(outcome=outcome)
        except GADError:
            self._state = "failed"
            raise
        self._state = "ended"
        _live.discard(self)
        return report

    close = end

    @property
    def committed(self) -> dict[str, int]:
        """Samples committed so far, by kind."""
        return dict(self._committed)

    @property
    def recording(self) -> bool:
        return self._state == "recording"

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._state == "recording":
            try:
                self.end(Outcome.ABORTED if exc_type else Outcome.INCOMPLETE)
            except GADError:
                if exc_type is None:
                    raise

    # ------------------------------------------------------------------ internals
    def _check_recording(self) -> None:
        if self._state != "recording":
            raise RecorderError(f"recorder is {self._state}: call begin() first, and nothing after end()")

    def _track_object(self, frames: TrackingFrames) -> None:
        """The object's tracked pose in the tool frame of the last tick before each frame."""
        name = self.info.object if self.info is not None else None
        tr = next((x for x in frames.trackables if x.name == name), None)
        if tr is None or self._chain is None or not self._recent_ticks or self._chain.dof != self._dof:
            return
        tk = ControllerTicks.concat(list(self._recent_ticks)) if len(self._recent_ticks) > 1 else self._recent_ticks[0]
        pose = object_in_tool(self._chain, tk.t, tk.q, frames.t, tr.tracked, tr.position, tr.quaternion)
        if len(pose.t):
            self._in_tool.append(pose)

    def _run(self) -> None:
        while not self._stop.wait(self.flush_interval):
            try:
                self._flush()
            except GADError as e:
                with self._lock:
                    self._error = e
                return
            except Exception as e:  # a bug, not a storage error: keep it for the producer
                with self._lock:
                    self._error = RecorderError(f"flush of experiment {self.experiment_id} failed: {e!r}")
                return

    def _stop_thread(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        self._thread = None

    def _flush(self, outcome: Outcome | None = None) -> FlushReport:
        eid = self.experiment_id
        with self._flush_lock:
            with self._lock:
                batch, self._pending = self._pending, _Pending()
            n = dict(self._committed)
            cache_before = (dict(self._trackables.ids), dict(self._trackables.bases))
            now = utc_now()
            try:
                if batch.empty() and outcome is None:
                    return self._report(now)
                with self.db.writing() as conn:
                    # one bulk insert for all buffered ticks: a 1 kHz producer hands
                    # over ~10-tick batches, and per-statement overhead would dominate
                    if batch.ticks:
                        tk = ControllerTicks.concat(batch.ticks) if len(batch.ticks) > 1 else batch.ticks[0]
                        store.insert_ticks(conn, eid, n["ticks"], tk)
                        n["ticks"] += len(tk)
                    if batch.tracking:
                        n["tracking"] += store.insert_tracking(conn, eid, n["tracking"], batch.tracking,
                                                               self._trackables)
                    if batch.hand:
                        h = HandSamples.concat(batch.hand)
                        store.insert_hand(conn, eid, n["hand"], h)
                        n["hand"] += len(h)
                    if batch.steps:
                        s = EnvSteps.concat(batch.steps)
                        store.insert_steps(conn, eid, n["steps"], s)
                        n["steps"] += len(s)
                    if batch.contacts:
                        gc = GraspContacts.concat(batch.contacts)
                        store.insert_contacts(conn, eid, n["contacts"], gc)
                        n["contacts"] += len(gc)
                    values: dict[str, Any] = dict(n_ticks=n["ticks"], n_tracking=n["tracking"],
                                                  n_hand=n["hand"], n_steps=n["steps"], n_contacts=n["contacts"],
                                                  last_flush_at=now)
                    if not self._dof_stored and self._dof is not None:
                        values["dof"] = self._dof
                    if batch.has_initial_observation:
                        values["initial_observation"] = codec.encode(batch.initial_observation)
                    if outcome is not None:
                        values.update(outcome=outcome.value, ended_at=now)
                        values.update(store.grasp_columns(summarise_grasp(
                            GraspContacts.concat(self._contacts), pose=ObjectInTool.concat(self._in_tool))))
                    store.update_experiment(conn, eid, **values)
            except BaseException:
                # rolled back: keep the batch for a retry, forget trackables it created
                self._trackables.ids, self._trackables.bases = cache_before
                with self._lock:
                    self._pending.prepend(batch)
                raise
            self._committed = n
            if "dof" in values:
                self._dof_stored = True
            report = self._report(now, final=outcome is not None)
        if self.on_flush is not None:
            self.on_flush(report)
        return report

    def _report(self, now: datetime, final: bool = False) -> FlushReport:
        c = self._committed
        return FlushReport(self.experiment_id, c["ticks"], c["tracking"], c["hand"], c["steps"], now, final,
                           c["contacts"])


# Recorders still open at interpreter exit get their buffer flushed; their
# outcome stays `incomplete` because nobody closed them.
_live: weakref.WeakSet[Recorder] = weakref.WeakSet()


@atexit.register
def _flush_open_recorders() -> None:
    for rec in list(_live):
        if rec.recording:
            rec._stop_thread()
            try:
                rec._flush()
            except Exception as e:  # noqa: BLE001 - at exit there is no one left to raise to
                print(f"wam_gad: experiment {rec.experiment_id}: the last samples were not saved at exit: {e}",
                      file=sys.stderr)


class DatabaseSink:
    """An :class:`~wam_gad.records.EpisodeSink` that records each episode it
    is given as a new experiment, through a fresh :class:`Recorder`."""

    def __init__(self, db: Database, *, flush_interval: float = 0.5, background: bool = True,
                 on_flush: Callable[[FlushReport], None] | None = None):
        self.db = db
        self._kw = dict(flush_interval=flush_interval, background=background, on_flush=on_flush)
        self.recorder: Recorder | None = None
        self.experiment_ids: list[int] = []

    @property
    def experiment_id(self) -> int | None:
        """Id of the episode being (or last) recorded."""
        return self.experiment_ids[-1] if self.experiment_ids else None

    def begin(self, info: ExperimentInfo) -> None:
        if self.recorder is not None and self.recorder.recording:
            raise RecorderError("DatabaseSink.begin: the previous episode was not ended")
        self.recorder = Recorder(self.db, **self._kw)
        self.experiment_ids.append(self.recorder.begin(info))

    def set_initial_observation(self, observation: Any) -> None:
        self._current().set_initial_observation(observation)

    def write(self, record: Record) -> None:
        self._current().write(record)

    def end(self, outcome: Outcome) -> None:
        self._current().end(outcome)

    def _current(self) -> Recorder:
        if self.recorder is None:
            raise RecorderError("DatabaseSink: no episode begun")
        return self.recorder


def write_episode(db: Database, ep: Episode) -> int:
    """Insert a complete stored episode in one transaction (import path);
    a uuid already present is refused."""
    import sqlalchemy as sa


    info = ep.record.info
    with db.writing() as conn:
        existing = conn.execute(sa.select(S.experiment.c.id).where(S.experiment.c.uuid == info.uuid)).scalar()
        if existing is not None:
            raise DatabaseError(f"experiment uuid {info.uuid} is already in the database (id {existing})",
                                url=db.display_url)
        # ids differ between databases: lineage travels as the replayed experiment's uuid
        replay_of = None
        if ep.replay_of_uuid is not None:
            replay_of = conn.execute(sa.select(S.experiment.c.id)
                                     .where(S.experiment.c.uuid == ep.replay_of_uuid)).scalar()
        eid = store.insert_experiment(conn, info.with_updates(replay_of=replay_of))
        if ep.ticks is not None:
            store.insert_ticks(conn, eid, 0, ep.ticks)
        store.insert_tracking(conn, eid, 0, ep.tracking, store.TrackableCache())
        store.insert_hand(conn, eid, 0, ep.hand)
        store.insert_steps(conn, eid, 0, ep.steps)
        store.insert_contacts(conn, eid, 0, ep.contacts)
        r = ep.record
        store.update_experiment(
            conn, eid, n_ticks=len(ep.ticks) if ep.ticks is not None else 0, n_tracking=len(ep.tracking),
            n_hand=len(ep.hand), n_steps=len(ep.steps), n_contacts=len(ep.contacts), **store.grasp_columns(r.grasp),
            outcome=r.outcome.value, ended_at=r.ended_at,
            last_flush_at=r.last_flush_at,
            initial_observation=None if ep.initial_observation is None else codec.encode(ep.initial_observation))
        return eid
