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
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from . import codec
from . import schema as S
from .db import Episode
from .errors import ExportError, GADError
from .records import (Calibration, ControllerTicks, EnvSteps, ExperimentInfo, HandSamples, Outcome, Source,
                      TrackableTrack, TrackingFrames, cartesian_width)
from .store import ExperimentRecord, as_utc

CODEBASE_VERSION = "v3.0"
FORMAT = "wam_gad-lerobot"
FORMAT_VERSION = 1
CHUNKS_SIZE = 1000
DATA_FILE_SIZE_MB = 100
VIDEO_FILE_SIZE_MB = 500
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
STREAMS = ("env_steps", "tracking_frames", "trackables", "trackable_samples", "hand_samples", "calibrations")

# (feature, ControllerTicks field)
_TICK_FEATURES = (("observation.state", "q"), ("observation.velocity", "qd"), ("observation.effort", "tau"),
                  ("action", "qdes"), ("action.velocity", "qddes"), ("action.cartesian", "wdes"),
                  ("action.cartesian_velocity", "wddes"))


@dataclass(frozen=True)
class ExportReport:
    root: Path
    episodes: int
    frames: int
    fps: int


def _vec(a: np.ndarray, width: int) -> pa.FixedSizeListArray:
    a = np.ascontiguousarray(a, dtype=np.float64).reshape(-1)
    return pa.FixedSizeListArray.from_arrays(pa.array(a, pa.float64()), width)


def _list_of_points(arrays: Sequence[np.ndarray], width: int = 3) -> pa.ListArray:
    """Variable-length lists of fixed-size points: one list per row."""
    offsets = np.zeros(len(arrays) + 1, np.int32)
    offsets[1:] = np.cumsum([a.shape[0] for a in arrays])
    flat = np.concatenate([np.asarray(a, np.float64).reshape(-1) for a in arrays]) if arrays else np.zeros(0)
    return pa.ListArray.from_arrays(pa.array(offsets), _vec(flat, width))


def _points(col: pa.ChunkedArray | pa.Array, width: int = 3) -> list[np.ndarray]:
    col = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    offsets = col.offsets.to_numpy()
    flat = col.values.values.to_numpy(zero_copy_only=False).reshape(-1, width)
    return [flat[offsets[j]:offsets[j + 1]].copy() for j in range(len(col))]


def _fsl(col: pa.ChunkedArray | pa.Array, width: int) -> np.ndarray:
    col = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    return col.values.to_numpy(zero_copy_only=False).reshape(-1, width).copy()


def _iso(dt: datetime | None) -> str | None:
    return None if dt is None else dt.isoformat()


def _from_iso(s: str | None) -> datetime | None:
    return None if s is None else as_utc(datetime.fromisoformat(s))


# --------------------------------------------------------------------------- writer

