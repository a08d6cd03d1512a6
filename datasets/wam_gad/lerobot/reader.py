"""Reading back a dataset :mod:`wam_gad.lerobot.export` wrote: every
episode as the database's :class:`~wam_gad.db.Episode`, without loss, and
importing it into a database."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from .. import codec
from .. import schema as S
from ..analysis.grasp import GraspSummary
from ..db import Episode
from ..errors import ExportError
from ..records import (Calibration, ControllerTicks, EnvSteps, ExperimentInfo, GraspContacts, HandSamples, Outcome,
                       Source, TrackableTrack, TrackingFrames, cartesian_width)
from ..store import ExperimentRecord
from .frames import MASKED, TICK_FEATURES, ticks_from_frames
from .layout import FORMAT, FORMAT_VERSION, from_iso, fsl, points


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
    level = man.get("level", "controller")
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
            created_at=from_iso(meta["created_at"]), study=meta.get("study"), study_cell=meta.get("study_cell"))
        if level == "controller":
            ticks = _ticks_from(data, data_r.get(e), n) if n else None
        else:
            ticks = _ticks_from(st.get("controller_ticks"), rng.get("controller_ticks", {}).get(e), n) if n else None
        tracking = _tracking_from(st, rng, e)
        hand = _hand_from(st.get("hand_samples"), rng.get("hand_samples", {}).get(e))
        steps = _steps_from(st.get("env_steps"), rng.get("env_steps", {}).get(e))
        contacts = _contacts_from(st.get("grasp_contacts"), rng.get("grasp_contacts", {}).get(e))
        grasp = meta.get("grasp")       # absent from datasets written before contacts were kept
        rec = ExperimentRecord(id=-1, info=info, outcome=Outcome(meta["outcome"]),
                               ended_at=from_iso(meta["ended_at"]), last_flush_at=from_iso(meta["last_flush_at"]),
                               n_ticks=len(ticks) if ticks is not None else 0, n_tracking=len(tracking),
                               n_hand=len(hand), n_steps=len(steps), n_contacts=len(contacts),
                               grasp=None if grasp is None else GraspSummary.from_json(grasp))
        obs = row["gad/initial_observation"]
        yield Episode(record=rec, ticks=ticks, tracking=tracking, hand=hand, steps=steps,
                      initial_observation=None if obs is None else codec.decode(obs),
                      replay_of_uuid=meta.get("replay_of_uuid"), contacts=contacts)


def _read_calibrations(t: pa.Table | None) -> dict[str, Calibration]:
    out = {}
    for r in (t.to_pylist() if t is not None else []):
        out[r["uuid"]] = Calibration(
            T_cam_base=codec.decode_array(r["t_cam_base"]), err_mean=r["err_mean"], err_max=r["err_max"],
            residual=codec.decode_array(r["residual"]), q=codec.decode_array(r["q"]),
            p_cam=codec.decode_array(r["p_cam"]), tracked_markers=codec.decode_array(r["tracked_markers"]),
            marker3=codec.decode_array(r["marker3"]), marker_failures=r["marker_failures"],
            procedure=json.loads(r["procedure"]), uuid=r["uuid"], created_at=from_iso(r["created_at"]))
    return out


def _ticks_from(data: pa.Table | None, r: tuple[int, int] | None, n: int) -> ControllerTicks:
    if data is None or r is None:
        return ControllerTicks.empty(n)
    t = data.slice(r[0], r[1] - r[0])
    w = cartesian_width(n)
    cols = {feat: fsl(t.column(feat), w if fld.startswith("w") else n) for feat, fld, _ in TICK_FEATURES}
    cols.update({m: fsl(t.column(m), w) for m in MASKED.values() if m in t.column_names})   # v1: NaN stored as is
    cols.update({c: t.column(c).to_numpy() for c in ("controller.t", "controller.block", "controller.mode")})
    return ticks_from_frames(cols)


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
        bases = points(trs.column("marker_base"))
        samples = ts.slice(rs[0], rs[1] - rs[0]) if ts is not None and rs is not None else None
        for name, base in zip(trs.column("name").to_pylist(), bases):
            k = base.shape[0]
            sel = samples.filter(pc.equal(samples.column("name"), name)) if samples is not None else None
            if sel is None or sel.num_rows != f:
                raise ExportError(f"episode {e}: trackable {name!r} has {0 if sel is None else sel.num_rows} "
                                  f"samples for {f} frames")
            tracks.append(TrackableTrack(
                name=name, marker_base=base, tracked=sel.column("tracked").to_numpy(zero_copy_only=False),
                position=fsl(sel.column("position"), 3), quaternion=fsl(sel.column("quaternion"), 4),
                marker_actual=np.array(points(sel.column("marker_actual"))).reshape(f, k, 3),
                marker_expected=np.array(points(sel.column("marker_expected"))).reshape(f, k, 3),
                marker_error=np.array(points(sel.column("marker_error"), 1)).reshape(f, k)))
    return TrackingFrames(t=fr.column("t").to_numpy(), frame_updated=fr.column("frame_updated").to_numpy(
        zero_copy_only=False), raw_markers=tuple(points(fr.column("raw_markers"))), trackables=tuple(tracks))


def _hand_from(t: pa.Table | None, r: tuple[int, int] | None) -> HandSamples:
    if t is None or r is None:
        return HandSamples(t=np.zeros(0), position=np.zeros((0, 4)), velocity=np.zeros((0, 4)),
                           strain=np.zeros((0, 3)), command=())
    h = t.slice(r[0], r[1] - r[0])
    return HandSamples(t=h.column("t").to_numpy(), position=fsl(h.column("position"), 4),
                       velocity=fsl(h.column("velocity"), 4), strain=fsl(h.column("strain"), 3),
                       command=tuple(h.column("command").to_pylist()))


def _contacts_from(t: pa.Table | None, r: tuple[int, int] | None) -> GraspContacts:
    if t is None or r is None:
        return GraspContacts.empty()
    c = t.slice(r[0], r[1] - r[0])
    return GraspContacts(t=c.column("t").to_numpy(), link=tuple(c.column("link").to_pylist()),
                         position=fsl(c.column("position"), 3), normal=fsl(c.column("normal"), 3),
                         force=fsl(c.column("force"), 3), friction=c.column("friction").to_numpy(),
                         torsion=c.column("torsion").to_numpy(), center=fsl(c.column("center"), 3),
                         length=c.column("length").to_numpy(),
                         **{n: c.column(n).to_numpy() for n in ("position_sd", "normal_sd", "force_sd")
                            if n in c.column_names})     # exports before schema 7 have none: exact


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
