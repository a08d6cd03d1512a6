"""The grasp database website (thesis §3.4.1, §4.1: "a front-end website which
can be used to access grasping data and replay experiments").

Built on FastAPI (on Starlette and uvicorn): the JSON API and its OpenAPI
schema (``/openapi.json``, ``/docs``) come from the same typed routes as the
pages, its test client drives the app in process, and it is the ASGI framework
the field's tools (Ray Serve, LeRobot's servers) already use; Litestar would
serve as well, with a smaller community. Pages are rendered on the server
(Jinja2), plots are SVG drawn on the server from decimated data
(:mod:`.series`, :mod:`.svg`); the only JavaScript polls a page that is still
recording (a few lines in ``templates/base.html``).

Who may do what: reading is open on loopback; every write (notes, labels,
excluded, trash, restore) needs the token given at start, as
``Authorization: Bearer TOKEN`` or, from the pages' forms, a ``token`` field.
Served beyond loopback, reading needs the token too (header, the ``token``
query parameter once, then a cookie). Every input is checked and a bad one
answered 400 with what was wrong and what is accepted; SQL goes only
through SQLAlchemy with bound parameters (:mod:`wam_gad.db`).
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import io
import json
import os
import secrets
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote, urlencode

import numpy as np
from fastapi import Depends, FastAPI, Form, Query, Request
from fastapi import Path as PathParam
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
import sqlalchemy as sa
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException
from starlette.middleware.trustedhost import TrustedHostMiddleware

from .. import schema as S
from ..db import SORT_KEYS, Database, ExperimentFilter
from ..errors import (CurationError, DatabaseError, ExperimentNotFoundError, ExportError, FilterError, GADError,
                      ReadOnlyDatabaseError, ReplayError, StudyNotFoundError, ViewerError)
from ..records import Outcome, Source
from ..replay import trajectory_distance
from ..statistics import GROUPS, statistics
from ..study_report import build_report, report_body
from ..viewer import LOOPBACK, WebViewer
from . import svg
from .series import SIGNALS, Series, check_width, load_series, parse_signal, parse_signals

HERE = Path(__file__).resolve().parent
PER_PAGE_MAX = 200
PAGE_MAX = 1_000_000
ID_MAX = 2 ** 63 - 1
EXPORT_TIMEOUT_S = 900.0
EXPORTS_AT_ONCE = 2          #: downloads made at the same time (each a child process of seconds of CPU)
Eid = Annotated[int, PathParam(ge=1, le=ID_MAX, description="the experiment's id")]
Sid = Annotated[int, PathParam(ge=1, le=ID_MAX, description="the study's id")]
LOOPBACK_HOSTS = ["127.0.0.1", "localhost", "::1", "[::1]"]
COOKIE = "wam_token"


def is_loopback(host: str) -> bool:
    return host in ("127.0.0.1", "::1", "localhost") or host.startswith("127.")


@dataclass
class SiteConfig:
    """How ``wam db serve`` runs the site."""

    token: str = field(default_factory=lambda: secrets.token_urlsafe(18))
    bind: str = LOOPBACK
    trash_days: float = 30.0                 #: days an experiment stays in the trash before it is deleted
    rerun: bool = True                       #: embed Rerun's web viewer (started on first use)
    rerun_web_port: int = 0                  #: 0: a free port
    rerun_grpc_port: int = 0
    cache_dir: Path | None = None            #: where made downloads are kept (default: a temporary directory)

    @property
    def read_needs_token(self) -> bool:
        return not is_loopback(self.bind)


class NoteIn(BaseModel):
    text: str = Field(..., min_length=1, max_length=10_000, description="the note")


class LabelsIn(BaseModel):
    labels: list[str] = Field(..., max_length=32, description="the labels (replacing the present ones)")


class ExcludedIn(BaseModel):
    excluded: bool


# --------------------------------------------------------------------------- query parameters

def _blank(v: str | None) -> str | None:
    if v is not None and "\x00" in v:
        raise FilterError("a filter may not contain a NUL character")
    return None if v is None or not v.strip() else v.strip()


def _when(name: str, v: str | None, *, end_of_day: bool = False) -> datetime | None:
    v = _blank(v)
    if v is None:
        return None
    try:
        dt = datetime.fromisoformat(v)
    except ValueError:
        raise FilterError(f"{name}: not a date or time: {v!r} (ISO 8601, e.g. 2026-03-01 or 2026-03-01T14:00)") \
            from None
    if end_of_day and len(v) == 10:          # a date alone: up to the end of that day
        try:
            dt += timedelta(days=1)
        except OverflowError:
            raise FilterError(f"{name}: {v!r} is past the last date there is") from None
    return dt.replace(tzinfo=timezone.utc) if dt.tzinfo is None else dt


@dataclass(frozen=True)
class ListQuery:
    """A listing's filter, order and page, as the URL gives them."""

    filter: ExperimentFilter
    page: int
    per_page: int
    params: dict[str, str]                   #: the non-empty query parameters, to build links with

    def link(self, **changes: Any) -> str:
        p = {**self.params, **{k: str(v) for k, v in changes.items() if v is not None}}
        return "?" + urlencode({k: v for k, v in p.items() if v != ""})


