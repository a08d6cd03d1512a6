"""Export to a LeRobot v3.0 dataset (parquet, via pyarrow), at either level.

Why LeRobot v3 rather than Minari
---------------------------------
* The database's core record is the controller tick at the full control
  rate, from the simulator *and from the real robot*, where no Gymnasium
  environment exists; LeRobot's data model is frames of a robot at a fixed
  ``fps`` with named state and action vectors and per-episode metadata, which
  holds both that and the policy's 10 Hz steps. Minari's model is the
  Gymnasium transition of an environment it can re-create, which a
  real-robot session is not.
* v3 packs many episodes per parquet file with relational episode metadata
  (``meta/episodes``), which scales to the thousands of experiments the
  thesis hopes to mine (§3.4.1), and the per-episode parquet is where our
  experiment fields (object, outcome, policy, gains ...) belong.
* It is parquet, written here with pyarrow alone, and the Rerun viewer
  opens LeRobot v3 datasets natively.

Layout written (``<root>``)::

    meta/info.json                               LeRobot DatasetInfo (fps = the level's rate)
    meta/stats.json                              min/max/mean/std/count/q01..q99 per feature
    meta/tasks.parquet                           task (the instruction) <-> task_index
    meta/episodes/chunk-000/file-000.parquet     one row per episode: LeRobot's columns,
                                                 stats/<feature>/<stat>, + gad/* columns
    data/chunk-000/file-000.parquet              one frame per tick or per step (.frames)
    meta/wam_gad.json                            our manifest (format version, level, streams)
    streams/<name>/chunk-000/file-000.parquet    the episode's other records: env_steps,
                                                 tracking_frames, trackables, trackable_samples,
                                                 hand_samples, grasp_contacts, calibrations, and at the policy
                                                 level controller_ticks

Every value is finite and every feature has its statistics, per episode and
for the dataset (.stats). ``timestamp`` is the frame's place on the fps grid
(float32 s from the episode start); the controller level keeps the exact
controller time in ``controller.t`` (float64). The streams (LeRobot readers
ignore the directory) make the import back lossless at either level.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .. import codec
from ..errors import ExportError, GADError
from ..records import Calibration, ControllerTicks, Source
from ..store import ExperimentRecord
from . import stats as st
from .frames import (LEVELS, Feature, PolicyLayout, controller_features, controller_frames, observation_times,
                     policy_frames)
from .video import VideoWriter
from .layout import (CHUNK_FILE, CHUNKS_SIZE, CODEBASE_VERSION, DATA_FILE_SIZE_MB, FORMAT, FORMAT_VERSION, STREAMS,
                     VIDEO_FILE_SIZE_MB, ChunkedParquet, iso, list_of_points, vec, write_tasks)


@dataclass(frozen=True)
class ExportReport:
    root: Path
    episodes: int
    frames: int
    fps: int
    level: str = "controller"
    skipped: tuple[int, ...] = ()     # experiments with no frames at this level (no ticks / no steps)


#: LeRobot's own per-frame columns
DEFAULT_FEATURES = {"timestamp": Feature("float32", None), "frame_index": Feature("int64", None),
                    "episode_index": Feature("int64", None), "index": Feature("int64", None),
                    "task_index": Feature("int64", None)}


def _column(a: np.ndarray, f: Feature) -> pa.Array:
    a = np.asarray(a)
    if f.width == 1 and f.names is None:
        return pa.array(a.reshape(-1).astype(f.dtype))
    return vec(a, f.width) if f.dtype == "float64" else pa.FixedSizeListArray.from_arrays(
        pa.array(a.astype(f.dtype).reshape(-1)), f.width)


def _fps(rates: list[float], what: str) -> int:
    got = sorted({round(r, 6) for r in rates})
    if len(got) > 1:
        raise ExportError(f"the selected experiments have different {what} rates {got} Hz; a LeRobot dataset "
                          "has one fps - export them separately")
    fps = got[0]
    if abs(fps - round(fps)) > 1e-6 or round(fps) < 1:
        raise ExportError(f"a LeRobot dataset's fps is a whole number of Hz; the {what} rate is {fps:g} Hz")
    return int(round(fps))


def _rate(rec: ExperimentRecord, level: str) -> float | None:
    i = rec.info
    if level == "controller":
        return i.control_rate_hz
    return ((i.robot_config or {}).get("rates_hz") or {}).get("policy")


def _check_grid(times: np.ndarray, fps: int, what: str, real: bool = False) -> None:
    """The frames' own spacing must be the dataset's fps (LeRobot indexes
    ``delta_timestamps`` by it). A real episode's steps are wall-clock: a
    policy that ran late is said, not refused (its steps' own times are in
    ``streams/env_steps``)."""
    if len(times) > 1:
        dt = float(np.median(np.diff(times)))
        if abs(dt * fps - 1.0) > 0.1:      # a wrong rate, not the real path's jitter
            message = f"{what}: frames {dt * 1e3:.4g} ms apart, but the recorded rate says {fps} Hz"
            if not real:
                raise ExportError(message)
            warnings.warn(f"{message} (the real loop ran late); the frames keep their order at {fps} Hz, "
                          f"their own times are in streams/env_steps", stacklevel=3)


def _task(info) -> str:
    return (info.extra or {}).get("instruction") or info.description or info.experiment_type


#: ``images(episode, times) -> {camera: (k, H, W, 3) uint8}``, e.g. :class:`wam_env.episode_video.EpisodeImages`
ImageSource = Callable[[Any, np.ndarray], dict[str, np.ndarray]]


def export_lerobot(db, experiments: Sequence[int | str], out_dir: str | os.PathLike, *, level: str = "controller",
                   images: ImageSource | None = None, overwrite: bool = False, progress: bool = True,
                   repo_id: str | None = None) -> ExportReport:
    """Export ``experiments`` (ids or uuids) from ``db`` to a LeRobot v3
    dataset at ``out_dir``, one frame per controller tick (``level=
    "controller"``) or per environment step (``"policy"``; with ``images``,
    each frame's camera images as ``observation.images.<camera>`` videos).
    Written into a temporary sibling directory and renamed at the end, so a
    failure leaves no half-written dataset."""
    from tqdm import tqdm

    if level not in LEVELS:
        raise ExportError(f"level must be one of {', '.join(LEVELS)}, got {level!r}")
    if images is not None and level != "policy":
        raise ExportError("camera images are exported at the policy level (--level policy)")
    out = Path(out_dir).expanduser().absolute()
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise ExportError(f"{out} exists and is not empty (pass overwrite=True / --overwrite)")
    if not experiments:
        raise ExportError("no experiments selected for export")
    # Check everything before writing: all experiments exist, one arm, one fps, one environment.
    recs = [db.experiment(e) for e in experiments]
    has_frames = [r for r in recs if (r.n_ticks if level == "controller" else r.n_steps)]
    skipped = tuple(r.id for r in recs if r not in has_frames)
    if not has_frames:
        raise ExportError(f"none of the selected experiments has {'controller ticks' if level == 'controller' else 'environment steps'}")
    dofs = {r.info.dof for r in has_frames if r.info.dof is not None}
    if len(dofs) > 1:
        raise ExportError(f"the selected experiments mix arms with {sorted(dofs)} joints; "
                          "a LeRobot dataset has one state shape - export them separately")
    robots = {r.info.robot for r in has_frames}
    if len(robots) > 1:
        raise ExportError(f"the selected experiments mix robots {sorted(map(str, robots))}; a LeRobot dataset has one "
                          "robot_type - export them separately")
    if level == "policy":
        envs = {r.info.env_id for r in has_frames}
        if len(envs) > 1:
            raise ExportError(f"the selected experiments come from environments {sorted(map(str, envs))}; a policy-"
                              "level dataset has one observation and action space - export them separately")
    missing = [r.id for r in has_frames if not _rate(r, level)]
    if missing:
        raise ExportError(f"experiments {missing} do not record their {level} rate (recorded before issue 14's "
                          "metadata); a LeRobot dataset needs its fps")
    fps = _fps([_rate(r, level) for r in has_frames], level)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        episodes, frames = _write(db, has_frames, tmp, level, fps, progress, repo_id or out.name, tqdm, images)
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ExportReport(root=out, episodes=episodes, frames=frames, fps=fps, level=level, skipped=skipped)


def _write(db, recs: list[ExperimentRecord], root: Path, level: str, fps: int, progress: bool, repo_id: str,
           tqdm, images: ImageSource | None) -> tuple[int, int]:
    videos: dict[str, VideoWriter] = {}
    try:
        return _write_dataset(db, recs, root, level, fps, progress, repo_id, tqdm, images, videos)
    finally:
        for w in videos.values():      # a failed export still ends its encoders (the files are removed)
            w.close()


def _write_dataset(db, recs: list[ExperimentRecord], root: Path, level: str, fps: int, progress: bool, repo_id: str,
                   tqdm, images: ImageSource | None, videos: dict[str, VideoWriter]) -> tuple[int, int]:
    data = ChunkedParquet(root, "data")
    names = STREAMS + (("controller_ticks",) if level == "policy" else ())
    streams = {name: ChunkedParquet(root, f"streams/{name}") for name in names}
    tasks: dict[str, int] = {}
    per_episode: dict[str, list[st.Stats]] = {}
    ep_rows: list[dict[str, Any]] = []
    calibrations: dict[str, Calibration] = {}
    features: dict[str, Feature] | None = None
    layout: PolicyLayout | None = None
    index = 0
    for e_idx, rec in enumerate(tqdm(recs, desc=f"export ({level} level)", unit="episode", disable=not progress)):
        ep = db.load_episode(rec.id)
        info = ep.info
        task = _task(info)
        task_index = tasks.setdefault(task, len(tasks))
        if level == "controller":
            n = ep.ticks.n_joints
            features = features or {**controller_features(n), **DEFAULT_FEATURES}
            cols = controller_frames(ep.ticks)
            _check_grid(ep.ticks.t, fps, f"experiment {rec.id}'s controller ticks")
            t = ep.ticks.t - ep.ticks.t[0]
        else:
            layout = layout or PolicyLayout.of(ep)
            features = features or {**layout.features(), **DEFAULT_FEATURES}
            cols = policy_frames(ep, layout)
            # (a real episode's twin, wam db resim, replays its steps' real lengths)
            _check_grid(ep.steps.t, fps, f"experiment {rec.id}'s environment steps",
                        real=rec.info.source == Source.REAL or rec.info.replay_of is not None)
            t = np.arange(len(ep.steps)) / fps
            if ep.ticks is not None and len(ep.ticks):
                streams["controller_ticks"].write(_frames_table(
                    {**controller_frames(ep.ticks), "episode_index": np.full(len(ep.ticks), e_idx, np.int64)},
                    {**controller_features(ep.ticks.n_joints), "episode_index": Feature("int64", None)}))
        k = len(t)
        cols.update(timestamp=(np.round(t * fps) / fps).astype(np.float32), frame_index=np.arange(k, dtype=np.int64),
                    episode_index=np.full(k, e_idx, np.int64), index=np.arange(index, index + k, dtype=np.int64),
                    task_index=np.full(k, task_index, np.int64))
        chunk, file = data.location()
        data.write(_frames_table(cols, features))
        ep_stats = {f: st.episode_stats(f, cols[f]) for f in features}
        video_cols: dict[str, Any] = {}
        if images is not None:
            for cam, frames in images(ep, observation_times(ep)).items():
                key = f"observation.images.{cam}"
                if key not in videos:
                    if e_idx:
                        raise ExportError(f"experiment {rec.id}: camera {cam!r} was not in the first episode")
                    videos[key] = VideoWriter(root, key, fps, frames.shape[1], frames.shape[2])
                start, end = videos[key].append(frames)
                video_cols.update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                                   f"videos/{key}/from_timestamp": start, f"videos/{key}/to_timestamp": end})
                ep_stats[key] = st.image_stats(key, frames)
        for f, s in ep_stats.items():
            per_episode.setdefault(f, []).append(s)
        if info.calibration is not None:
            calibrations[info.calibration.uuid] = info.calibration
        _write_streams(streams, e_idx, ep)
        ep_rows.append({
            "episode_index": e_idx, "tasks": [task], "length": k,
            "data/chunk_index": chunk, "data/file_index": file,
            "dataset_from_index": index, "dataset_to_index": index + k,
            "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
            **video_cols, **st.episode_columns(ep_stats),
            "gad/uuid": info.uuid, "gad/experiment_type": info.experiment_type, "gad/source": info.source.value,
            "gad/outcome": rec.outcome.value, "gad/object": info.object, "gad/policy": info.policy,
            "gad/created_at": iso(info.created_at),
            "gad/experiment": json.dumps(_experiment_json(ep.record, _uuid_of(db, info.replay_of))),
            "gad/initial_observation": None if ep.initial_observation is None
            else codec.encode(ep.initial_observation),
        })
        index += k
    data.close()
    if calibrations:
        streams["calibrations"].write(_calibration_table(list(calibrations.values())))
    for w in streams.values():
        w.close()
    _write_episodes(root, ep_rows, features, list(videos))
    write_tasks(root, tasks)
    info_json = {
        "codebase_version": CODEBASE_VERSION, "robot_type": recs[0].info.robot, "total_episodes": len(recs),
        "total_frames": index, "total_tasks": len(tasks), "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_SIZE_MB, "video_files_size_in_mb": VIDEO_FILE_SIZE_MB,
        "fps": fps, "splits": {"train": f"0:{len(recs)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4" if videos else None,
        "features": {**{k: f.spec() for k, f in features.items()}, **{k: w.feature() for k, w in videos.items()}},
    }
    (root / "meta/info.json").write_text(json.dumps(info_json, indent=4))
    dataset_stats = {f: st.aggregate(v) for f, v in per_episode.items()}
    (root / "meta/stats.json").write_text(json.dumps(st.to_json(dataset_stats), indent=4))
    manifest = {"format": FORMAT, "format_version": FORMAT_VERSION, "level": level, "repo_id": repo_id,
                "dof": recs[0].info.dof, "schema_version": getattr(db, "version", None), "data_files": data.files,
                "streams": {name: w.files for name, w in streams.items()},
                "codec": "actions/observations: wam_gad.codec (.npy, or GADV1 for dict/tuple values)"}
    (root / "meta/wam_gad.json").write_text(json.dumps(manifest, indent=4))
    return len(recs), index


def _frames_table(cols: dict[str, np.ndarray], features: dict[str, Feature]) -> pa.Table:
    return pa.table({k: _column(cols[k], f) for k, f in features.items()})


def _write_episodes(root: Path, rows: list[dict[str, Any]], features: dict[str, Feature],
                    video_keys: list[str]) -> None:
    fields = [("episode_index", pa.int64()), ("tasks", pa.list_(pa.string())), ("length", pa.int64()),
              ("data/chunk_index", pa.int64()), ("data/file_index", pa.int64()),
              ("dataset_from_index", pa.int64()), ("dataset_to_index", pa.int64()),
              ("meta/episodes/chunk_index", pa.int64()), ("meta/episodes/file_index", pa.int64())]
    for key in video_keys:
        fields += [(f"videos/{key}/chunk_index", pa.int64()), (f"videos/{key}/file_index", pa.int64()),
                   (f"videos/{key}/from_timestamp", pa.float64()), (f"videos/{key}/to_timestamp", pa.float64())]
    image = pa.list_(pa.list_(pa.list_(pa.float64())))          # (3, 1, 1) per channel, as lerobot keeps them
    for f in [*features, *video_keys]:
        fields += [(f"stats/{f}/{k}", pa.list_(pa.int64()) if k == "count" else image if f in video_keys
                    else pa.list_(pa.float64())) for k in st.STATS]
    fields += [("gad/uuid", pa.string()), ("gad/experiment_type", pa.string()), ("gad/source", pa.string()),
               ("gad/outcome", pa.string()), ("gad/object", pa.string()), ("gad/policy", pa.string()),
               ("gad/created_at", pa.string()), ("gad/experiment", pa.string()),
               ("gad/initial_observation", pa.binary())]
    path = root / "meta/episodes" / CHUNK_FILE.format(chunk_index=0, file_index=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows, schema=pa.schema(fields)), path)


def _experiment_json(rec: ExperimentRecord, replay_of_uuid: str | None) -> dict[str, Any]:
    i = rec.info
    return {
        "uuid": i.uuid, "created_at": iso(i.created_at), "ended_at": iso(rec.ended_at),
        "last_flush_at": iso(rec.last_flush_at), "outcome": rec.outcome.value,
        "experiment_type": i.experiment_type, "description": i.description, "source": i.source.value,
        "robot": i.robot, "dof": i.dof, "with_hand": i.with_hand, "robot_config": i.robot_config,
        "controller": i.controller, "gains": i.gains, "control_rate_hz": i.control_rate_hz,
        "env_id": i.env_id, "env_module": i.env_module, "env_kwargs": i.env_kwargs, "seed": i.seed,
        "reset_options": i.reset_options, "policy": i.policy, "object": i.object,
        "handedness": i.handedness, "extra": i.extra,
        "calibration_uuid": i.calibration.uuid if i.calibration is not None else None,
        "replay_of_uuid": replay_of_uuid, "study": i.study, "study_cell": i.study_cell,
        "grasp": None if rec.grasp is None else rec.grasp.to_json(),
    }


def _uuid_of(db, experiment_id: int | None) -> str | None:
    if experiment_id is None:
        return None
    try:
        return db.experiment(experiment_id).uuid
    except GADError:
        return None


def _write_streams(streams: dict[str, ChunkedParquet], e: int, ep) -> None:
    s = ep.steps
    if len(s):
        streams["env_steps"].write(pa.table({
            "episode_index": pa.array(np.full(len(s), e, np.int64)), "i": pa.array(np.arange(len(s))),
            "t": pa.array(s.t), "action": pa.array([codec.encode(a) for a in s.action], pa.binary()),
            "reward": pa.array(s.reward), "terminated": pa.array(s.terminated), "truncated": pa.array(s.truncated),
            "observation": pa.array([codec.encode(o) for o in s.observation], pa.binary())}))
    fr = ep.tracking
    f = len(fr)
    if f:
        streams["tracking_frames"].write(pa.table({
            "episode_index": pa.array(np.full(f, e, np.int64)), "i": pa.array(np.arange(f)), "t": pa.array(fr.t),
            "frame_updated": pa.array(fr.frame_updated), "raw_markers": list_of_points(fr.raw_markers)}))
    if fr.trackables:
        streams["trackables"].write(pa.table({
            "episode_index": pa.array(np.full(len(fr.trackables), e, np.int64)),
            "name": pa.array([tr.name for tr in fr.trackables]),
            "marker_base": list_of_points([tr.marker_base for tr in fr.trackables])}))
        for tr in fr.trackables:
            streams["trackable_samples"].write(pa.table({
                "episode_index": pa.array(np.full(f, e, np.int64)), "frame_i": pa.array(np.arange(f)),
                "name": pa.array([tr.name] * f), "tracked": pa.array(tr.tracked),
                "position": vec(tr.position, 3), "quaternion": vec(tr.quaternion, 4),
                "marker_actual": list_of_points(list(tr.marker_actual)),
                "marker_expected": list_of_points(list(tr.marker_expected)),
                "marker_error": list_of_points([m.reshape(-1, 1) for m in tr.marker_error], 1)}))
    h = ep.hand
    if len(h):
        streams["hand_samples"].write(pa.table({
            "episode_index": pa.array(np.full(len(h), e, np.int64)), "i": pa.array(np.arange(len(h))),
            "t": pa.array(h.t), "position": vec(h.position, 4), "velocity": vec(h.velocity, 4),
            "strain": vec(h.strain, 3), "command": pa.array(list(h.command), pa.string())}))
    c = ep.contacts
    if len(c):
        streams["grasp_contacts"].write(pa.table({
            "episode_index": pa.array(np.full(len(c), e, np.int64)), "i": pa.array(np.arange(len(c))),
            "t": pa.array(c.t), "link": pa.array(list(c.link), pa.string()), "position": vec(c.position, 3),
            "normal": vec(c.normal, 3), "force": vec(c.force, 3), "friction": pa.array(c.friction),
            "torsion": pa.array(c.torsion), "center": vec(c.center, 3), "length": pa.array(c.length),
            "position_sd": pa.array(c.position_sd), "normal_sd": pa.array(c.normal_sd),
            "force_sd": pa.array(c.force_sd)}))


def _calibration_table(cals: list[Calibration]) -> pa.Table:
    return pa.table({
        "uuid": [c.uuid for c in cals], "created_at": [iso(c.created_at) for c in cals],
        "t_cam_base": pa.array([codec.encode_array(c.T_cam_base) for c in cals], pa.binary()),
        "err_mean": [c.err_mean for c in cals], "err_max": [c.err_max for c in cals],
        "residual": pa.array([codec.encode_array(c.residual) for c in cals], pa.binary()),
        "q": pa.array([codec.encode_array(c.q) for c in cals], pa.binary()),
        "p_cam": pa.array([codec.encode_array(c.p_cam) for c in cals], pa.binary()),
        "tracked_markers": pa.array([codec.encode_array(c.tracked_markers) for c in cals], pa.binary()),
        "marker3": pa.array([codec.encode_array(c.marker3) for c in cals], pa.binary()),
        "marker_failures": pa.array([c.marker_failures for c in cals], pa.int64()),
        "procedure": [json.dumps(c.procedure) for c in cals]})
