"""The hand's contacts with the object in the database (issue 18): every
step's contacts stored as rows of ``grasp_contact`` at the step's time, each
episode's grasp summarised at the hold (the last instant the hand touches
the object: contacts per finger there, every finger's first touch, and
GraspIt!'s ε and volume of those contacts), and ``wam db list --min-epsilon``
over it; on SQLite and on the real PostgreSQL server.

The test environment (``gad_testenv``) touches its cylinder with F3 alone at
step 6 and with F3 opposite F1 and F2 (at ±60°) from step 7 on."""

from __future__ import annotations

import json

import numpy as np
import pytest

import wam_gad
from gad_support import record_episodes
from wam_env.cli import main as wam
from wam_gad.analysis import contact_quality


@pytest.fixture
def touched(url):
    """One episode whose hand touches the object; its id and stored episode."""
    with wam_gad.Database(url) as db:
        (eid,) = record_episodes(db, 1)
        yield url, eid, db.load_episode(eid)


def test_every_steps_contacts_are_stored_at_the_steps_time(touched):
    url, eid, ep = touched
    c = ep.contacts
    steps = len(ep.steps)
    assert ep.record.n_contacts == len(c) == 1 + 3 * (steps - 6)
    assert set(c.t) <= set(ep.steps.t)                        # one clock: the step's record and its contacts
    assert c.at(ep.steps.t[5]).link == ("f3_outer",)           # step 6 (the sixth row)
    assert c.at(ep.steps.t[6]).link == ("f3_outer", "f1_outer", "f2_outer")
    assert np.allclose(np.linalg.norm(c.normal, axis=1), 1.0)
    with wam_gad.Database(url) as db:
        cols, rows = db.sql("SELECT COUNT(*) FROM grasp_contact c JOIN env_step s "
                            "ON s.experiment_id = c.experiment_id AND s.t = c.t WHERE c.experiment_id = :e",
                            {"e": eid})
    assert rows == [(len(c),)]


def test_the_grasp_is_summarised_at_the_hold(touched):
    _, _, ep = touched
    g = ep.record.grasp
    c = ep.contacts
    hold = c.at(ep.steps.t[-1])
    assert g.t_hold == ep.steps.t[-1] and g.contacts == 3
    assert g.per_finger == {"f1": 1, "f2": 1, "f3": 1, "palm": 0}
    assert g.first_contact == {"f1": ep.steps.t[6], "f2": ep.steps.t[6], "f3": ep.steps.t[5], "palm": None}
    q = contact_quality(hold)
    assert (g.epsilon, g.volume, g.force_closure) == (q.epsilon, q.volume, q.force_closure)
    # three soft fingers around the cylinder's equator, μ = 0.8: force closure
    assert g.force_closure and g.epsilon > 0.05 and (g.edges, g.norm) == (8, "L1")


def test_an_estimated_contacts_uncertainty_is_kept(url):
    """The real path's contacts carry how well they are known: kept as they
    are, a force not estimated as NULL (NaN again when read); MuJoCo's,
    exact, as 0."""
    with wam_gad.Database(url) as db:
        (est,) = record_episodes(db, 1, make_kwargs={"estimated": True})
        (exact,) = record_episodes(db, 1)
        c, m = db.load_episode(est).contacts, db.load_episode(exact).contacts
        _, rows = db.sql("SELECT COUNT(*) FROM grasp_contact WHERE experiment_id = :e AND force_sd IS NULL",
                         {"e": est})
    assert len(c) > 0 and np.all(c.position_sd == 0.003) and np.all(c.normal_sd == 0.05)
    assert np.all(np.isnan(c.force_sd)) and np.all(c.force == 0.0) and rows == [(len(c),)]
    assert np.all(m.position_sd == 0.0) and np.all(m.normal_sd == 0.0) and np.all(m.force_sd == 0.0)


def test_an_episode_that_never_touches_has_no_grasp(url):
    with wam_gad.Database(url) as db:
        (eid,) = record_episodes(db, 1, make_kwargs={"touch": False})
        rec = db.experiment(eid)
        assert (rec.n_contacts, rec.grasp) == (0, None)
        assert len(db.load_episode(eid).contacts) == 0


def test_deleting_an_experiment_deletes_its_contacts(touched):
    url, eid, _ = touched
    with wam_gad.Database(url) as db:
        db.delete([eid])
        assert db.sql("SELECT COUNT(*) FROM grasp_contact")[1] == [(0,)]


def test_wam_db_list_and_show_by_epsilon(tmp_path, capsys):
    path = str(tmp_path / "gad.sqlite")
    with wam_gad.Database(path) as db:
        (grasped,) = record_episodes(db, 1)
        (missed,) = record_episodes(db, 1, make_kwargs={"touch": False})
        eps = db.experiment(grasped).grasp.epsilon
    capsys.readouterr()
    assert wam(["db", "--db", path, "list", "--min-epsilon", "0.05", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in rows] == [grasped] and rows[0]["epsilon"] == eps and rows[0]["n_contacts"] > 0
    assert wam(["db", "--db", path, "list"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert "epsilon" in table[0] and f"{eps:.4f}" in table[1 + [grasped, missed].index(grasped)]
    assert wam(["db", "--db", path, "list", "--min-epsilon", f"{eps + 1e-6}"]) == 0
    assert capsys.readouterr().out == "no matching experiments\n"
    assert wam(["db", "--db", path, "show", str(grasped), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["grasp"]["per_finger"] == {"f1": 1, "f2": 1, "f3": 1, "palm": 0}
    with pytest.raises(SystemExit) as e:
        wam(["db", "--db", path, "list", "--min-epsilon", "lots"])
    assert e.value.code == 2
    assert "not an epsilon: 'lots' (a number from 0 to 1, e.g. 0.05)" in capsys.readouterr().err
