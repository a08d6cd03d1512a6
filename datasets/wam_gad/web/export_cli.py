"""``python -m wam_gad.web.export_cli rrd|lerobot ID OUT``: one download of the
website, made in a child process (see :class:`wam_gad.web.app.Downloads`).
The database is ``$WAM_GAD_URL`` (not an argument: a PostgreSQL URL may hold
a password, and a process's arguments are visible to every user)."""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from ..db import Database
from ..errors import GADError
from ..lerobot import export_lerobot
from ..rerun_log import replay_from_database


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m wam_gad.web.export_cli",
                                description="Write one experiment as a Rerun recording (rrd) or a zipped LeRobot "
                                            "v3 dataset (lerobot, one frame per controller tick). The database is "
                                            "$WAM_GAD_URL.")
    p.add_argument("what", choices=["rrd", "lerobot"], help="what to write")
    p.add_argument("experiment", type=int, help="the experiment's id")
    p.add_argument("out", help="the file to write (.rrd or .zip)")
    a = p.parse_args(argv)
    try:
        with Database(read_only=True) as db:
            if a.what == "rrd":
                replay_from_database(db, a.experiment, save=a.out).close()
            else:
                with tempfile.TemporaryDirectory(prefix="wam-lerobot-") as tmp:
                    root = Path(tmp) / f"experiment-{a.experiment}"
                    export_lerobot(db, [a.experiment], root, progress=False)
                    made = shutil.make_archive(str(Path(tmp) / "out"), "zip", root_dir=tmp,
                                               base_dir=root.name)
                    shutil.move(made, a.out)
    except GADError as e:
        print(f"export_cli: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
