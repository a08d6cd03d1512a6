"""WAMGrasp: grasp an object on the table and lift it."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

import wamctl
from wam_description.objects import OBJECTS
from wam_gad.records import TrackingFrames

from ..errors import EnvConfigError
from .base import WAMEnv
from .real import WAMRealEnv
from .simulated import WAMSimEnv

LIFT_HEIGHT = 0.10              # m above the table (the success criterion)
HOLD_TIME = 1.0                 # s the object must stay lifted
DENSE_LIFT_WEIGHT = 10.0


def _info_values(info, key: str, n: int | None) -> np.ndarray:
    """``info[key]`` from one info dict or a batch (array/list of dicts, as
    SB3's HER and check_env pass them)."""
    if isinstance(info, Mapping):
        return np.asarray(info[key], dtype=np.float64)
    return np.array([i[key] for i in info], dtype=np.float64)


def _reward_info(info, key: str, n: int | None, reader: str, otherwise: str = "") -> np.ndarray:
    """:func:`_info_values` for a reward term; a missing entry names what reads it."""
    try:
        return _info_values(info, key, n)
    except (KeyError, TypeError) as e:
        raise KeyError(f"{reader} needs info[{key!r}] (with SB3's HER, pass "
                       f"replay_buffer_kwargs=dict(copy_info_dict=True)){otherwise}") from e


class GraspTask(WAMEnv):
    """The grasp task's rules over any backend: the object is chosen and
    put on the table (the backend's :meth:`_put_object`), observed only
    through the motion capture, and the episode judged from the object's
    pose as the backend knows it (:meth:`_object_pose`: the simulator's
    truth, the real test bed's tracked pose). Mixed over a backend:
    :class:`WAMGraspEnv` (simulation), :class:`WAMGraspRealEnv` (the lab)."""

    defaults = {"objects": ("box", "cylinder", "sphere"), "terminate_on_success": True}

    def _task_obs_size(self) -> int:
        return 12

    reset_options = {"object": "the object to put on the table (one of the environment's objects)",
                     "object_pose": "(x, y, yaw) where it stands, base frame (m, rad)",
                     "object_mass": "its mass in kg instead of a drawn one (simulation only)",
                     "object_friction": "its sliding friction instead of a drawn one (simulation only)"}

    def _reset_task(self, rng: np.random.Generator) -> None:
        objects = self.cfg.objects
        if not objects:
            raise EnvConfigError("the grasp task needs at least one object (objects=...)")
        name = objects[int(rng.integers(len(objects)))]        # drawn either way: seeded episodes stay the same
        opts = self._options
        if "object" in opts:
            if opts["object"] not in objects:
                raise EnvConfigError(f"reset(options=...): object {opts['object']!r} is not one of this "
                                     f"environment's objects {list(objects)} (gym.make(..., objects=...))")
            name = opts["object"]
        pose = self._table_pose(opts["object_pose"]) if "object_pose" in opts else None
        physics = {}
        for key, arg, hi in (("object_mass", "mass", 10.0), ("object_friction", "friction", 5.0)):
            if key in opts:
                try:
                    v = float(opts[key])
                except (TypeError, ValueError):
                    v = float("nan")
                if not 0 < v <= hi:
                    raise EnvConfigError(f"reset(options=...): {key} must be a number in (0, {hi:g}], "
                                         f"got {opts[key]!r}")
                physics[arg] = v
        self._put_object(name, rng, pose, **physics)
        self._hold = 0.0
        self._lifted_prev = False
        self._last_fit_t = 0.0
        self.goal = None

    def _task_obstacles(self) -> list:
        # the object where it rests: the hand may reach it, the arm may not
        if self._rest_box is None:
            return []
        center, half, R = self._rest_box
        return [wamctl.Obstacle(self._object, center, half, R, grasp_target=True)]

    def _start_tracking(self, frames: TrackingFrames) -> None:
        p0 = frames.track(self._object).position[-1]
        self.goal = p0 + np.array([0.0, 0.0, LIFT_HEIGHT])

    def _task_observation(self, tool_p: np.ndarray, frames: TrackingFrames) -> np.ndarray:
        tr = frames.track(self._object)
        p, q = tr.position[-1], tr.quaternion[-1][[1, 2, 3, 0]]   # the record is (w, x, y, z); obs (x, y, z, w)
        tracked = tr.tracked
        t = frames.t
        if tracked[-1]:
            self._last_fit_t = float(t[-1])
        elif tracked.any():
            self._last_fit_t = float(t[np.flatnonzero(tracked)[-1]])
        age = float(t[-1]) - self._last_fit_t
        self._obj_p = p
        return np.concatenate([p, q, p - tool_p, (1.0 if tracked[-1] else 0.0, age)])

    def _goals(self, tool_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._obj_p.copy(), self.goal.copy()

    @property
    def reward_reads_info(self) -> bool:
        return self.cfg.reward_type == "dense" or self.cfg.fall_penalty > 0.0

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray | float:
        ag, dg = np.asarray(achieved_goal, float), np.asarray(desired_goal, float)
        shortfall = np.maximum(0.0, dg[..., 2] - ag[..., 2])
        lifted = (shortfall <= 0.0).astype(np.float64)
        n = None if ag.ndim == 1 else ag.shape[0]
        if self.cfg.reward_type == "sparse":
            r = lifted - 1.0
        else:
            d = _reward_info(info, "tool_to_object", n, "the dense grasp reward", ", or use reward_type='sparse'")
            r = -d - DENSE_LIFT_WEIGHT * shortfall + lifted
        if self.cfg.fall_penalty > 0.0:     # the fall is the transition's, whatever goal HER gives it
            r = r - self.cfg.fall_penalty * _reward_info(info, "object_fell", n, "fall_penalty")
        return float(r) if np.ndim(r) == 0 else r

    def _evaluate(self, obs: dict, info: dict) -> tuple[float, bool]:
        """Success, reward and the episode's end from the object's pose as
        the backend knows it (:meth:`_object_pose`); its lowest point goes to
        the ground truth where there is one, else to
        ``info["object_lowest_point_tracked"]``."""
        R, p = self._object_pose(info)
        reward, terminated, low = self._judge(obs, info, R, p)
        if "ground_truth" in info:
            info["ground_truth"]["object_lowest_point"] = low
        else:
            info["object_lowest_point_tracked"] = float(low)
        return reward, terminated

    def _judge(self, obs: dict, info: dict, R: np.ndarray, p: np.ndarray) -> tuple[float, bool, float]:
        """The task's rules for an object at pose (R, p) (base frame): lifted
        when its lowest point is LIFT_HEIGHT above the table, success after
        HOLD_TIME lifted, fallen when below the table or off it; fills
        ``info`` and returns (reward, terminated, lowest point z)."""
        name = self._object
        low = OBJECTS[name].lowest_point(R, p)
        lifted = low >= self.table_z + LIFT_HEIGHT
        if lifted and self._lifted_prev:
            self._hold += self.cfg.dt
        elif not lifted:
            self._hold = 0.0
        self._lifted_prev = lifted
        ox, oy, oz = (float(x) for x in p)
        (x0, x1), (y0, y1) = self._table_extent()
        fell = bool(oz < self.table_z - 0.05 or not (x0 <= ox <= x1 and y0 <= oy <= y1))
        obs_vec = obs["observation"]
        d = obs["achieved_goal"] - obs_vec[2 * self.n:2 * self.n + 3]
        info["tool_to_object"] = math.sqrt(float(d @ d))
        info.update(object=name, lifted=bool(lifted), hold_time=float(self._hold), object_fell=fell,
                    is_success=bool(self._hold >= HOLD_TIME - 1e-9))
        shortfall = max(0.0, float(obs["desired_goal"][2] - obs["achieved_goal"][2]))
        info["reward_terms"] = {"tool_to_object": -info["tool_to_object"],
                                "lift_shortfall": -DENSE_LIFT_WEIGHT * shortfall,
                                "lifted": float(shortfall <= 0.0)}
        reward = self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        terminated = (fell and self.cfg.terminate_on_fall) or (self.cfg.terminate_on_success and info["is_success"])
        return reward, bool(terminated), low

    def _table_extent(self) -> tuple[tuple[float, float], tuple[float, float]]:
        (hx, hy), (cx, cy) = self.scene.table_half, self.scene.table_center_xy
        return (cx - hx, cx + hx), (cy - hy, cy + hy)

    def _reset_info(self, info: dict) -> None:
        info["object"] = self._object

    def _instruction(self) -> str:
        return f"grasp the {self._object} and lift it {LIFT_HEIGHT * 100:g} cm"


class WAMGraspEnv(GraspTask, WAMSimEnv):
    """Barrett WAM + BarrettHand on a table: grasp the object in front of the
    arm and lift it 0.1 m, holding it for 1 s. The object's pose comes only
    from the simulated motion capture (markers at 100 Hz, noise and dropouts,
    rigid-body fit, camera-to-base transform; eqs. 3.14–3.18,
    :mod:`wam_env.tracking`).

    ## Action space

    As :class:`wam_env.envs.reach.WAMReachEnv`: ``Box(-1, 1, (k,), float32)``

    | action_mode / arm | k | entries | command per step |
    |---|---|---|---|
    | cartesian, wam4 | 6 | dx, dy, dz (× 0.03 m), dJ3 (× 0.1 rad), grasp, spread | DLS IK → ``move_joints`` trapezoid |
    | cartesian, wam7 | 8 | dx, dy, dz, ωx, ωy, ωz (× 0.1 rad), grasp, spread | ``move_cartesian`` (6-D) |
    | joint | n+2 | dq (× 0.1 rad), grasp, spread | ``move_joints`` |

    grasp −1 open … +1 closed (absolute); spread −1 = 0 … +1 = π. NaN/inf →
    :class:`wam_env.errors.InvalidAction`; out of range → clipped.

    ## Observation space

    ``observation`` (float64) = the reach task's 2n+13 entries (encoder joint
    positions, velocity estimate, tool position, tool x and z axes, hand
    joints) followed by

    | entries | meaning |
    |---|---|
    | 3 | tracked object position (m, base frame; eq. 3.16) |
    | 4 | tracked object orientation, quaternion x, y, z, w (w ≥ 0) |
    | 3 | object position − tool position |
    | 1 | 1.0 if the object was fitted in the step's last camera frame, else 0.0 (its pose is then held, §3.4.2) |
    | 1 | age of the held pose (s) |

    ``achieved_goal``: tracked object position; ``desired_goal``: the lift
    target, 0.1 m above the object's tracked resting position.

    ## Rewards (from the observation; ``compute_reward`` is vectorised)

    * ``"sparse"`` (default): 0 when the tracked object is at or above the
      lift target's height, else −1.
    * ``"dense"``: −‖object − tool‖ − 10·max(0, target z − object z) +
      1[lifted]; the tool distance is taken from ``info["tool_to_object"]``,
      so HER relabelling of the dense reward needs ``copy_info_dict=True``.

    ``info["reward_terms"]`` has the three dense terms.

    ## Success (ground truth, ``info["is_success"]``)

    The object's lowest point at least 0.1 m above the table, continuously
    for 1 s (11 consecutive step ends at 10 Hz).

    ## Starting state

    Arm at the ready pose (tool 0.5 m ahead, 0.25 m above the table,
    approach down) ± ``start_noise`` per joint, hand open. One object, drawn
    uniformly from ``objects`` (default box, cylinder, sphere; the others are
    parked out of the scene), upright on the table at a radius from the base
    axis of 0.50–0.62 m (box), 0.45–0.57 m (cylinder), 0.51–0.62 m (sphere)
    and an azimuth of −0.45..0.45 rad, yaw uniform in (−π, π]; mass and
    friction uniform in the object's range (:mod:`wam_description.scene`: box 0.10–0.40
    kg, cylinder 0.20–0.60 kg, sphere 0.05–0.25 kg; friction 0.6–1.2).

    ## Episode end

    * Termination: success (``terminate_on_success``, default True here), or
      the object fell off the table (``info["object_fell"]``;
      ``terminate_on_fall``, default True). Ended at the fall, a failure costs
      less than trying on; with ``terminate_on_fall=False`` the episode runs
      on at −1 a step, as a failing one does (README, issue 17). ``fall_penalty``
      (default 0) is also paid at the fall that ends the episode: at
      γ/(1 − γ) an ended fall costs what failing on does.
    * Truncation: 100 steps (10 s; ``max_episode_steps``), or the simulation
      diverged (warning; reset before stepping again).

    ## Arguments

    As the reach task (:class:`wam_env.envs.config.WAMEnvConfig`), plus
    ``objects`` (a name or a tuple of "box", "cylinder", "sphere").

    ## Info

    As the reach task, plus ``object`` (its name), ``lifted``, ``hold_time``,
    ``tool_to_object``, ``object_fell``, ``tracking`` (the step's camera
    frames of the object: :class:`wam_gad.records.TrackingFrames`),
    ``contacts`` (the hand's contacts with the object at the step's end,
    MuJoCo's: :class:`wam_gad.records.GraspContacts`) and the object's true
    pose, mass and friction in ``ground_truth``.

    ## Version history

    * v0: initial version.
    """


class WAMGraspRealEnv(GraspTask, WAMRealEnv):
    """``WAMGraspReal-v0``: the grasp task on the real test bed (or the
    emulated lab), through the real protocols (:mod:`wam_env.envs.real`).
    The spaces, the reward, the observation layout and the ``info`` records
    are those of ``WAMGrasp-v0``, ``contacts`` estimated (nothing measures
    them: :mod:`wam_gad.analysis.contact_estimate`, with each contact's
    uncertainty); there is no ``ground_truth``: success and
    the object falling are judged from the TRACKED pose (the lowest point of
    the tracked object ≥ 0.1 m above the table for 1 s).

    Arguments: those of ``WAMGrasp-v0`` (``calibration`` is required: the
    saved ``wam calibrate`` JSON), plus ``backend``
    (:class:`~wam_env.envs.real.RealBackend` or a dict of its fields) and
    ``operator`` (called as ``operator(name, rng)`` at every reset to put the
    object on the table). Only ``arm="wam4"`` (the thesis packets carry four
    joints) and ``action_mode`` "cartesian" or "joint"."""
