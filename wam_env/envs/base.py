"""What every WAM environment shares, whatever runs it: the robot's
description, the action-to-command mapping (IK, trapezoids, the workspace),
the observation, the spaces and the bad-input rules.

The environments are task × backend, as Gymnasium-Robotics builds Fetch's
tasks over a backend class:

* the backends (:mod:`wam_env.envs.simulated`: MuJoCo under the compiled
  controller; :mod:`wam_env.envs.real`: wamd, the BarrettHand's driver and
  NatNet) implement ``reset``, ``step`` and the hooks that touch a robot;
* the tasks (:mod:`wam_env.envs.reach`, :mod:`wam_env.envs.grasp`) add the
  goal, the reward and the episode end from what the backend measured; their
  docstrings carry the tables.

A registered environment is one task mixed over one backend
(``class WAMGraspEnv(GraspTask, WAMSimEnv)``).
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import wamctl
from wam_description import load
from wam_description.objects import OBJECTS
from wam_description.scene import SceneConfig, table_z
from wam_description.urdf import to_urdf
from wam_gad.records import TrackingFrames

from ..calibration_file import load_saved_calibration
from ..errors import EnvConfigError, InvalidAction
from ..ik import ArmIK
from ..provenance import software
from ..sim import Disturbances, SimConfig, controller_config
from .config import CONTROLLERS, WAMEnvConfig

# The tool's commanded position is kept inside this box (base frame, m); z
# from the table plane up.
WORKSPACE_XY = ((0.20, 0.85), (-0.50, 0.50))
WORKSPACE_Z_ABOVE_TABLE = (0.03, 0.60)
READY_TOOL = np.array([0.50, 0.0, -0.10])  # tool position of the ready pose (above the table centre)
HAND_CLOSED = 2.2                  # rad, finger inner-joint target at grasp action +1 (range 0..2.443)


class WAMEnv(gym.Env):
    """The backend- and task-independent core; see
    :class:`wam_env.envs.reach.WAMReachEnv` and
    :class:`wam_env.envs.grasp.WAMGraspEnv` for the task tables.

    A backend implements ``reset``, ``step``, :meth:`_open_backend` and
    :meth:`_hand_positions`; a task the hooks under "task hooks"."""

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}
    #: per-task defaults of the constructor arguments
    defaults: dict[str, Any] = {}

    def __init__(self, render_mode: str | None = None, **kwargs: Any):
        self._kwargs = dict(kwargs)
        self.cfg = cfg = WAMEnvConfig.from_kwargs(self.defaults, kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise gym.error.Error(f"render_mode must be one of {self.metadata['render_modes']} or None, "
                                  f"got {render_mode!r}")
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": int(round(cfg.policy_hz))}
        self.robot = load(cfg.arm)
        self.n = self.robot.dof
        self.table_z = table_z(self.robot)
        self.scene = SceneConfig(objects=cfg.objects, obstacles=cfg.obstacles)
        #: each object's marker base positions m_b (k, 3) in its body frame (eq. 3.17)
        self.marker_base = {o: np.array(OBJECTS[o].markers, dtype=float) for o in cfg.objects}
        # a saved calibration (calibration=<path>) is the T_base^camera estimate (wam_env.calibration_file)
        self._loaded_calibration = self._calibration_record = None
        if cfg.calibration:
            self._loaded_calibration, self._calibration_record = load_saved_calibration(cfg.calibration)
        # the controller's settings (its law, estimator and feed-forwards; the
        # simulated plant's rates and disturbances for the simulation backend)
        preset = CONTROLLERS[cfg.controller]
        self.sim_config = SimConfig(arm=cfg.arm, control_hz=cfg.control_hz, physics_hz=cfg.physics_hz,
                                    disturbances=Disturbances() if cfg.disturbances else Disturbances.none(), **preset)
        self.arm_model = wamctl.ArmModel.from_urdf_xml(to_urdf(self.robot))
        resolution = self._open_backend()
        self.ctrl_config = controller_config(self.robot, self.sim_config, resolution)
        # the table guard watches the scene's table, and every link its
        # declared obstacles (§4.1 "Object Avoidance")
        self.ctrl_config.table_z = self.table_z
        self._scene_obstacles = [wamctl.Obstacle(o.name, np.array(o.center), np.array(o.half), o.rotation)
                                 for o in self.scene.obstacles]
        self.ctrl_config.obstacles = self._scene_obstacles
        self.ik = ArmIK(self.arm_model)
        self.v_limit = np.asarray(self.arm_model.v_max)
        self._v_cap = 0.95 * self.v_limit
        (x0, x1), (y0, y1) = WORKSPACE_XY
        z0, z1 = WORKSPACE_Z_ABOVE_TABLE
        self._workspace_lo = np.array([x0, y0, self.table_z + z0])
        self._workspace_hi = np.array([x1, y1, self.table_z + z1])
        # the 4-DOF Cartesian action's mapping (position IK + J3, trapezoid) runs in C++: one call per step
        self._position_joint_action = wamctl.PositionJointAction(
            self._workspace_lo, self._workspace_hi, cfg.max_step, cfg.max_rot_step, 2, 2, self.ik.config.damping,
            self.ik.config.secondary_damping, self.ik.lower, self.ik.upper, self._v_cap, cfg.max_joint_accel,
            self.ctrl_config.j_max, cfg.step_profile_s) if self.n < 6 else None
        self.ready_q = self._ready_configuration()
        # the hand's ranges (the description's; the scene's servos and the real hand share them)
        hand = self.robot.hand
        self._spread_max = float(hand.spread_range[1])
        self._closed = min(HAND_CLOSED, float(hand.inner_range[1]))
        self.hand_closed = self._closed  # rad of the finger target at grasp action +1
        # action space
        if cfg.action_mode == "joint":
            n_arm = self.n
        else:
            n_arm = 4 if self.n < 6 else 6
        self.action_space = spaces.Box(-1.0, 1.0, (n_arm + 2,), np.float32)
        n_obs = 2 * self.n + 13 + self._task_obs_size()
        self.observation_space = spaces.Dict({
            "observation": spaces.Box(-np.inf, np.inf, (n_obs,), np.float64),
            "achieved_goal": spaces.Box(-np.inf, np.inf, (3,), np.float64),
            "desired_goal": spaces.Box(-np.inf, np.inf, (3,), np.float64),
        })
        self._needs_reset = True
        self._options: dict[str, Any] = {}
        self._object: str | None = None
        self._rest_box: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._last_obs: dict[str, np.ndarray] | None = None

    # ------------------------------------------------------------------
    # the experiment's description
    def _experiment_info(self) -> dict[str, Any]:
        """The experiment as the grasp database describes it, in
        :class:`wam_gad.records.ExperimentInfo`'s fields (reset's
        ``info["experiment"]``; thesis §3.4.2 "one set of meta data for each
        experiment"): the robot, its controller law, estimator and gains, the
        rates, the object and the scene, the calibration and the software.
        A backend adds what only it knows (its source, measured rate, the
        object's drawn parameters)."""
        cfg, sc, c = self.cfg, self.sim_config, self.ctrl_config
        obj = None
        if self._object is not None:
            spec = OBJECTS[self._object]
            # geom and size: a one-primitive object's MuJoCo geom, else "compound" and its bounding half extents
            obj = {"name": spec.name, "geom": spec.geom, "size": [float(x) for x in spec.size],
                   "parts": len(spec.parts), "density": spec.density,
                   "markers": [[float(x) for x in m] for m in spec.markers]}
        return {
            "robot": cfg.arm, "dof": self.n, "with_hand": bool(self.robot.with_hand),
            "controller": sc.law,
            "gains": gains_record(c.kp, c.ki, c.kd),
            "control_rate_hz": float(cfg.control_hz),
            "object": self._object,
            "calibration": copy.deepcopy(self._calibration_record),   # fresh info on every call (gymnasium)
            "robot_config": {
                "description": self.robot.description,
                "controller": {"law": sc.law, "preset": cfg.controller, "estimator": sc.estimator,
                               "gravity_comp": bool(c.gravity_comp), "inertia_ff": bool(c.inertia_ff),
                               "friction_comp": bool(c.friction_comp), "coriolis_comp": bool(c.coriolis_comp)},
                "rates_hz": {"control": float(cfg.control_hz), "policy": float(cfg.policy_hz),
                             "mocap": float(cfg.mocap_hz)},
                "action_mode": cfg.action_mode,
                "blend_steps": bool(cfg.blend_steps),
                "scene": {"objects": list(cfg.objects), "table_z": float(self.table_z),
                          "obstacles": [dataclasses.asdict(o) for o in self.scene.obstacles]},
                "object": obj,
            },
            "extra": {"software": dict(software()), "instruction": self._instruction()},
        }

    # ------------------------------------------------------------------
    # backend hooks
    def _open_backend(self) -> np.ndarray | None:
        """Build or connect what runs the task (before the controller's
        configuration is made); returns the joints' encoder resolution (rad),
        or None if unknown."""
        raise NotImplementedError

    def _put_object(self, name: str | None, rng: np.random.Generator, pose: tuple | None = None, *,
                    mass: float | None = None, friction: float | None = None) -> None:
        """Put the object ``name`` (None: none) on the table for this
        episode, at ``pose`` (x, y, yaw; base frame) or a drawn place, of
        ``mass`` (kg) and sliding ``friction`` or drawn ones; set
        :attr:`_object` and, where known, :attr:`_rest_box`."""
        raise NotImplementedError

    def _hand_positions(self) -> np.ndarray:
        """The hand's finger 1, 2, 3 inner joints and spread (rad)."""
        raise NotImplementedError

    def _object_pose(self, info: dict) -> tuple[np.ndarray, np.ndarray]:
        """The pose (R, p) in the base frame of the object in play, as this
        backend knows it (the simulator: the truth; the lab: the tracked
        pose); the task judges the step by it."""
        raise NotImplementedError

    # ------------------------------------------------------------------
    # reset(options=...)
    #: the options a task's reset takes: name -> what it is (the error lists them)
    reset_options: dict[str, str] = {}
    backend_reset_options: dict[str, str] = {}   # a backend's own (the simulation's start pose)

    def _check_reset_options(self, options: Any) -> dict[str, Any]:
        """``reset(options=...)`` checked before anything moves: a dict of this
        task's documented options (:attr:`reset_options`); unknown ones refused."""
        if options is None:
            return {}
        if not isinstance(options, dict):
            raise EnvConfigError(f"reset(options=...) takes a dict, got {type(options).__name__}")
        known = {**self.reset_options, **self.backend_reset_options}
        unknown = sorted(set(options) - set(known))
        if unknown:
            accepted = "; ".join(f"{k}: {v}" for k, v in known.items()) or "none"
            raise EnvConfigError(f"reset(options=...): unknown option(s) {', '.join(map(repr, unknown))}; "
                                 f"{type(self).__name__} accepts {accepted}")
        return dict(options)

    def _table_pose(self, pose: Any) -> tuple[float, float, float]:
        """A reset option's (x, y, yaw) on the table, inside the workspace (m, rad)."""
        try:
            x, y, yaw = (float(v) for v in pose)
        except (TypeError, ValueError):
            raise EnvConfigError(f"reset(options=...): object_pose is (x, y, yaw) in m and rad, got {pose!r}") from None
        (x0, x1), (y0, y1) = WORKSPACE_XY
        if not (np.isfinite([x, y, yaw]).all() and x0 <= x <= x1 and y0 <= y <= y1):
            raise EnvConfigError(f"reset(options=...): object_pose ({x:g}, {y:g}) is outside the workspace "
                                 f"x in [{x0}, {x1}], y in [{y0}, {y1}] m (base frame)")
        return x, y, yaw

    # ------------------------------------------------------------------
    # task hooks
    def _task_obs_size(self) -> int:
        return 0

    def _reset_task(self, rng: np.random.Generator) -> None:
        raise NotImplementedError

    def _start_tracking(self, frames: TrackingFrames) -> None:
        """The reset's first tracking frame (a task may set its goal from it)."""

    def _task_observation(self, tool_p: np.ndarray, frames: TrackingFrames) -> np.ndarray:
        return np.zeros(0)

    def _goals(self, tool_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _evaluate(self, obs: dict, info: dict) -> tuple[float, bool]:
        """Fill ``info`` (is_success, reward terms) and return (reward, terminated)."""
        raise NotImplementedError

    def _reset_info(self, info: dict) -> None:
        pass

    def _instruction(self) -> str:
        """The task in words (a LeRobot dataset's task string)."""
        raise NotImplementedError

    def _task_obstacles(self) -> list:
        """The task's obstacles for this episode (wamctl.Obstacle), besides the scene's."""
        return []

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray | float:
        raise NotImplementedError

    @property
    def reward_reads_info(self) -> bool:
        """Whether :meth:`compute_reward` reads ``info`` (a HER buffer must then
        keep the step infos: SB3's ``copy_info_dict``)."""
        return False

    def compute_terminated(self, achieved_goal, desired_goal, info) -> bool:
        return False

    def compute_truncated(self, achieved_goal, desired_goal, info) -> bool:
        return False

    # ------------------------------------------------------------------
    def _ready_configuration(self) -> np.ndarray:
        """The ready pose: the tool above the table centre, approach straight
        down (4-DOF: the position-approach IK; 7-DOF: the full pose with the
        hand's x axis along base x)."""
        q0 = np.zeros(self.n)
        q0[1], q0[3] = 0.8, 2.2
        if self.n < 6:
            q, _ = self.ik.position_approach(q0, READY_TOOL, np.array([0.0, 0.0, -1.0]), iterations=200)
        else:
            R = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
            q, _, _ = self.ik.pose(q0, READY_TOOL, R, iterations=300)
        return q

    # ------------------------------------------------------------------ actions
    def _check_action(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise InvalidAction(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if not np.isfinite(a).all():
            bad = ~np.isfinite(a)
            raise InvalidAction(f"action has non-finite entries at index {np.flatnonzero(bad).tolist()}: {a.tolist()}")
        # (np.minimum/np.maximum: np.clip's Python dispatch costs more than the rest of this check)
        return np.minimum(np.maximum(a, -1.0), 1.0)

    def _trapezoid_limits(self, delta: np.ndarray, v_cap: np.ndarray, a_cap: float) -> tuple[np.ndarray, np.ndarray]:
        """Per-joint (v, a) of a profile covering ``delta`` in
        ``cfg.step_profile_s``: accelerate a third, cruise a third, decelerate
        a third (App. A.2), within the joint's velocity limit and ``a_cap``;
        the period is shortened by the controller's jerk ramps
        (``wamctl.fit_step``)."""
        d = np.abs(delta)
        T = wamctl.fit_step(self.cfg.step_profile_s, float(np.max(d / self.ctrl_config.j_max)))
        v = np.minimum(np.maximum(d * (1.5 / T), 1e-3), v_cap)
        a = np.minimum(np.maximum(d * (4.5 / T ** 2), 1e-2), a_cap)
        return v, a

    @staticmethod
    def _step_base(last: np.ndarray, goal: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Where the next step's move is planned from, given where the last
        one was planned from (``last``): the last step's
        target ``goal`` (blended steps add to it), but no farther ahead of
        the ``reference`` at the step's end than the step profile's own
        remainder (a quarter of the last step's move; 0.3 with the jerk
        ramps' margin). An arm that falls behind its plan (wamd advancing on
        fewer ticks than the wall clock's, a profile capped by the limits)
        would otherwise have its targets wound up ahead of it, each step's
        action added to the last one's unreached target."""
        reach = 0.3 * np.abs(goal - last) + 1e-9
        return reference + np.clip(goal - reference, -reach, reach)

    def _joint_action_move(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The joint action's move: (target, v, a) of a trapezoid covering
        dq = action × max_joint_step from the reference, within the limits."""
        cfg = self.cfg
        target = np.clip(self._q_ref + a[:self.n] * cfg.max_joint_step, self.ik.lower, self.ik.upper)
        v, acc = self._trapezoid_limits(target - self._q_ref, 0.95 * self.v_limit, cfg.max_joint_accel)
        return target, v, acc

    def _clip_workspace(self, p: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(p, self._workspace_lo), self._workspace_hi)

    # ------------------------------------------------------------------ observation
    def _tool(self) -> tuple[np.ndarray, np.ndarray]:
        """Tool pose from the encoders (what the controller computes)."""
        return self.ik.tool_pose(self._q_meas)

    def _observe(self, frames: TrackingFrames) -> dict[str, np.ndarray]:
        p, R = self._tool()
        obs = np.concatenate([self._q_meas, self._qd_est, p, R[:, 0], R[:, 2], self._hand_positions(),
                              self._task_observation(p, frames)])
        ag, dg = self._goals(p)          # fresh float64 arrays (the tasks copy)
        return {"observation": obs, "achieved_goal": ag, "desired_goal": dg}


def gains_record(kp, ki, kd) -> dict[str, list[float]]:
    """PID gains as the grasp database records them (Table B.3's per-joint lists)."""
    return {"kp": [float(x) for x in kp], "ki": [float(x) for x in ki], "kd": [float(x) for x in kd]}
