"""Export to a LeRobot v3.0 dataset and import back without loss (issue 5, item 4)."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

import wam_gad
from gad_support import CALIBRATION, assert_episodes_equal, record_episodes
from wam_gad.lerobot import export_lerobot, import_lerobot, read_lerobot


@pytest.fixture
def source(tmp_path):
    """An SQLite database with two 7-DOF episodes (one Cartesian, with a
    calibration, a replay of it), and one real-robot style recording made
    through the bare Recorder."""
    db = wam_gad.Database(tmp_path / "source.sqlite")
    a = record_episodes(db, 1, make_kwargs={"n_joints": 7, "cartesian": True}, experiment_type="grasp",
                        description="pinch the mug", policy="p1", info={"calibration": CALIBRATION})
    b = record_episodes(db, 1, make_kwargs={"n_joints": 7}, experiment_type="grasp", description="power grasp",
                        policy="p2", info={"replay_of": a[0], "extra": {"note": "second"}})
    yield db, a + b
    db.close()


def test_round_trip_compares_every_value_sqlite_to_postgresql(source, tmp_path, pg_url):
    db, ids = source
    rep = export_lerobot(db, ids, tmp_path / "ds", progress=False)
    assert (rep.episodes, rep.frames, rep.fps) == (2, 800, 1000)
    with wam_gad.Database(pg_url) as dst:
        new_ids = import_lerobot(dst, tmp_path / "ds", progress=False)
        assert len(new_ids) == 2
        for old, new in zip(ids, new_ids):
            assert_episodes_equal(db.load_episode(old), dst.load_episode(new))
        # lineage survives although ids differ between databases: it travels by uuid
        assert dst.experiment(new_ids[1]).info.replay_of == new_ids[0]
        # and back again, into SQLite, from a PostgreSQL export
        export_lerobot(dst, new_ids, tmp_path / "ds2", progress=False)
    with wam_gad.Database(tmp_path / "again.sqlite") as again:
        for old, new in zip(ids, import_lerobot(again, tmp_path / "ds2", progress=False)):
            assert_episodes_equal(db.load_episode(old), again.load_episode(new))


def test_the_layout_is_a_lerobot_v3_dataset(source, tmp_path):
    db, ids = source
    root = tmp_path / "ds"
    export_lerobot(db, ids, root, progress=False)
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 1000 and info["robot_type"] == "wam7"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (2, 800, 2)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    f = info["features"]
    assert f["observation.state"]["shape"] == [7] and f["action"]["info"]["gad_field"] == "qdes"
    assert {"timestamp", "frame_index", "episode_index", "index", "task_index"} <= set(f)
    assert not any("/" in k for k in f)  # LeRobot forbids '/' in feature names
    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    assert data.num_rows == 800 and set(f) == set(data.column_names)
    assert data.schema.field("observation.state").type.list_size == 7
    eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(e["episode_index"], e["length"], e["dataset_from_index"], e["dataset_to_index"]) for e in eps] == \
        [(0, 400, 0, 400), (1, 400, 400, 800)]
    assert [e["tasks"] for e in eps] == [["pinch the mug"], ["power grasp"]]
    assert [e["gad/policy"] for e in eps] == ["p1", "p2"]
    ep0 = db.load_episode(ids[0])
    q = np.array(data.column("observation.state").to_pylist()[:400])
    assert np.array_equal(q, ep0.ticks.q)
    ts = data.column("timestamp").to_numpy()[:400]
    assert ts.dtype == np.float32 and np.allclose(ts, ep0.ticks.t - ep0.ticks.t[0])
    tasks = pq.read_table(root / "meta/tasks.parquet")
    assert tasks.column("task").to_pylist() == ["pinch the mug", "power grasp"]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    stats = json.loads((root / "meta/stats.json").read_text())
    both = np.vstack([db.load_episode(i).ticks.q for i in ids])
    assert np.allclose(stats["observation.state"]["min"], both.min(axis=0))
    assert np.allclose(stats["observation.state"]["mean"], both.mean(axis=0))
    man = json.loads((root / "meta/wam_gad.json").read_text())
    assert man["format"] == "wam_gad-lerobot" and man["dof"] == 7
    assert set(man["streams"]) == {"env_steps", "tracking_frames", "trackables", "trackable_samples",
                                   "hand_samples", "grasp_contacts", "calibrations"}


def test_export_refuses_what_it_cannot_write_and_leaves_nothing_behind(source, tmp_path):
    db, ids = source
    out = tmp_path / "ds"
    (four,) = record_episodes(db, 1, make_kwargs={"n_joints": 4})
    with pytest.raises(wam_gad.ExportError, match=r"mix arms with \[4, 7\] joints"):
        export_lerobot(db, ids + [four], out, progress=False)
    assert not out.exists() and not list(tmp_path.glob(".ds.*"))
    with pytest.raises(wam_gad.ExperimentNotFoundError):
        export_lerobot(db, [ids[0], 4242], out, progress=False)
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(wam_gad.ExportError, match="not empty"):
        export_lerobot(db, ids, out, progress=False)
    assert (out / "keep.txt").read_text() == "mine"


def test_import_refuses_foreign_datasets_and_duplicates(source, tmp_path):
    db, ids = source
    export_lerobot(db, ids, tmp_path / "ds", progress=False)
    with pytest.raises(wam_gad.DatabaseError, match="already in the database"):
        import_lerobot(db, tmp_path / "ds", progress=False)
    assert len(db.experiments()) == 2  # nothing half-imported
    assert import_lerobot(db, tmp_path / "ds", skip_existing=True, progress=False) == []
    (tmp_path / "foreign/meta").mkdir(parents=True)
    (tmp_path / "foreign/meta/info.json").write_text(json.dumps({"codebase_version": "v3.0"}))
    with pytest.raises(wam_gad.ExportError, match="not written by wam_gad"):
        list(read_lerobot(tmp_path / "foreign"))
    with pytest.raises(wam_gad.ExportError, match="not a LeRobot dataset"):
        list(read_lerobot(tmp_path / "nothing"))
