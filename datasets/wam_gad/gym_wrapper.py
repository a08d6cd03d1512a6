"""Gymnasium wrappers that turn every episode into the record stream.

:class:`StreamEpisodes` hands the stream to any sinks (the Rerun logger,
the database); :class:`RecordEpisodes` is the one most users want: "every
episode is recorded without the user doing anything beyond choosing the
database" (issue 5, item 3)::

    env = wam_gad.RecordEpisodes(gym.make("WamGrasp-v0"), db="~/lab.sqlite",
                                 experiment_type="grasp", description="top grasp, mug")

Contract with the wrapped environment (every key optional)
----------------------------------------------------------
``reset(...)`` and ``step(...)`` may return in ``info``:

Each is the record type itself (what the WAM environments put there; taken as
it is) or a dict of its fields (what any other environment may give):

``info["controller_ticks"]``
    the controller ticks run during that call: a
    :class:`~wam_gad.records.ControllerTicks`, or a dict of numpy arrays with
    exactly the keys ``t`` (k,), ``block`` (k,), ``mode`` (k,), ``q``,
    ``qd``, ``qdes``, ``qddes``, ``tau`` (k, n) and ``wdes``, ``wddes``
    (k, 4 on a 4-DOF arm, 6 on a 7-DOF arm) — see its docstring for units.
``info["tracking"]``
    tracking frames of that call: a :class:`~wam_gad.records.TrackingFrames`
    or ``{"t": (f,), "frame_updated": (f,),
    "raw_markers": f arrays (m_i, 3), "trackables": {name: {"marker_base":
    (k, 3), "tracked": (f,), "position": (f, 3), "quaternion": (f, 4) wxyz,
    "marker_actual": (f, k, 3), "marker_expected": (f, k, 3),
    "marker_error": (f, k)}}}`` — :class:`~wam_gad.records.TrackingFrames`.
``info["hand"]``
    hand samples: ``{"t", "position" (h, 4), "velocity"?, "strain"?,
    "command"?}`` — :class:`~wam_gad.records.HandSamples`.
``info["contacts"]``
    the hand's contacts with the object at the end of that call: a
    :class:`~wam_gad.records.GraspContacts` or a dict of its fields
    (``t`` (c,), ``link``, ``position``/``normal``/``force``/``center``
    (c, 3), ``friction``/``length`` (c,), ``torsion``? (c,), and how well
    each is known, ``position_sd``/``normal_sd``/``force_sd``? (c,)).
``info["is_success"]``
    at the last step, whether the episode succeeded.

``reset`` returns ``info["experiment"]``, a dict of
:class:`~wam_gad.records.ExperimentInfo` fields the environment knows best
(``robot``, ``dof``, ``with_hand``, ``robot_config``, ``controller``,
``gains``, ``control_rate_hz``, ``object``, ``source``, ...); the WAM
environments give all of them. Keywords given to the wrapper take precedence
over it. The policy's name comes from the ``policy`` keyword or from the
policy itself, which names itself with
``env.set_wrapper_attr("policy_name", NAME)`` (as
:class:`wam_env.scripted.ScriptedGrasp` does). An episode lacking any of
:data:`~wam_gad.records.REQUIRED_EPISODE_FIELDS` is refused at ``reset`` with
the missing fields named: a record that cannot say what robot, controller or
policy made it is not kept.

The environment id, its ``gym.make`` kwargs (``env.spec.kwargs``) and the
reset seed and options are stored so :mod:`wam_env.resim` can rebuild it.
With ``auto_seed`` (default) a reset without a seed gets one drawn by the
wrapper, so every recorded episode can be re-simulated exactly.

Episode ends: ``terminated``/``truncated`` close it with the outcome of
``outcome_fn(terminated, truncated, info)`` (default: ``info["is_success"]``
if present, else success when terminated and failure when truncated); a
reset or ``close()`` in mid-episode, or an exception from ``step``, closes
it ``aborted``; a killed process leaves it ``incomplete``.
"""

from __future__ import annotations

