"""LeRobot datasets people can train on (issue 14, item 3): the controller
level (a frame per tick) and the policy level (a frame per environment
step), each with its rate as fps, finite values only, LeRobot's full
statistics per episode and for the dataset, and a lossless import back."""

from __future__ import annotations

import dataclasses
import json
import uuid

import gymnasium as gym
import numpy as np
import pyarrow.parquet as pq
import pytest

import wam_env  # noqa: F401  (registers the environments)
import wam_gad
from gad_support import assert_episodes_equal, record_episodes
from wam_env.scripted import ScriptedGrasp, run_episode
from wam_gad import EnvSteps, ExportError, RecordEpisodes, Source
from wam_gad.lerobot import export_lerobot, import_lerobot
from wam_gad.lerobot.stats import STATS


def _grasp(db, obj: str, seed: int) -> int:
    env = RecordEpisodes(gym.make("WAMGrasp-v0", objects=(obj,)), db=db, experiment_type="scripted-grasp")
    run_episode(env, ScriptedGrasp(env), seed)
    eid = env.experiment_id
    env.close()
    return eid


@pytest.fixture(scope="module")
def grasps(tmp_path_factory):
    """Two scripted WAM grasps (box, cylinder) in one database."""
    db = wam_gad.Database(tmp_path_factory.mktemp("gad") / "gad.sqlite")
    ids = [_grasp(db, "box", 0), _grasp(db, "cylinder", 1)]
    yield db, ids
    db.close()


def _frames(root):
    return pq.read_table(root / "data/chunk-000/file-000.parquet")


def _assert_trainable(root, fps: int):
    """What lerobot needs of any dataset: fps = 1 / the timestamp step, no null
    or NaN anywhere, every feature's statistics per episode and overall."""
    info = json.loads((root / "meta/info.json").read_text())
    assert info["fps"] == fps and info["robot_type"]
    data = _frames(root)
    ts = data.column("timestamp").to_numpy()
    # on the fps grid within float32's resolution (LeRobot's tolerance is 1e-4 s)
    np.testing.assert_allclose(ts, data.column("frame_index").to_numpy() / fps, rtol=0, atol=1e-6)
    for name in data.column_names:
        col = data.column(name)
        assert col.null_count == 0, name
        flat = np.asarray(col.combine_chunks().flatten() if hasattr(col.type, "list_size") else col, dtype=float)
        assert np.isfinite(flat).all(), f"{name} has NaN"
    stats = json.loads((root / "meta/stats.json").read_text())
    eps = pq.read_table(next((root / "meta/episodes").glob("*/*.parquet")))
    for feat, spec in info["features"].items():
        assert set(stats[feat]) == set(STATS), feat
        assert all(np.isfinite(v).all() for k, v in stats[feat].items()), feat
        assert len(stats[feat]["q50"]) == (3 if spec["dtype"] == "video" else spec["shape"][0])  # video: per channel
        for k in STATS:
            assert f"stats/{feat}/{k}" in eps.column_names
    assert stats["index"]["count"] == [info["total_frames"]]
    return info, data, stats, eps


def test_the_controller_level_is_at_the_control_rate_with_the_cartesian_set_point_masked(tmp_path):
    with wam_gad.Database(tmp_path / "src.sqlite") as db:
        ids = record_episodes(db, 1, make_kwargs={"n_joints": 7, "cartesian": True})
        ids += record_episodes(db, 1, make_kwargs={"n_joints": 7})          # joint mode: wdes NaN by design
        root = tmp_path / "ds"
        export_lerobot(db, ids, root, level="controller", progress=False)
        info, data, stats, _ = _assert_trainable(root, fps=1000)
        mask = np.asarray(data.column("action.cartesian_mask").to_pylist())
        assert mask[:400].all() and not mask[400:].any()                   # episode 0 Cartesian, episode 1 not
        assert info["features"]["action.cartesian_mask"]["info"] == {"masks": "action.cartesian"}
        with wam_gad.Database(tmp_path / "back.sqlite") as back:
            for old, new in zip(ids, import_lerobot(back, root, progress=False)):
                ep = back.load_episode(new)
                assert_episodes_equal(db.load_episode(old), ep)             # the NaN come back under the mask
            assert np.isnan(ep.ticks.wdes).all()


