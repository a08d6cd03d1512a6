"""``wam db ...``: list, show, query, export, import, delete, replay the grasp database.

The database is ``--db URL|PATH``, else ``$WAM_GAD_URL``, else the SQLite
file in the user data directory (see :func:`wam_gad.db.resolve_url`).
Reading commands open the database read-only (they never create, upgrade
or write it, and work on read-only media); ``wam db migrate`` upgrades an
older schema explicitly (recording from Python upgrades it too).
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import os
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .db import Database, create_postgresql_database   # the [db] extra: without it `wam --help` names it
from .errors import DatabaseUnavailableError, GADError, NotAGraspDatabaseError
from .viewer import (GRPC_PORT, LOOPBACK, NO_DISPLAY, WEB_PORT, FileServer, WebViewer, has_display,  # stdlib only
                     rerun_executable, wait_for_interrupt)

TOKEN_ENV = "WAM_WEB_TOKEN"
say = logging.getLogger("wam").info   # status lines: the program's voice (wam_env.cli; --quiet hides them)


def _when(s: str) -> datetime:
    try:
        dt = datetime.fromisoformat(s)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not an ISO date/time: {s!r} (e.g. 2026-03-01 or 2026-03-01T14:00)") from None
    return dt.replace(tzinfo=timezone.utc) if dt.tzinfo is None else dt


def _filters(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("filters")
    g.add_argument("--type", dest="experiment_type", help="experiment type")
    g.add_argument("--source", choices=["sim", "real"])
    g.add_argument("--outcome", choices=["success", "failure", "aborted", "incomplete"])
    g.add_argument("--object", help="grasped object")
    g.add_argument("--policy", help="policy name")
    g.add_argument("--env", dest="env_id", help="environment id")
    g.add_argument("--since", type=_when, help="created at or after (UTC unless an offset is given)")
    g.add_argument("--until", type=_when, help="created before")
    g.add_argument("--min-epsilon", type=_epsilon, metavar="EPS",
                   help="the grasp's epsilon at the hold at least EPS (GraspIt!'s, L1, 8 cone edges; 0 to 1): "
                        "episodes whose hand never touched the object are left out")
    g.add_argument("--study", metavar="UUID", help="a grasp study's episodes (its uuid: wam experiment list)")


def _epsilon(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        v = float("nan")
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"not an epsilon: {s!r} (a number from 0 to 1, e.g. 0.05)")
    return v


def _filter_of(a: argparse.Namespace, **kw: Any):
    from .db import ExperimentFilter

    return ExperimentFilter(experiment_type=a.experiment_type, source=a.source, outcome=a.outcome, object=a.object,
                            policy=a.policy, env_id=a.env_id, since=a.since, until=a.until,
                            min_epsilon=a.min_epsilon, study=a.study, **kw)


def open_database(a: argparse.Namespace, *, write: bool = False, create: bool = False, migrate: bool = False):
    """The database of ``--db``: read-only unless the command writes."""
    return Database(a.db, create=create, migrate=migrate, read_only=not write)


def _table(rows: list[dict[str, Any]], cols: list[str], out=None) -> None:
    out = out or sys.stdout
    text = [[("" if r.get(c) is None else str(r.get(c))) for c in cols] for r in rows]
    widths = [max([len(c)] + [len(t[i]) for t in text]) for i, c in enumerate(cols)]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths)), file=out)
    for t in text:
        print("  ".join(v.ljust(w) for v, w in zip(t, widths)), file=out)


# --------------------------------------------------------------------------- commands

def cmd_list(a: argparse.Namespace) -> int:
    with open_database(a) as db:
        recs = db.experiments(_filter_of(a, limit=a.limit, newest_first=a.newest))
    rows = [r.summary() for r in recs]
    if a.json:
        print(json.dumps(rows, indent=2))
    elif rows:
        for r in rows:
            r["created_at"] = r["created_at"][:19].replace("T", " ")
            r["epsilon"] = None if r["epsilon"] is None else f"{r['epsilon']:.4f}"
        _table(rows, ["id", "created_at", "type", "source", "outcome", "robot", "object", "policy", "env_id",
                      "n_ticks", "n_steps", "epsilon", "description"])
    else:
        print("no matching experiments")
    return 0


def cmd_show(a: argparse.Namespace) -> int:
    import numpy as np

    with open_database(a) as db:
        rec = db.experiment(a.id)
        ticks = db.ticks(rec.id, 0, 1) if rec.n_ticks else None
        last = db.ticks(rec.id, rec.n_ticks - 1, rec.n_ticks) if rec.n_ticks else None
    i = rec.info
    d: dict[str, Any] = {**rec.summary(), "last_flush_at": rec.last_flush_at.isoformat() if rec.last_flush_at else None,
                         "dof": i.dof, "with_hand": i.with_hand, "controller": i.controller, "gains": i.gains,
                         "control_rate_hz": i.control_rate_hz, "env_module": i.env_module, "env_kwargs": i.env_kwargs,
                         "seed": i.seed, "reset_options": i.reset_options, "handedness": i.handedness,
                         "robot_config": i.robot_config, "extra": i.extra, "replay_of": i.replay_of,
                         "study": i.study, "study_cell": i.study_cell}
    if i.calibration is not None:
        c = i.calibration
        d["calibration"] = {"uuid": c.uuid, "err_mean": c.err_mean, "err_max": c.err_max,
                            "T_cam_base": c.T_cam_base.tolist(), "n_configurations": int(c.q.shape[0]),
                            "marker_failures": c.marker_failures}
    if rec.grasp is not None:
        d["grasp"] = rec.grasp.to_json()
    if ticks is not None and len(ticks):
        d["ticks"] = {"t_first": float(ticks.t[0]), "t_last": float(last.t[-1]),
                      "duration_s": float(last.t[-1] - ticks.t[0]), "q_first": np.round(ticks.q[0], 6).tolist(),
                      "q_last": np.round(last.q[-1], 6).tolist()}
    if a.json:
        print(json.dumps(d, indent=2, default=str))
    else:
        for k, v in d.items():
            print(f"{k:>16}: {json.dumps(v, default=str) if isinstance(v, (dict, list)) else v}")
    return 0


def _selection(a: argparse.Namespace, db) -> list[int]:
    if a.ids:
        return [db.experiment(e).id for e in a.ids]
    recs = db.experiments(_filter_of(a))
    return [r.id for r in recs]


def cmd_export(a: argparse.Namespace) -> int:
    from .lerobot import export_lerobot

    if not a.ids and not a.all and not any(getattr(a, k) for k in ("experiment_type", "source", "outcome", "object",
                                                                    "policy", "env_id", "since", "until")):
        print("wam db export: give experiment ids, filters or --all", file=sys.stderr)
        return 2
    with open_database(a) as db:
        ids = _selection(a, db)
        images = None
        if a.level == "policy" and not a.no_images:
            source = getattr(a, "image_source", None)
            if source is None:
                print("wam db export: camera images are rendered by the simulation side (pip install "
                      "'wam-testbed[sim]'); or pass --no-images", file=sys.stderr)
                return 2
            try:
                images = source(cameras=tuple(c for c in a.cameras.split(",") if c), height=a.image_size[1],
                                width=a.image_size[0])
            except ValueError as e:
                print(f"wam db export: --cameras: {e}", file=sys.stderr)
                return 2
        rep = export_lerobot(db, ids, a.out, level=a.level, images=images, overwrite=a.overwrite,
                             progress=not a.quiet)
    per = "controller tick" if rep.level == "controller" else "environment step"
    say(f"exported {rep.episodes} episodes, {rep.frames} frames (one per {per}) at {rep.fps} Hz to {rep.root} "
          f"(LeRobot v3.0)" + (f"; skipped experiments {list(rep.skipped)} (nothing at this level)" if rep.skipped
                               else ""))
    return 0


def cmd_import(a: argparse.Namespace) -> int:
    from .lerobot import import_lerobot

    with open_database(a, write=True, create=True, migrate=True) as db:
        ids = import_lerobot(db, a.path, skip_existing=a.skip_existing, progress=not a.quiet)
    print(f"imported {len(ids)} episodes: ids {ids}")
    return 0


def cmd_delete(a: argparse.Namespace) -> int:
    with open_database(a, write=True) as db:
        recs = [db.experiment(e) for e in a.ids]
        if not a.yes:
            print("would delete: " + ", ".join(f"{r.id} ({r.info.experiment_type}, {r.n_ticks} ticks)" for r in recs))
            print("pass --yes to delete")
            return 1
        n = db.delete([r.id for r in recs])
    say(f"deleted {n} experiments")
    return 0


def cmd_query(a: argparse.Namespace) -> int:
    import numpy as np

    with open_database(a) as db:
        if a.what == "sql":
            if not a.sql:
                print("wam db query sql: give the query with --sql", file=sys.stderr)
                return 2
            cols, rows = db.sql(a.sql)
        elif a.what == "grasps":
            if not a.object:
                print("wam db query grasps: give --object", file=sys.stderr)
                return 2
            recs = db.successful_grasps(a.object)
            cols = ["id", "created_at", "policy", "env_id", "n_ticks", "description"]
            rows = [tuple(r.summary()[c] for c in cols) for r in recs]
        else:  # finger-vs-arm
            res = db.finger_velocity_vs_arm_pose(_filter_of(a))
            cols = ["experiment_id", "t", *[f"finger_v{j}" for j in range(1, 5)], *[f"q{j}" for j in range(1, 8)]]
            A = np.column_stack([res["t"], res["finger_velocity"], res["q"]]).tolist()
            rows = [(int(e), *[None if x != x else x for x in r]) for e, r in zip(res["experiment_id"], A)]
    if a.format == "json":
        print(json.dumps([dict(zip(cols, r)) for r in rows], indent=2, default=str))
    elif a.format == "csv":
        w = csv.writer(sys.stdout)
        w.writerow(cols)
        w.writerows(rows)
    else:
        _table([dict(zip(cols, r)) for r in rows], cols)
    return 0


def cmd_replay(a: argparse.Namespace) -> int:
    from .rerun_log import replay_from_database

    if a.spawn and not has_display():
        print(f"wam db replay: --spawn opens a window, and {NO_DISPLAY}; use --serve (a web viewer on {LOOPBACK}) "
              "or --save FILE.rrd", file=sys.stderr)
        return 2
    if not (a.save or a.spawn or a.serve):
        if has_display():
            a.spawn = True
        else:
            a.serve = True
            say("no display here: serving the replay in Rerun's web viewer (or --save FILE.rrd)")
    with open_database(a) as db:
        logger = replay_from_database(db, a.id, save=a.save, spawn=a.spawn, serve=a.serve, bind=a.bind,
                                      web_port=a.web_port, grpc_port=a.grpc_port)
    if a.save:
        say(f"saved {logger.paths[0]}")
    elif a.serve:
        print(f"open {logger.served_url} in a browser; Ctrl-C to stop", flush=True)
        wait_for_interrupt()
    logger.close()
    return 0


def cmd_info(a: argparse.Namespace) -> int:
    with open_database(a) as db:
        counts = db.counts()
        print(f"database: {db.display_url}\nschema version: {db.version}")
        for k, v in counts.items():
            print(f"{k:>20}: {v}")
    return 0


def cmd_migrate(a: argparse.Namespace) -> int:
    with Database(a.db, create=False, migrate=True) as db:
        print(f"{db.display_url}: schema version {db.version}")
    return 0


def cmd_serve(a: argparse.Namespace) -> int:
    """``wam db serve``: the grasp database website (:mod:`wam_gad.web`)."""
    import socket

    try:
        import uvicorn

        from .web.app import SiteConfig, create_app, is_loopback
    except ModuleNotFoundError as e:
        if not e.name or e.name.startswith(("wam_", "wamctl")):
            raise
        print(f"wam db serve: the website needs the [web] extra (no {e.name} here): "
              "pip install 'wam-testbed[web]' (make install and make test install it)", file=sys.stderr)
        return 2
    from .errors import ReadOnlyDatabaseError
    from .schema import LATEST_VERSION

    if a.port < 0 or a.port > 65535:
        print(f"wam db serve: --port {a.port} is not a port (0 to 65535)", file=sys.stderr)
        return 2
    if not 0 <= a.trash_days <= 36500:
        print(f"wam db serve: --trash-days {a.trash_days:g} is not 0 to 36500 days", file=sys.stderr)
        return 2
    token = a.token or os.environ.get(TOKEN_ENV) or None
    if not is_loopback(a.bind):
        say(f"serving beyond loopback ({a.bind}): reading needs the token too")
    try:
        db = Database(a.db, create=False, migrate=True)
    except NotAGraspDatabaseError as e:
        print(f"wam db serve: error: {e}; record an episode into it (make demo) or create an empty one with "
              "`wam db init`", file=sys.stderr)
        return 1
    except ReadOnlyDatabaseError:
        db = Database(a.db, read_only=True)
        say(f"{db.display_url} is on read-only storage: serving it read-only (no notes, labels or trash)")
    with db:
        if db.version < LATEST_VERSION:
            print(f"wam db serve: error: {db.display_url} has schema version {db.version}; the site needs "
                  f"{LATEST_VERSION} (`wam db migrate` on a writable copy)", file=sys.stderr)
            return 1
        cfg = SiteConfig(bind=a.bind, trash_days=a.trash_days, rerun=not a.no_rerun,
                         **({"token": token} if token else {}))
        app = create_app(db, cfg)
        family = socket.AF_INET6 if ":" in a.bind else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((a.bind, a.port))
        except OSError as e:
            print(f"wam db serve: cannot listen on {a.bind}:{a.port} ({e.strerror}); choose another with --port "
                  "(0: any free port)", file=sys.stderr)
            return 1
        sock.listen(128)
        host, port = sock.getsockname()[:2]
        shown = f"[{host}]" if ":" in host else host
        print(f"open http://{shown}:{port}/ in a browser (the grasp database {db.display_url}); Ctrl-C to stop",
              flush=True)
        if not token:
            print(f"write token (shown once; writes need it): {cfg.token}", flush=True)
        server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False, lifespan="on"))
        try:
            server.run(sockets=[sock])
        except KeyboardInterrupt:     # uvicorn shuts down gracefully (the app's lifespan too), then re-raises
            pass
    say("stopped")
    return 0


def _viewer_options(s: argparse.ArgumentParser) -> None:
    s.add_argument("--bind", default=LOOPBACK, help=f"address the web viewer listens on (default: {LOOPBACK}; "
                                                   "0.0.0.0 shows it to the network)")
    s.add_argument("--web-port", type=int, default=WEB_PORT, help=f"the web viewer's page (default: {WEB_PORT})")
    s.add_argument("--grpc-port", type=int, default=GRPC_PORT, help=f"the viewer's gRPC server (default: {GRPC_PORT})")


def cmd_view(a: argparse.Namespace) -> int:
    """``wam view FILE.rrd``: a window where there is a display, else the web viewer."""
    path = Path(a.file)
    if not path.is_file():
        print(f"wam view: {path}: no such file (a Rerun recording, .rrd)", file=sys.stderr)
        return 2
    if not a.serve:
        if has_display():
            return subprocess.run([str(rerun_executable()), str(path)]).returncode
        say("no display here: serving the recording in Rerun's web viewer")
    files = FileServer(path.parent, bind=a.bind)
    try:
        with WebViewer(bind=a.bind, web_port=a.web_port, grpc_port=a.grpc_port) as viewer:
            print(f"open {viewer.url(files.url_for(path))} in a browser; Ctrl-C to stop", flush=True)
            wait_for_interrupt()
    finally:
        files.close()
    return 0


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 320x240, got {text!r}") from None
    if w < 16 or h < 16 or w % 2 or h % 2:
        raise argparse.ArgumentTypeError(f"width and height must be even and at least 16, got {text!r}")
    return w, h


def guard(func, command: str | None = None):
    """A database error as one line naming the command (``wam db list: error: ...``), exit 1."""
    def run(a: argparse.Namespace) -> int:
        try:
            return func(a)
        except GADError as e:
            print(f"wam {command or 'db ' + a.db_command}: error: {e}", file=sys.stderr)
            return 1
    return run


DESCRIPTION = """The Grasp Acquisition Database: list, show, query, export, import, delete and replay
recorded experiments.

