"""`wam experiment run|report|list`: grasp studies (issue 18, item 4).

Example::

    wam experiment run study.toml                 # runs, or resumes, the grid; progress on stderr
    wam experiment list
    wam experiment report library-scripted --out out/reports
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from wam_gad import Database, ExperimentFilter, StudyNotFoundError

from ..errors import EnvConfigError

say = logging.getLogger("wam").info
DB_HELP = "database URL or path (default: WAM_GAD_URL or the embedded SQLite)"


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="grasp studies: run a grid of recorded episodes, and report on it",
                       description="A study is a grid of grasp episodes (objects × approaches × perturbations of "
                                   "mass, friction and pose × policies × seeds) given by a TOML spec (see "
                                   "wam_env/studies/spec.py), every episode recorded to the grasp database with "
                                   "the study and its cell. Running a spec again resumes it.")
    esub = p.add_subparsers(dest="experiment_command", metavar="ACTION")
    esub.required = True
    r = esub.add_parser("run", help="run (or resume) a study from its TOML spec",
                        description="Run every cell of the spec's grid not yet recorded as a finished episode; "
                                    "an episode an interruption left incomplete is marked (excluded, labelled "
                                    "interrupted) and its cell run again.")
    r.add_argument("spec", type=Path, help="the study's TOML spec")
    r.add_argument("--db", default=None, help=DB_HELP)
    r.set_defaults(func=run)
    rp = esub.add_parser("report", help="a study's report: HTML, PNG and JSON",
                         description="Success per object and policy (95 %% Wilson intervals), along each perturbed "
                                     "axis, ε at the hold against success (ROC AUC), hold-time and slip "
                                     "distributions, failures by first contact.")
    rp.add_argument("study", help="the study's id, uuid or name")
    rp.add_argument("--out", type=Path, default=Path("out"), help="directory for study-ID.html, .png and .json")
    rp.add_argument("--db", default=None, help=DB_HELP)
    rp.set_defaults(func=report)
    ls = esub.add_parser("list", help="the studies in the database, with their episode counts")
    ls.add_argument("--db", default=None, help=DB_HELP)
    ls.set_defaults(func=list_studies)


def run(args: argparse.Namespace) -> int:
    from .runner import run_study
    from .spec import load_spec

    try:
        spec = load_spec(args.spec)
    except EnvConfigError as e:
        print(f"wam experiment run: {e}", file=sys.stderr)
        return 2
    with Database(args.db) as db:
        try:
            s = run_study(db, spec, progress=not args.quiet)
        except EnvConfigError as e:
            print(f"wam experiment run: {e}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print("wam experiment run: interrupted; run the same spec again to resume (an episode it cut short "
                  "is kept, excluded and labelled interrupted)", file=sys.stderr)
            return 130
        say(f"study {s.study.name!r} (id {s.study.id}): ran {s.run} episodes ({s.successes} succeeded), "
            f"{s.skipped} were done; report: wam experiment report {s.study.id}")
        print(json.dumps({"study": s.study.id, "uuid": s.study.uuid, "cells": s.cells, "ran": s.run,
                          "skipped": s.skipped, "successes": s.successes, "interrupted_marked": s.interrupted_marked,
                          "database": db.display_url}))
    return 0


def report(args: argparse.Namespace) -> int:
    from wam_gad.study_report import write_report

    with Database(args.db, read_only=True) as db:
        try:
            study = db.study(args.study)
        except StudyNotFoundError as e:
            print(f"wam experiment report: {e}", file=sys.stderr)
            return 2
        paths = write_report(db, study, args.out)
    rep = json.loads(paths["json"].read_text())
    say(f"study {study.id} ({study.name}): {rep['successes']}/{rep['episodes']} succeeded; ε AUC "
        f"{rep['epsilon_auc']}; open {paths['html']}")
    print(json.dumps({"study": study.id, "episodes": rep["episodes"], "successes": rep["successes"],
                      "epsilon_auc": rep["epsilon_auc"], "epsilon_auc_by_policy": rep["epsilon_auc_by_policy"],
                      **{k: str(v) for k, v in paths.items()}}))
    return 0


def list_studies(args: argparse.Namespace) -> int:
    with Database(args.db, read_only=True) as db:
        studies = db.studies()
        if not studies:
            say("no studies yet (wam experiment run SPEC.toml)")
        for s in studies:
            n = db.count(ExperimentFilter(study=s.uuid))
            print(f"{s.id:4d}  {s.name:32s} {n:6d} episodes  {s.created_at:%Y-%m-%d %H:%M}  {s.uuid}")
    return 0


__all__ = ["add_commands"]
