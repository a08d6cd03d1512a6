"""What a replay needs from the database (thesis §3.4.1: experiments "can
later be ... replayed on the robot or in simulation"): the recorded commands
of an episode, and the distance between two joint trajectories. Running them
again is the simulation side's (:mod:`wam_env.resim`, ``wam db resim``).

* :func:`commands` (of an id; :func:`commands_of` an episode already
  loaded) — what was commanded: the environment id, its ``gym.make``
  kwargs, the reset seed and options, and the env actions.
* :func:`trajectory_distance` — RMS and maximum joint-position error between
  two tick streams, time-aligned.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .db import Database, Episode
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
    robot_config: dict = field(default_factory=dict)   # the recorded robot and step settings

    @property
    def replayable(self) -> bool:
        return self.env_id is not None and len(self.actions) > 0


def database(db: Any) -> Database:
    """``db`` itself if it is a Database, else the Database at that URL or path (None: the default)."""
    return db if isinstance(db, Database) else Database(db)


def commands(experiment_id: int | str, db: Any = None) -> ReplayCommands:
    """The recorded env actions of an experiment, with its env id, kwargs,
    seed and reset options. ``db`` is a Database, URL, path or None (default)."""
    return commands_of(database(db).load_episode(experiment_id))


def commands_of(ep: Episode) -> ReplayCommands:
    """The recorded commands of an episode already loaded."""
    i = ep.info
    return ReplayCommands(experiment_id=ep.id, env_id=i.env_id, env_module=i.env_module,
                          env_kwargs=dict(i.env_kwargs), max_episode_steps=i.extra.get("max_episode_steps"),
                          seed=i.seed, reset_options=i.reset_options, actions=ep.steps.action,
                          robot_config=dict(i.robot_config or {}))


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
