"""The grasp database website's JSON API and forms (issue 16), through FastAPI's
test client, over SQLite and the session's real PostgreSQL server: every
filter, the plots' decimated data, statistics with their intervals, compare,
and who may write (the token), with bad input answered 400 and a message,
never a 500."""

from __future__ import annotations

import math
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
from fastapi.testclient import TestClient

import wam_gad
from gad_support import record_episodes
from wam_gad.records import ControllerTicks, ExperimentInfo, Outcome
from wam_gad.statistics import wilson_interval
from wam_gad.web.app import SiteConfig, create_app
from wam_gad.web.series import minmax_decimate

TOKEN = "s3cret-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
def site(url):
    """Three recorded episodes: two of the goal policy on the mug (successes),
    one that never moves on the box (a failure), and the app over them."""
    db = wam_gad.Database(url)
    ids = record_episodes(db, 2, policy="goal", description="reach the goal",
                          outcome_fn=lambda *_: Outcome.SUCCESS)
    ids += record_episodes(db, 1, policy="still", object="box", description="slipped at the lift",
                           policy_action=lambda env: np.zeros(env.unwrapped.n), outcome_fn=lambda *_: Outcome.FAILURE)
    client = TestClient(create_app(db, SiteConfig(token=TOKEN, rerun=False)), raise_server_exceptions=False,
                        base_url="http://127.0.0.1")
    yield db, client, ids
    client.close()
    db.close()


def ids_of(client, query: str = "") -> list[int]:
    r = client.get("/api/experiments" + query)
    assert r.status_code == 200, r.text
    return [e["id"] for e in r.json()["items"]]


# --------------------------------------------------------------------------- listing

def test_the_list_is_newest_first_paginated_with_its_total(site):
    _, client, ids = site
    assert ids_of(client) == ids[::-1]
    r = client.get("/api/experiments?per_page=1&page=2").json()
    assert (r["total"], r["page"], [e["id"] for e in r["items"]]) == (3, 2, [ids[1]])
    assert ids_of(client, "?sort=id&order=asc") == ids


def test_every_filter(site):
    db, client, ids = site
    a, b, c = ids
    assert ids_of(client, "?outcome=success&sort=id&order=asc") == [a, b]
    assert ids_of(client, "?outcome=failure") == [c]
    assert ids_of(client, "?object=box") == [c] and ids_of(client, "?object=mug&order=asc&sort=id") == [a, b]
    assert ids_of(client, "?policy=still") == [c]
    assert ids_of(client, "?source=sim&sort=id&order=asc") == ids and ids_of(client, "?source=real") == []
    assert ids_of(client, "?env=GadTest/TickArm-v0&sort=id&order=asc") == ids
    assert ids_of(client, "?type=sim&sort=id&order=asc") == ids and ids_of(client, "?type=grasp") == []
    today = datetime.now(timezone.utc).date()
    assert ids_of(client, f"?since={today}&until={today}&sort=id&order=asc") == ids     # a date: the whole day
    assert ids_of(client, f"?until={today - timedelta(days=1)}") == []
    assert ids_of(client, "?q=SLIPPED") == [c]                                          # text: case-insensitive
    assert ids_of(client, "?min_epsilon=0.0&sort=id&order=asc") == ids                   # every episode touched
    assert ids_of(client, "?min_epsilon=1") == []
    assert ids_of(client, "?excluded=yes") == [] and len(ids_of(client, "?excluded=no")) == 3
    # empty fields, as an HTML form sends them, filter nothing
    assert len(ids_of(client, "?object=&policy=&since=&min_epsilon=&excluded=")) == 3


