"""Bad input (issue 5, item 7): unknown experiment ids, corrupt files, a
newer schema (test_db_schema.py), a full disk, unreachable servers — each a
clear error, and nothing recorded before is damaged."""

from __future__ import annotations

import os
import socket
import subprocess

import numpy as np
import pytest

import wam_gad
from gad_support import assert_episodes_equal, record_episodes, url  # noqa: F401  (fixture)
from wam_env.cli import main as run_wam
from wam_gad import ControllerTicks, ExperimentInfo, Outcome
from wam_gad.replay import commands


def test_unknown_experiment_ids_are_named_in_the_error(url, capsys):
    with wam_gad.Database(url) as db:
        (eid,) = record_episodes(db, 1)
        for bad in (9999, "9999", "0123456789abcdef0123456789abcdef"):
            with pytest.raises(wam_gad.ExperimentNotFoundError, match=f"no experiment with id '?{bad}'?"):
                db.experiment(bad)
        with pytest.raises(wam_gad.ExperimentNotFoundError):
            db.load_episode(-3)
        with pytest.raises(wam_gad.ExperimentNotFoundError, match="9999"):
            db.delete([eid, 9999])  # all or nothing
        assert db.experiment(eid).n_ticks == 400
        with pytest.raises(wam_gad.ExperimentNotFoundError):
            commands(9999, db)
        assert db.experiment(db.experiment(eid).uuid).id == eid  # a uuid works where an id does
    assert run_wam(["db", "--db", url, "show", "9999"]) == 1
    err = capsys.readouterr().err
    assert "wam db show: error: no experiment with id '9999'" in err


def test_a_file_that_is_not_a_database(tmp_path):
    path = tmp_path / "gad.sqlite"
    path.write_bytes(np.random.default_rng(0).bytes(16384))
    with pytest.raises(wam_gad.CorruptDatabaseError, match="corrupt database file .*not a database"):
        wam_gad.Database(path)
    assert path.stat().st_size == 16384  # left as found


def test_damaged_pages_are_reported_as_corruption(tmp_path):
    path = tmp_path / "gad.sqlite"
    with wam_gad.Database(path) as db:
        (eid,) = record_episodes(db, 1, make_kwargs={"n_joints": 7})
    assert not (tmp_path / "gad.sqlite-wal").exists() or (tmp_path / "gad.sqlite-wal").stat().st_size == 0
    data = bytearray(path.read_bytes())
    page = 4096
    n_pages = len(data) // page
    rng = np.random.default_rng(1)
    for p in range(n_pages // 3, 2 * n_pages // 3):  # the middle third: table and index pages
        data[p * page:(p + 1) * page] = rng.bytes(page)
    path.write_bytes(bytes(data))
    with pytest.raises(wam_gad.CorruptDatabaseError, match="malformed"):
        with wam_gad.Database(path) as db:
            db.load_episode(eid)


@pytest.fixture(params=["tmpfs", "max_page_count"])
def small_storage(request, tmp_path):
    """(mechanism, path, pragmas) of a database that fills up after ~1 MiB.

    "tmpfs": a real 1 MiB tmpfs, when this process may mount one (root with
    CAP_SYS_ADMIN, as on the project's CI machine): the writes fail with
    ENOSPC and SQLite reports SQLITE_FULL. "max_page_count": SQLite's page
    cap of 256 pages raises the very same SQLITE_FULL on the same write path;
    it is also the fallback where mounting is not permitted, so the test
    runs (never skips) everywhere and says which mechanism it used."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    mounted = False
    if request.param == "tmpfs" and os.geteuid() == 0:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True,
                           timeout=30)
        mounted = r.returncode == 0
    try:
        yield ("tmpfs", mnt / "gad.sqlite", {}) if mounted else \
            ("max_page_count", mnt / "gad.sqlite", {"max_page_count": 256})
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=30)


def _ticks(k: int, block0: int) -> ControllerTicks:
    rng = np.random.default_rng(block0)
    z = rng.normal(size=(k, 7))
    return ControllerTicks(t=(block0 + np.arange(k)) / 500, block=block0 + np.arange(k), mode=np.zeros(k), q=z,
                           qd=z, qdes=z, qddes=z, wdes=np.full((k, 4), np.nan), wddes=np.full((k, 4), np.nan), tau=z)


def test_a_full_disk_is_a_clear_error_and_corrupts_nothing(small_storage, record_property):
    mechanism, path, pragmas = small_storage
    record_property("full_disk_mechanism", mechanism)
    db = wam_gad.Database(path, sqlite_pragmas=pragmas)
    (first,) = record_episodes(db, 1, make_kwargs={"n_joints": 7})
    before = db.load_episode(first)

    rec = db.recorder(background=False)
    eid = rec.begin(ExperimentInfo(robot="wam7", dof=7, description="fills the disk"))
    committed = 0
    with pytest.raises(wam_gad.StorageFullError, match="storage full, transaction rolled back") as err:
        for i in range(400):  # bounded: 400 x 500 ticks is ~80 MB, far past 1 MiB
            rec.write(_ticks(500, 1 + 500 * i))
            committed = rec.flush().n_ticks
    assert "database" in str(err.value)  # names the database
    with pytest.raises(wam_gad.StorageFullError):  # still full: the end cannot be written either
        rec.end(Outcome.SUCCESS)

    # everything committed before is intact and consistent
    assert_episodes_equal(before, db.load_episode(first), same_ids=True)
    part = db.experiment(eid)
    assert (part.outcome, part.n_ticks) == (Outcome.INCOMPLETE, committed)
    assert committed > 0
    stored = db.ticks(eid)
    assert len(stored) == committed and np.array_equal(stored.block, np.arange(1, committed + 1))
    _, rows = db.sql("PRAGMA integrity_check")
    assert rows == [("ok",)]
    db.close()


def test_an_unreachable_server_and_unusable_urls(tmp_path):
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(wam_gad.DatabaseUnavailableError, match=f"cannot reach the database .*127.0.0.1:{port}"):
        wam_gad.Database(f"postgresql://postgres@127.0.0.1:{port}/gad")
    with pytest.raises(wam_gad.DatabaseError, match="nosuchdriver"):
        wam_gad.Database("nosuchdriver://x/y")
    with pytest.raises(wam_gad.DatabaseUnavailableError, match="directory"):
        wam_gad.Database(tmp_path)
    with pytest.raises(wam_gad.NotAGraspDatabaseError, match="no database file"):
        wam_gad.Database(tmp_path / "absent.sqlite", create=False)
    assert not (tmp_path / "absent.sqlite").exists()


def test_read_only_queries_cannot_write(url):
    with wam_gad.Database(url) as db:
        record_episodes(db, 1)
        with pytest.raises(wam_gad.DatabaseError, match="(?i)read.?only"):
            db.sql("DELETE FROM experiment")
        assert len(db.experiments()) == 1
        cols, rows = db.sql("SELECT COUNT(*) AS n FROM experiment")  # and the connection still writes after
        assert rows == [(1,)]
        record_episodes(db, 1)
        assert len(db.experiments()) == 2
