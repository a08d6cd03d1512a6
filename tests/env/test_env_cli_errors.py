"""One-line errors for user mistakes (issue 19, item 5): every command line
is driven with wrong inputs; each is refused before any work starts with
exit 2 and one line naming the argument, what was wrong and what is
accepted, and never a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = ROOT / "scripts"
WAM = [sys.executable, "-m", "wam_env.cli"]

CASES = [
    # (command line, what the one line must say)
    ([*WAM[:1], str(SCRIPTS / "evaluate.py"), "--scripted", "--env-kwargs", "{'objects': 'box'}"],
     "argument --env-kwargs: not JSON (Expecting property name enclosed in double quotes at column 2)"),
    ([*WAM[:1], str(SCRIPTS / "evaluate.py"), "--scripted", "--env-kwargs", '["box"]'],
     "argument --env-kwargs: must be a JSON object {...} of gym.make keywords, got a list"),
    ([*WAM[:1], str(SCRIPTS / "evaluate.py"), "--scripted", "--objects", "box", "--env-kwargs", '{"objects": "sphere"}'],
     "--objects box and --env-kwargs objects sphere disagree; give one"),
    ([*WAM[:1], str(SCRIPTS / "evaluate.py"), "--scripted", "--objects", "teapot"],
     "argument --objects: unknown object(s) teapot; the objects: battery, bowl, box, cube"),
    ([*WAM[:1], str(SCRIPTS / "evaluate.py"), "--scripted", "--env", "WAMReach-v0"],
     "--scripted is the scripted grasp: it runs on WAMGrasp-v0 (or WAMGraspReal-v0), not WAMReach-v0"),
    ([*WAM[:1], str(SCRIPTS / "evaluate.py"), "--model", "runs/nope/model.zip"],
     "--model: no such file runs/nope/model.zip"),
    ([*WAM[:1], str(SCRIPTS / "evaluate.py"), "--scripted", "--env", "WAMNope-v0"], "--env WAMNope-v0:"),
    ([*WAM[:1], str(SCRIPTS / "evaluate.py"), "--scripted", "--env-kwargs", '{"speed": 2}'],
     "--env-kwargs: unknown environment argument(s) ['speed']"),
    ([*WAM[:1], str(SCRIPTS / "train.py"), "--env-kwargs", "{x"], "argument --env-kwargs: not JSON"),
    ([*WAM[:1], str(SCRIPTS / "train.py"), "--env", "WAMGrasp-v0", "--env-kwargs", '{"arm": "wam5"}'],
     "--env-kwargs: arm must be one of ('wam4', 'wam7'), got 'wam5'"),
    ([*WAM[:1], str(SCRIPTS / "train_bc.py"), "--objects", "teapot"], "argument --objects: unknown object(s) teapot"),
    ([*WAM, "lab-emulate", "--place", "bottle"], "argument --place: invalid choice: 'bottle'"),
    ([*WAM, "lab-emulate", "--objects", "box", "--place", "sphere"], "--place sphere: not in the scene's --objects (box)"),
    ([*WAM, "db", "export", "--out", "x", "--image-size", "33x10"],
     "argument --image-size: width and height must be even and at least 16, got '33x10'"),
    ([*WAM, "view", "nothing-here.rrd"], "wam view: nothing-here.rrd: no such file"),
    ([*WAM, "demo", "--object", "teapot"], "argument --object: invalid choice: 'teapot'"),
]


@pytest.mark.processes
@pytest.mark.parametrize("argv,says", CASES, ids=[" ".join(Path(a).name for a in c[0][1:4]) for c in CASES])
def test_a_mistake_is_one_line_and_exit_2(argv, says, tmp_path):
    run = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert run.returncode == 2, (run.returncode, run.stderr[-2000:])
    assert "Traceback" not in run.stderr and run.stdout == ""
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert says in lines[0], lines[0]