def list_query(
        type: str | None = Query(None, description="experiment type, e.g. grasp"),
        source: str | None = Query(None, description="sim or real"),
        outcome: str | None = Query(None, description="success, failure, aborted or incomplete"),
        object: str | None = Query(None, description="the grasped object"),
        policy: str | None = Query(None, description="the policy's name"),
        env: str | None = Query(None, description="the environment id"),
        since: str | None = Query(None, description="created at or after (ISO 8601, UTC unless an offset is given)"),
        until: str | None = Query(None, description="created before (a date alone: up to its end)"),
        q: str | None = Query(None, description="text in the description or the notes (case-insensitive)"),
        label: str | None = Query(None, description="carries this label"),
        excluded: str | None = Query(None, description="yes: only those excluded; no: only the others"),
        min_epsilon: str | None = Query(None, description="the grasp's epsilon at the hold at least this (0 to 1)"),
        study: str | None = Query(None, description="a grasp study's uuid: its episodes"),
        sort: str = Query("created", description="one of " + ", ".join(SORT_KEYS)),
        order: str = Query("desc", description="asc or desc"),
        page: int = Query(1, ge=1, le=PAGE_MAX, description=f"page number, from 1 (at most {PAGE_MAX})"),
        per_page: int = Query(50, ge=1, le=PER_PAGE_MAX, description=f"rows per page (1 to {PER_PAGE_MAX})"),
) -> ListQuery:
    if order not in ("asc", "desc"):
        raise FilterError(f"order: {order!r} is not asc or desc")
    ex = _blank(excluded)
    if ex not in (None, "yes", "no"):
        raise FilterError(f"excluded: {excluded!r} is not yes or no")
    eps = _blank(min_epsilon)
    if eps is not None:
        try:
            eps_v = float(eps)
        except ValueError:
            eps_v = float("nan")
        if not 0.0 <= eps_v <= 1.0:
            raise FilterError(f"min_epsilon: {eps!r} is not a number from 0 to 1")
    flt = ExperimentFilter(
        experiment_type=_blank(type), source=_blank(source), outcome=_blank(outcome), object=_blank(object),
        policy=_blank(policy), env_id=_blank(env), since=_when("since", since),
        until=_when("until", until, end_of_day=True), text=_blank(q), label=_blank(label),
        excluded=None if ex is None else ex == "yes", min_epsilon=None if eps is None else eps_v,
        study=_blank(study), sort=sort, newest_first=order == "desc", limit=per_page, offset=(page - 1) * per_page)
    params = {k: v for k, v in dict(type=type, source=source, outcome=outcome, object=object, policy=policy,
                                    env=env, since=since, until=until, q=q, label=label, excluded=excluded,
                                    min_epsilon=min_epsilon, study=study, sort=sort, order=order,
                                    per_page=str(per_page)).items() if _blank(v) is not None}
    return ListQuery(flt, page, per_page, params)


def parse_ids(text: str | None, *, at_least: int = 1, at_most: int = 8) -> list[int]:
    parts = [p.strip() for p in (text or "").split(",") if p.strip()]
    if not all(p.isdigit() and 1 <= int(p) <= ID_MAX for p in parts) or not at_least <= len(parts) <= at_most:
        raise FilterError(f"ids: {text!r} is not {at_least} to {at_most} experiment ids, comma-separated "
                          "(e.g. 3,7)")
    return [int(p) for p in parts]


# --------------------------------------------------------------------------- what pages show

def experiment_detail(db: Database, eid: int) -> dict[str, Any]:
    """One experiment for the page and ``GET /api/experiments/{id}``."""
    rec = db.experiment(eid)
    i = rec.info
    d = rec.summary()
    d.update(dof=i.dof, with_hand=i.with_hand, controller=i.controller, gains=i.gains,
             control_rate_hz=i.control_rate_hz, env_kwargs=i.env_kwargs, seed=i.seed, handedness=i.handedness,
             extra=i.extra, replay_of=i.replay_of, replays=db.replays_of(eid),
             last_flush_at=rec.last_flush_at.isoformat() if rec.last_flush_at else None,
             duration_s=(rec.ended_at - i.created_at).total_seconds() if rec.ended_at else None,
             grasp=None if rec.grasp is None else rec.grasp.to_json(),
             notes=[n.to_json() for n in db.notes(eid)], study=None, study_cell=i.study_cell)
    if i.study is not None:
        try:
            s = db.study(i.study)
            d["study"] = {"id": s.id, "uuid": s.uuid, "name": s.name}
        except StudyNotFoundError:              # imported without its study: the uuid is what is known
            d["study"] = {"id": None, "uuid": i.study, "name": i.study}
    if i.calibration is not None:
        c = i.calibration
        d["calibration"] = {"uuid": c.uuid, "err_mean_m": c.err_mean, "err_max_m": c.err_max,
                            "n_configurations": int(c.q.shape[0]), "marker_failures": c.marker_failures,
                            "T_cam_base": np.round(c.T_cam_base, 6).tolist()}
    return d