@pytest.mark.parametrize("query, field", [
    ("outcome=won", "outcome"), ("source=lab", "source"), ("since=yesterday", "since"), ("until=2026-13-01", "until"),
    ("sort=colour", "sort"), ("order=up", "order"), ("page=0", "page"), ("page=x", "page"),
    ("per_page=1000", "per_page"), ("min_epsilon=2", "min_epsilon"), ("min_epsilon=abc", "min_epsilon"),
    ("excluded=maybe", "excluded"), ("q=" + "x" * 201, "text"), ("page=99999999999999999999", "page"),
    ("until=9999-12-31", "until"), ("q=a%00b", "NUL"), ("object=%00", "NUL"),
])
def test_a_bad_filter_is_a_400_naming_the_field(site, query, field):
    _, client, _ = site
    for path in ("/api/experiments", "/api/stats", "/experiments"):
        r = client.get(f"{path}?{query}")
        assert r.status_code == 400, (path, query, r.status_code, r.text[:200])
        text = r.json()["detail"] if path.startswith("/api") else r.text
        assert field in text


def test_bad_and_unknown_ids(site):
    _, client, _ = site
    for path in ("/api/experiments/abc", "/api/experiments/1.5", "/experiments/abc", "/api/experiments/abc/series"):
        r = client.get(path)
        assert r.status_code == 400 and "eid" in r.text, (path, r.text)
    for path in ("/api/experiments/999", "/experiments/999", "/api/experiments/999/series",
                 "/experiments/999/plots/joints.svg", "/experiments/999/episode.csv"):
        r = client.get(path)
        assert r.status_code == 404 and "999" in r.text, path
    assert client.get("/api/compare?ids=1").status_code == 400
    assert client.get("/api/compare?ids=1,x").status_code == 400
    for path in ("/api/experiments/99999999999999999999", "/api/experiments/0", "/compare?ids=99999999999999999999,1"):
        assert client.get(path).status_code == 400, path             # out of range: refused, never a 500
    assert client.delete("/api/experiments/99999999999999999999", headers=AUTH).status_code == 400


def test_only_loopback_names_reach_a_loopback_site(site):
    """A page elsewhere can point a name of its own at 127.0.0.1 (DNS rebinding); the site answers
    loopback names only, and the .rrd is readable cross-origin only by the embedded viewer's page."""
    _, client, (a, _, _) = site
    assert client.get("/api/experiments", headers={"Host": "evil.example"}).status_code == 400
    assert client.get("/api/experiments", headers={"Host": "localhost:8765"}).status_code == 200
    r = client.get(f"/experiments/{a}/episode.csv", headers={"Origin": "http://evil.example"})
    assert "access-control-allow-origin" not in r.headers


# --------------------------------------------------------------------------- one experiment

def test_an_experiment_has_its_metadata_and_outcome(site):
    _, client, (a, _, c) = site
    d = client.get(f"/api/experiments/{a}").json()
    assert (d["id"], d["outcome"], d["robot"], d["dof"], d["object"], d["policy"]) == (a, "success", "wam4", 4,
                                                                                       "mug", "goal")
    assert d["control_rate_hz"] == 1000.0 and d["n_ticks"] > 0 and d["duration_s"] > 0 and d["notes"] == []
    assert client.get(f"/api/experiments/{c}").json()["outcome"] == "failure"
    page = client.get(f"/experiments/{a}")
    assert page.status_code == 200 and "Experiment" in page.text and "plots/joints.svg" in page.text


def test_the_plot_data_is_decimated_to_the_width(site):
    db, client, (a, _, _) = site
    r = client.get(f"/api/experiments/{a}/series?signals=joints,hand,reward,tool,object&width=20")
    assert r.status_code == 200
    series = r.json()["series"]
    names = {s["name"] for s in series}
    assert {"q1", "q4", "qdes1", "qdes4", "F1", "spread", "reward", "tool x", "tool desired z", "object z"} <= names
    assert all(len(s["t"]) == len(s["y"]) <= 2 * 20 for s in series)
    q1 = next(s for s in series if s["name"] == "q1")
    ticks = db.ticks(a)
    assert max(q1["y"]) == pytest.approx(float(ticks.q[:, 0].max()), abs=1e-6)    # the extremes survive
    assert min(q1["y"]) == pytest.approx(float(ticks.q[:, 0].min()), abs=1e-6)
    assert client.get(f"/api/experiments/{a}/series?signals=colour").status_code == 400
    assert client.get(f"/api/experiments/{a}/series?width=5").status_code == 400
    svg = client.get(f"/experiments/{a}/plots/joints.svg")
    assert svg.status_code == 200 and svg.headers["content-type"].startswith("image/svg+xml")
    assert svg.text.count('class="series"') >= 8          # q and qdes of four joints


