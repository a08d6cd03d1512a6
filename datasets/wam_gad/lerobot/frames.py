"""The frames of the two dataset levels: which features a frame has, and
an episode's values of them (``{feature: array (frames, ...)}``).

* **controller** — one frame per controller tick (``fps`` = the control
  rate): the B.4.2 feedback packet under LeRobot's names. The Cartesian set
  point (wdes, wddes) is NaN by design on every tick outside Cartesian mode
  (B.4.2); LeRobot features must be finite, so the values are stored as 0
  there, with ``action.cartesian_mask`` / ``action.cartesian_velocity_mask``
  (1 = the value was set, 0 = NaN) beside them: the import puts the NaN back.
* **policy** — one frame per environment step (``fps`` = the policy rate,
  10 Hz by default): what a policy saw and did. ``observation.state`` (the
  WAM observation's robot part: q, the velocity estimate, the tool pose,
  the hand joints), ``observation.environment_state`` (the object's tracked
  pose, position and quaternion wxyz, at the observation's camera frame; the
  last tracked pose where a frame lost it), ``observation.goal``,
  ``action`` (the env's action as the policy gave it), ``next.reward``,
  ``next.done``, ``next.success`` (the episode's outcome, on its last frame).
  Frame i holds the observation before step i and what step i returned, as
  LeRobot's recorders do.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ExportError, RecordError
from ..records import ControllerTicks, Outcome, cartesian_width

LEVELS = ("controller", "policy")


@dataclass(frozen=True)
class Feature:
    """One LeRobot feature (``meta/info.json``'s ``features`` entry)."""

    dtype: str                       # float64 | int64 | bool | float32
    names: tuple[str, ...] | None    # one per dimension
    info: dict | None = None

    @property
    def width(self) -> int:
        return len(self.names) if self.names else 1

    def spec(self) -> dict[str, Any]:
        d: dict[str, Any] = {"dtype": self.dtype, "shape": [self.width],
                             "names": list(self.names) if self.names else None}
        if self.info:
            d["info"] = self.info
        return d


def _joint(prefix: str, n: int) -> tuple[str, ...]:
    return tuple(f"{prefix}{j + 1}" for j in range(n))


# --------------------------------------------------------------------------- controller level

# (feature, ControllerTicks field, dimension names' prefix)
TICK_FEATURES = (("observation.state", "q", "q"), ("observation.velocity", "qd", "qd"),
                 ("observation.effort", "tau", "tau"), ("action", "qdes", "qdes"),
                 ("action.velocity", "qddes", "qddes"), ("action.cartesian", "wdes", "wdes"),
                 ("action.cartesian_velocity", "wddes", "wddes"))
MASKED = {"action.cartesian": "action.cartesian_mask", "action.cartesian_velocity": "action.cartesian_velocity_mask"}


def controller_features(n: int) -> dict[str, Feature]:
    w = cartesian_width(n)
    f: dict[str, Feature] = {}
    for feat, fld, prefix in TICK_FEATURES:
        f[feat] = Feature("float64", _joint(prefix, w if fld.startswith("w") else n), {"gad_field": fld})
        if feat in MASKED:
            f[MASKED[feat]] = Feature("float64", _joint(f"{prefix}_set", w), {"masks": feat})
    f["controller.t"] = Feature("float64", None)
    f["controller.block"] = Feature("int64", None)
    f["controller.mode"] = Feature("int64", None)
    return f


def controller_frames(tk: ControllerTicks) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for feat, fld, _ in TICK_FEATURES:
        a = np.asarray(getattr(tk, fld), np.float64)
        if feat in MASKED:
            ok = ~np.isnan(a)
            out[MASKED[feat]] = ok.astype(np.float64)
            a = np.where(ok, a, 0.0)
        out[feat] = a
    out["controller.t"] = np.asarray(tk.t, np.float64)
    out["controller.block"] = np.asarray(tk.block, np.int64)
    out["controller.mode"] = np.asarray(tk.mode, np.int64)
    return out


def ticks_from_frames(cols: dict[str, np.ndarray]) -> ControllerTicks:
    """The ticks back from :func:`controller_frames`' columns (the NaN
    restored under the masks)."""
    vals = {}
    for feat, fld, _ in TICK_FEATURES:
        a = cols[feat]
        if feat in MASKED and MASKED[feat] in cols:
            a = np.where(cols[MASKED[feat]] > 0.5, a, np.nan)
        vals[fld] = a
    return ControllerTicks(t=cols["controller.t"], block=cols["controller.block"], mode=cols["controller.mode"], **vals)


# --------------------------------------------------------------------------- policy level

def wam_state_names(n: int) -> tuple[str, ...]:
    """The robot part of the WAM observation vector (wam_env.envs.base: q, qd,
    tool position, tool x and z axes, the hand's F1-F3 inner joints and spread)."""
    return (_joint("q", n) + _joint("qd", n) + ("tool_x", "tool_y", "tool_z")
            + ("tool_xaxis_x", "tool_xaxis_y", "tool_xaxis_z", "tool_zaxis_x", "tool_zaxis_y", "tool_zaxis_z")
            + ("f1", "f2", "f3", "spread"))


POSE_NAMES = ("x", "y", "z", "qw", "qx", "qy", "qz")


@dataclass(frozen=True)
class PolicyLayout:
    """How one environment's steps become policy frames (one per dataset)."""

    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    goal: bool
    object_pose: bool

    def features(self) -> dict[str, Feature]:
        f = {"observation.state": Feature("float64", self.state_names)}
        if self.object_pose:
            f["observation.environment_state"] = Feature("float64", POSE_NAMES)
        if self.goal:
            f["observation.goal"] = Feature("float64", ("goal_x", "goal_y", "goal_z"))
        f["action"] = Feature("float64", self.action_names)
        f["next.reward"] = Feature("float64", None)
        f["next.done"] = Feature("bool", None)
        f["next.success"] = Feature("bool", None)
        return f

    @classmethod
    def of(cls, ep) -> "PolicyLayout":
        obs0 = ep.initial_observation
        if obs0 is None or not len(ep.steps):
            raise ExportError(f"experiment {ep.info.uuid}: no environment steps (a policy-level frame is one)")
        vec = _obs_vector(obs0)
        n = ep.info.dof or 0
        wam = ep.info.robot in ("wam4", "wam7") and n and vec.shape[0] >= 2 * n + 13
        state = wam_state_names(n) if wam else _joint("s", vec.shape[0])
        a = np.asarray(ep.steps.action[0], np.float64).ravel()
        return cls(state_names=state, action_names=_joint("a", a.shape[0]),
                   goal=isinstance(obs0, dict) and "desired_goal" in obs0, object_pose=ep.info.object is not None)


def _obs_vector(obs: Any) -> np.ndarray:
    return np.asarray(obs["observation"] if isinstance(obs, dict) else obs, np.float64).ravel()


def policy_frames(ep, layout: PolicyLayout) -> dict[str, np.ndarray]:
    s = ep.steps
    k = len(s)
    observations = (ep.initial_observation,) + tuple(s.observation[:-1])   # before each step
    d = len(layout.state_names)
    out: dict[str, np.ndarray] = {"observation.state": np.stack([_obs_vector(o)[:d] for o in observations])}
    if layout.object_pose:
        out["observation.environment_state"] = _tracked_pose(ep, observation_times(ep))
    if layout.goal:
        out["observation.goal"] = np.stack([np.asarray(o["desired_goal"], np.float64) for o in observations])
    out["action"] = np.stack([np.asarray(a, np.float64).ravel() for a in s.action])
    out["next.reward"] = np.asarray(s.reward, np.float64)
    out["next.done"] = np.asarray(s.terminated, bool) | np.asarray(s.truncated, bool)
    success = np.zeros(k, bool)
    success[-1] = ep.record.outcome is Outcome.SUCCESS
    out["next.success"] = success
    for key in ("observation.state", "action"):
        if out[key].shape[1] != (d if key == "observation.state" else len(layout.action_names)):
            raise ExportError(f"experiment {ep.info.uuid}: {key} has {out[key].shape[1]} values, the dataset's "
                              "first episode had another width (export one environment per dataset)")
    return out


def observation_times(ep) -> np.ndarray:
    """When each policy frame's observation was made: the reset's camera
    frame, then the end of each step but the last."""
    s = ep.steps
    return np.concatenate([[ep.tracking.t[0] if len(ep.tracking) else 0.0], s.t[:-1]])


def _tracked_pose(ep, t_obs: np.ndarray) -> np.ndarray:
    """The object's pose (position, quaternion wxyz) at the camera frame of
    each observation, held from the last frame that tracked it."""
    try:
        return ep.tracking.held_pose(ep.info.object, t_obs)
    except (KeyError, RecordError):
        raise ExportError(f"experiment {ep.info.uuid}: the {ep.info.object} was never tracked") from None
