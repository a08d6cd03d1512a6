"""`wam db ...` (issue 5, item 4): list/filter, show, query, export, import,
delete, resim, through the project's one `wam` entry point."""

from __future__ import annotations

import json
from datetime import datetime, timedelta, timezone

import pytest
import sqlalchemy as sa

import wam_gad
from gad_support import record_episodes
from wam_env.cli import main as wam
from wam_gad import schema as S


def run(capsys, *args: str) -> tuple[int, str, str]:
    rc = wam(["db", *args])
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.fixture
def lab(url):
    """Five experiments: 3 sim (2 policies), 1 real, 1 on another object; one succeeds
    (tolerance 100: at once), the others cannot (tolerance 0; a random goal can
    otherwise be reached by chance within an episode)."""
    never = {"goal_tolerance": 0.0}
    with wam_gad.Database(url) as db:
        record_episodes(db, 2, experiment_type="grasp", policy="p1", make_kwargs=never)
        record_episodes(db, 1, experiment_type="grasp", policy="p2", make_kwargs={"goal_tolerance": 100.0})
        record_episodes(db, 1, experiment_type="calibration", source="real", policy="p1", make_kwargs=never)
        record_episodes(db, 1, experiment_type="grasp", object="cup", make_kwargs=never)
        with db.writing() as conn:  # back-date experiment 1 for the date filters
            conn.execute(S.experiment.update().where(S.experiment.c.id == 1)
                         .values(created_at=datetime(2025, 1, 2, tzinfo=timezone.utc)))
    return url


def ids_of(out: str) -> list[int]:
    return [r["id"] for r in json.loads(out)]


def test_list_filters(lab, capsys):
    assert ids_of(run(capsys, "--db", lab, "list", "--json")[1]) == [1, 2, 3, 4, 5]
    assert ids_of(run(capsys, "--db", lab, "list", "--json", "--policy", "p1")[1]) == [1, 2, 4]
    assert ids_of(run(capsys, "--db", lab, "list", "--json", "--source", "real")[1]) == [4]
    assert ids_of(run(capsys, "--db", lab, "list", "--json", "--type", "grasp", "--object", "mug")[1]) == [1, 2, 3]
    assert ids_of(run(capsys, "--db", lab, "list", "--json", "--outcome", "success")[1]) == [3]
    assert ids_of(run(capsys, "--db", lab, "list", "--json", "--until", "2025-06-01")[1]) == [1]
    today = (datetime.now(timezone.utc) - timedelta(days=1)).date().isoformat()
    assert ids_of(run(capsys, "--db", lab, "list", "--json", "--since", today, "--newest", "--limit", "2")[1]) == [5, 4]
    rc, out, _ = run(capsys, "--db", lab, "list", "--object", "cup")
    assert rc == 0 and out.splitlines()[0].split()[:3] == ["id", "created_at", "type"] and " cup " in out
    assert run(capsys, "--db", lab, "list", "--object", "nothing")[1].strip() == "no matching experiments"
    with pytest.raises(SystemExit) as e:
        run(capsys, "--db", lab, "list", "--since", "yesterday")
    assert e.value.code == 2 and "not an ISO date/time: 'yesterday'" in capsys.readouterr().err


def test_show_query_and_delete(lab, capsys):
    rc, out, _ = run(capsys, "--db", lab, "show", "3", "--json")
    d = json.loads(out)
    assert rc == 0 and (d["id"], d["outcome"], d["policy"], d["dof"], d["n_ticks"]) == (3, "success", "p2", 4, 10)
    assert d["gains"]["kp"] == [400.0] * 4 and d["ticks"]["t_first"] == pytest.approx(0.001)
    rc, out, _ = run(capsys, "--db", lab, "query", "grasps", "--object", "mug", "--format", "json")
    assert [r["id"] for r in json.loads(out)] == [3]
    rc, out, _ = run(capsys, "--db", lab, "query", "finger-vs-arm", "--policy", "p2", "--format", "csv")
    lines = out.strip().splitlines()
    assert lines[0].startswith("experiment_id,t,finger_v1") and len(lines) == 1 + 1  # one hand sample (1 step)
    rc, out, _ = run(capsys, "--db", lab, "query", "sql", "--sql", "SELECT COUNT(*) AS n FROM controller_tick",
                     "--format", "json")
    assert json.loads(out) == [{"n": 4 * 400 + 10}]
    rc, out, _ = run(capsys, "--db", lab, "delete", "2")
    assert rc == 1 and "pass --yes" in out
    rc, out, _ = run(capsys, "--db", lab, "delete", "2", "4", "--yes")
    assert rc == 0 and "deleted 2" in out
    with wam_gad.Database(lab) as db:
        assert [r.id for r in db.experiments()] == [1, 3, 5]
        with db.reading() as conn:  # the samples went with them
            n = conn.execute(sa.select(sa.func.count()).select_from(S.controller_tick)
                             .where(S.controller_tick.c.experiment_id.in_([2, 4]))).scalar()
        assert n == 0


