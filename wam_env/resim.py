"""Re-simulation of a recorded episode (thesis §3.4.1: experiments "can later
be ... replayed on the robot or in simulation"; §1.1: experiment against
simulation): the recorded environment made again from its id and kwargs,
reset with the recorded seed and options, stepped with the recorded actions,
and its new joint trajectory compared with the stored one. ``wam db resim``.

An episode of the real test bed (``WAMGraspReal-v0``) is re-simulated in its
simulation twin (``WAMGrasp-v0``, the same task and settings): started where
the real one began (the reference its arm held at its first tick, ``arm_q``; the object
where the cameras saw it at the start, its nominal mass and friction) and
stepped with the same actions, each step as long as the real one ran (from
its command to the next: the host's time between steps, when the last move
runs on and the hand goes on closing, included). What differs is the divergence of the two
paths (issue 15, item 5): per joint over time, and of the object's pose (the
recorded tracked pose against the simulation's) — a table, and with
``--rerun FILE`` both overlaid in one Rerun recording.

It joins the database (:mod:`wam_gad`: the recorded commands, the distance,
the recorder) and the simulation (any registered Gymnasium environment,
``WAMGrasp-v0`` and the others once :mod:`wam_env` is imported), so it sits
with the ``wam`` commands on top of both layers.
"""

from __future__ import annotations

import argparse
import logging
import importlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np

from wam_gad.cli import db_option, guard, open_database
from wam_gad.errors import ReplayError
from wam_gad.gym_wrapper import RecordEpisodes
from wam_description.objects import OBJECTS
from wam_gad.records import ControllerTicks, TrackingFrames
from wam_gad.replay import ReplayCommands, TrajectoryDistance, commands_of, database, trajectory_distance

from .episode_video import EpisodeImages
from .rotations import matrix_from_quat, wxyz_to_xyzw

say = logging.getLogger("wam").info   # status lines: the program's voice (wam_env.cli; --quiet hides them)


def make_env(cmds: ReplayCommands, **overrides: Any):
    """``gymnasium.make`` the recorded environment (kwargs overridable)."""
    if cmds.env_id is None:
        raise ReplayError(f"experiment {cmds.experiment_id} has no environment id (a real-robot "
                          "recording?); it cannot be re-simulated")
    if cmds.env_id not in gym.registry and cmds.env_module:
        try:
            importlib.import_module(cmds.env_module)
        except ImportError as e:
            raise ReplayError(f"environment {cmds.env_id!r} is not registered and its module "
                              f"{cmds.env_module!r} cannot be imported: {e}") from e
    if cmds.env_id not in gym.registry:
        raise ReplayError(f"environment {cmds.env_id!r} is not registered with gymnasium")
    kwargs = {**cmds.env_kwargs, **overrides}
    if cmds.robot_config.get("description") is not None and "blend_steps" not in kwargs:
        # a WAM environment's episode steps as it was recorded: one from before blended
        # steps (issue 15) records no blend_steps and ran each step rest to rest
        kwargs["blend_steps"] = bool(cmds.robot_config.get("blend_steps", False))
    if cmds.max_episode_steps is not None and "max_episode_steps" not in kwargs:
        kwargs["max_episode_steps"] = cmds.max_episode_steps
    return gym.make(cmds.env_id, **kwargs)


SIM_TWIN = {"WAMGraspReal-v0": "WAMGrasp-v0"}      #: a real environment's simulation, the same task
REAL_ONLY_KWARGS = ("backend", "operator", "calibration")   # the lab's devices and camera: not the simulation's


