"""Bad input (issue 5, item 7): unknown experiment ids, corrupt files, a
newer schema (test_db_schema.py), a full disk, unreachable servers — each a
clear error, and nothing recorded before is damaged. Issue 12, item 8: a
damaged file is refused for recording before anything is written, and a
database on read-only storage opens for reading."""

from __future__ import annotations

import os
import re
import socket
import sqlite3
import subprocess
from pathlib import Path

import numpy as np
import pytest

import wam_gad
import gymnasium as gym

import gad_testenv
from gad_support import assert_episodes_equal, record_episodes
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


PAGE = 4096


def _damage_pages(path: Path, pages: range | None = None, seed: int = 1) -> None:
    """Overwrite whole pages of a closed (checkpointed) SQLite file with
    random bytes; by default the middle third, where table and index pages
    are, past the schema's own pages (made first, with every table's root:
    damage there leaves nothing readable)."""
    assert not Path(f"{path}-wal").exists() or Path(f"{path}-wal").stat().st_size == 0
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        roots = int(con.execute("SELECT max(rootpage) FROM sqlite_master").fetchone()[0])
    finally:
        con.close()
    data = bytearray(path.read_bytes())
    n_pages = len(data) // PAGE
    rng = np.random.default_rng(seed)
    if pages is None:
        pages = range(max(n_pages // 3, roots), 2 * n_pages // 3)
        assert len(pages) > 0, f"{path}: {n_pages} pages, the schema's up to {roots}: nothing to damage"
    for p in pages:
        data[p * PAGE:(p + 1) * PAGE] = rng.bytes(PAGE)
    path.write_bytes(bytes(data))


def test_damaged_pages_are_reported_as_corruption(tmp_path):
    path = tmp_path / "gad.sqlite"
    with wam_gad.Database(path) as db:
        (eid,) = record_episodes(db, 1, make_kwargs={"n_joints": 7})
    _damage_pages(path)
    with pytest.raises(wam_gad.CorruptDatabaseError, match="malformed"):
        with wam_gad.Database(path) as db:
            db.load_episode(eid)
    with pytest.raises(wam_gad.CorruptDatabaseError, match="malformed"):  # reading meets the damage too
        with wam_gad.Database(path, read_only=True) as db:
            db.load_episode(eid)


# --------------------------------------------------------------------------- damaged pages, when recording

def test_recording_into_damaged_pages_is_refused_before_anything_is_written(tmp_path, capsys):
    """Every way of opening for recording runs quick_check first: one line
    naming the file, the first damage found and what to do; the file is
    left byte for byte as found, and what is intact can still be read."""
    path = tmp_path / "gad.sqlite"
    with wam_gad.Database(path) as db:
        ids = record_episodes(db, 1, make_kwargs={"n_joints": 7})
    _damage_pages(path)
    found = path.read_bytes()
    expected = (r"corrupt database file \(database disk image is malformed: .*\); refusing to open it for writing, "
                rf"nothing was written\. .*{re.escape(str(path))} .*\.recover.*new file")
    with pytest.raises(wam_gad.CorruptDatabaseError, match=expected) as err:
        wam_gad.Database(path)
    assert "\n" not in str(err.value)
    with pytest.raises(wam_gad.CorruptDatabaseError, match=expected):
        wam_gad.RecordEpisodes(gym.make(gad_testenv.ENV_ID), db=path)
    for command in (["delete", str(ids[0]), "--yes"], ["migrate"]):
        assert run_wam(["db", "--db", str(path), *command]) == 1
        assert re.search(f"wam db {command[0]}: error: {expected}", capsys.readouterr().err)
    assert path.read_bytes() == found
    with wam_gad.Database(path, read_only=True) as db:  # the way out the message names
        assert [r.id for r in db.experiments()] == ids


def _free_pages(path: Path) -> int:
    """Record, delete one episode (its pages go to the freelist) and close;
    returns the first freelist trunk page (file header bytes 32..35)."""
    with wam_gad.Database(path) as db:
        first, _ = record_episodes(db, 2, make_kwargs={"n_joints": 7})
        db.delete([first])
    trunk = int.from_bytes(path.read_bytes()[32:36], "big")
    assert trunk > 0
    return trunk


def test_beginning_an_experiment_checks_the_freelist_and_experiment_table(tmp_path):
    """Pages damaged after the database was opened (the open's full check
    passed): the recorder's cheap check at begin refuses, nothing is written."""
    path = tmp_path / "gad.sqlite"
    trunk = _free_pages(path)
    with wam_gad.Database(path) as db:
        before = [r.id for r in db.experiments()]
        _damage_pages(path, range(trunk - 1, trunk))  # the freelist trunk: new pages would come from it
        rec = db.recorder(background=False)
        with pytest.raises(wam_gad.CorruptDatabaseError, match="Main freelist.*refusing to begin an experiment"):
            rec.begin(ExperimentInfo(robot="wam7", dof=7))
        assert not rec.recording and rec.experiment_id is None
        assert [r.id for r in db.experiments()] == before


def test_a_flush_that_meets_a_damaged_page_raises_corruption_and_keeps_the_batch(tmp_path):
    """Damage found mid-recording is not swallowed: the flush raises
    CorruptDatabaseError (the next one and the end too), nothing half-written."""
    path = tmp_path / "gad.sqlite"
    db = wam_gad.Database(path)
    rec = db.recorder(background=False)
    eid = rec.begin(ExperimentInfo(robot="wam7", dof=7))
    rec.write(_ticks(500, 1))
    assert rec.flush().n_ticks == 500
    with sqlite3.connect(path) as raw:  # the recorder's pages into the file, then damage the ticks table
        raw.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        (root,) = raw.execute("SELECT rootpage FROM sqlite_master WHERE name = 'controller_tick'").fetchone()
    raw.close()
    _damage_pages(path, range(root - 1, root))
    db.engine.dispose()  # a new connection reads the damaged page from disk (no page cache)
    rec.write(_ticks(500, 501))
    for attempt in (rec.flush, rec.flush, rec.end):
        with pytest.raises(wam_gad.CorruptDatabaseError, match="malformed"):
            attempt()
    assert db.experiment(eid).n_ticks == 500 and db.experiment(eid).outcome == Outcome.INCOMPLETE
    db.close()


# --------------------------------------------------------------------------- read-only storage

@pytest.fixture
def read_only_storage(tmp_path, record_property):
    """(mechanism, directory, path, episode) of a recorded database on storage this process cannot write.

    "read-only mount": a tmpfs remounted read-only, when this process may
    mount (root with CAP_SYS_ADMIN, as on the project's CI machine) — the
    honest test, since root ignores file permissions. "chmod": a read-only
    directory and file, for a non-root user. Root without mount permission
    can make neither, and the test says so."""
    src = tmp_path / "src" / "gad.sqlite"
    src.parent.mkdir()
    with wam_gad.Database(src) as db:
        (eid,) = record_episodes(db, 1)
        episode = db.load_episode(eid)
    directory = tmp_path / "ro"
    directory.mkdir()
    path = directory / "gad.sqlite"
    mounted = False
    if os.geteuid() == 0:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(directory)], capture_output=True,
                           timeout=30)
        mounted = r.returncode == 0
        if not mounted:
            pytest.skip(f"root without permission to mount ({r.stderr.decode().strip()}): read-only storage "
                        "cannot be made here (chmod does not bind root)")
    try:
        path.write_bytes(src.read_bytes())
        if mounted:
            subprocess.run(["mount", "-o", "remount,ro", str(directory)], check=True, capture_output=True, timeout=30)
        else:
            path.chmod(0o444)
            directory.chmod(0o555)
        mechanism = "read-only mount" if mounted else "chmod"
        record_property("read_only_mechanism", mechanism)
        yield mechanism, directory, path, episode
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(directory)], capture_output=True, timeout=30)
        else:
            directory.chmod(0o755)


