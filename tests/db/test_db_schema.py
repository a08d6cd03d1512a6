"""Schema, storage location and migrations of the grasp database (issue 5,
items 1-2), on SQLite and on a real PostgreSQL server."""

from __future__ import annotations

import numpy as np
import pytest
import sqlalchemy as sa

import wam_gad
from gad_support import new_url, record_episodes
from wam_gad import schema as S
from wam_gad.db import resolve_url
from wam_gad.migrations import VERSION_TABLE, current_version

THESIS_TABLES = {"experiment", "calibration", "controller_tick", "tracking_frame", "trackable",
                 "trackable_sample", "hand_sample", "env_step", VERSION_TABLE}


def _schema(engine: sa.Engine) -> dict:
    """Tables -> (columns with nullability and type class, indexes, foreign keys)."""
    insp = sa.inspect(engine)
    out = {}
    for t in insp.get_table_names():
        cols = {c["name"]: (type(c["type"]).__name__, c["nullable"]) for c in insp.get_columns(t)}
        idx = {i["name"]: tuple(i["column_names"]) for i in insp.get_indexes(t)}
        if engine.dialect.name == "sqlite":
            # SQLAlchemy's reflection misses ON DELETE on a column-level
            # REFERENCES (what ALTER TABLE ADD COLUMN writes); SQLite's pragma does not
            with engine.connect() as conn:
                fks = {((r[3],), r[2], None if r[6] == "NO ACTION" else r[6])
                       for r in conn.exec_driver_sql(f"PRAGMA foreign_key_list({t})")}
        else:
            fks = {(tuple(f["constrained_columns"]), f["referred_table"], (f.get("options") or {}).get("ondelete"))
                   for f in insp.get_foreign_keys(t)}
        out[t] = (cols, idx, fks)
    return out


def test_new_database_has_every_thesis_table_at_the_latest_version(url):
    with wam_gad.Database(url) as db:
        assert db.version == S.LATEST_VERSION
        assert THESIS_TABLES <= set(sa.inspect(db.engine).get_table_names())
        cols = {c["name"] for c in sa.inspect(db.engine).get_columns("controller_tick")}
        # B.4.2: block number, the Cartesian set point (the 4-DOF arm's 4 values, the 7-DOF arm's 6) and
        # the 7 x 5 joint-space values, per tick
        assert {"t", "block", "mode", "q7", "qd7", "qdes7", "qddes7", "tau7", "wdes6", "wddes6"} <= cols
        exp = {c["name"] for c in sa.inspect(db.engine).get_columns("experiment")}
        # §3.4.2 meta data + the list
        assert {"created_at", "experiment_type", "description", "source", "robot", "robot_config", "controller",
                "gains", "env_id", "env_kwargs", "seed", "outcome", "calibration_id", "policy", "object"} <= exp
        cal = {c["name"] for c in sa.inspect(db.engine).get_columns("calibration")}
        assert {"t_cam_base", "err_mean", "err_max", "residual"} <= cal  # B.3 tformData


def test_reopening_keeps_the_version_and_adds_no_stamp(url):
    wam_gad.Database(url).close()
    with wam_gad.Database(url) as db, db.reading() as conn:
        assert current_version(conn) == S.LATEST_VERSION
        assert conn.execute(sa.text(f"SELECT COUNT(*) FROM {VERSION_TABLE}")).scalar() == 1