def test_dataset_statistics_aggregate_the_episodes_as_lerobot_does(tmp_path):
    with wam_gad.Database(tmp_path / "src.sqlite") as db:
        ids = record_episodes(db, 3, make_kwargs={"n_joints": 4})
        root = tmp_path / "ds"
        export_lerobot(db, ids, root, progress=False)
    q = np.asarray(_frames(root).column("observation.state").to_pylist())
    stats = json.loads((root / "meta/stats.json").read_text())["observation.state"]
    # mean, std, min, max are exact over all frames (pooled variance)
    np.testing.assert_allclose(stats["mean"], q.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(stats["std"], q.std(axis=0), rtol=1e-10)
    np.testing.assert_array_equal(stats["min"], q.min(axis=0))
    # quantiles are the count-weighted mean of the episodes' exact ones (LeRobot's aggregate_stats)
    eps = pq.read_table(next((root / "meta/episodes").glob("*/*.parquet")))
    per = np.asarray(eps.column("stats/observation.state/q50").to_pylist())
    w = np.asarray(eps.column("length").to_pylist(), float)
    np.testing.assert_allclose(stats["q50"], (w[:, None] * per).sum(0) / w.sum(), rtol=1e-12)
    np.testing.assert_allclose(per[0], np.quantile(q[:int(w[0])], 0.5, axis=0), rtol=1e-12)


def test_the_policy_level_is_one_frame_per_step_with_what_the_policy_saw_and_did(grasps, tmp_path):
    db, ids = grasps
    root = tmp_path / "policy"
    rep = export_lerobot(db, ids, root, level="policy", progress=False)
    info, data, _, eps = _assert_trainable(root, fps=10)
    eps0 = [db.load_episode(i) for i in ids]
    assert rep.frames == info["total_frames"] == sum(len(e.steps) for e in eps0)
    names = info["features"]["observation.state"]["names"]
    assert names[:4] == ["q1", "q2", "q3", "q4"] and names[-4:] == ["f1", "f2", "f3", "spread"] and len(names) == 21
    tasks = eps.column("tasks").to_pylist()
    assert tasks == [["grasp the box and lift it 10 cm"], ["grasp the cylinder and lift it 10 cm"]]
    ep, k = eps0[0], len(eps0[0].steps)
    state = np.asarray(data.column("observation.state").to_pylist())[:k]
    np.testing.assert_array_equal(state[0], ep.initial_observation["observation"][:21])     # before step 0
    np.testing.assert_array_equal(state[5], ep.steps.observation[4]["observation"][:21])
    np.testing.assert_array_equal(np.asarray(data.column("action").to_pylist())[:k], np.stack(ep.steps.action))
    np.testing.assert_array_equal(data.column("next.reward").to_numpy()[:k], ep.steps.reward)
    success = data.column("next.success").to_numpy(zero_copy_only=False)[:k]
    assert success[-1] == (ep.record.outcome is wam_gad.Outcome.SUCCESS) and not success[:-1].any()
    assert data.column("next.done").to_numpy(zero_copy_only=False)[k - 1]
    # the object's pose is the tracked one the policy saw (the task observation's object position)
    env_state = np.asarray(data.column("observation.environment_state").to_pylist())[:k]
    tr = ep.tracking.track("box")
    np.testing.assert_array_equal(env_state[0], np.r_[tr.position[0], tr.quaternion[0]])
    with wam_gad.Database(tmp_path / "back.sqlite") as back:
        for old, new in zip(ids, import_lerobot(back, root, progress=False)):
            assert_episodes_equal(db.load_episode(old), back.load_episode(new))   # ticks too, from the streams


def test_a_policy_level_export_takes_one_environment_and_the_recorded_rates(grasps, tmp_path):
    db, ids = grasps
    other = record_episodes(db, 1)
    with pytest.raises(ExportError, match="come from environments .*export them separately"):
        export_lerobot(db, ids + other, tmp_path / "mixed", level="policy", progress=False)
    assert not (tmp_path / "mixed").exists()
    with pytest.raises(ExportError, match="level must be one of controller, policy"):
        export_lerobot(db, ids, tmp_path / "x", level="steps", progress=False)


def test_the_policy_level_stores_camera_images_as_lerobot_videos(grasps, tmp_path):
    """observation.images.<camera>: rendered from each record (the arm's measured
    joints, the hand's, the object's tracked pose), AV1 video at the dataset's fps."""
    import av

    from wam_env.episode_video import EpisodeImages

    db, ids = grasps
    images = EpisodeImages(cameras=("overview",), height=48, width=64)
    root = tmp_path / "with_images"
    export_lerobot(db, ids, root, level="policy", images=images, progress=False)
    info, _, stats, eps = _assert_trainable(root, fps=10)
    key = "observation.images.overview"
    assert info["features"][key]["dtype"] == "video" and info["features"][key]["shape"] == [48, 64, 3]
    assert info["features"][key]["info"]["video.codec"] == "av1"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    assert np.asarray(stats[key]["mean"]).shape == (3, 1, 1) and 0 < np.min(stats[key]["mean"]) < 1
    lengths = eps.column("length").to_pylist()
    assert eps.column(f"videos/{key}/from_timestamp").to_pylist() == [0.0, lengths[0] / 10]
    assert eps.column(f"videos/{key}/to_timestamp").to_pylist() == [lengths[0] / 10, sum(lengths) / 10]
    with av.open(str(root / f"videos/{key}/chunk-000/file-000.mp4")) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert len(frames) == info["total_frames"]
    # the video's first frame is the scene posed from the record at the first observation (lossy: AV1)
    from wam_gad.lerobot.frames import observation_times
    ep = db.load_episode(ids[0])
    first = images(ep, observation_times(ep)[:1])["overview"][0]
    assert np.abs(frames[0].astype(int) - first.astype(int)).mean() < 8
    with pytest.raises(ExportError, match="camera images are exported at the policy level"):
        export_lerobot(db, ids, tmp_path / "x", level="controller", images=images, progress=False)
    with pytest.raises(ValueError, match="unknown camera\\(s\\) gopro; the scene's cameras: overview"):
        EpisodeImages(cameras=("gopro",))


@pytest.mark.parametrize("source", ["real", "sim"])
def test_steps_off_the_policy_rate_are_refused_in_simulation_and_said_on_the_real_path(grasps, tmp_path, source):
    """A real loop that ran late (steps 160 ms apart at a 10 Hz policy) is
    exported with a warning, its steps' own times kept in streams/env_steps;
    in simulation the same spacing is a wrong rate, refused."""
    db, ids = grasps
    ep = db.load_episode(ids[0])
    s = ep.steps
    late = EnvSteps(t=s.t[0] + 1.6 * (s.t - s.t[0]), action=s.action, reward=s.reward, terminated=s.terminated,
                    truncated=s.truncated, observation=s.observation)
    info = ep.info.with_updates(source=Source(source), uuid=uuid.uuid4().hex)
    with wam_gad.Database(tmp_path / f"{source}.sqlite") as other:
        eid = other.insert_episode(dataclasses.replace(ep, steps=late,
                                                       record=dataclasses.replace(ep.record, info=info)))
        if source == "real":
            with pytest.warns(UserWarning, match=r"frames 160 ms apart, but the recorded rate says 10 Hz "
                                                 r"\(the real loop ran late\)"):
                export_lerobot(other, [eid], tmp_path / "out", level="policy", progress=False)
            back = wam_gad.Database(tmp_path / "back.sqlite")
            (new,) = import_lerobot(back, tmp_path / "out", progress=False)
            assert np.array_equal(back.load_episode(new).steps.t, late.t)
            back.close()
        else:
            with pytest.raises(ExportError, match="frames 160 ms apart, but the recorded rate says 10 Hz$"):
                export_lerobot(other, [eid], tmp_path / "out", level="policy", progress=False)