import secrets
import time
import warnings
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from . import codec
from .db import Database
from .errors import RecordError
from .recorder import DatabaseSink
from .records import _own
from .records import (REQUIRED_EPISODE_FIELDS, ControllerTicks, EnvSteps, EpisodeSink, ExperimentInfo,
                      GraspContacts, HandSamples, Outcome, Source, TrackingFrames)

OutcomeFn = Callable[[bool, bool, Mapping[str, Any]], Outcome]

_INFO_FIELDS = {"robot", "dof", "with_hand", "robot_config", "controller", "gains", "control_rate_hz",
                "object", "source", "experiment_type", "description", "policy", "handedness",
                "calibration", "extra"}


def default_outcome(terminated: bool, truncated: bool, info: Mapping[str, Any]) -> Outcome:
    """``info["is_success"]`` decides when present; otherwise reaching a
    terminal state counts as success and running out of time as failure."""
    if "is_success" in info:
        return Outcome.SUCCESS if bool(np.asarray(info["is_success"]).any()) else Outcome.FAILURE
    return Outcome.SUCCESS if terminated else Outcome.FAILURE


def records_from_info(info: Mapping[str, Any]) -> list:
    """The record batches carried by one ``info`` dict (see module docstring)."""
    out: list = []
    if info.get("controller_ticks") is not None:
        out.append(ControllerTicks.from_mapping(info["controller_ticks"]))
    if info.get("tracking") is not None:
        out.append(TrackingFrames.from_mapping(info["tracking"]))
    if info.get("hand") is not None:
        out.append(HandSamples.from_mapping(info["hand"]))
    if info.get("contacts") is not None:
        out.append(GraspContacts.from_mapping(info["contacts"]))
    return out


def _env_identity(env: gym.Env) -> dict[str, Any]:
    spec = env.spec
    ident: dict[str, Any] = {"env_id": None, "env_module": type(env.unwrapped).__module__, "env_kwargs": {},
                             "extra": {}}
    if spec is not None:
        ident["env_id"] = spec.id
        if isinstance(spec.entry_point, str) and ":" in spec.entry_point:
            ident["env_module"] = spec.entry_point.split(":")[0]
        kwargs = {}
        for k, v in (spec.kwargs or {}).items():
            try:
                kwargs[k] = codec.json_safe(v, f"env kwarg {k}")
            except RecordError as e:
                warnings.warn(f"{e}; not stored, so this episode replays with that kwarg's default",
                              stacklevel=3)
        ident["env_kwargs"] = kwargs
        if spec.max_episode_steps is not None:
            ident["extra"]["max_episode_steps"] = int(spec.max_episode_steps)
    return ident