class _ChunkedParquet:
    """Parquet files under ``<root>/<prefix>/chunk-XXX/file-YYY.parquet``;
    a new file starts (between episodes) once one passes ``max_mb``."""

    def __init__(self, root: Path, prefix: str, max_mb: float = DATA_FILE_SIZE_MB):
        self.root, self.prefix, self.max_bytes = root, prefix, max_mb * 1024 * 1024
        self.chunk = self.file = 0
        self._writer: pq.ParquetWriter | None = None
        self._bytes = 0
        self.files: list[str] = []

    def location(self) -> tuple[int, int]:
        """(chunk_index, file_index) the next episode goes to."""
        if self._writer is not None and self._bytes >= self.max_bytes:
            self._close_file()
            self.file += 1
            if self.file == CHUNKS_SIZE:
                self.chunk, self.file = self.chunk + 1, 0
        return self.chunk, self.file

    def write(self, table: pa.Table) -> None:
        if self._writer is None:
            rel = f"{self.prefix}/" + CHUNK_FILE.format(chunk_index=self.chunk, file_index=self.file)
            path = self.root / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(path, table.schema)
            self.files.append(rel)
            self._bytes = 0
        self._writer.write_table(table)
        self._bytes += table.nbytes

    def _close_file(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def close(self) -> None:
        self._close_file()


def _tick_table(tk: ControllerTicks, episode_index: int, index0: int, task_index: int) -> pa.Table:
    k = len(tk)
    t0 = tk.t[0] if k else 0.0
    cols: dict[str, pa.Array] = {}
    for feat, fld in _TICK_FEATURES:
        a = getattr(tk, fld)
        cols[feat] = _vec(a, a.shape[1])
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
    for feat, fld in _TICK_FEATURES:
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
        "uuid": i.uuid, "created_at": _iso(i.created_at), "ended_at": _iso(rec.ended_at),
        "last_flush_at": _iso(rec.last_flush_at), "outcome": rec.outcome.value,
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
    data = _ChunkedParquet(root, "data")
    streams = {name: _ChunkedParquet(root, f"streams/{name}") for name in STREAMS}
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
            for feat, fld in _TICK_FEATURES:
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
            "gad/created_at": _iso(info.created_at),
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
    _write_tasks(root, tasks)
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


def _write_tasks(root: Path, tasks: dict[str, int]) -> None:
    """``meta/tasks.parquet`` as pandas writes LeRobot's DataFrame indexed
    by task string (pandas metadata included, so ``pd.read_parquet`` gives
    the same frame back)."""
    names = list(tasks)
    table = pa.table({"task_index": pa.array([tasks[t] for t in names], pa.int64()),
                      "task": pa.array(names, pa.string())})
    pandas_meta = {"index_columns": ["task"], "column_indexes": [{"name": None, "field_name": None,
                   "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
                   "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                                "numpy_type": "int64", "metadata": None},
                               {"name": "task", "field_name": "task", "pandas_type": "unicode",
                                "numpy_type": "object", "metadata": None}],
                   "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0"}
    table = table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    pq.write_table(table, root / "meta/tasks.parquet")


def _write_streams(streams: dict[str, _ChunkedParquet], e: int, ep) -> None:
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
            "frame_updated": pa.array(fr.frame_updated), "raw_markers": _list_of_points(fr.raw_markers)}))
    if fr.trackables:
        streams["trackables"].write(pa.table({
            "episode_index": pa.array(np.full(len(fr.trackables), e, np.int64)),
            "name": pa.array([tr.name for tr in fr.trackables]),
            "marker_base": _list_of_points([tr.marker_base for tr in fr.trackables])}))
        for tr in fr.trackables:
            streams["trackable_samples"].write(pa.table({
                "episode_index": pa.array(np.full(f, e, np.int64)), "frame_i": pa.array(np.arange(f)),
                "name": pa.array([tr.name] * f), "tracked": pa.array(tr.tracked),
                "position": _vec(tr.position, 3), "quaternion": _vec(tr.quaternion, 4),
                "marker_actual": _list_of_points(list(tr.marker_actual)),
                "marker_expected": _list_of_points(list(tr.marker_expected)),
                "marker_error": _list_of_points([m.reshape(-1, 1) for m in tr.marker_error], 1)}))
    h = ep.hand
    if len(h):
        streams["hand_samples"].write(pa.table({
            "episode_index": pa.array(np.full(len(h), e, np.int64)), "i": pa.array(np.arange(len(h))),
            "t": pa.array(h.t), "position": _vec(h.position, 4), "velocity": _vec(h.velocity, 4),
            "strain": _vec(h.strain, 3), "command": pa.array(list(h.command), pa.string())}))


def _calibration_table(cals: list[Calibration]) -> pa.Table:
    return pa.table({
        "uuid": [c.uuid for c in cals], "created_at": [_iso(c.created_at) for c in cals],
        "t_cam_base": pa.array([codec.encode_array(c.T_cam_base) for c in cals], pa.binary()),
        "err_mean": [c.err_mean for c in cals], "err_max": [c.err_max for c in cals],
        "residual": pa.array([codec.encode_array(c.residual) for c in cals], pa.binary()),
        "q": pa.array([codec.encode_array(c.q) for c in cals], pa.binary()),
        "p_cam": pa.array([codec.encode_array(c.p_cam) for c in cals], pa.binary()),
        "tracked_markers": pa.array([codec.encode_array(c.tracked_markers) for c in cals], pa.binary()),
        "marker3": pa.array([codec.encode_array(c.marker3) for c in cals], pa.binary()),
        "marker_failures": pa.array([c.marker_failures for c in cals], pa.int64()),
        "procedure": [json.dumps(c.procedure) for c in cals]})


# --------------------------------------------------------------------------- reader

def _read_all(root: Path, files: list[str]) -> pa.Table | None:
    tables = [pq.read_table(root / f) for f in files]
    return pa.concat_tables(tables) if tables else None


def _ranges(table: pa.Table | None, key: str = "episode_index") -> dict[int, tuple[int, int]]:
    """Contiguous row range of every episode (exports write them in order)."""
    if table is None or table.num_rows == 0:
        return {}
    e = table.column(key).to_numpy()
    starts = np.flatnonzero(np.r_[True, e[1:] != e[:-1]])
    ends = np.r_[starts[1:], len(e)]
    out = {}
    for s, t in zip(starts, ends):
        if int(e[s]) in out:
            raise ExportError(f"episode {int(e[s])} is not contiguous in its {key} stream")
        out[int(e[s])] = (int(s), int(t))
    return out