def test_min_max_decimation_keeps_every_spike_and_at_most_two_points_a_column():
    t = np.arange(10_000) / 500.0
    y = np.sin(t)
    y[1234] = 5.0                                         # one spike between two pixel columns' samples
    y[7777] = -4.0
    tt, yy = minmax_decimate(t, y, 100)
    assert len(tt) <= 200 and np.all(np.diff(tt) > 0)
    assert yy.max() == 5.0 and yy.min() == -4.0 and tt[np.argmax(yy)] == t[1234]
    short_t, short_y = minmax_decimate(t[:150], y[:150], 100)     # fewer samples than 2 x width: all of them
    assert len(short_t) == 150


def test_the_ticks_download_as_csv(site):
    db, client, (a, _, _) = site
    r = client.get(f"/experiments/{a}/episode.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    lines = r.text.strip().splitlines()
    assert lines[0].startswith("t,block,mode,q1,q2,q3,q4,qd1") and len(lines) == 1 + db.experiment(a).n_ticks


# --------------------------------------------------------------------------- writing needs the token

WRITES = [("post", "/api/experiments/{}/notes", {"text": "gripper slipped"}),
          ("put", "/api/experiments/{}/labels", {"labels": ["slipped"]}),
          ("put", "/api/experiments/{}/excluded", {"excluded": True}),
          ("delete", "/api/experiments/{}", None),
          ("post", "/api/experiments/{}/restore", None)]


@pytest.mark.parametrize("method, path, body", WRITES)
def test_every_write_is_refused_without_the_token_and_changes_nothing(site, method, path, body):
    db, client, (a, _, _) = site
    before = client.get(f"/api/experiments/{a}").json()
    kw = {} if body is None else {"json": body}
    r = client.request(method, path.format(a), **kw)
    assert r.status_code == 401 and "token" in r.json()["detail"]
    r = client.request(method, path.format(a), headers={"Authorization": "Bearer wrong"}, **kw)
    assert r.status_code == 403 and "wrong token" in r.json()["detail"]
    assert client.get(f"/api/experiments/{a}").json() == before
    assert client.request(method, path.format(999), headers=AUTH, **kw).status_code == 404


def test_notes_labels_and_exclusion_with_the_token(site):
    _, client, (a, b, c) = site
    r = client.post(f"/api/experiments/{a}/notes", json={"text": "  the cup tipped over  "}, headers=AUTH)
    assert r.status_code == 201 and r.json()["text"] == "the cup tipped over"
    assert [n["text"] for n in client.get(f"/api/experiments/{a}").json()["notes"]] == ["the cup tipped over"]
    assert ids_of(client, "?q=tipped") == [a]                                # the notes are searched
    assert client.post(f"/api/experiments/{a}/notes", json={"text": ""}, headers=AUTH).status_code == 400
    r = client.put(f"/api/experiments/{b}/labels", json={"labels": ["review", "slipped", "review"]}, headers=AUTH)
    assert r.json()["labels"] == ["review", "slipped"]
    assert ids_of(client, "?label=slipped") == [b] and ids_of(client, "?label=slip") == []
    client.put(f"/api/experiments/{b}/labels", json={"labels": ["Review", "slipped"]}, headers=AUTH)
    assert ids_of(client, "?label=REVIEW") == [b]                 # labels are words of either case, stored lower
    r = client.put(f"/api/experiments/{b}/labels", json={"labels": ["no spaces allowed"]}, headers=AUTH)
    assert r.status_code == 400 and "label" in r.json()["detail"]
    assert client.put(f"/api/experiments/{c}/excluded", json={"excluded": True}, headers=AUTH).status_code == 200
    assert ids_of(client, "?excluded=yes") == [c]
    st = client.get("/api/stats").json()
    assert st["excluded"] == 1 and st["success_rate"]["object"] == [
        {"key": "mug", "n": 2, "successes": 2, "rate": 1.0, "ci95": list(wilson_interval(2, 2))}]


def test_the_trash_hides_keeps_restores_and_purges_after_the_grace_period(site):
    db, client, (a, b, c) = site
    r = client.delete(f"/api/experiments/{c}", headers=AUTH)
    assert r.status_code == 200 and r.json()["trashed"]
    assert c not in ids_of(client) and [e["id"] for e in client.get("/api/trash").json()] == [c]
    assert client.get(f"/api/experiments/{c}").json()["deleted_at"] is not None    # still there, whole
    assert client.post(f"/api/experiments/{c}/restore", headers=AUTH).json()["restored"]
    assert c in ids_of(client) and client.get("/api/trash").json() == []
    client.delete(f"/api/experiments/{c}", headers=AUTH)
    assert db.purge_trash(timedelta(days=30)) == 0                               # within the grace period: kept
    n_ticks = db.experiment(c).n_ticks
    assert n_ticks > 0 and db.purge_trash(timedelta(0)) == 1                      # after it: deleted for good
    with pytest.raises(wam_gad.ExperimentNotFoundError):
        db.experiment(c)
    assert sorted(ids_of(client)) == [a, b]


def test_the_pages_forms_need_the_token_too(site):
    _, client, (a, _, _) = site
    r = client.post(f"/experiments/{a}/notes", data={"text": "from the page"}, follow_redirects=False)
    assert r.status_code == 401 and "token" in r.text
    r = client.post(f"/experiments/{a}/notes", data={"text": "from the page", "token": "nope"})
    assert r.status_code == 403
    assert client.get(f"/api/experiments/{a}/notes").json() == []
    r = client.post(f"/experiments/{a}/notes", data={"text": "from the page", "token": TOKEN}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == f"/experiments/{a}"
    assert "from the page" in client.get(f"/experiments/{a}").text
    r = client.post(f"/experiments/{a}/delete", data={"token": TOKEN}, follow_redirects=False)
    assert r.status_code == 303 and str(a) in client.get("/trash").text


def test_beyond_loopback_reading_needs_the_token(url):
    with wam_gad.Database(url) as db:
        record_episodes(db, 1)
        with TestClient(create_app(db, SiteConfig(token=TOKEN, bind="0.0.0.0", rerun=False))) as client:
            assert client.get("/api/experiments").status_code == 401
            assert client.get("/experiments").status_code == 401
            assert client.get("/api/health").status_code == 200
            assert client.get("/api/experiments", headers=AUTH).json()["total"] == 1
            assert client.get("/experiments?token=" + TOKEN).status_code == 200     # sets the cookie ...
            assert client.get("/api/experiments").status_code == 200               # ... which then suffices


# --------------------------------------------------------------------------- statistics and compare

def test_wilson_intervals_as_derived_by_hand():
    """p = k/n, z = 1.96: centre (p + z²/2n)/(1 + z²/n), half-width
    z sqrt(p(1-p)/n + z²/4n²)/(1 + z²/n). For 0 of 10: centre = 0.19208/1.38415
    = 0.13877 = half-width, so (0, 0.27753); 10 of 10 mirrors it; 5 of 10 is
    0.5 ± 0.30742/1.38415 = (0.23659, 0.76341)."""
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.27753), abs=1e-5)
    assert wilson_interval(10, 10) == pytest.approx((0.72247, 1.0), abs=1e-5)
    assert wilson_interval(5, 10) == pytest.approx((0.23659, 0.76341), abs=1e-5)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_statistics_by_object_policy_environment_and_day(site):
    _, client, _ = site
    st = client.get("/api/stats").json()
    assert st["experiments"] == 3 and st["outcomes"] == {"success": 2, "failure": 1, "aborted": 0, "incomplete": 0}
    by_policy = {r["key"]: (r["n"], r["successes"]) for r in st["success_rate"]["policy"]}
    assert by_policy == {"goal": (2, 2), "still": (1, 0)}
    (day,) = st["success_rate_by_day"]
    assert (day["n"], day["successes"]) == (3, 2) and day["ci95"] == pytest.approx(list(wilson_interval(2, 3)))
    assert sum(st["episode_length"]["counts"]) == 3
    edges = st["episode_length"]["bin_edges"]
    assert all(e == int(e) for e in edges) and len(set(np.diff(edges))) == 1     # whole steps, equal bins
    first = client.get("/api/experiments?sort=id&order=asc").json()["items"][0]["created_at"]
    since = client.get("/api/stats", params={"since": first}).json()
    assert since["experiments"] == client.get("/api/experiments", params={"since": first}).json()["total"] == 3
    assert client.get("/api/stats?object=box").json()["outcomes"]["failure"] == 1
    page = client.get("/stats")
    assert page.status_code == 200 and page.text.count('class="bar"') >= 5 and "Wilson" in page.text