class EpisodeStream:
    """One environment's episodes as the record stream, from what its
    ``reset`` and ``step`` returned: the part of :class:`StreamEpisodes`
    that wraps no environment, so that a vector environment's recorder
    (:class:`~wam_gad.vector_recording.RecordVectorEpisodes`) keeps one
    per world."""

    def __init__(self, sinks: Iterable[EpisodeSink], *, overrides: Mapping[str, Any],
                 outcome_fn: OutcomeFn = default_outcome, dt: float | None = None):
        self.sinks = list(sinks)
        self.overrides = overrides
        self.outcome_fn = outcome_fn
        self.dt = dt
        self.open = False
        self._t0 = 0.0
        self._n_steps = 0

    def begin(self, obs: Any, info: Mapping[str, Any], *, seed: int | None, options: Mapping[str, Any] | None,
              identity: Mapping[str, Any], policy: str | None, env_name: str) -> None:
        """A reset's results open an episode (the previous one must be ended)."""
        env_info = dict(info.get("experiment") or {})
        unknown = set(env_info) - _INFO_FIELDS
        if unknown:
            raise RecordError(f'info["experiment"]: unknown field(s) {sorted(unknown)}')
        ident = dict(identity)
        extra = {**ident.pop("extra", {}), **env_info.pop("extra", {}), **self.overrides.get("extra", {})}
        fields = {**ident, **env_info, **{k: v for k, v in self.overrides.items() if k != "extra"}}
        if "source" not in fields:
            fields["source"] = Source.SIM
        if fields.get("policy") is None:
            fields["policy"] = policy
        exp = ExperimentInfo(seed=seed, reset_options=None if options is None else dict(options), extra=extra,
                             **fields)
        missing = exp.missing(REQUIRED_EPISODE_FIELDS)
        if missing:
            raise RecordError(_missing_message(missing, env_name))
        for s in self.sinks:
            s.begin(exp)
        self.open = True
        self._t0 = time.monotonic()
        self._n_steps = 0
        for s in self.sinks:
            s.set_initial_observation(obs)
        self._forward(records_from_info(info))

    def step(self, action: Any, obs: Any, reward: float, terminated: bool, truncated: bool,
             info: Mapping[str, Any]) -> None:
        """A step's results (``action`` as it was before the step: a copy);
        the episode ends with it when it terminated or was truncated."""
        batches = records_from_info(info)
        self._n_steps += 1
        ticks = [b for b in batches if isinstance(b, ControllerTicks) and len(b)]
        if ticks:
            t = float(ticks[-1].t[-1])
        elif self.dt is not None:
            t = self._n_steps * float(self.dt)
        else:
            t = time.monotonic() - self._t0
        batches.append(EnvSteps.single(t, action, float(reward), bool(terminated), bool(truncated), obs))
        self._forward(batches)
        if terminated or truncated:
            self.end(Outcome.parse(self.outcome_fn(bool(terminated), bool(truncated), info)))

    def end(self, outcome: Outcome) -> None:
        """End the episode in every sink, then report the first sink's failure."""
        self.open = False
        errors = []
        for s in self.sinks:
            try:
                s.end(outcome)
            except Exception as e:
                errors.append(e)
        if errors:
            raise errors[0]

    def _forward(self, batches: list) -> None:
        for b in batches:
            for s in self.sinks:
                s.write(b)


class StreamEpisodes(gym.Wrapper):
    """Feed every episode of ``env`` to ``sinks`` as the record stream
    (module docstring gives the contract). ``info`` overrides the
    :class:`ExperimentInfo` fields of every episode."""

    #: the policy's name when the ``policy`` keyword gives none; a policy sets
    #: it with ``env.set_wrapper_attr("policy_name", NAME)``
    policy_name: str | None = None

    def __init__(self, env: gym.Env, sinks: Iterable[EpisodeSink], *, info: Mapping[str, Any] | None = None,
                 outcome_fn: OutcomeFn = default_outcome, auto_seed: bool = True):
        super().__init__(env)
        self._overrides = check_overrides(info)
        self.stream = EpisodeStream(sinks, overrides=self._overrides, outcome_fn=outcome_fn,
                                    dt=getattr(env.unwrapped, "dt", None))
        self.auto_seed = auto_seed

    @property
    def sinks(self) -> list[EpisodeSink]:
        return self.stream.sinks

    def set_episode_info(self, **fields: Any) -> None:
        """:class:`ExperimentInfo` fields for the episodes from the next reset
        on (a grasp study's cell); None removes one."""
        known = set(ExperimentInfo.__dataclass_fields__)
        unknown = set(fields) - known
        if unknown:
            raise RecordError(f"unknown ExperimentInfo field(s) {sorted(unknown)}; its fields: {', '.join(sorted(known))}")
        for k, v in fields.items():
            if v is None:
                self._overrides.pop(k, None)
            else:
                self._overrides[k] = v

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if self.stream.open:
            self.stream.end(Outcome.ABORTED)
        if seed is None and self.auto_seed:
            seed = secrets.randbits(31)
        obs, info = self.env.reset(seed=seed, options=options)
        self.stream.begin(obs, info, seed=seed, options=options, identity=_env_identity(self.env),
                          policy=self._policy_name(), env_name=type(self.env.unwrapped).__name__)
        return obs, info

    def step(self, action):
        if not self.stream.open:
            # gymnasium's OrderEnforcing will complain too; we must not record a stepless episode
            return self.env.step(action)
        action_copy = _own(action)  # before step: an env that clips in place must not change the record
        try:
            obs, reward, terminated, truncated, info = self.env.step(action)
        except BaseException:
            self.stream.end(Outcome.ABORTED)
            raise
        self.stream.step(action_copy, obs, reward, terminated, truncated, info)
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        try:
            if self.stream.open:
                self.stream.end(Outcome.ABORTED)
        finally:
            super().close()

    # ------------------------------------------------------------------ internals
    def _policy_name(self) -> str | None:
        if self.policy_name is not None:
            return self.policy_name
        # a policy built on the inner environment, before this wrapper, named itself there
        if self.env.has_wrapper_attr("policy_name"):
            return self.env.get_wrapper_attr("policy_name")
        return None