def read_lerobot(in_dir: str | os.PathLike) -> Iterator:
    """Yield every episode of a dataset written by :func:`export_lerobot`
    as a :class:`~wam_gad.db.Episode` (``record.id`` is -1: not stored)."""

    root = Path(in_dir).expanduser()
    man_path = root / "meta/wam_gad.json"
    if not man_path.is_file():
        if (root / "meta/info.json").is_file():
            raise ExportError(f"{root} is a LeRobot dataset but was not written by wam_gad "
                              "(no meta/wam_gad.json); only wam_gad exports import without loss")
        raise ExportError(f"{root} is not a LeRobot dataset (no meta/info.json)")
    try:
        man = json.loads(man_path.read_text())
        info_json = json.loads((root / "meta/info.json").read_text())
    except (OSError, ValueError) as e:
        raise ExportError(f"{root}: unreadable metadata ({e})") from e
    if man.get("format") != FORMAT or int(man.get("format_version", 0)) > FORMAT_VERSION:
        raise ExportError(f"{root}: format {man.get('format')} v{man.get('format_version')} is not "
                          f"{FORMAT} v<={FORMAT_VERSION}")
    try:
        episodes = pa.concat_tables([pq.read_table(p) for p in sorted((root / "meta/episodes").glob("*/*.parquet"))])
        data = _read_all(root, man["data_files"])
        st = {name: _read_all(root, files) for name, files in man["streams"].items()}
    except (OSError, pa.ArrowException) as e:
        raise ExportError(f"{root}: cannot read dataset files ({e})") from e
    n = man.get("dof") or 0
    data_r = _ranges(data)
    rng = {name: _ranges(t) for name, t in st.items() if name not in ("calibrations",)}
    cals = _read_calibrations(st.get("calibrations"))
    del info_json
    for row in episodes.to_pylist():
        e = row["episode_index"]
        meta = json.loads(row["gad/experiment"])
        cal = cals.get(meta.get("calibration_uuid")) if meta.get("calibration_uuid") else None
        if meta.get("calibration_uuid") and cal is None:
            raise ExportError(f"episode {e}: calibration {meta['calibration_uuid']} missing from the dataset")
        info = ExperimentInfo(
            experiment_type=meta["experiment_type"], description=meta["description"], source=Source(meta["source"]),
            robot=meta["robot"], dof=meta["dof"], with_hand=meta["with_hand"], robot_config=meta["robot_config"],
            controller=meta["controller"], gains=meta["gains"], control_rate_hz=meta["control_rate_hz"],
            env_id=meta["env_id"], env_module=meta["env_module"], env_kwargs=meta["env_kwargs"], seed=meta["seed"],
            reset_options=meta["reset_options"], policy=meta["policy"], object=meta["object"],
            handedness=meta["handedness"], calibration=cal, extra=meta["extra"], uuid=meta["uuid"],
            created_at=_from_iso(meta["created_at"]))
        ticks = _ticks_from(data, data_r.get(e), n) if n else None
        tracking = _tracking_from(st, rng, e)
        hand = _hand_from(st.get("hand_samples"), rng.get("hand_samples", {}).get(e))
        steps = _steps_from(st.get("env_steps"), rng.get("env_steps", {}).get(e))
        rec = ExperimentRecord(id=-1, info=info, outcome=Outcome(meta["outcome"]),
                               ended_at=_from_iso(meta["ended_at"]), last_flush_at=_from_iso(meta["last_flush_at"]),
                               n_ticks=len(ticks) if ticks is not None else 0, n_tracking=len(tracking),
                               n_hand=len(hand), n_steps=len(steps))
        obs = row["gad/initial_observation"]
        yield Episode(record=rec, ticks=ticks, tracking=tracking, hand=hand, steps=steps,
                      initial_observation=None if obs is None else codec.decode(obs),
                      replay_of_uuid=meta.get("replay_of_uuid"))


def _read_calibrations(t: pa.Table | None) -> dict[str, Calibration]:
    out = {}
    for r in (t.to_pylist() if t is not None else []):
        out[r["uuid"]] = Calibration(
            T_cam_base=codec.decode_array(r["t_cam_base"]), err_mean=r["err_mean"], err_max=r["err_max"],
            residual=codec.decode_array(r["residual"]), q=codec.decode_array(r["q"]),
            p_cam=codec.decode_array(r["p_cam"]), tracked_markers=codec.decode_array(r["tracked_markers"]),
            marker3=codec.decode_array(r["marker3"]), marker_failures=r["marker_failures"],
            procedure=json.loads(r["procedure"]), uuid=r["uuid"], created_at=_from_iso(r["created_at"]))
    return out