def test_migration_from_version_1_preserves_data_and_equals_a_new_database(url, tmp_path):
    from wam_gad.migrations import _stamp

    engine = sa.create_engine(resolve_url(url))
    with engine.begin() as conn:
        S.build_metadata(1).create_all(conn)
        _stamp(conn, 1, "created at version 1 (test)")
        conn.execute(S.build_metadata(1).tables["experiment"].insert(), dict(
            uuid="a" * 32, created_at=wam_gad.records.utc_now(), experiment_type="grasp", description="old",
            source="real", robot_config={}, gains={"kp": [1, 2]}, env_kwargs={}, handedness="right", extra={}))
    engine.dispose()
    with wam_gad.Database(url) as db:
        assert db.version == S.LATEST_VERSION
        rec = db.experiments()[0]
        assert (rec.info.description, rec.info.gains, rec.info.replay_of) == ("old", {"kp": [1, 2]}, None)
        assert (rec.n_contacts, rec.grasp) == (0, None)          # version 4: no contacts were kept then
        upgraded = _schema(db.engine)
        with db.reading() as conn:
            versions = [r[0] for r in conn.execute(sa.text(f"SELECT version FROM {VERSION_TABLE} ORDER BY version"))]
        assert versions == list(range(1, S.LATEST_VERSION + 1))
    fresh_url = new_url("postgresql" if "://" in url else "sqlite", tmp_path)
    with wam_gad.Database(fresh_url) as fresh:
        assert upgraded == _schema(fresh.engine)


def test_migration_7_marks_the_contacts_before_it_exact(url):
    """Version 7 adds how well each contact is known; every contact kept
    before it is MuJoCo's (the real path recorded none), so exact: 0."""
    from wam_gad.migrations import _stamp

    engine = sa.create_engine(resolve_url(url))
    md = S.build_metadata(6)
    with engine.begin() as conn:
        md.create_all(conn)
        _stamp(conn, 6, "created at version 6 (test)")
        eid = conn.execute(md.tables["experiment"].insert().returning(md.tables["experiment"].c.id), dict(
            uuid="b" * 32, created_at=wam_gad.records.utc_now(), experiment_type="grasp", description="v6",
            source="sim", robot_config={}, gains={}, env_kwargs={}, handedness="right", extra={},
            n_contacts=1)).scalar_one()
        conn.execute(md.tables["grasp_contact"].insert(), dict(
            experiment_id=eid, i=0, t=0.5, link="f1_outer", px=0.5, py=0.0, pz=0.1, nx=1.0, ny=0.0, nz=0.0,
            fx=2.0, fy=0.0, fz=0.0, friction=0.9, torsion=0.01, cx=0.52, cy=0.0, cz=0.1, length=0.06))
    engine.dispose()
    with wam_gad.Database(url) as db:
        c = db.load_episode(eid).contacts
    assert c.link == ("f1_outer",) and c.force[0].tolist() == [2.0, 0.0, 0.0]
    assert (c.position_sd.tolist(), c.normal_sd.tolist(), c.force_sd.tolist()) == ([0.0], [0.0], [0.0])


def test_a_newer_schema_is_refused_before_anything_is_written(url):
    wam_gad.Database(url).close()
    engine = sa.create_engine(resolve_url(url))
    with engine.begin() as conn:
        conn.execute(sa.text(f"INSERT INTO {VERSION_TABLE} (version, applied_at, description) "
                             "VALUES (99, CURRENT_TIMESTAMP, 'from the future')"))
    with pytest.raises(wam_gad.SchemaVersionError, match=rf"version 99 is newer .*\(up to {S.LATEST_VERSION}\)") as e:
        wam_gad.Database(url)
    assert (e.value.found, e.value.supported) == (99, S.LATEST_VERSION)
    with engine.connect() as conn:
        assert conn.execute(sa.text(f"SELECT COUNT(*) FROM {VERSION_TABLE}")).scalar() == 2
    engine.dispose()


def test_an_older_schema_is_not_upgraded_behind_the_users_back_when_migrate_is_false(url):
    from wam_gad.migrations import _stamp

    engine = sa.create_engine(resolve_url(url))
    with engine.begin() as conn:
        S.build_metadata(1).create_all(conn)
        _stamp(conn, 1, "v1")
    engine.dispose()
    with pytest.raises(wam_gad.DatabaseError, match=f"older than {S.LATEST_VERSION}.*migrate"):
        wam_gad.Database(url, migrate=False)
    with wam_gad.Database(url, migrate=True) as db:
        assert db.version == S.LATEST_VERSION