def test_compare_overlays_experiments_with_their_distance(site):
    _, client, (a, b, _) = site
    r = client.get(f"/api/compare?ids={a},{a},{b}&signal=joints&width=50").json()
    assert r["distance_to_first"][str(a)]["rms"] == 0.0                            # the same trajectory
    assert r["distance_to_first"][str(b)]["rms"] > 0.0
    assert set(r["series"]) == {str(a), str(b)}
    page = client.get(f"/compare?ids={a},{b}")
    assert page.status_code == 200 and "joint RMS" in page.text
    assert client.get(f"/compare/plot.svg?ids={a},{b}").text.count('class="series"') >= 8


def test_the_api_is_described_by_its_openapi_schema(site):
    _, client, _ = site
    paths = client.get("/openapi.json").json()["paths"]
    assert {"/api/experiments", "/api/experiments/{eid}", "/api/experiments/{eid}/series", "/api/stats",
            "/api/compare", "/api/experiments/{eid}/notes", "/api/trash"} <= set(paths)
    params = {p["name"] for p in paths["/api/experiments"]["get"]["parameters"]}
    assert {"outcome", "object", "since", "q", "sort", "page"} <= params


# --------------------------------------------------------------------------- live

def test_an_experiment_being_recorded_is_listed_at_once_and_grows(site):
    db, client, _ = site
    rec = db.recorder()
    eid = rec.begin(ExperimentInfo(experiment_type="grasp", description="live", robot="wam4", dof=4,
                                   created_at=datetime.now(timezone.utc)))

    def batch(i0: int, n: int) -> ControllerTicks:
        t = (i0 + np.arange(n)) / 500.0
        q = np.column_stack([np.sin(t)] * 4)
        return ControllerTicks(t=t, block=i0 + np.arange(n), mode=np.zeros(n, dtype=int), q=q, qd=q, qdes=q,
                               qddes=q, tau=q, wdes=np.full((n, 4), np.nan), wddes=np.full((n, 4), np.nan))

    rec.write(batch(0, 100))
    rec.flush()
    first = client.get(f"/api/experiments?q=live").json()["items"]
    assert [e["id"] for e in first] == [eid] and first[0]["outcome"] == "incomplete" and first[0]["n_ticks"] == 100
    page = client.get(f"/experiments/{eid}")
    assert "setInterval" in page.text                                     # the page polls while it records
    rec.write(batch(100, 150))
    rec.flush()
    assert client.get(f"/api/experiments/{eid}").json()["n_ticks"] == 250
    assert len(client.get(f"/api/experiments/{eid}/series?width=1000").json()["series"][0]["t"]) == 250
    rec.end(Outcome.SUCCESS)
    done = client.get(f"/experiments/{eid}")
    assert "setInterval" not in done.text and math.isfinite(client.get(f"/api/experiments/{eid}").json()["duration_s"])
