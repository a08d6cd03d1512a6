"""Replay: drive the simulated environment with a recorded episode's commands
and measure how far the new trajectory is from the recorded one (issue 5,
item 5; thesis §3.4.1: experiments "can later be ... replayed on the robot or
in simulation").

* :func:`commands` — what was commanded: the environment id, its
  ``gym.make`` kwargs, the reset seed and options, and the env actions.
* :func:`make_env` — ``gymnasium.make(env_id, **kwargs)`` for any registered
  id (importing the recorded module first if the id is not registered yet).
* :func:`trajectory_distance` — RMS and maximum joint-position error between
  two tick streams, time-aligned.
* :func:`replay` — all three: reset with the recorded seed, step through the
  recorded actions, compare the new ticks with the stored ones (and
  optionally record the replay, linked by ``experiment.replay_of``).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ReplayError
from .records import ControllerTicks


@dataclass(frozen=True)
class ReplayCommands:
    """Everything needed to re-run one recorded episode in simulation."""

    experiment_id: int
    env_id: str | None
    env_module: str | None
    env_kwargs: dict
    max_episode_steps: int | None
    seed: int | None
    reset_options: dict | None
    actions: tuple[Any, ...]

    @property
    def replayable(self) -> bool:
        return self.env_id is not None and len(self.actions) > 0


def _db(db: Any):
    from .db import Database

    return db if isinstance(db, Database) else Database(db)


def commands(experiment_id: int | str, db: Any = None) -> ReplayCommands:
    """The recorded env actions of an experiment, with its env id, kwargs,
    seed and reset options. ``db`` is a Database, URL, path or None (default)."""
    d = _db(db)
    ep = d.load_episode(experiment_id)
    i = ep.info
    return ReplayCommands(experiment_id=ep.id, env_id=i.env_id, env_module=i.env_module,
                          env_kwargs=dict(i.env_kwargs), max_episode_steps=i.extra.get("max_episode_steps"),
                          seed=i.seed, reset_options=i.reset_options, actions=ep.steps.action)


def make_env(cmds: ReplayCommands, **overrides: Any):
    """``gymnasium.make`` the recorded environment (kwargs overridable)."""
    import gymnasium as gym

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
    if cmds.max_episode_steps is not None and "max_episode_steps" not in kwargs:
        kwargs["max_episode_steps"] = cmds.max_episode_steps
    return gym.make(cmds.env_id, **kwargs)


@dataclass(frozen=True)
class TrajectoryDistance:
    """Joint-position error of a new trajectory against a recorded one (rad).

    ``rms`` is over all aligned ticks and joints, ``max`` the largest
    absolute error; ``per_joint_*`` the same for each joint; ``n_aligned``
    the number of recorded ticks inside the common time span.
    """

    rms: float
    max: float
    per_joint_rms: np.ndarray
    per_joint_max: np.ndarray
    n_aligned: int
    span_s: float

    def as_dict(self) -> dict[str, Any]:
        return {"rms": self.rms, "max": self.max, "per_joint_rms": self.per_joint_rms.tolist(),
                "per_joint_max": self.per_joint_max.tolist(), "n_aligned": self.n_aligned, "span_s": self.span_s}


def trajectory_distance(recorded: ControllerTicks, new: ControllerTicks) -> TrajectoryDistance:
    """RMS and maximum of q_new - q_recorded over time-aligned ticks.

    Both streams' times are taken relative to their first tick; the new
    joint positions are linearly interpolated at the recorded tick times
    that fall inside the common span (so different control rates, or a
    replay that ends early, still compare like with like; identical streams
    give exactly 0).
    """
    if recorded.n_joints != new.n_joints:
        raise ReplayError(f"cannot compare a {recorded.n_joints}-joint trajectory with a {new.n_joints}-joint one")
    if len(recorded) == 0 or len(new) == 0:
        raise ReplayError("cannot compare trajectories: one of them has no controller ticks")
    tr = recorded.t - recorded.t[0]
    tn = new.t - new.t[0]
    if np.any(np.diff(tn) <= 0):
        raise ReplayError("the new trajectory's tick times are not strictly increasing")
    span = min(tr[-1], tn[-1])
    sel = tr <= span + 1e-12
    err = np.stack([np.interp(tr[sel], tn, new.q[:, j]) - recorded.q[sel, j] for j in range(new.n_joints)], axis=1)
    a = np.abs(err)
    return TrajectoryDistance(rms=float(np.sqrt(np.mean(err ** 2))), max=float(a.max()),
                              per_joint_rms=np.sqrt(np.mean(err ** 2, axis=0)), per_joint_max=a.max(axis=0),
                              n_aligned=int(sel.sum()), span_s=float(span))


@dataclass(frozen=True, eq=False)
class ReplayResult:
    experiment_id: int
    steps_run: int
    steps_recorded: int
    ended_early: bool
    distance: TrajectoryDistance | None
    new_ticks: ControllerTicks | None
    replay_experiment_id: int | None = None


def _ticks_of(info: Mapping[str, Any]) -> ControllerTicks | None:
    d = info.get("controller_ticks")
    return None if d is None else ControllerTicks.from_mapping(d)


def replay(experiment_id: int | str, db: Any = None, *, record: bool = False,
           env_overrides: Mapping[str, Any] | None = None) -> ReplayResult:
    """Re-simulate a recorded episode and compare trajectories.

    The environment is made from the stored id/kwargs, reset with the
    stored seed and options, and stepped with the stored actions until they
    run out or the episode ends. With ``record`` the replay is itself
    recorded (``experiment_type="replay"``, ``replay_of`` = the original).
    """
    d = _db(db)
    cmds = commands(experiment_id, d)
    if not cmds.replayable:
        raise ReplayError(f"experiment {cmds.experiment_id} has no environment id or no recorded actions")
    env = make_env(cmds, **dict(env_overrides or {}))
    if record:
        from .gym_wrapper import RecordEpisodes

        env = RecordEpisodes(env, db=d, experiment_type="replay",
                             description=f"replay of experiment {cmds.experiment_id}",
                             info={"replay_of": cmds.experiment_id}, auto_seed=False)
    recorded = d.load_episode(cmds.experiment_id).ticks
    batches: list[ControllerTicks] = []
    try:
        _obs, info = env.reset(seed=cmds.seed, options=cmds.reset_options)
        if (tk := _ticks_of(info)) is not None:
            batches.append(tk)
        steps = 0
        done = False
        for a in cmds.actions:
            _obs, _r, term, trunc, info = env.step(a)
            steps += 1
            if (tk := _ticks_of(info)) is not None:
                batches.append(tk)
            if term or trunc:
                done = True
                break
        rid = env.experiment_id if record else None
    finally:
        env.close()
    new = ControllerTicks.concat(batches) if batches else None
    dist = None
    if new is not None and recorded is not None and len(new) and len(recorded):
        dist = trajectory_distance(recorded, new)
    return ReplayResult(experiment_id=cmds.experiment_id, steps_run=steps, steps_recorded=len(cmds.actions),
                        ended_early=done and steps < len(cmds.actions), distance=dist, new_ticks=new,
                        replay_experiment_id=rid)
