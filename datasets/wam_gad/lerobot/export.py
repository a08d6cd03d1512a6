"""Export to, and import from, a LeRobot v3.0 dataset (parquet, via pyarrow).

Why LeRobot v3 rather than Minari
---------------------------------
* The database's core record is the controller tick at the full control
  rate, from the simulator *and from the real robot*, where no Gymnasium
  environment exists. LeRobot's data model is exactly that: frames of a
  robot at a fixed ``fps`` with named state and action vectors and
  per-episode metadata. Minari's model is the Gymnasium transition (obs,
  action, reward, termination) of an environment it can re-create, which a
  real-robot session is not.
* v3 packs many episodes per parquet file with relational episode metadata
  (``meta/episodes``), which scales to the thousands of experiments the
  thesis hopes to mine (§3.4.1), and the per-episode parquet is where our
  experiment fields (object, outcome, policy, gains ...) belong (LeRobot
  issue #2999 asks for exactly that).
* It is parquet, written here with pyarrow alone (Minari's default storage
  is HDF5 and needs h5py); and the Rerun viewer opens LeRobot v3 datasets
  natively (Rerun 0.28+).

Layout written (``<root>``)::

    meta/info.json                               LeRobot DatasetInfo (fps = control rate)
    meta/stats.json                              min/max/mean/std/count per float feature
    meta/tasks.parquet                           task string <-> task_index
    meta/episodes/chunk-000/file-000.parquet     one row per episode, + gad/* columns
    data/chunk-000/file-000.parquet              one frame per controller tick
    meta/wam_gad.json                            our manifest (format version, streams)
    streams/<name>/chunk-000/file-000.parquet    env_steps, tracking_frames, trackables,
                                                 trackable_samples, hand_samples, calibrations

Frames (``data/``) map the B.4.2 feedback packet onto LeRobot's names:
``observation.state`` = q, ``observation.velocity`` = qd,
``observation.effort`` = tau, ``action`` = qdes, ``action.velocity`` =
qddes, ``action.cartesian`` = wdes, ``action.cartesian_velocity`` = wddes,
and the exact ``controller.t`` (float64; LeRobot's ``timestamp`` is
float32 seconds from the episode start), ``controller.block``,
``controller.mode``. All values are float64, so nothing is rounded.
The other streams live under ``streams/`` (LeRobot readers ignore the
directory); ``meta/wam_gad.json`` marks a dataset this module can import
back without loss.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .. import codec
from ..errors import ExportError, GADError
from ..records import Calibration, ControllerTicks
from ..store import ExperimentRecord
from .layout import (CHUNK_FILE, CHUNKS_SIZE, CODEBASE_VERSION, DATA_FILE_SIZE_MB, FORMAT, FORMAT_VERSION, STREAMS,
                     TICK_FEATURES, VIDEO_FILE_SIZE_MB, ChunkedParquet, iso, list_of_points, vec, write_tasks)


@dataclass(frozen=True)
class ExportReport:
    root: Path
    episodes: int
    frames: int
    fps: int


def _tick_table(tk: ControllerTicks, episode_index: int, index0: int, task_index: int) -> pa.Table:
    k = len(tk)
    t0 = tk.t[0] if k else 0.0
    cols: dict[str, pa.Array] = {}
    for feat, fld in TICK_FEATURES:
        a = getattr(tk, fld)
        cols[feat] = vec(a, a.shape[1])
    cols["controller.t"] = pa.array(tk.t, pa.float64())
    cols["controller.block"] = pa.array(tk.block, pa.int64())
    cols["controller.mode"] = pa.array(tk.mode, pa.int64())
    cols["timestamp"] = pa.array((tk.t - t0).astype(np.float32), pa.float32())
    cols["frame_index"] = pa.array(np.arange(k, dtype=np.int64))
    cols["episode_index"] = pa.array(np.full(k, episode_index, np.int64))
    cols["index"] = pa.array(np.arange(index0, index0 + k, dtype=np.int64))
    cols["task_index"] = pa.array(np.full(k, task_index, np.int64))
    return pa.table(cols)


def _features(n: int) -> dict[str, dict[str, Any]]:
    joint = [f"joint{j + 1}" for j in range(n)]
    cart = ["w1", "w2", "w3", "w4"]
    f: dict[str, dict[str, Any]] = {}
    for feat, fld in TICK_FEATURES:
        names = cart if fld.startswith("w") else joint
        f[feat] = {"dtype": "float64", "shape": [len(names)], "names": names, "info": {"gad_field": fld}}
    f["controller.t"] = {"dtype": "float64", "shape": [1], "names": None}
    f["controller.block"] = {"dtype": "int64", "shape": [1], "names": None}
    f["controller.mode"] = {"dtype": "int64", "shape": [1], "names": None}
    for key, dtype in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                       ("index", "int64"), ("task_index", "int64")):
        f[key] = {"dtype": dtype, "shape": [1], "names": None}
    return f


class _Stats:
    """Running min/max/sum/sum-of-squares per float feature (NaN ignored)."""

    def __init__(self) -> None:
        self.acc: dict[str, dict[str, np.ndarray]] = {}

    def add(self, key: str, a: np.ndarray) -> None:
        a = np.asarray(a, np.float64).reshape(len(a), -1)
        if not len(a):
            return
        finite = np.isfinite(a)
        z = np.where(finite, a, 0.0)
        s = self.acc.setdefault(key, {"min": np.full(a.shape[1], np.inf), "max": np.full(a.shape[1], -np.inf),
                                      "sum": np.zeros(a.shape[1]), "sq": np.zeros(a.shape[1]),
                                      "count": np.zeros(a.shape[1])})
        s["min"] = np.minimum(s["min"], np.where(finite, a, np.inf).min(axis=0))
        s["max"] = np.maximum(s["max"], np.where(finite, a, -np.inf).max(axis=0))
        s["sum"] += z.sum(axis=0)
        s["sq"] += (z * z).sum(axis=0)
        s["count"] += finite.sum(axis=0)

    def to_json(self) -> dict[str, Any]:
        def clean(v: np.ndarray) -> list:
            return [None if not np.isfinite(x) else float(x) for x in v]

        out = {}
        for key, s in self.acc.items():
            c = np.maximum(s["count"], 1)
            mean = np.where(s["count"] > 0, s["sum"] / c, np.nan)
            std = np.sqrt(np.maximum(s["sq"] / c - mean ** 2, 0.0))
            out[key] = {"min": clean(np.where(s["count"] > 0, s["min"], np.nan)),
                        "max": clean(np.where(s["count"] > 0, s["max"], np.nan)),
                        "mean": clean(mean), "std": clean(np.where(s["count"] > 0, std, np.nan)),
                        "count": [int(s["count"].max()) if len(s["count"]) else 0]}
        return out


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
        "replay_of_uuid": replay_of_uuid,
    }


def _uuid_of(db, experiment_id: int | None) -> str | None:
    if experiment_id is None:
        return None
    try:
        return db.experiment(experiment_id).uuid
    except GADError:
        return None


def _fps_of(episodes_fps: list[float]) -> int:
    rates = sorted({round(f, 6) for f in episodes_fps if f})
    if len(rates) > 1:
        raise ExportError(f"the selected experiments have different control rates {rates} Hz; a LeRobot "
                          "dataset has one fps - export them separately")
    return int(round(rates[0])) if rates else 1


def export_lerobot(db, experiments: Sequence[int | str], out_dir: str | os.PathLike, *,
                   overwrite: bool = False, progress: bool = True, repo_id: str | None = None) -> ExportReport:
    """Export ``experiments`` (ids or uuids) from ``db`` to a LeRobot v3
    dataset at ``out_dir``. Written into a temporary sibling directory and
    renamed at the end, so a failure leaves no half-written dataset."""
    from tqdm import tqdm

    out = Path(out_dir).expanduser().absolute()
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise ExportError(f"{out} exists and is not empty (pass overwrite=True / --overwrite)")
    if not experiments:
        raise ExportError("no experiments selected for export")
    # Check everything before writing: all experiments exist, one dof, one fps.
    recs = [db.experiment(e) for e in experiments]
    dofs = {r.info.dof for r in recs if r.info.dof is not None and r.n_ticks}
    if len(dofs) > 1:
        raise ExportError(f"the selected experiments mix arms with {sorted(dofs)} joints; "
                          "a LeRobot dataset has one state shape - export them separately")
    n = dofs.pop() if dofs else 0
    fps = _fps_of([r.info.control_rate_hz for r in recs])
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        report = _write(db, recs, tmp, n, fps, progress, repo_id or out.name, tqdm)
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ExportReport(root=out, episodes=report[0], frames=report[1], fps=fps)


def _write(db, recs: list[ExperimentRecord], root: Path, n: int, fps: int, progress: bool, repo_id: str,
           tqdm) -> tuple[int, int]:
    data = ChunkedParquet(root, "data")
    streams = {name: ChunkedParquet(root, f"streams/{name}") for name in STREAMS}
    tasks: dict[str, int] = {}
    stats = _Stats()
    ep_rows: list[dict[str, Any]] = []
    calibrations: dict[str, Calibration] = {}
    index = 0
    robot_types = set()
    for e_idx, rec in enumerate(tqdm(recs, desc="export", unit="episode", disable=not progress)):
        ep = db.load_episode(rec.id)
        info = ep.info
        robot_types.add(info.robot)
        task = info.description or info.experiment_type
        task_index = tasks.setdefault(task, len(tasks))
        chunk, file = data.location()
        ticks = ep.ticks if ep.ticks is not None and len(ep.ticks) else None
        k = len(ticks) if ticks is not None else 0
        if ticks is not None:
            data.write(_tick_table(ticks, e_idx, index, task_index))
            for feat, fld in TICK_FEATURES:
                stats.add(feat, getattr(ticks, fld))
            stats.add("controller.t", ticks.t)
        if info.calibration is not None:
            calibrations[info.calibration.uuid] = info.calibration
        _write_streams(streams, e_idx, ep)
        ep_rows.append({
            "episode_index": e_idx, "tasks": [task], "length": k,
            "data/chunk_index": chunk, "data/file_index": file,
            "dataset_from_index": index, "dataset_to_index": index + k,
            "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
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
    # meta/episodes
    ep_path = root / "meta/episodes" / CHUNK_FILE.format(chunk_index=0, file_index=0)
    ep_path.parent.mkdir(parents=True, exist_ok=True)
    schema = pa.schema([("episode_index", pa.int64()), ("tasks", pa.list_(pa.string())), ("length", pa.int64()),
                        ("data/chunk_index", pa.int64()), ("data/file_index", pa.int64()),
                        ("dataset_from_index", pa.int64()), ("dataset_to_index", pa.int64()),
                        ("meta/episodes/chunk_index", pa.int64()), ("meta/episodes/file_index", pa.int64()),
                        ("gad/uuid", pa.string()), ("gad/experiment_type", pa.string()),
                        ("gad/source", pa.string()), ("gad/outcome", pa.string()), ("gad/object", pa.string()),
                        ("gad/policy", pa.string()), ("gad/created_at", pa.string()),
                        ("gad/experiment", pa.string()), ("gad/initial_observation", pa.binary())])
    pq.write_table(pa.Table.from_pylist(ep_rows, schema=schema), ep_path)
    write_tasks(root, tasks)
    robot_type = robot_types.pop() if len(robot_types) == 1 else None
    info_json = {
        "codebase_version": CODEBASE_VERSION, "robot_type": robot_type, "total_episodes": len(recs),
        "total_frames": index, "total_tasks": len(tasks), "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_SIZE_MB, "video_files_size_in_mb": VIDEO_FILE_SIZE_MB,
        "fps": fps, "splits": {"train": f"0:{len(recs)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet", "video_path": None,
        "features": _features(n or 1),
    }
    (root / "meta/info.json").write_text(json.dumps(info_json, indent=4))
    (root / "meta/stats.json").write_text(json.dumps(stats.to_json(), indent=4))
    manifest = {"format": FORMAT, "format_version": FORMAT_VERSION, "repo_id": repo_id, "dof": n or None,
                "schema_version": getattr(db, "version", None), "data_files": data.files,
                "streams": {name: w.files for name, w in streams.items()},
                "codec": "actions/observations: wam_gad.codec (.npy, or GADV1 for dict/tuple values)"}
    (root / "meta/wam_gad.json").write_text(json.dumps(manifest, indent=4))
    return len(recs), index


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