def check_overrides(info: Mapping[str, Any] | None) -> dict[str, Any]:
    """The :class:`ExperimentInfo` fields a recorder's keywords set (None: unset)."""
    overrides = {k: v for k, v in (info or {}).items() if v is not None}
    unknown = set(overrides) - {f for f in ExperimentInfo.__dataclass_fields__}
    if unknown:
        raise RecordError(f"unknown ExperimentInfo field(s) {sorted(unknown)}")
    return overrides


def recorder_fields(*, experiment_type: str, description: str, source: str | Source | None, policy: str | None,
                    object: str | None, info: Mapping[str, Any] | None) -> dict[str, Any]:
    """The :class:`ExperimentInfo` fields a database recorder's keywords
    give (RecordEpisodes, and RecordVectorEpisodes per world)."""
    return {"experiment_type": experiment_type, "description": description or None, "source": source,
            "policy": policy, "object": object, **(info or {})}


def _missing_message(missing: list[str], env_name: str) -> str:
    what = []
    if "policy" in missing:
        what.append('no policy name (pass RecordEpisodes(..., policy="NAME"), or let the policy call '
                    'env.set_wrapper_attr("policy_name", "NAME"))')
    rest = [m for m in missing if m != "policy"]
    if rest:
        what.append(f'{env_name}.reset gave no {", ".join(rest)} in info["experiment"] '
                    f'(an environment describes its robot there: {", ".join(f for f in REQUIRED_EPISODE_FIELDS if f != "policy")})')
    return "episode not recorded: " + "; ".join(what)


class RecordEpisodes(StreamEpisodes):
    """Record every episode of ``env`` into the grasp database ``db`` (a
    :class:`~wam_gad.db.Database`, a URL or path, or None for
    ``$WAM_GAD_URL`` / the default SQLite file). ``rerun`` (a
    :class:`~wam_gad.rerun_log.RerunLogger`) also shows it live.

    ``experiment_id`` is the id of the episode being (or last) recorded,
    ``experiment_ids`` all of them; ``on_flush`` receives a
    :class:`~wam_gad.recorder.FlushReport` after every commit.
    """

    def __init__(self, env: gym.Env, db: Any = None, *, experiment_type: str = "sim", description: str = "",
                 source: str | Source | None = None, policy: str | None = None, object: str | None = None,
                 info: Mapping[str, Any] | None = None, outcome_fn: OutcomeFn = default_outcome,
                 flush_interval: float = 0.5, auto_seed: bool = True, rerun: EpisodeSink | None = None,
                 on_flush: Callable[[Any], None] | None = None):

        self._own_db = not isinstance(db, Database)
        self.db = Database(db) if self._own_db else db
        self.database_sink = DatabaseSink(self.db, flush_interval=flush_interval, on_flush=on_flush)
        sinks: list[EpisodeSink] = [self.database_sink] + ([rerun] if rerun is not None else [])
        overrides = recorder_fields(experiment_type=experiment_type, description=description, source=source,
                                    policy=policy, object=object, info=info)
        super().__init__(env, sinks, info=overrides, outcome_fn=outcome_fn, auto_seed=auto_seed)

    @property
    def experiment_id(self) -> int | None:
        return self.database_sink.experiment_id

    @property
    def experiment_ids(self) -> list[int]:
        return list(self.database_sink.experiment_ids)

    def close(self) -> None:
        try:
            super().close()
        finally:
            if self._own_db:
                self.db.close()


__all__ = ["EpisodeStream", "RecordEpisodes", "StreamEpisodes", "default_outcome", "records_from_info"]