@dataclass(frozen=True, eq=False)
class ObjectDivergence:
    """The object's pose in the re-simulation against the recorded one, at
    each re-simulated step's end (the recorded tracked frame nearest in time)."""

    t: np.ndarray               # (k,) s, the episode's clock
    recorded: np.ndarray        # (k, 3) m, base frame
    resimulated: np.ndarray     # (k, 3) m
    position_error: np.ndarray  # (k,) m
    rotation_error: np.ndarray  # (k,) rad

    def as_dict(self) -> dict[str, Any]:
        e = self.position_error
        return {"rms_mm": float(1e3 * np.sqrt(np.mean(e ** 2))), "max_mm": float(1e3 * e.max()),
                "final_mm": float(1e3 * e[-1]), "max_deg": float(np.degrees(self.rotation_error.max())),
                "n": int(len(e))}


@dataclass(frozen=True, eq=False)
class ResimResult:
    """A re-simulated episode: steps run, whether it ended before its actions
    did, the new ticks and their distance from the recorded ones; for a real
    episode, the simulation twin it ran in and the object's divergence."""

    experiment_id: int
    steps_run: int
    steps_recorded: int
    ended_early: bool
    distance: TrajectoryDistance | None
    new_ticks: ControllerTicks | None
    replay_experiment_id: int | None = None
    env_id: str | None = None
    recorded_ticks: ControllerTicks | None = None
    object_divergence: ObjectDivergence | None = None
    twin_of: str | None = None          # the real environment the episode ran in, re-simulated in its twin


