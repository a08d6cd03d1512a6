"""Grasp studies (issue 18, item 4): a TOML spec is a grid of episodes;
`wam experiment run` records each cell once (resuming after a kill without
a duplicate), and `wam experiment report` and the website report on it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

import wam_gad
from wam_description.objects import OBJECTS
from wam_env.cli import main as run_wam
from wam_env.errors import EnvConfigError
from wam_env.studies.runner import TrackingError, run_study
from wam_env.studies.spec import cell_key, parse_spec
from wam_gad.study_report import INTERRUPTED, build_report, failure_mode, roc_auc
from wam_gad.web.app import SiteConfig, create_app

SPEC = """
name = "two objects"
description = "a test study"
objects = ["box", "cube"]
seeds = 2
[[approach]]
name = "default"
[[approach]]
name = "higher"
approach_height = 0.14
[perturb]
mass_scale = [1.0, 1.6]
"""


# ---------------------------------------------------------------- the spec
def test_a_spec_is_the_product_of_its_axes():
    spec = parse_spec(SPEC)
    cells = spec.cells()
    assert len(cells) == 2 * 2 * 2 * 2                       # objects × approaches × masses × seeds
    assert len({cell_key(c) for c in cells}) == len(cells)
    assert {c["mass_scale"] for c in cells} == {1.0, 1.6} and {c["friction"] for c in cells} == {None}
    assert spec.approach("higher").script_parameters().approach_height == 0.14
    everything = parse_spec('name = "all"\nobjects = "library"\nseeds = [4, 9]')
    assert everything.objects == tuple(OBJECTS) and everything.seeds == (4, 9)


@pytest.mark.parametrize("text, message", [
    ('objects = ["box"]', "name: a study's name"),
    ('name = "x"\nobjects = ["teapot"]', "objects: unknown teapot"),
    ('name = "x"\nobjects = ["box"]\nseeds = 0', "seeds: a count"),
    ('name = "x"\nobjects = ["box"]\ncolour = 3', "unknown key(s) colour"),
    ('name = "x"\nobjects = ["box"]\n[[approach]]\nname = "a"\nspeed = 2', "unknown parameter(s) speed"),
    ('name = "x"\nobjects = ["box"]\n[perturb]\nfriction = [-1]', "perturb.friction: each a number"),
    ('name = "x"\nobjects = ["box"]\npolicies = ["nothing.zip"]', "no model file nothing.zip"),
    ('name = "x"\nobjects = ["box"]\nenv_kwargs = {objects = ["box"]}', "env_kwargs"),
    ('name = "x"\nobjects = ["box", "cube", "box"]', "objects: each value once, got 'box'"),
    ('name = "x"\nobjects = ["box"]\n[perturb]\nmass_scale = [1.0, 1]', "mass_scale: each value once"),
    ('name = "12"\nobjects = ["box"]', "not only digits"),
    ('name = "x" objects', "not valid TOML"),
])
def test_a_bad_spec_is_refused_naming_the_field(text, message):
    with pytest.raises(EnvConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_spec(text)


def test_the_tracking_error_is_what_the_policy_sees():
    import gymnasium as gym
    env = gym.make("WAMGrasp-v0", objects=("box",))
    biased = TrackingError(env, np.array([0.01, -0.02]))
    obs, _ = biased.reset(seed=0)
    true, _ = env.reset(seed=0)
    n = env.unwrapped.n
    d = obs["observation"] - true["observation"]
    assert np.allclose(d[2 * n + 13:2 * n + 16], [0.01, -0.02, 0.0]) and np.allclose(d[2 * n + 20:2 * n + 23],
                                                                                    [0.01, -0.02, 0.0])
    assert np.count_nonzero(np.abs(d) > 1e-12) == 4
    env.close()


# ---------------------------------------------------------------- the report's measures
def test_roc_auc_of_hand_derived_cases():
    """Perfectly separating scores: 1; reversed: 0; all equal: 0.5 (ties count half);
    one positive at 0.6 among negatives 0.2, 0.6, 0.9: (1 + 0.5 + 0) / 3."""
    y = np.array([1, 1, 0, 0], bool)
    assert roc_auc(np.array([0.9, 0.8, 0.1, 0.0]), y) == 1.0
    assert roc_auc(np.array([0.0, 0.1, 0.8, 0.9]), y) == 0.0
    assert roc_auc(np.full(4, 0.3), y) == 0.5
    assert roc_auc(np.array([0.6, 0.2, 0.6, 0.9]), np.array([1, 0, 0, 0], bool)) == pytest.approx(0.5)
    assert roc_auc(np.array([0.1, 0.2]), np.array([1, 1], bool)) is None


# ---------------------------------------------------------------- running and reporting
@pytest.fixture(scope="module")
def study_db(tmp_path_factory):
    path = tmp_path_factory.mktemp("study") / "gad.sqlite"
    with wam_gad.Database(path) as db:
        summary = run_study(db, parse_spec(SPEC), progress=False)
    return path, summary


def test_every_cell_is_recorded_once_with_its_study_and_cell(study_db):
    path, summary = study_db
    assert (summary.cells, summary.run, summary.skipped) == (16, 16, 0)
    with wam_gad.Database(path) as db:
        recs = db.experiments(wam_gad.ExperimentFilter(study=summary.study.uuid))
        assert len(recs) == 16 and {cell_key(r.info.study_cell) for r in recs} == \
            {cell_key(c) for c in parse_spec(SPEC).cells()}
        for r in recs:                      # the perturbation reached the simulation: the mass as asked
            c = r.info.study_cell
            assert r.info.reset_options["object_mass"] == pytest.approx(c["mass_scale"] * OBJECTS[c["object"]].nominal_mass)
            assert r.info.robot_config["object"]["mass"] == pytest.approx(r.info.reset_options["object_mass"])
            assert r.info.seed == c["seed"] and r.info.object == c["object"] and r.info.policy == "scripted"
        again = run_study(db, parse_spec(SPEC), progress=False)
        assert (again.run, again.skipped) == (0, 16)
        with pytest.raises(EnvConfigError, match="exists with another spec .*seeds"):
            run_study(db, parse_spec(SPEC.replace("seeds = 2", "seeds = 3")), progress=False)


def test_the_report_counts_rates_auc_and_failures(study_db, tmp_path):
    path, summary = study_db
    with wam_gad.Database(path) as db:
        rep = build_report(db, db.study(summary.study.id))
        recs = db.experiments(wam_gad.ExperimentFilter(study=summary.study.uuid))
    assert rep.episodes == 16 and rep.successes == sum(r.outcome.value == "success" for r in recs)
    assert {r["key"] for r in rep.by_object_policy} == {"box · scripted", "cube · scripted"}
    assert set(rep.by_axis) == {"approach", "mass_scale"} and sum(r["n"] for r in rep.by_axis["mass_scale"]) == 16
    assert len(rep.epsilon["success"]) + len(rep.epsilon["failure"]) == 16
    assert list(rep.epsilon_auc_by_policy) == ["scripted"] and rep.epsilon_auc_by_policy["scripted"] == rep.epsilon_auc
    assert sum(sum(v.values()) for v in rep.failure_modes.values()) == 16 - rep.successes
    assert run_wam(["experiment", "report", "two objects", "--db", str(path), "--out", str(tmp_path)]) == 0
    html = (tmp_path / f"study-{summary.study.id}.html").read_text()
    assert "Success per object and policy" in html and "<svg" in html and "data:image/png;base64," in html
    assert (tmp_path / f"study-{summary.study.id}.png").stat().st_size > 5000
    assert json.loads((tmp_path / f"study-{summary.study.id}.json").read_text())["episodes"] == 16


def test_the_website_shows_the_study_and_links_its_episodes(study_db):
    path, summary = study_db
    with wam_gad.Database(path, read_only=True) as db:
        client = TestClient(create_app(db, SiteConfig(token="t", rerun=False)), base_url="http://127.0.0.1")
        listing = client.get("/studies")
        assert listing.status_code == 200 and "two objects" in listing.text
        page = client.get(f"/studies/{summary.study.id}")
        assert page.status_code == 200 and "Success by mass scale" in page.text
        assert client.get(f"/api/studies/{summary.study.id}").json()["episodes"] == 16
        assert client.get(f"/api/experiments?study={summary.study.uuid}").json()["total"] == 16
        assert "study-link" in client.get("/experiments/1").text
        assert client.get("/studies/99").status_code == 404


def test_failure_modes_name_the_first_contact():
    from wam_gad.analysis.grasp import GraspSummary
    from wam_gad.store import ExperimentRecord

    def rec(first):
        g = None if first is None else GraspSummary(1.0, 2, {}, first, 0.0, 0.0, False, 8, "L1")
        return ExperimentRecord(1, wam_gad.ExperimentInfo(), wam_gad.Outcome.FAILURE, None, None, 0, 0, 0, 0, grasp=g)

    assert failure_mode(rec(None)) == "never touched"
    assert failure_mode(rec({"f1": 0.5, "f2": None, "f3": None, "palm": None})) == "only f1 touched"
    assert failure_mode(rec({"f1": 0.5, "f2": 0.4, "f3": None, "palm": 0.9})) == "f2 touched first"


@pytest.mark.processes
@pytest.mark.parametrize("how, cut_outcomes", [(signal.SIGKILL, {"incomplete"}),
                                               (signal.SIGINT, {"aborted", "incomplete"})])
def test_an_interrupted_run_resumes_without_a_duplicate(tmp_path, how, cut_outcomes):
    """`wam experiment run` killed (SIGKILL) or stopped with Ctrl-C (SIGINT)
    mid-episode, then run again: each cell ends with exactly one finished
    episode; the episode cut short stays (incomplete after a kill, aborted
    after Ctrl-C), excluded and labelled interrupted."""
    spec = tmp_path / "study.toml"
    # a tracked position 6 cm off: every grasp misses and runs to the time limit (100 steps), so the
    # signal lands inside an episode, not in the short gap between two
    spec.write_text('name = "killed"\nobjects = ["box"]\nseeds = 6\n[perturb]\npose_error_mm = [[60, 0]]\n')
    db_path = tmp_path / "gad.sqlite"
    proc = subprocess.Popen([sys.executable, "-m", "wam_env.cli", "experiment", "run", str(spec), "--db",
                             str(db_path), "-q"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                with wam_gad.Database(db_path, read_only=True) as db:
                    done = db.count(wam_gad.ExperimentFilter(outcome="success")) + \
                        db.count(wam_gad.ExperimentFilter(outcome="failure"))
                    running = db.count(wam_gad.ExperimentFilter(outcome="incomplete"))
            except wam_gad.DatabaseError:             # not created yet
                done = running = 0
            if done >= 2 and running == 1:           # two finished, the third being recorded
                break
            time.sleep(0.05)
        assert proc.poll() is None, f"the run ended before it could be killed: {proc.stderr.read()[-2000:]}"
        os.killpg(proc.pid, how)
        code = proc.wait(timeout=120)
        if how == signal.SIGINT:
            assert code == 130, proc.stderr.read()[-2000:]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert run_wam(["experiment", "run", str(spec), "--db", str(db_path), "-q"]) == 0
    with wam_gad.Database(db_path) as db:
        recs = db.experiments(wam_gad.ExperimentFilter(study=db.study("killed").uuid))
    finished = [r for r in recs if r.outcome.value in ("success", "failure")]
    cut = [r for r in recs if r.outcome.value not in ("success", "failure")]
    assert sorted(r.info.study_cell["seed"] for r in finished) == list(range(6))       # every cell once
    # the episode the signal cut (a signal in its final flush leaves it incomplete, as a kill does)
    assert len(cut) == 1 and cut[0].outcome.value in cut_outcomes
    assert cut[0].excluded and INTERRUPTED in cut[0].labels