The database is --db URL|PATH (before or after the command), else $WAM_GAD_URL,
else the SQLite file in the user data directory. Reading commands open it
read-only (they never create, upgrade or write it, and work on read-only media);
`wam db init` creates an empty one, `wam db migrate` upgrades an older schema."""

DB_HELP = ("database URL (postgresql://...) or SQLite path; default $WAM_GAD_URL or "
           "<user data dir>/wam-testbed/gad.sqlite")


def db_option(parser: argparse.ArgumentParser) -> None:
    """``--db`` after the subcommand too (``wam db list --db X`` as ``wam db --db X list``):
    one grammar, as git's options. Unset, it leaves the one before the subcommand."""
    parser.add_argument("--db", metavar="URL", default=argparse.SUPPRESS, help=DB_HELP)


def cmd_init(a: argparse.Namespace) -> int:
    """``wam db init [URL]``: an empty grasp database, or say that one is there."""
    url = a.url or a.db
    try:
        with Database(url, create=False, migrate=False, read_only=True) as db:
            n = db.counts().get("experiment", 0)
            say(f"{db.display_url} is already a grasp database (schema version {db.version}, {n} experiments); "
                  "nothing changed")
            return 0
    except NotAGraspDatabaseError:
        pass
    except DatabaseUnavailableError as e:
        if not create_postgresql_database(url, e):
            raise
    with Database(url, create=True, migrate=True) as db:
        say(f"created an empty grasp database at {db.display_url} (schema version {db.version})")
    return 0


