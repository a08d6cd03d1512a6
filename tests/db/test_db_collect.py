"""`wam collect` (issue 17, item 2): episodes as Ray tasks on a local
two-CPU cluster, every worker recording into one PostgreSQL database; a
worker killed mid-episode is retried by Ray and leaves one finished record
of its episode and one marked incomplete, never a duplicate; a collection
run again resumes."""

from __future__ import annotations

import json
import os
import threading
from collections import Counter
from pathlib import Path

import pytest

import wam_gad
from collect_policies import KILL_MARKER
from wam_env.cli import main as run_wam
from wam_env.collect import CollectSpec, collect
from wam_gad import ExperimentFilter, Outcome
from wam_gad.study_report import INTERRUPTED

pytestmark = pytest.mark.processes
HERE = Path(__file__).resolve().parent


def _records(url: str, name: str):
    with wam_gad.Database(url) as db:
        study = db.study(name)
        return [r for r in db.experiments(ExperimentFilter(study=study.uuid))]


def test_a_worker_killed_mid_episode_leaves_one_finished_record_and_one_marked(pg_url, tmp_path):
    marker = tmp_path / "killed"
    spec = CollectSpec(env_kwargs={"objects": "box"}, policy="collect_policies:scripted_killed_once", episodes=6,
                       name="killed-worker")
    env_vars = {"PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]), KILL_MARKER: str(marker)}
    summary = collect(spec, pg_url, use_ray=True, workers=2, runtime_env={"env_vars": env_vars}, progress=False)
    assert marker.exists()                                    # a worker did die at its 10th step
    rows = _records(pg_url, "killed-worker")
    finished = [r for r in rows if r.outcome in (Outcome.SUCCESS, Outcome.FAILURE)]
    cut = [r for r in rows if r not in finished]
    episodes = Counter(r.info.study_cell["episode"] for r in finished)
    assert sorted(episodes) == list(range(6)) and set(episodes.values()) == {1}     # none lost, none twice
    assert len(cut) == 1 and cut[0].outcome == Outcome.INCOMPLETE and cut[0].excluded
    assert INTERRUPTED in cut[0].labels
    assert cut[0].info.extra["collector"]["pid"] == int(marker.read_text())
    assert {r.info.seed for r in finished} == set(range(6)) and {r.info.policy for r in finished} == {"scripted"}
    assert (summary.run, summary.interrupted_marked, summary.already) == (6, 1, 0)


def test_the_command_line_collects_on_a_local_ray_instance_and_resumes(pg_url, capsys):
    args = ["-q", "collect", "--episodes", "3", "--env-kwargs", '{"objects": "box"}', "--db", pg_url, "--ray",
            "--workers", "2", "--name", "cli"]
    assert run_wam(args) == 0
    first = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (first["run"], first["successes"], first["already"]) == (3, 3, 0)
    assert run_wam([*args[:2], "--episodes", "3", *args[4:]]) == 0                # the same collection again
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (again["run"], again["already"]) == (0, 3)
    assert len(_records(pg_url, "cli")) == 3
    # another spec under the same name is refused, naming what differs
    with pytest.raises(SystemExit, match=r"exists with another spec \(differs in episodes\)"):
        run_wam([*args[:2], "--episodes", "4", *args[4:]])


def test_two_collectors_on_one_collection_record_each_episode_once(pg_url):
    """Each episode's attempt holds its lock (a PostgreSQL advisory lock):
    the second collector waits on an episode the first is recording, then
    finds it finished."""
    spec = CollectSpec(env="WAMGrasp-v0", env_kwargs={"objects": "box"}, episodes=4, name="two-collectors")
    out: list = []
    threads = [threading.Thread(target=lambda: out.append(collect(spec, pg_url, progress=False))) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert len(out) == 2
    rows = _records(pg_url, "two-collectors")
    assert sorted(r.info.study_cell["episode"] for r in rows) == [0, 1, 2, 3]        # once each, none cut
    assert sum(s.run for s in out) == 4 and all(r.outcome == Outcome.SUCCESS for r in rows)