def test_export_import_and_resim(lab, tmp_path, capsys):
    rc, out, err = run(capsys, "--db", lab, "export", "--policy", "p1", "--type", "grasp", "--out",
                       str(tmp_path / "ds"))
    assert rc == 0 and "exported 2 episodes, 800 frames (one per controller tick) at 1000 Hz" in out
    assert "export (controller level)" in err                   # the progress bar
    rc, _, err = run(capsys, "--db", lab, "export", "--out", str(tmp_path / "x"))
    assert rc == 2 and "give experiment ids, filters or --all" in err
    other = str(tmp_path / "other.sqlite")
    rc, out, err = run(capsys, "--db", other, "import", str(tmp_path / "ds"), "--quiet")
    assert rc == 0 and "imported 2 episodes" in out and err == ""   # the ids are the result; no bar
    rc, out, _ = run(capsys, "--db", other, "import", str(tmp_path / "ds"), "--quiet")
    assert rc == 1  # the uuids are there already
    rc, out, _ = run(capsys, "--db", other, "resim", "1", "--json")
    d = json.loads(out)
    assert rc == 0 and d["steps_run"] == 40 and d["distance"]["max"] == 0.0
    rc, out, _ = run(capsys, "--db", other, "info")
    assert f"schema version: {S.LATEST_VERSION}" in out and "controller_tick: 800" in out


def test_every_subcommand_has_help(capsys):
    for cmd in ("list", "show", "export", "import", "delete", "query", "replay", "resim", "info", "migrate"):
        with pytest.raises(SystemExit) as e:
            wam(["db", cmd, "--help"])
        assert e.value.code == 0
        assert "usage: wam db" in capsys.readouterr().out


def test_reading_commands_do_not_create_a_database(tmp_path, capsys):
    rc, _, err = run(capsys, "--db", str(tmp_path / "typo.sqlite"), "list")
    assert rc == 1 and "no database file" in err and not (tmp_path / "typo.sqlite").exists()


# --------------------------------------------------------------------------- one grammar (issue 19, item 4)

def test_db_is_accepted_before_and_after_the_subcommand(lab, capsys):
    url = lab
    before = run(capsys, "--db", url, "list", "--source", "real")
    after = run(capsys, "list", "--source", "real", "--db", url)
    assert before[0] == after[0] == 0 and before[1] == after[1] and "real" in after[1]


def test_db_init_creates_an_empty_sqlite_database_and_leaves_an_existing_one(tmp_path, capsys):
    path = tmp_path / "new" / "gad.sqlite"
    rc, out, _ = run(capsys, "init", str(path))
    assert rc == 0 and out.startswith("created an empty grasp database at sqlite:///") and path.is_file()
    rc, out, _ = run(capsys, "init", str(path))
    assert rc == 0 and f"is already a grasp database (schema version {S.LATEST_VERSION}, 0 experiments); nothing changed" in out
    assert run(capsys, "--db", str(path), "list")[1] == "no matching experiments\n"


def test_db_init_makes_a_postgresql_database_and_no_password_is_printed(capsys, tmp_path):
    from gad_support import postgres
    import uuid

    server = postgres()
    name = "gad_init_" + uuid.uuid4().hex[:8]
    url = f"postgresql://postgres:s3cret@127.0.0.1:{server.port}/{name}"     # the server trusts loopback
    rc, out, err = run(capsys, "--db", url, "migrate")
    assert rc == 1 and f"database \"{name}\" does not exist" in err and "s3cret" not in err
    rc, out, err = run(capsys, "init", url)
    assert rc == 0 and f"created an empty grasp database at postgresql+psycopg://postgres:***@127.0.0.1:{server.port}/{name}" \
        in out and "s3cret" not in out + err
    empty = server.create_database(name + "_empty")                           # a database without the schema
    rc, _, err = run(capsys, "--db", empty, "migrate")
    assert rc == 1 and "an empty database, not yet a grasp database (create one with `wam db init URL`)" in err
    assert run(capsys, "init", empty)[0] == 0 and run(capsys, "--db", empty, "migrate")[0] == 0
    # and the demo records into it, printing the URL without the password
    assert wam(["demo", "--db", url, "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "s3cret" not in out and "postgres:***@" in out
