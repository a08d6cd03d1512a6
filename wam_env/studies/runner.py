"""Run a grasp study (``wam experiment run``): every cell of its grid as one
recorded episode, resumable.

The study is a row of the grasp database (its name, the spec as parsed and
as written); each episode names the study and its cell. Running a spec again
resumes it: a cell with a finished episode is skipped, and an episode an
interruption left incomplete is marked (excluded from analyses, labelled
``interrupted``) and its cell run again, so no cell ends with two finished
episodes. A spec whose name exists with another grid is refused (give the
study a new name).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from wam_description.objects import OBJECTS
from wam_gad import Database, ExperimentFilter, Outcome, RecordEpisodes, StudyRecord, StudyNotFoundError
from wam_gad.study_report import INTERRUPTED

from ..errors import EnvConfigError
from ..policies import load_policy
from .spec import StudySpec, cell_key

say = logging.getLogger("wam").info
EXPERIMENT_TYPE = "study"


class TrackingError(gym.ObservationWrapper):
    """The tracked object position the policy sees, off by ``offset`` (m, base
    frame): a pose perturbation of the grasp. It shifts every entry derived
    from the tracked position: the observation's object position and object −
    tool, the achieved goal (the tracked position) and the desired goal (0.1 m
    above the tracked rest). The recorder, inside, keeps what the environment
    observed."""

    def __init__(self, env: gym.Env, offset_m: np.ndarray):
        super().__init__(env)
        self.offset = np.zeros(3)
        self.offset[:2] = offset_m
        n = env.unwrapped.n
        self._pos = slice(2 * n + 13, 2 * n + 16)     # tracked object position (WAMGraspEnv's layout)
        self._rel = slice(2 * n + 20, 2 * n + 23)     # object − tool

    def observation(self, obs):
        if not self.offset.any():
            return obs
        o = obs["observation"].copy()
        o[self._pos] += self.offset
        o[self._rel] += self.offset
        return {**obs, "observation": o, "achieved_goal": obs["achieved_goal"] + self.offset,
                "desired_goal": obs["desired_goal"] + self.offset}


@dataclass
class RunSummary:
    study: StudyRecord
    cells: int
    skipped: int
    run: int
    successes: int
    interrupted_marked: int


def open_study(db: Database, spec: StudySpec, *, kind: str = "study") -> StudyRecord:
    """The study of ``spec``'s name (checked to be the same grid), or a new
    one. ``spec`` is anything with a ``name``, ``to_json()`` and ``text``
    (a collection's spec too: :mod:`wam_env.collect`, ``kind="collection"``)."""
    try:
        found = db.study(spec.name)
    except StudyNotFoundError:
        found = None
    if found is None or found.name != spec.name:      # (a name is never all digits: spec.parse_spec)
        return db.add_study(spec.name, spec.to_json(), spec.text)
    mine = spec.to_json()
    if found.spec != mine:
        changed = sorted(k for k in set(found.spec) | set(mine) if found.spec.get(k) != mine.get(k))
        raise EnvConfigError(f"{kind} {spec.name!r} (id {found.id}) exists with another spec (differs in "
                             f"{', '.join(changed)}): give this spec a new name to start a new {kind}")
    return found


def finished_cells(db: Database, study: StudyRecord) -> tuple[set[str], list[int]]:
    """Keys of the cells with a finished episode (a success or a failure), and
    the ids of those an interruption cut short not yet marked: left incomplete
    (a kill) or aborted (Ctrl-C closes the open episode as aborted; a study's
    episode always runs to its end otherwise)."""
    done, stale = set(), []
    for r in db.experiments(ExperimentFilter(study=study.uuid)):
        if r.outcome in (Outcome.SUCCESS, Outcome.FAILURE) and r.info.study_cell is not None:
            done.add(cell_key(r.info.study_cell))
        elif r.outcome in (Outcome.INCOMPLETE, Outcome.ABORTED) and INTERRUPTED not in r.labels:
            stale.append(r.id)
    return done, stale


def mark_interrupted(db: Database, ids) -> None:
    """Episodes an interruption cut short: kept, but out of analyses."""
    for eid in ids:
        db.set_excluded(eid, True)
        db.set_labels(eid, [INTERRUPTED])


def run_study(db: Database, spec: StudySpec, *, progress: bool = True,
              on_episode: Callable[[dict, bool], None] | None = None) -> RunSummary:
    """Run (or resume) ``spec``'s study into ``db``. Interrupted (Ctrl-C), the
    episode it cut short is marked before the interruption goes on."""
    # the environment is made before the study is recorded: a bad env or env_kwargs is refused first
    env, rec = _make(spec, spec.objects[0]), None
    try:
        study = open_study(db, spec)
        done, stale = finished_cells(db, study)
        mark_interrupted(db, stale)
        cells = spec.cells()
        todo = [c for c in cells if cell_key(c) not in done]
        say(f"study {study.name!r} (id {study.id}): {len(cells)} episodes, {len(cells) - len(todo)} done"
            + (f", {len(stale)} interrupted ones marked" if stale else "") + f"; running {len(todo)}")
        rec, env = _recorder(db, spec, env), None
        current, policies, successes = spec.objects[0], {}, 0
        for cell in tqdm(todo, desc=f"study {study.name}", unit="episode", disable=not progress, mininterval=1.0):
            if cell["object"] != current:          # cells are object-major: one environment per object
                old, rec = rec, None
                old.close()
                env = _make(spec, cell["object"])
                rec, env = _recorder(db, spec, env), None
                current, policies = cell["object"], {}
            key = (cell["policy"], cell["approach"])
            if key not in policies:
                params = spec.approach(cell["approach"]).script_parameters() if cell["policy"] == "scripted" else None
                policies[key] = load_policy(cell["policy"], rec, params=params)
            policy = policies[key]
            seen = TrackingError(rec, np.asarray(cell["pose_error_mm"], float) / 1000.0)
            rec.set_episode_info(study=study.uuid, study_cell=cell, policy=policy.name)
            options = {}
            if cell["mass_scale"] is not None:
                options["object_mass"] = cell["mass_scale"] * OBJECTS[cell["object"]].nominal_mass
            if cell["friction"] is not None:
                options["object_friction"] = cell["friction"]
            obs, info = seen.reset(seed=cell["seed"], options=options or None)
            policy.start(info)
            while True:
                obs, _, term, trunc, info = seen.step(policy.act(obs, info))
                if term or trunc:
                    break
            ok = bool(info.get("is_success"))
            successes += ok
            if on_episode is not None:
                on_episode(cell, ok)
    except BaseException:
        if rec is not None:
            cut = rec.experiment_id
            rec.close()
            if cut is not None and db.experiment(cut).outcome not in (Outcome.SUCCESS, Outcome.FAILURE):
                mark_interrupted(db, [cut])
        elif env is not None:
            env.close()
        raise
    rec.close()
    return RunSummary(study, len(cells), len(cells) - len(todo), len(todo), successes, len(stale))


def _recorder(db: Database, spec: StudySpec, env: gym.Env) -> RecordEpisodes:
    """``env`` recorded into ``db`` (closed if the recorder cannot be made)."""
    try:
        return RecordEpisodes(env, db, experiment_type=EXPERIMENT_TYPE,
                              description=spec.description or f"study {spec.name}")
    except BaseException:
        env.close()
        raise


def _make(spec: StudySpec, obj: str) -> gym.Env:
    try:
        return gym.make(spec.env, objects=(obj,), **spec.env_kwargs)
    except (gym.error.Error, TypeError) as e:
        raise EnvConfigError(f"env {spec.env!r} with env_kwargs {spec.env_kwargs}: {e}") from None


__all__ = ["EXPERIMENT_TYPE", "INTERRUPTED", "RunSummary", "TrackingError", "finished_cells", "mark_interrupted",
           "open_study", "run_study"]