def _tracked_object(tracking: TrackingFrames, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(t, position, rotation matrices) of the frames where ``name`` is tracked."""
    if name not in {tr.name for tr in tracking.trackables}:
        return None
    tr = tracking.track(name)
    keep = np.asarray(tr.tracked, bool) & np.isfinite(tr.position).all(axis=1) & np.isfinite(tr.quaternion).all(axis=1)
    if not keep.any():
        return None
    return tracking.t[keep], tr.position[keep], matrix_from_quat(wxyz_to_xyzw(tr.quaternion[keep]))


def real_step_frames(step_t: np.ndarray, mocap_hz: float) -> np.ndarray:
    """How many mocap frames each step of a real episode lasted, but its last:
    from its command to the next one's (its record's time, the last tick of
    its window, is that long after the last step's, whatever its window),
    rounded on the episode's clock so that the rounding does not add up
    (but for a step shorter than half a frame, which runs one)."""
    frames = np.round(np.asarray(step_t, float) * mocap_hz)
    return np.maximum(np.diff(frames), 1).astype(int)


def _first_move(ticks: ControllerTicks, threshold: float = 1e-4) -> float | None:
    """The time (s) of the first tick whose reference has left the first one's (rad); None: it never moves."""
    moved = np.flatnonzero(np.abs(ticks.qdes - ticks.qdes[0]).max(axis=1) > threshold)
    return float(ticks.t[moved[0]]) if len(moved) else None


def _shifted(ticks: ControllerTicks, offset: float, start: float) -> ControllerTicks:
    """The ticks from ``start + offset`` on, their times less ``offset``."""
    keep = ticks.t >= start + offset - 1e-9
    return ControllerTicks(**{k: (getattr(ticks, k)[keep] - offset if k == "t" else getattr(ticks, k)[keep])
                              for k in ticks.keys()})


def sim_twin(cmds: ReplayCommands, ep) -> tuple[ReplayCommands, str]:
    """A real episode's commands for its simulation twin: the same task and
    kwargs less the lab's, reset where the real episode began; and the object."""
    i = ep.info
    name = i.object
    if name is None or name not in OBJECTS:
        raise ReplayError(f"experiment {cmds.experiment_id} names no object of the library ({name!r})")
    if ep.ticks is None or not len(ep.ticks):
        raise ReplayError(f"experiment {cmds.experiment_id} has no controller ticks to start the simulation from")
    seen = _tracked_object(ep.tracking, name)
    if seen is None:
        raise ReplayError(f"experiment {cmds.experiment_id}: the {name} is never tracked; where it stood is unknown")
    _, p, R = seen
    spec = OBJECTS[name]
    yaw = float(np.arctan2(R[0, 1, 0], R[0, 0, 0]))
    options = {"object": name, "object_pose": (float(p[0, 0]), float(p[0, 1]), yaw),
               "object_mass": spec.nominal_mass, "object_friction": spec.nominal_friction,
               "arm_q": ep.ticks.qdes[0].tolist()}
    kwargs = {k: v for k, v in cmds.env_kwargs.items() if k not in REAL_ONLY_KWARGS}
    return replace(cmds, env_id=SIM_TWIN[cmds.env_id], env_module="wam_env", env_kwargs=kwargs,
                   reset_options=options), name


def object_divergence(recorded: TrackingFrames, name: str, t: np.ndarray, position: np.ndarray,
                      rotation: np.ndarray, offset: float = 0.0) -> ObjectDivergence | None:
    """The re-simulated object's pose at times ``t`` against the recorded
    tracked pose nearest in time to ``t + offset`` on the recorded clock."""
    seen = _tracked_object(recorded, name)
    if seen is None or not len(t):
        return None
    tr, pr, Rr = seen
    at = np.asarray(t, float) + offset
    i = np.clip(np.searchsorted(tr, at), 1, len(tr) - 1)
    i = np.where(np.abs(tr[i - 1] - at) <= np.abs(tr[i] - at), i - 1, i)
    cos = np.clip((np.einsum("kij,kij->k", Rr[i], rotation) - 1.0) / 2.0, -1.0, 1.0)   # trace(R_rᵀ R) = 1 + 2 cos θ
    return ObjectDivergence(t=np.asarray(t, float), recorded=pr[i], resimulated=np.asarray(position, float),
                            position_error=np.linalg.norm(position - pr[i], axis=1), rotation_error=np.arccos(cos))


def _ticks_of(info: Mapping[str, Any]) -> ControllerTicks | None:
    d = info.get("controller_ticks")
    return None if d is None else ControllerTicks.from_mapping(d)


def resimulate(experiment_id: int | str, db: Any = None, *, record: bool = False,
               env_overrides: Mapping[str, Any] | None = None) -> ResimResult:
    """Re-simulate a recorded episode and compare trajectories.

    The environment is made from the stored id/kwargs, reset with the
    stored seed and options, and stepped with the stored actions until they
    run out or the episode ends. With ``record`` the replay is itself
    recorded (``experiment_type="replay"``, ``replay_of`` = the original).
    """
    d = database(db)
    episode = d.load_episode(experiment_id)          # once: its commands and what they are compared with
    cmds = commands_of(episode)
    if not cmds.replayable:
        raise ReplayError(f"experiment {cmds.experiment_id} has no environment id or no recorded actions")
    name, real = None, None
    if cmds.env_id in SIM_TWIN:
        real = cmds.env_id
        cmds, name = sim_twin(cmds, episode)
    env = make_env(cmds, **dict(env_overrides or {}))
    if record:
        env = RecordEpisodes(env, db=d, experiment_type="replay",
                             description=f"replay of experiment {cmds.experiment_id}",
                             policy=f"replay of {cmds.experiment_id}", info={"replay_of": cmds.experiment_id},
                             auto_seed=False)
    recorded = episode.ticks
    batches: list[ControllerTicks] = []
    poses: list[tuple[float, np.ndarray, np.ndarray]] = []      # the twin's object: (t, position, rotation)

    def object_pose(info: Mapping[str, Any]) -> None:
        gt = info.get("ground_truth")
        if name is not None and gt is not None and "object_position" in gt:
            poses.append((float(gt["time"]), np.asarray(gt["object_position"], float),
                          matrix_from_quat(np.asarray(gt["object_quaternion"], float))))
    try:
        _obs, info = env.reset(seed=cmds.seed, options=cmds.reset_options)
        if (tk := _ticks_of(info)) is not None:
            batches.append(tk)
        object_pose(info)
        steps = 0
        done = False
        lasting = real_step_frames(episode.steps.t, env.unwrapped.cfg.mocap_hz) if real is not None else None
        for k, a in enumerate(cmds.actions):
            if lasting is not None and k < len(lasting):
                env.unwrapped.set_next_step_duration(lasting[k] / env.unwrapped.cfg.mocap_hz)
            _obs, _r, term, trunc, info = env.step(a)
            steps += 1
            if (tk := _ticks_of(info)) is not None:
                batches.append(tk)
            object_pose(info)
            if term or trunc:
                done = True
                break
        rid = env.experiment_id if record else None
    finally:
        env.close()
    new = ControllerTicks.concat(batches) if batches else None
    offset = 0.0
    if real is not None and recorded is not None and new is not None and len(new) and len(recorded):
        # the real episode's clock runs on wall time, and its first command went out when the
        # policy first answered: the two paths are aligned where the arm's reference first moves
        # (where either never moves, at their starts), and compared from their common start
        moves = _first_move(recorded), _first_move(new)
        offset = moves[0] - moves[1] if None not in moves else float(recorded.t[0] - new.t[0])
        start = max(float(new.t[0]), float(recorded.t[0]) - offset)
        recorded, new = _shifted(recorded, offset, start), _shifted(new, 0.0, start)
    dist = None
    if new is not None and recorded is not None and len(new) and len(recorded):
        dist = trajectory_distance(recorded, new)
    drift = None
    if poses:   # on the twin's clock, as the ticks
        drift = object_divergence(episode.tracking, name, np.array([p[0] for p in poses]),
                                  np.array([p[1] for p in poses]), np.array([p[2] for p in poses]), offset)
    return ResimResult(experiment_id=cmds.experiment_id, steps_run=steps, steps_recorded=len(cmds.actions),
                       ended_early=done and steps < len(cmds.actions), distance=dist, new_ticks=new,
                       replay_experiment_id=rid, env_id=cmds.env_id, recorded_ticks=recorded,
                       object_divergence=drift, twin_of=real)


def divergence_table(res: ResimResult, every_s: float = 0.5) -> str:
    """The divergence over time, one row per ``every_s``: the joints' error
    (re-simulated − recorded, rad) and the object's (mm, degrees)."""
    new, rec = res.new_ticks, res.recorded_ticks
    if new is None or rec is None or not len(new) or not len(rec):
        return ""
    tr, tn = rec.t - rec.t[0], new.t - new.t[0]
    n = rec.q.shape[1]
    cols = [f"{'t (s)':>6}"] + [f"{f'J{j + 1} (rad)':>10}" for j in range(n)]
    od = res.object_divergence
    if od is not None:
        cols += [f"{'object (mm)':>12}", f"{'(deg)':>7}"]
    rows = ["  ".join(cols)]
    for t in np.arange(0.0, min(tr[-1], tn[-1]) + 1e-9, every_s):
        i = int(np.searchsorted(tr, t))
        row = [f"{t:6.2f}"] + [f"{np.interp(tr[i], tn, new.q[:, j]) - rec.q[i, j]:+10.4f}" for j in range(n)]
        if od is not None:
            k = int(np.argmin(np.abs(od.t - rec.t[0] - t)))
            row += [f"{1e3 * od.position_error[k]:12.1f}", f"{np.degrees(od.rotation_error[k]):7.2f}"]
        rows.append("  ".join(row))
    return "\n".join(rows)


def save_overlay(res: ResimResult, path: str) -> None:
    """Both paths in one Rerun recording: each joint's recorded and
    re-simulated position on one plot, the object's tracked and re-simulated
    position per axis, and their paths in 3-D."""
    import rerun as rr        # the viz extra, needed only for this file

    rec = rr.RecordingStream(f"wam-resim-{res.experiment_id}")
    rec.save(path)
    for label, tk in (("recorded", res.recorded_ticks), ("resimulated", res.new_ticks)):
        if tk is None or not len(tk):
            continue
        times = [rr.TimeColumn("time", duration=tk.t - tk.t[0])]
        for j in range(tk.q.shape[1]):
            rec.send_columns(f"plots/joint{j + 1}/{label}", indexes=times,
                             columns=rr.Scalars.columns(scalars=tk.q[:, j]))
    od = res.object_divergence
    if od is not None:
        t0 = res.recorded_ticks.t[0] if res.recorded_ticks is not None and len(res.recorded_ticks) else 0.0
        times = [rr.TimeColumn("time", duration=od.t - t0)]
        for label, p in (("recorded", od.recorded), ("resimulated", od.resimulated)):
            for k, axis in enumerate("xyz"):
                rec.send_columns(f"plots/object_{axis}/{label}", indexes=times,
                                 columns=rr.Scalars.columns(scalars=p[:, k]))
            rec.log(f"world/object_path/{label}", rr.LineStrips3D([p], colors=[[80, 160, 255] if label == "recorded"
                                                                                else [255, 140, 0]]), static=True)
        rec.send_columns("plots/object_error_mm", indexes=times,
                         columns=rr.Scalars.columns(scalars=1e3 * od.position_error))
    rec.flush()


def cmd_resim(a: argparse.Namespace) -> int:
    with open_database(a, write=a.record) as db:
        res = resimulate(a.id, db, record=a.record)
    if a.rerun:
        save_overlay(res, a.rerun)
    d = {"experiment_id": res.experiment_id, "env_id": res.env_id, "steps_run": res.steps_run,
         "steps_recorded": res.steps_recorded, "ended_early": res.ended_early, "twin_of": res.twin_of,
         "replay_experiment_id": res.replay_experiment_id,
         "distance": res.distance.as_dict() if res.distance else None,
         "object": res.object_divergence.as_dict() if res.object_divergence else None}
    if a.json:
        print(json.dumps(d, indent=2))
        return 0
    say(f"replayed experiment {res.experiment_id} in {res.env_id}: {res.steps_run}/{res.steps_recorded} steps"
        + (" (episode ended early)" if res.ended_early else ""))
    if res.distance:
        say(f"joint-position error vs recorded: RMS {res.distance.rms:.3e} rad, max {res.distance.max:.3e} rad "
            f"over {res.distance.n_aligned} ticks ({res.distance.span_s:.3f} s); per joint RMS "
            + ", ".join(f"J{j + 1} {x:.2e}" for j, x in enumerate(res.distance.per_joint_rms)))
    if res.object_divergence:
        o = res.object_divergence.as_dict()
        say(f"object vs its tracked pose: RMS {o['rms_mm']:.1f} mm, max {o['max_mm']:.1f} mm, at the end "
            f"{o['final_mm']:.1f} mm; rotation max {o['max_deg']:.2f}°")
    if a.table or res.twin_of:
        print(divergence_table(res))
    if a.rerun:
        say(f"saved the overlay to {a.rerun} (open it with: rerun {a.rerun})")
    if res.replay_experiment_id:
        say(f"recorded as experiment {res.replay_experiment_id}")
    return 0


def add_db_commands(db_subparsers) -> None:
    """Add ``resim`` to ``wam db``, and give ``wam db export`` its camera
    images (rendered here, on the simulation side: :mod:`wam_env.episode_video`)."""
    db_subparsers.choices["export"].set_defaults(image_source=EpisodeImages)
    s = db_subparsers.add_parser("resim", help="re-simulate an experiment with its recorded actions and report the "
                                               "error")
    s.add_argument("id")
    s.add_argument("--record", action="store_true", help="record the replay as a new experiment")
    s.add_argument("--table", action="store_true",
                   help="print the divergence over time (default: for a real-path episode)")
    s.add_argument("--rerun", metavar="FILE.rrd", default=None,
                   help="save the recorded and re-simulated paths overlaid in one Rerun recording")
    s.add_argument("--json", action="store_true")
    db_option(s)
    s.set_defaults(func=guard(cmd_resim))