@pytest.mark.processes
def test_a_database_on_read_only_storage_opens_for_reading(read_only_storage, tmp_path, capsys):
    _mechanism, directory, path, episode = read_only_storage
    with wam_gad.Database(path, read_only=True) as db:
        assert_episodes_equal(episode, db.load_episode(episode.id), same_ids=True)
        assert db.sql("SELECT COUNT(*) FROM experiment")[1] == [(1,)]
        with pytest.raises(wam_gad.ReadOnlyDatabaseError, match="opened read-only"):
            db.recorder().begin(ExperimentInfo())
    for command in (["list"], ["show", str(episode.id)], ["info"],
                    ["export", str(episode.id), "--out", str(tmp_path / "exported")]):
        assert run_wam(["db", "--db", str(path), *command]) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "exported 1 episodes" in out and episode.info.uuid in out
    assert sorted(p.name for p in directory.iterdir()) == ["gad.sqlite"]  # no -wal, -shm or journal made


@pytest.mark.processes
def test_opening_for_writing_on_read_only_storage_is_refused(read_only_storage, capsys):
    _mechanism, directory, path, _episode = read_only_storage
    expected = rf"cannot open for writing, {re.escape(str(path))}.* is (on a )?read-only.*read_only=True"
    with pytest.raises(wam_gad.ReadOnlyDatabaseError, match=expected) as err:
        wam_gad.Database(path)
    assert "\n" not in str(err.value)
    with pytest.raises(wam_gad.ReadOnlyDatabaseError, match=expected):
        wam_gad.RecordEpisodes(gym.make(gad_testenv.ENV_ID), db=path)
    assert run_wam(["db", "--db", str(path), "delete", "1", "--yes"]) == 1
    assert re.search(f"wam db delete: error: {expected}", capsys.readouterr().err)
    with pytest.raises(wam_gad.ReadOnlyDatabaseError, match=f"its directory {re.escape(str(directory))} is"):
        wam_gad.Database(directory / "new.sqlite")
    assert sorted(p.name for p in directory.iterdir()) == ["gad.sqlite"]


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
                           qd=z, qdes=z, qddes=z, wdes=np.full((k, 6), np.nan), wddes=np.full((k, 6), np.nan), tau=z)


@pytest.mark.processes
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
