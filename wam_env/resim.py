"""Re-simulation of a recorded episode (thesis §3.4.1: experiments "can later
be ... replayed on the robot or in simulation"; §1.1: experiment against
simulation): the recorded environment made again from its id and kwargs,
reset with the recorded seed and options, stepped with the recorded actions,
and its new joint trajectory compared with the stored one. ``wam db resim``.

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
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from wam_gad.cli import db_option, guard, open_database
from wam_gad.errors import ReplayError
from wam_gad.gym_wrapper import RecordEpisodes
from wam_gad.records import ControllerTicks
from wam_gad.replay import ReplayCommands, TrajectoryDistance, commands, database, trajectory_distance

from .episode_video import EpisodeImages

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
    if cmds.max_episode_steps is not None and "max_episode_steps" not in kwargs:
        kwargs["max_episode_steps"] = cmds.max_episode_steps
    return gym.make(cmds.env_id, **kwargs)


@dataclass(frozen=True, eq=False)
class ResimResult:
    """A re-simulated episode: steps run, whether it ended before its actions
    did, the new ticks and their distance from the recorded ones."""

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


def resimulate(experiment_id: int | str, db: Any = None, *, record: bool = False,
               env_overrides: Mapping[str, Any] | None = None) -> ResimResult:
    """Re-simulate a recorded episode and compare trajectories.

    The environment is made from the stored id/kwargs, reset with the
    stored seed and options, and stepped with the stored actions until they
    run out or the episode ends. With ``record`` the replay is itself
    recorded (``experiment_type="replay"``, ``replay_of`` = the original).
    """
    d = database(db)
    cmds = commands(experiment_id, d)
    if not cmds.replayable:
        raise ReplayError(f"experiment {cmds.experiment_id} has no environment id or no recorded actions")
    env = make_env(cmds, **dict(env_overrides or {}))
    if record:
        env = RecordEpisodes(env, db=d, experiment_type="replay",
                             description=f"replay of experiment {cmds.experiment_id}",
                             policy=f"replay of {cmds.experiment_id}", info={"replay_of": cmds.experiment_id},
                             auto_seed=False)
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
    return ResimResult(experiment_id=cmds.experiment_id, steps_run=steps, steps_recorded=len(cmds.actions),
                        ended_early=done and steps < len(cmds.actions), distance=dist, new_ticks=new,
                        replay_experiment_id=rid)


def cmd_resim(a: argparse.Namespace) -> int:
    with open_database(a, write=a.record) as db:
        res = resimulate(a.id, db, record=a.record)
    d = {"experiment_id": res.experiment_id, "steps_run": res.steps_run, "steps_recorded": res.steps_recorded,
         "ended_early": res.ended_early, "replay_experiment_id": res.replay_experiment_id,
         "distance": res.distance.as_dict() if res.distance else None}
    if a.json:
        print(json.dumps(d, indent=2))
    else:
        say(f"replayed experiment {res.experiment_id}: {res.steps_run}/{res.steps_recorded} steps"
              + (" (episode ended early)" if res.ended_early else ""))
        if res.distance:
            say(f"joint-position error vs recorded: RMS {res.distance.rms:.3e} rad, max {res.distance.max:.3e} rad "
                  f"over {res.distance.n_aligned} ticks ({res.distance.span_s:.3f} s)")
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
    s.add_argument("--json", action="store_true")
    db_option(s)
    s.set_defaults(func=guard(cmd_resim))