def test_tables_with_our_names_but_no_stamp_are_not_touched(url):
    engine = sa.create_engine(resolve_url(url))
    with engine.begin() as conn:
        conn.execute(sa.text("CREATE TABLE experiment (id INTEGER PRIMARY KEY, other TEXT)"))
    with pytest.raises(wam_gad.NotAGraspDatabaseError, match="experiment"):
        wam_gad.Database(url)
    assert set(sa.inspect(engine).get_table_names()) == {"experiment"}
    engine.dispose()


def test_storage_location_default_env_var_and_explicit_url(monkeypatch, tmp_path):
    monkeypatch.delenv("WAM_GAD_URL", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    default = resolve_url(None)
    assert default == f"sqlite:///{tmp_path / 'xdg' / 'wam-testbed' / 'gad.sqlite'}"
    with wam_gad.Database() as db:  # the embedded default needs no server and creates its directory
        assert db.path == tmp_path / "xdg" / "wam-testbed" / "gad.sqlite" and db.path.exists()
    monkeypatch.setenv("WAM_GAD_URL", str(tmp_path / "lab.sqlite"))
    assert resolve_url(None) == f"sqlite:///{tmp_path / 'lab.sqlite'}"
    assert resolve_url("postgresql://me@host/gad") == "postgresql+psycopg://me@host/gad"
    assert resolve_url(tmp_path / "x.db") == f"sqlite:///{tmp_path / 'x.db'}"


def test_indexes_serve_the_researchers_queries_on_sqlite(tmp_path):
    """EXPLAIN QUERY PLAN shows SQLite using the indexes for the three
    queries the issue names (successful grasps of an object, finger
    velocities against arm pose, episodes by policy or date)."""
    with wam_gad.Database(tmp_path / "g.sqlite") as db:
        record_episodes(db, 1)
        with db.reading() as conn:
            def plan(sql: str) -> str:
                return " | ".join(r[-1] for r in conn.exec_driver_sql("EXPLAIN QUERY PLAN " + sql))

            assert "ix_experiment_object_outcome" in plan(
                "SELECT id FROM experiment WHERE object = 'mug' AND outcome = 'success'")
            assert "ix_experiment_policy_created" in plan(
                "SELECT id FROM experiment WHERE policy = 'p' AND created_at >= '2026-01-01'")
            assert "ix_experiment_created" in plan("SELECT id FROM experiment WHERE created_at >= '2026-01-01'")
            # the correlated subquery of Database.finger_velocity_vs_arm_pose
            assert "ix_controller_tick_time" in plan(
                "SELECT h.t, (SELECT c.i FROM controller_tick c WHERE c.experiment_id = h.experiment_id "
                "AND c.t <= h.t ORDER BY c.t DESC LIMIT 1) FROM hand_sample h")


def test_the_same_indexes_exist_on_postgresql(url):
    with wam_gad.Database(url) as db:
        names = {i["name"] for t in ("experiment", "controller_tick", "hand_sample")
                 for i in sa.inspect(db.engine).get_indexes(t)}
    assert {"ix_experiment_object_outcome", "ix_experiment_policy_created", "ix_experiment_created",
            "ix_controller_tick_time", "ix_hand_sample_time"} <= names


def test_per_tick_values_are_plain_sql_columns(url):
    """Every per-tick value is queryable in SQL (no BLOB to unpack); NaN
    (wdes outside Cartesian mode) reads back as NaN through the API."""
    with wam_gad.Database(url) as db:
        (eid,) = record_episodes(db, 1, make_kwargs={"cartesian": False})
        ep = db.load_episode(eid)
        cols, rows = db.sql("SELECT i, q2, qdes2, tau4 FROM controller_tick WHERE experiment_id = :e ORDER BY i",
                            {"e": eid})
        assert cols == ["i", "q2", "qdes2", "tau4"]
        got = np.array([r[1:] for r in rows], dtype=float)
        assert np.array_equal(got, np.column_stack([ep.ticks.q[:, 1], ep.ticks.qdes[:, 1], ep.ticks.tau[:, 3]]))
        assert np.isnan(ep.ticks.wdes).all()
        _, q5 = db.sql("SELECT COUNT(*) FROM controller_tick WHERE q5 IS NOT NULL")
        assert q5 == [(0,)]  # a 4-DOF arm leaves joints 5-7 empty