_UNITS = {"joints": "rad", "velocity": "rad/s", "torque": "N·m", "tool": "m", "object": "m", "hand": "rad",
          "reward": ""}


def series_chart(series: list[Series], signal: str, width: int, *, by_experiment: bool = False) -> str:
    """One signal family's lines as stacked panels (one per joint, axis ...)."""
    panels: dict[str, svg.Panel] = {}
    colours: dict[str, str] = {}
    for s in series:
        p = panels.setdefault(s.panel, svg.Panel(s.panel, unit=_UNITS[signal]))
        if by_experiment:   # the name carries the experiment ("#3 q1"): one colour per experiment
            key = s.name.split(" ", 1)[0]
            colour = colours.setdefault(key, svg.PALETTE[len(colours) % len(svg.PALETTE)])
        elif s.desired:
            colour = svg.PALETTE[1]
        else:
            colour = svg.PALETTE[0] if len(p.lines) == 0 or signal not in ("object", "hand") \
                else svg.PALETTE[len(p.lines) % len(svg.PALETTE)]
        p.lines.append(svg.Line(s.name, s.t, s.y, colour, dashed=s.desired))
    height = 110 if len(panels) > 3 else 150
    return svg.line_chart(list(panels.values()), width=width, panel_height=height, title=SIGNALS[signal])


# --------------------------------------------------------------------------- caches

class Memo:
    """Results kept while what they were made from is unchanged: each entry
    is keyed by its query and by a stamp of the data it read (an
    experiment's sample counts and outcome; the experiment table's size,
    newest id, last flush and end, its notes and this site's own writes), so
    a recording that grows or a new note makes a new entry. Least recently
    used ones go first. What the table's stamp cannot see (labels set by
    another process) is seen after ``ttl_s`` at the latest; an experiment's
    plots need no such limit (its samples are only ever appended, and its
    counts say how many)."""

    def __init__(self, size: int = 128, ttl_s: float = 5.0):
        self.size, self.ttl_s = size, ttl_s
        self._d: OrderedDict[Any, tuple[float, Any]] = OrderedDict()
        self._making: dict[Any, threading.Lock] = {}
        self._lock = threading.Lock()

    def _fresh(self, key: Any, ttl_s: float) -> tuple[bool, Any]:
        hit = self._d.get(key)
        if hit is not None and time.monotonic() - hit[0] < ttl_s:
            self._d.move_to_end(key)
            return True, hit[1]
        return False, None

    def get(self, key: Any, make, *, expires: bool = True) -> Any:
        """The remembered value, else ``make()``: once, however many
        requests ask for it meanwhile (they wait for the one making it).
        ``expires`` False: the key's stamp says all it depends on."""
        ttl_s = self.ttl_s if expires else float("inf")
        with self._lock:
            found, value = self._fresh(key, ttl_s)
            if found:
                return value
            making = self._making.setdefault(key, threading.Lock())
        with making:
            with self._lock:
                found, value = self._fresh(key, ttl_s)
            if found:
                return value
            try:
                value = make()
                with self._lock:
                    self._d[key] = (time.monotonic(), value)
                    self._d.move_to_end(key)
                    while len(self._d) > self.size:
                        self._d.popitem(last=False)
            finally:
                with self._lock:
                    self._making.pop(key, None)
        return value


def experiment_stamp(db: Database, eid: int) -> tuple:
    """What an experiment's plots depend on: its sample counts and outcome."""
    c = S.experiment.c
    with db.reading() as conn:
        row = conn.execute(sa.select(c.n_ticks, c.n_tracking, c.n_hand, c.n_steps, c.outcome, c.uuid)
                           .where(c.id == eid)).first()
    if row is None:
        raise ExperimentNotFoundError(eid, url=db.display_url)
    return tuple(row)


def table_stamp(db: Database) -> tuple:
    """What a listing and its statistics depend on, besides this site's own
    writes: one scan of the experiment table (a few ms at 10^4 rows) for the
    experiments there, their samples (a recording grows), outcomes still
    open, exclusions, the trash, and the notes. Clocks are not trusted: a
    recorder on another host may run behind."""
    c, n = S.experiment.c, S.experiment_note.c
    open_ = sa.func.sum(sa.case((c.outcome == Outcome.INCOMPLETE.value, 1), else_=0))
    excluded = sa.func.sum(sa.case((c.excluded.is_(True), 1), else_=0))
    with db.reading() as conn:
        return tuple(conn.execute(sa.select(
            sa.func.count(), sa.func.max(c.id), sa.func.sum(c.n_ticks + c.n_tracking + c.n_hand + c.n_steps),
            open_, excluded, sa.func.count(c.deleted_at), sa.func.max(c.last_flush_at),
            sa.select(sa.func.count(n.id)).scalar_subquery())).one())


# --------------------------------------------------------------------------- the Rerun viewer and downloads

