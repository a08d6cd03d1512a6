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

import wam_env  # noqa: F401  (registers the environments)
from wam_description.objects import OBJECTS
from wam_gad import Database, ExperimentFilter, Outcome, RecordEpisodes, StudyRecord, StudyNotFoundError

from ..errors import EnvConfigError
from ..policies import load_policy
from .spec import StudySpec, cell_key

say = logging.getLogger("wam").info
EXPERIMENT_TYPE = "study"
INTERRUPTED = "interrupted"


class TrackingError(gym.ObservationWrapper):
    """The tracked object position the policy sees, off by ``offset`` (m, base
    frame): a pose perturbation of the grasp (the recorder, inside, keeps
    what the environment observed)."""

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
        return {**obs, "observation": o}


@dataclass
class RunSummary:
    study: StudyRecord
    cells: int
    skipped: int
    run: int
    successes: int
    interrupted_marked: int


def open_study(db: Database, spec: StudySpec) -> StudyRecord:
    """The study of ``spec``'s name (checked to be the same grid), or a new one."""
    try:
        found = db.study(spec.name)
    except StudyNotFoundError:
        return db.add_study(spec.name, spec.to_json(), spec.text)
    mine = spec.to_json()
    if found.spec != mine:
        changed = sorted(k for k in set(found.spec) | set(mine) if found.spec.get(k) != mine.get(k))
        raise EnvConfigError(f"study {spec.name!r} (id {found.id}) exists with another spec (differs in "
                             f"{', '.join(changed)}): give this spec a new name to start a new study")
    return found


def finished_cells(db: Database, study: StudyRecord) -> tuple[set[str], list[int]]:
    """Keys of the cells with a finished episode, and the ids of incomplete ones not yet marked."""
    done, stale = set(), []
    for r in db.experiments(ExperimentFilter(study=study.uuid)):
        if r.outcome == Outcome.INCOMPLETE:
            if not r.excluded:
                stale.append(r.id)
        elif r.info.study_cell is not None:
            done.add(cell_key(r.info.study_cell))
    return done, stale


def run_study(db: Database, spec: StudySpec, *, progress: bool = True,
              on_episode: Callable[[dict, bool], None] | None = None) -> RunSummary:
    """Run (or resume) ``spec``'s study into ``db``."""
    study = open_study(db, spec)
    done, stale = finished_cells(db, study)
    for eid in stale:                     # left by an interruption: kept, but out of analyses
        db.set_excluded(eid, True)
        db.set_labels(eid, [INTERRUPTED])
    cells = spec.cells()
    todo = [c for c in cells if cell_key(c) not in done]
    say(f"study {study.name!r} (id {study.id}): {len(cells)} episodes, {len(cells) - len(todo)} done"
        + (f", {len(stale)} interrupted ones marked" if stale else "") + f"; running {len(todo)}")
    from tqdm import tqdm

    envs: dict[str, tuple] = {}
    successes = 0
    bar = tqdm(todo, desc=f"study {study.name}", unit="episode", disable=not progress, mininterval=1.0)
    try:
        for cell in bar:
            obj = cell["object"]
            if obj not in envs:
                for rec, _ in envs.values():
                    rec.close()
                envs.clear()
                base = gym.make(spec.env, objects=(obj,), **spec.env_kwargs)
                rec = RecordEpisodes(base, db, experiment_type=EXPERIMENT_TYPE,
                                     description=spec.description or f"study {spec.name}")
                envs[obj] = (rec, {})
            rec, policies = envs[obj]
            key = (cell["policy"], cell["approach"])
            if key not in policies:
                params = spec.approach(cell["approach"]).script_parameters() if cell["policy"] == "scripted" else None
                policies[key] = load_policy(cell["policy"], rec, params=params)
            policy = policies[key]
            env = TrackingError(rec, np.asarray(cell["pose_error_mm"], float) / 1000.0)
            rec.set_episode_info(study=study.uuid, study_cell=cell, policy=policy.name)
            options = {}
            if cell["mass_scale"] is not None:
                options["object_mass"] = cell["mass_scale"] * OBJECTS[obj].nominal_mass
            if cell["friction"] is not None:
                options["object_friction"] = cell["friction"]
            obs, info = env.reset(seed=cell["seed"], options=options or None)
            policy.start(info)
            while True:
                obs, _, term, trunc, info = env.step(policy.act(obs, info))
                if term or trunc:
                    break
            ok = bool(info.get("is_success"))
            successes += ok
            if on_episode is not None:
                on_episode(cell, ok)
    finally:
        for rec, _ in envs.values():
            rec.close()
    return RunSummary(study, len(cells), len(cells) - len(todo), len(todo), successes, len(stale))


__all__ = ["EXPERIMENT_TYPE", "INTERRUPTED", "RunSummary", "TrackingError", "finished_cells", "open_study",
           "run_study"]