def _ticks_from(data: pa.Table | None, r: tuple[int, int] | None, n: int) -> ControllerTicks:
    if data is None or r is None:
        return ControllerTicks.empty(n)
    t = data.slice(r[0], r[1] - r[0])
    out = {fld: _fsl(t.column(feat), cartesian_width(n) if fld.startswith("w") else n) for feat, fld in _TICK_FEATURES}
    return ControllerTicks(t=t.column("controller.t").to_numpy(), block=t.column("controller.block").to_numpy(),
                           mode=t.column("controller.mode").to_numpy(), **out)


def _tracking_from(st: dict[str, pa.Table | None], rng: dict, e: int) -> TrackingFrames:
    fr_t, r = st.get("tracking_frames"), rng.get("tracking_frames", {}).get(e)
    if fr_t is None or r is None:
        return TrackingFrames(t=np.zeros(0), frame_updated=np.zeros(0, bool), raw_markers=())
    fr = fr_t.slice(r[0], r[1] - r[0])
    f = fr.num_rows
    tracks = []
    tb, rb = st.get("trackables"), rng.get("trackables", {}).get(e)
    ts, rs = st.get("trackable_samples"), rng.get("trackable_samples", {}).get(e)
    if tb is not None and rb is not None:
        trs = tb.slice(rb[0], rb[1] - rb[0])
        bases = _points(trs.column("marker_base"))
        samples = ts.slice(rs[0], rs[1] - rs[0]) if ts is not None and rs is not None else None
        for name, base in zip(trs.column("name").to_pylist(), bases):
            k = base.shape[0]
            sel = samples.filter(pc.equal(samples.column("name"), name)) if samples is not None else None
            if sel is None or sel.num_rows != f:
                raise ExportError(f"episode {e}: trackable {name!r} has {0 if sel is None else sel.num_rows} "
                                  f"samples for {f} frames")
            tracks.append(TrackableTrack(
                name=name, marker_base=base, tracked=sel.column("tracked").to_numpy(zero_copy_only=False),
                position=_fsl(sel.column("position"), 3), quaternion=_fsl(sel.column("quaternion"), 4),
                marker_actual=np.array(_points(sel.column("marker_actual"))).reshape(f, k, 3),
                marker_expected=np.array(_points(sel.column("marker_expected"))).reshape(f, k, 3),
                marker_error=np.array(_points(sel.column("marker_error"), 1)).reshape(f, k)))
    return TrackingFrames(t=fr.column("t").to_numpy(), frame_updated=fr.column("frame_updated").to_numpy(
        zero_copy_only=False), raw_markers=tuple(_points(fr.column("raw_markers"))), trackables=tuple(tracks))


def _hand_from(t: pa.Table | None, r: tuple[int, int] | None) -> HandSamples:
    if t is None or r is None:
        return HandSamples(t=np.zeros(0), position=np.zeros((0, 4)), velocity=np.zeros((0, 4)),
                           strain=np.zeros((0, 3)), command=())
    h = t.slice(r[0], r[1] - r[0])
    return HandSamples(t=h.column("t").to_numpy(), position=_fsl(h.column("position"), 4),
                       velocity=_fsl(h.column("velocity"), 4), strain=_fsl(h.column("strain"), 3),
                       command=tuple(h.column("command").to_pylist()))


def _steps_from(t: pa.Table | None, r: tuple[int, int] | None) -> EnvSteps:
    if t is None or r is None:
        return EnvSteps(t=np.zeros(0), action=(), reward=np.zeros(0), terminated=np.zeros(0, bool),
                        truncated=np.zeros(0, bool), observation=())
    s = t.slice(r[0], r[1] - r[0])
    return EnvSteps(t=s.column("t").to_numpy(), action=tuple(codec.decode(b) for b in s.column("action").to_pylist()),
                    reward=s.column("reward").to_numpy(),
                    terminated=s.column("terminated").to_numpy(zero_copy_only=False),
                    truncated=s.column("truncated").to_numpy(zero_copy_only=False),
                    observation=tuple(codec.decode(b) for b in s.column("observation").to_pylist()))


def import_lerobot(db, in_dir: str | os.PathLike, *, skip_existing: bool = False,
                   progress: bool = True) -> list[int]:
    """Import every episode of a :func:`export_lerobot` dataset into ``db``;
    returns the new experiment ids. Each episode is one transaction; an
    experiment whose uuid is already in ``db`` is refused (or skipped)."""
    from tqdm import tqdm

    import sqlalchemy as sa


    episodes = list(read_lerobot(in_dir))
    ids: list[int] = []
    for ep in tqdm(episodes, desc="import", unit="episode", disable=not progress):
        if skip_existing:
            with db.reading() as conn:
                if conn.execute(sa.select(S.experiment.c.id).where(S.experiment.c.uuid == ep.info.uuid)).scalar():
                    continue
        ids.append(db.insert_episode(ep))
    return ids