class Downloads:
    """Files made from the database in a child process (``python -m
    wam_gad.web.export_cli``): an ``.rrd`` takes seconds of CPU and a
    LeRobot export more, which in the server's process would hold the
    interpreter and stall every other page (the live monitor among them).
    Made once per state of an experiment (its sample counts and outcome)."""

    def __init__(self, db: Database, cache_dir: Path | None):
        self.db = db
        self._tmp = None if cache_dir else tempfile.TemporaryDirectory(prefix="wam-web-")
        self.dir = Path(cache_dir) if cache_dir else Path(self._tmp.name)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._locks: dict[str, threading.Lock] = {}
        self._guard = threading.Lock()
        self._slots = threading.BoundedSemaphore(EXPORTS_AT_ONCE)

    def get(self, eid: int, what: str) -> Path:
        *counts, outcome, uuid = experiment_stamp(self.db, eid)
        suffix = {"rrd": ".rrd", "lerobot": ".zip"}[what]
        prefix = f"{eid}-{uuid[:8]}-{what}-"
        path = self.dir / f"{prefix}{'-'.join(map(str, counts))}-{outcome}{suffix}"
        with self._guard:
            lock = self._locks.setdefault(prefix, threading.Lock())
        with lock:
            if not path.exists():
                with self._slots:
                    self._make(eid, what, path, suffix)
                for old in self.dir.glob(prefix + "*" + suffix):     # a recording that grew: the older ones
                    if old != path:
                        old.unlink(missing_ok=True)
        return path

    def _make(self, eid: int, what: str, path: Path, suffix: str) -> None:
        part = path.with_suffix(".part" + suffix)
        env = {**os.environ, "WAM_GAD_URL": self.db.url, "RERUN_ANALYTICS": "0"}   # not in argv: a password
        try:
            r = subprocess.run([sys.executable, "-m", "wam_gad.web.export_cli", what, str(eid), str(part)],
                               env=env, capture_output=True, text=True, timeout=EXPORT_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            part.unlink(missing_ok=True)
            raise HTTPException(504, f"making the {what} of experiment {eid} took more than "
                                     f"{EXPORT_TIMEOUT_S:.0f} s; it was stopped") from None
        if r.returncode != 0 or not part.exists():
            part.unlink(missing_ok=True)
            lines = (r.stderr or r.stdout or "no message").strip().splitlines()
            raise HTTPException(409, f"the {what} of experiment {eid} cannot be made: "
                                     f"{lines[-1] if lines else 'no message'}")
        part.rename(path)

    def close(self) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()


class RerunService:
    """Rerun's web viewer (the ``rerun`` binary rerun-sdk ships), started on
    the first page that embeds it and stopped with the site."""

    def __init__(self, bind: str, web_port: int = 0, grpc_port: int = 0):
        self.bind, self.web_port, self.grpc_port = bind, web_port, grpc_port
        self.viewer: WebViewer | None = None
        self._lock = threading.Lock()

    def ensure(self) -> WebViewer:
        with self._lock:
            if self.viewer is None or self.viewer.proc is None or self.viewer.proc.poll() is not None:
                web = self.web_port or _free_port(self.bind)
                grpc = self.grpc_port or _free_port(self.bind)
                self.viewer = WebViewer(bind=self.bind, web_port=web, grpc_port=grpc).start()
            return self.viewer

    def close(self) -> None:
        with self._lock:
            if self.viewer is not None:
                self.viewer.close()
                self.viewer = None


def _free_port(bind: str) -> int:
    with socket.socket() as s:
        s.bind((bind if bind not in ("", "0.0.0.0", "::") else "", 0))
        return int(s.getsockname()[1])


# --------------------------------------------------------------------------- the application

def create_app(db: Database, config: SiteConfig | None = None) -> FastAPI:
    """The site over ``db`` (opened by the caller, who also closes it)."""
    cfg = config or SiteConfig()
    downloads = Downloads(db, cfg.cache_dir)
    rerun = RerunService(cfg.bind, cfg.rerun_web_port, cfg.rerun_grpc_port) if cfg.rerun else None
    if not 0 <= cfg.trash_days <= 36500:
        raise ValueError(f"trash_days: {cfg.trash_days} is not 0 to 36500 days")

    def purge() -> None:
        if not db.read_only:
            db.purge_trash(timedelta(days=cfg.trash_days))

    purge()
    memo = Memo()
    writes = [0]          # this site's writes: curation changes what statistics count

    def series_of(eid: int, names: list[str], width: int) -> list[Series]:
        return memo.get(("series", eid, tuple(names), width, experiment_stamp(db, eid)),
                        lambda: load_series(db, eid, names, width), expires=False)

    def curate(fn, *args):
        """A write of this site; statistics made before it no longer count."""
        try:
            return fn(*args)
        finally:
            writes[0] += 1

    def listing(lq: ListQuery) -> tuple[int, list[dict[str, Any]]]:
        """A page of the list and the total (the lab's monitor asks for the same page every 2 s)."""
        return memo.get(("list", lq.filter, writes[0], table_stamp(db)),
                        lambda: (db.count(lq.filter), [r.summary() for r in db.experiments(lq.filter)]))

    def stats_of(flt: ExperimentFilter):
        return memo.get(("stats", flt, writes[0], table_stamp(db)), lambda: statistics(db, flt))

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI):
        async def hourly() -> None:          # what the trash page promises: deleted for good after the days
            while True:
                await asyncio.sleep(3600)
                await asyncio.to_thread(purge)

        task = asyncio.create_task(hourly())
        yield
        task.cancel()
        downloads.close()
        if rerun is not None:
            rerun.close()

    app = FastAPI(title="The Grasp Acquisition Database", lifespan=lifespan,
                  description="Browse, query, plot and replay every recorded grasping experiment (sim and real). "
                              "Writes need the token printed by `wam db serve`: `Authorization: Bearer TOKEN`.",
                  version=str(db.version))
    app.state.db, app.state.config = db, cfg
    if is_loopback(cfg.bind):
        # a page elsewhere may point a name of its own at 127.0.0.1 (DNS rebinding): loopback names only
        app.add_middleware(TrustedHostMiddleware, allowed_hosts=LOOPBACK_HOSTS)
    app.mount("/static", StaticFiles(directory=HERE / "static"), name="static")
    templates = Jinja2Templates(directory=HERE / "templates")
    templates.env.globals.update(outcomes=[o.value for o in Outcome], sources=[s.value for s in Source],
                                 sort_keys=SORT_KEYS, signals=SIGNALS, db_url=db.display_url,
                                 read_only=db.read_only)

    # ---------------------------------------------------------------- errors: one line, the right status
    def wants_json(request: Request) -> bool:
        return request.url.path.startswith("/api/") or "application/json" in request.headers.get("accept", "")

    def error(request: Request, status: int, message: str) -> Response:
        if wants_json(request):
            return JSONResponse({"detail": message}, status_code=status)
        return templates.TemplateResponse(request, "error.html", {"status": status, "message": message},
                                          status_code=status)

    @app.exception_handler(RequestValidationError)
    def _bad_request(request: Request, exc: RequestValidationError) -> Response:
        parts = []
        for e in exc.errors():
            where = ".".join(str(x) for x in e.get("loc", ())[1:]) or "request"
            parts.append(f"{where}: {e.get('msg', 'invalid')}")
        return error(request, 400, "; ".join(parts))

    @app.exception_handler(GADError)
    def _gad_error(request: Request, exc: GADError) -> Response:
        if isinstance(exc, ExperimentNotFoundError):
            return error(request, 404, str(exc))
        if isinstance(exc, (FilterError, CurationError)):
            return error(request, 400, str(exc))
        if isinstance(exc, ReadOnlyDatabaseError):
            return error(request, 409, str(exc))
        if isinstance(exc, DatabaseError):
            return error(request, 503, str(exc))
        if isinstance(exc, (ReplayError, ExportError)):
            return error(request, 409, str(exc))
        return error(request, 500, str(exc))

    @app.exception_handler(HTTPException)
    def _http_error(request: Request, exc: HTTPException) -> Response:
        return error(request, exc.status_code, str(exc.detail))

    # ---------------------------------------------------------------- who may do what
    def token_ok(given: str | None) -> bool:
        return bool(given) and secrets.compare_digest(given.encode(), cfg.token.encode())

    def bearer(request: Request) -> str | None:
        h = request.headers.get("authorization", "")
        return h[7:].strip() if h[:7].lower() == "bearer " else None

    if cfg.read_needs_token:
        @app.middleware("http")
        async def _reading_needs_the_token(request: Request, call_next):
            given = bearer(request) or request.cookies.get(COOKIE) or request.query_params.get("token")
            if request.url.path != "/api/health" and not token_ok(given):
                return error(request, 401, f"this site is served beyond loopback ({cfg.bind}): reading needs the "
                                           "token printed at start (Authorization: Bearer TOKEN, or ?token=TOKEN)")
            response = await call_next(request)
            if request.query_params.get("token") and token_ok(request.query_params.get("token")):
                response.set_cookie(COOKIE, cfg.token, httponly=True, samesite="strict")
            return response

    def check_write(given: str | None, how: str) -> None:
        """A write's token (``how`` says where it goes) and a writable database."""
        if given is None:
            raise HTTPException(401, f"a write needs the token printed by `wam db serve` at start: {how}")
        if not token_ok(given):
            raise HTTPException(403, "wrong token: a write needs the token printed by `wam db serve` at start")
        if db.read_only:
            raise HTTPException(409, f"the database is open read-only ({db.display_url}): nothing can be written")

    def writer(request: Request) -> None:
        """An API write's token check (a dependency)."""
        check_write(bearer(request), "send it as Authorization: Bearer TOKEN")

    def form_writer(token: str) -> None:
        check_write(token or None, "enter it in the form's token field")

    def back(eid: int | None = None, where: str | None = None) -> RedirectResponse:
        return RedirectResponse(where or f"/experiments/{eid}", status_code=303)

    # ---------------------------------------------------------------- JSON API
    @app.get("/api/health", tags=["api"])
    def health() -> dict[str, Any]:
        return {"ok": True, "database": db.display_url, "schema_version": db.version, "read_only": db.read_only}

    @app.get("/api/experiments", tags=["api"])
    def api_experiments(lq: ListQuery = Depends(list_query)) -> dict[str, Any]:
        """Experiments matching the filter, one page of them, with the total."""
        total, rows = listing(lq)
        return {"total": total, "page": lq.page, "per_page": lq.per_page, "items": rows}

    @app.get("/api/experiments/{eid}", tags=["api"])
    def api_experiment(eid: Eid) -> dict[str, Any]:
        """One experiment: its metadata, outcome, grasp, notes and re-simulations."""
        return experiment_detail(db, eid)

    @app.get("/api/experiments/{eid}/series", tags=["api"], response_class=JSONResponse)
    def api_series(eid: Eid, signals: str = Query("joints", description="comma-separated: " + ", ".join(SIGNALS)),
                   width: int = Query(800, description="pixel columns: each line keeps at most 2 x width points")
                   ) -> Response:
        """Signals for plotting, decimated min/max per pixel column: ``{"series": [{"name", "panel",
        "desired", "t", "y"}, ...]}``, times in seconds from the first tick, gaps as null."""
        names = parse_signals(signals)
        check_width(width)
        body = memo.get(("series-json", eid, tuple(names), width, experiment_stamp(db, eid)), lambda: json.dumps(
            {"experiment": eid, "width": width, "series": [s.to_json() for s in series_of(eid, names, width)]},
            separators=(",", ":"), allow_nan=False).encode(), expires=False)
        return Response(body, media_type="application/json")

    @app.get("/api/experiments/{eid}/notes", tags=["api"])
    def api_notes(eid: Eid) -> list[dict[str, Any]]:
        return [n.to_json() for n in db.notes(eid)]

    @app.post("/api/experiments/{eid}/notes", tags=["api"], status_code=201, dependencies=[Depends(writer)])
    def api_add_note(eid: Eid, note: NoteIn) -> dict[str, Any]:
        return curate(db.add_note, eid, note.text).to_json()

    @app.put("/api/experiments/{eid}/labels", tags=["api"], dependencies=[Depends(writer)])
    def api_labels(eid: Eid, body: LabelsIn) -> dict[str, Any]:
        return {"experiment": eid, "labels": list(curate(db.set_labels, eid, body.labels))}

    @app.put("/api/experiments/{eid}/excluded", tags=["api"], dependencies=[Depends(writer)])
    def api_excluded(eid: Eid, body: ExcludedIn) -> dict[str, Any]:
        curate(db.set_excluded, eid, body.excluded)
        return {"experiment": eid, "excluded": body.excluded}

    @app.delete("/api/experiments/{eid}", tags=["api"], dependencies=[Depends(writer)])
    def api_trash(eid: Eid) -> dict[str, Any]:
        """Move to the trash (deleted for good after the grace period)."""
        curate(db.trash, [eid])
        return {"experiment": eid, "trashed": True, "purged_after_days": cfg.trash_days}

    @app.post("/api/experiments/{eid}/restore", tags=["api"], dependencies=[Depends(writer)])
    def api_restore(eid: Eid) -> dict[str, Any]:
        return {"experiment": eid, "restored": bool(curate(db.restore, [eid]))}

    @app.get("/api/trash", tags=["api"])
    def api_trash_list() -> list[dict[str, Any]]:
        return [r.summary() for r in db.experiments(ExperimentFilter(trashed=True, newest_first=True))]

    @app.get("/api/stats", tags=["api"])
    def api_stats(lq: ListQuery = Depends(list_query)) -> dict[str, Any]:
        """Success rates (95 % Wilson intervals) by object, policy, environment and day; outcome and
        episode-length distributions."""
        return stats_of(lq.filter).to_json()

    @app.get("/api/compare", tags=["api"])
    def api_compare(ids: str = Query(..., description="2 to 8 experiment ids, comma-separated"),
                    signal: str = Query("joints", description="one of " + ", ".join(SIGNALS)),
                    width: int = Query(800)) -> dict[str, Any]:
        """Experiments' signals side by side, and their joint trajectories' distance to the first."""
        eids = parse_ids(ids, at_least=2)
        name = parse_signal(signal)
        return {"ids": eids, "signal": name, "distance_to_first": compare_distances(eids),
                "series": {str(e): [s.to_json() for s in series_of(e, [name], check_width(width))]
                           for e in eids}}

    def compare_distances(eids: list[int]) -> dict[str, Any]:
        first = db.ticks(eids[0])
        out: dict[str, Any] = {}
        for e in eids[1:]:
            try:
                out[str(e)] = trajectory_distance(first, db.ticks(e)).as_dict()
            except ReplayError as err:
                out[str(e)] = {"error": str(err)}
        return out

    # ---------------------------------------------------------------- pages
    @app.get("/", include_in_schema=False)
    def home() -> RedirectResponse:
        return RedirectResponse("/experiments", status_code=307)

    @app.get("/experiments", response_class=HTMLResponse, include_in_schema=False)
    def page_experiments(request: Request, lq: ListQuery = Depends(list_query)) -> Response:
        total, rows = listing(lq)
        pages = max(1, -(-total // lq.per_page))
        ctx = {"rows": rows, "total": total, "lq": lq, "pages": pages, "p": lq.params,
               "live": lq.page == 1}
        name = "experiment_rows.html" if request.headers.get("x-fragment") == "rows" else "experiments.html"
        return templates.TemplateResponse(request, name, ctx)

    @app.get("/experiments/{eid}", response_class=HTMLResponse, include_in_schema=False)
    def page_experiment(request: Request, eid: Eid) -> Response:
        d = experiment_detail(db, eid)
        available = [s for s in SIGNALS if _has(d, s)]
        return templates.TemplateResponse(request, "experiment.html", {
            "e": d, "plots": available, "live": d["outcome"] == Outcome.INCOMPLETE.value,
            "rerun": rerun is not None and d["n_ticks"] > 0, "trash_days": cfg.trash_days})

    @app.get("/experiments/{eid}/plots/{signal}.svg", include_in_schema=False)
    def plot(eid: Eid, signal: str, width: int = Query(900)) -> Response:
        name = parse_signal(signal)
        check_width(width)
        body = memo.get(("svg", eid, name, width, experiment_stamp(db, eid)),
                        lambda: series_chart(series_of(eid, [name], max(16, width - 80)), name, width),
                        expires=False)
        return Response(body, media_type="image/svg+xml", headers={"Cache-Control": "no-cache"})

    @app.get("/experiments/{eid}/episode.csv", include_in_schema=False)
    def download_csv(eid: Eid) -> Response:
        """The controller ticks as CSV (one row per tick; the arm's joints only)."""
        tk = db.ticks(eid)
        n = tk.n_joints
        buf = io.StringIO()
        w = csv.writer(buf)
        vectors = ("q", "qd", "qdes", "qddes", "tau")
        w.writerow(["t", "block", "mode", *[f"{v}{j + 1}" for v in vectors for j in range(n)]])
        cols = np.column_stack([getattr(tk, v) for v in vectors]) if len(tk) else np.zeros((0, 5 * n))
        for k in range(len(tk)):
            w.writerow([repr(float(tk.t[k])), int(tk.block[k]), int(tk.mode[k]), *map(repr, cols[k].tolist())])
        return Response(buf.getvalue(), media_type="text/csv", headers={
            "Content-Disposition": f'attachment; filename="experiment-{eid}.csv"'})

    @app.get("/experiments/{eid}/episode.rrd", include_in_schema=False)
    def download_rrd(request: Request, eid: Eid) -> Response:
        path = downloads.get(eid, "rrd")
        headers = {}
        origin = request.headers.get("origin", "")
        viewer = rerun.viewer if rerun is not None else None
        # the embedded viewer's page fetches it from its own origin: that origin alone may read it
        if viewer is not None and origin.startswith("http://") and origin.rsplit(":", 1)[-1] == str(viewer.web_port):
            headers = {"Access-Control-Allow-Origin": origin, "Vary": "Origin"}
        return FileResponse(path, media_type="application/octet-stream", filename=f"experiment-{eid}.rrd",
                            headers=headers)

    @app.get("/experiments/{eid}/lerobot.zip", include_in_schema=False)
    def download_lerobot(eid: Eid) -> Response:
        path = downloads.get(eid, "lerobot")
        return FileResponse(path, media_type="application/zip", filename=f"experiment-{eid}-lerobot.zip")

    @app.get("/experiments/{eid}/rerun", include_in_schema=False)
    def rerun_view(request: Request, eid: Eid) -> Response:
        """Rerun's web viewer replaying the experiment (redirects to the viewer's page)."""
        if rerun is None:
            raise HTTPException(404, "the Rerun viewer is off (wam db serve --no-rerun)")
        db.experiment(eid)
        try:
            viewer = rerun.ensure()
        except ViewerError as e:
            raise HTTPException(503, str(e)) from None
        host = request.url.hostname or LOOPBACK
        rrd = f"{request.url.scheme}://{request.url.netloc}/experiments/{eid}/episode.rrd"
        if cfg.read_needs_token:
            rrd += "?" + urlencode({"token": cfg.token})
        return RedirectResponse(f"http://{host}:{viewer.web_port}/?url={quote(rrd, safe='')}", status_code=307)

    @app.get("/stats", response_class=HTMLResponse, include_in_schema=False)
    def page_stats(request: Request, lq: ListQuery = Depends(list_query)) -> Response:
        st = stats_of(lq.filter)

        def rate_chart(rates, title: str) -> str:
            return svg.bar_chart([r.key for r in rates], [r.rate for r in rates],
                                 lo=[r.interval[0] for r in rates], hi=[r.interval[1] for r in rates],
                                 notes=[f"{r.successes}/{r.n}" for r in rates], x_max=1.0, title=title)

        charts = {g: rate_chart(st.by[g], f"success rate by {g.replace('_id', '')} (95 % Wilson interval)")
                  for g in GROUPS if st.by[g]}
        if st.by_day:
            charts["day"] = rate_chart(st.by_day, "success rate by day (UTC)")
        charts["outcomes"] = svg.bar_chart(list(st.outcomes), [float(v) for v in st.outcomes.values()],
                                           notes=[str(v) for v in st.outcomes.values()], title="outcomes")
        edges, counts = st.steps_histogram
        if counts:
            labels = [f"{edges[k]:.0f}-{edges[k + 1] - 1:.0f}" for k in range(len(counts))]
            charts["length"] = svg.bar_chart(labels, [float(c) for c in counts], notes=[str(c) for c in counts],
                                             title="episode length (environment steps)")
        return templates.TemplateResponse(request, "stats.html", {"st": st, "charts": charts, "lq": lq,
                                                                  "p": lq.params})

    @app.get("/compare", response_class=HTMLResponse, include_in_schema=False)
    def page_compare(request: Request, ids: str = Query(""), signal: str = Query("joints")) -> Response:
        eids = parse_ids(ids, at_least=2)
        name = parse_signal(signal)
        recs = [experiment_detail(db, e) for e in eids]
        return templates.TemplateResponse(request, "compare.html", {
            "recs": recs, "ids": ",".join(map(str, eids)), "signal": name,
            "distances": compare_distances(eids)})

    @app.get("/compare/plot.svg", include_in_schema=False)
    def compare_plot(ids: str = Query(""), signal: str = Query("joints"), width: int = Query(900)) -> Response:
        eids = parse_ids(ids, at_least=2)
        name = parse_signal(signal)
        check_width(width)
        series = []
        for e in eids:
            for s in series_of(e, [name], max(16, width - 80)):
                if not s.desired:
                    series.append(replace(s, name=f"#{e} {s.name}"))
        return Response(series_chart(series, name, width, by_experiment=True), media_type="image/svg+xml")

    # ---------------------------------------------------------------- grasp studies (wam experiment)
    def study_report(sid: int):
        """The study's report and its page body, made once per state of the database."""
        try:
            study = db.study(sid)
        except StudyNotFoundError as e:
            raise HTTPException(404, str(e)) from None

        def make():
            rep = build_report(db, study)
            return rep, report_body(rep)
        return memo.get(("study", sid, writes[0], table_stamp(db)), make)

    @app.get("/api/studies", tags=["api"])
    def api_studies() -> list[dict[str, Any]]:
        """Every grasp study: id, uuid, name, creation time, episodes."""
        return [{"id": s.id, "uuid": s.uuid, "name": s.name, "created_at": s.created_at.isoformat(),
                 "episodes": db.count(ExperimentFilter(study=s.uuid))} for s in db.studies()]

    @app.get("/api/studies/{sid}", tags=["api"])
    def api_study(sid: Sid) -> dict[str, Any]:
        """One study's report: rates with 95 % intervals, ε's ROC AUC, distributions, failure modes."""
        return study_report(sid)[0].to_json()

    @app.get("/studies", response_class=HTMLResponse, include_in_schema=False)
    def page_studies(request: Request) -> Response:
        return templates.TemplateResponse(request, "studies.html", {"studies": api_studies()})

    @app.get("/studies/{sid}", response_class=HTMLResponse, include_in_schema=False)
    def page_study(request: Request, sid: Sid) -> Response:
        rep, body = study_report(sid)
        return templates.TemplateResponse(request, "study.html", {"s": rep.study, "body": body})

    @app.get("/trash", response_class=HTMLResponse, include_in_schema=False)
    def page_trash(request: Request) -> Response:
        rows = [r.summary() for r in db.experiments(ExperimentFilter(trashed=True, newest_first=True))]
        return templates.TemplateResponse(request, "trash.html", {"rows": rows, "trash_days": cfg.trash_days})

    # ---------------------------------------------------------------- the pages' forms (token field)
    @app.post("/experiments/{eid}/notes", include_in_schema=False)
    def form_note(eid: Eid, text: str = Form(""), token: str = Form("")) -> Response:
        form_writer(token)
        curate(db.add_note, eid, text)
        return back(eid)

    @app.post("/experiments/{eid}/labels", include_in_schema=False)
    def form_labels(eid: Eid, labels: str = Form(""), token: str = Form("")) -> Response:
        form_writer(token)
        curate(db.set_labels, eid, [x for x in labels.replace(",", " ").split() if x])
        return back(eid)

    @app.post("/experiments/{eid}/excluded", include_in_schema=False)
    def form_excluded(eid: Eid, excluded: str = Form(""), token: str = Form("")) -> Response:
        form_writer(token)
        if excluded not in ("yes", "no"):
            raise FilterError(f"excluded: {excluded!r} is not yes or no")
        curate(db.set_excluded, eid, excluded == "yes")
        return back(eid)

    @app.post("/experiments/{eid}/delete", include_in_schema=False)
    def form_delete(eid: Eid, token: str = Form("")) -> Response:
        form_writer(token)
        curate(db.trash, [eid])
        return back(where="/trash")

    @app.post("/experiments/{eid}/restore", include_in_schema=False)
    def form_restore(eid: Eid, token: str = Form("")) -> Response:
        form_writer(token)
        curate(db.restore, [eid])
        return back(eid)

    return app


def _has(d: dict[str, Any], signal: str) -> bool:
    """Whether an experiment has the samples a signal family is drawn from."""
    if signal in ("joints", "velocity", "torque", "tool"):
        return d["n_ticks"] > 0 and bool(d["dof"])
    return {"object": d["n_tracking"], "hand": d["n_hand"], "reward": d["n_steps"]}[signal] > 0


__all__ = ["SiteConfig", "create_app", "experiment_detail", "is_loopback", "list_query"]