def add_commands(subparsers):
    """Add ``db`` and its subcommands to the ``wam`` parser; returns ``db``'s
    subparsers, to which the simulation side adds ``resim`` (:mod:`wam_env.resim`)."""
    v = subparsers.add_parser("view", help="show a Rerun recording (.rrd): a window, or the web viewer where "
                                           "there is no display",
                              description="Show a Rerun recording. Where there is a display, in Rerun's native "
                                          "viewer; where there is none (or with --serve), in Rerun's web viewer on "
                                          "--bind, with the URL to open in a browser.")
    v.add_argument("file", help="the recording, e.g. out/demo_grasp_box_seed0.rrd")
    v.add_argument("--serve", action="store_true", help="the web viewer even where there is a display")
    _viewer_options(v)
    v.set_defaults(func=guard(cmd_view, command="view"))
    p = subparsers.add_parser("db", help="the grasp acquisition database (list, show, export, replay ...)",
                              description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--db", metavar="URL", default=None, help=DB_HELP)
    sub = p.add_subparsers(dest="db_command", metavar="COMMAND")
    sub.required = True

    s = sub.add_parser("list", help="list experiments (filtered)")
    _filters(s)
    s.add_argument("--limit", type=int)
    s.add_argument("--newest", action="store_true", help="newest first")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=guard(cmd_list))

    s = sub.add_parser("show", help="show one experiment")
    s.add_argument("id", help="experiment id or uuid")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=guard(cmd_show))

    s = sub.add_parser("export", help="export experiments as a LeRobot v3.0 dataset")
    s.add_argument("ids", nargs="*", help="experiment ids or uuids (or use filters / --all)")
    _filters(s)
    s.add_argument("--all", action="store_true", help="export every experiment")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--format", choices=["lerobot"], default="lerobot", help="dataset format (default: lerobot)")
    s.add_argument("--level", choices=["controller", "policy"], default="controller",
                   help="one frame per controller tick (fps = the control rate) or per environment step (fps = the "
                        "policy rate; what a policy is trained on) (default: controller)")
    s.add_argument("--no-images", action="store_true",
                   help="policy level: no camera images (default: render --cameras at every frame, stored as video)")
    s.add_argument("--cameras", default="overview,closeup",
                   help="policy level: the scene's cameras to render, comma-separated (default: overview,closeup; "
                        "also front, side, top)")
    s.add_argument("--image-size", type=_size, default=(320, 240), metavar="WxH",
                   help="policy level: image width x height, even numbers (default: 320x240)")
    s.add_argument("--overwrite", action="store_true")
    s.set_defaults(func=guard(cmd_export))

    s = sub.add_parser("import", help="import a dataset written by `wam db export`")
    s.add_argument("path")
    s.add_argument("--skip-existing", action="store_true", help="skip experiments whose uuid is present")
    s.set_defaults(func=guard(cmd_import))

    s = sub.add_parser("delete", help="delete experiments and all their samples")
    s.add_argument("ids", nargs="+")
    s.add_argument("--yes", action="store_true", help="really delete")
    s.set_defaults(func=guard(cmd_delete))

    s = sub.add_parser("query", help="run a read-only SQL query or a named query")
    s.add_argument("what", choices=["sql", "grasps", "finger-vs-arm"],
                   help="sql: --sql QUERY; grasps: successful grasps of --object; "
                        "finger-vs-arm: finger velocities against arm pose (§3.4.1)")
    s.add_argument("--sql", help="the SQL (read-only)")
    _filters(s)
    s.add_argument("--format", choices=["table", "csv", "json"], default="table")
    s.set_defaults(func=guard(cmd_query))

    s = sub.add_parser("replay", help="show a stored experiment in Rerun")
    s.add_argument("id")
    s.add_argument("--save", metavar="OUT.rrd", help="write an .rrd file instead of showing it")
    s.add_argument("--spawn", action="store_true", help="a native viewer window (the default where there is a display)")
    s.add_argument("--serve", action="store_true",
                   help="Rerun's web viewer, to open in a browser (the default where there is no display)")
    _viewer_options(s)
    s.set_defaults(func=guard(cmd_replay))

    s = sub.add_parser("serve", help="the grasp database website: browse, plot, replay, annotate",
                       description="Serve the grasp database website on --bind (loopback by default): experiments "
                                   "with filters, each one's plots, Rerun replay and downloads, statistics, "
                                   "comparisons, and a JSON API (/docs). Writes (notes, labels, excluded, trash) "
                                   "need the token printed at start or given with --token; beyond loopback, "
                                   "reading needs it too.")
    s.add_argument("--bind", default=LOOPBACK, help=f"address to listen on (default: {LOOPBACK}; 0.0.0.0 serves "
                                                    "the network, and then reading needs the token)")
    s.add_argument("--port", type=int, default=8765, help="port (default: 8765; 0: any free port)")
    s.add_argument("--token", help=f"the write token (default: ${{{TOKEN_ENV}}}, else a new one, printed once; "
                                    f"prefer ${TOKEN_ENV}: a command line is visible to every user of the machine)")
    s.add_argument("--trash-days", type=float, default=30.0,
                   help="days an experiment stays in the trash before it is deleted for good (default: 30)")
    s.add_argument("--no-rerun", action="store_true", help="do not embed Rerun's web viewer in experiment pages")
    s.set_defaults(func=guard(cmd_serve))

    s = sub.add_parser("init", help="create an empty grasp database (SQLite file or PostgreSQL database)",
                       description="Create an empty grasp database at URL (default: --db, $WAM_GAD_URL or the "
                                   "default SQLite file): an SQLite file, or on a PostgreSQL server a database "
                                   "(created on the server if it is not there) with the schema in it. A grasp "
                                   "database already there is left as it is.")
    s.add_argument("url", nargs="?", default=None, help="postgresql://USER@HOST/NAME or an SQLite path")
    s.set_defaults(func=guard(cmd_init))

    s = sub.add_parser("info", help="database URL, schema version and table sizes")
    s.set_defaults(func=guard(cmd_info))

    s = sub.add_parser("migrate", help="upgrade an older database schema")
    s.set_defaults(func=guard(cmd_migrate))
    for sp in sub.choices.values():
        db_option(sp)
    return sub
