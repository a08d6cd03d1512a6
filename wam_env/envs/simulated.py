"""The simulation backend: the test bed in MuJoCo under the compiled
controller (thesis §2.1; :mod:`wam_env.sim`), with the simulated motion
capture (:mod:`wam_env.tracking`) and the hand's set-point loop, one C++ call
per step (``wamctl.sim.run_frames``). A task (:mod:`wam_env.envs.reach`,
:mod:`wam_env.envs.grasp`) over :class:`WAMSimEnv` is a simulated
environment; its ``info`` has the simulator's ``ground_truth``.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

import wamctl
import wamctl.sim
from wam_description.objects import OBJECTS
from wam_description.scene import build_mjcf, parking_position, resting_box, sample_placement
from wam_gad.records import ControllerTicks, HandSamples, TrackableTrack, TrackingFrames
from wam_lab.scene_index import HAND_JOINTS, SceneIndex

from ..contacts import hand_object_contacts, subtree
from ..errors import EnvConfigError, MotionCaptureError, RenderUnavailable, ResetNeeded
from ..rotations import matrix_from_rotation_vector, rotation_vector_from_matrix
from ..sim import SimArm
from ..tracking import MarkerTracker, TrackerConfig
from .base import WAMEnv

RESET_TRACKING_ATTEMPTS = 1000


@dataclasses.dataclass(frozen=True)
class PendingStep:
    """A step between its command and its physics (:meth:`WAMSimEnv._begin_step`):
    what ``wamctl.sim.run_frames`` is to run and what the step's info carries."""
    frames: int                 # motion-capture frames to run
    ticks_per_frame: int        # control ticks per frame
    frame_dt: float             # s, one frame (the hand loop's period)
    object_qpos: int            # the object in play's free-joint qpos address, -1 for none
    command_refused: str | None
    faults_cleared: int


class WAMSimEnv(WAMEnv):
    """A task in simulation (module docstring)."""

    def _open_backend(self) -> np.ndarray:
        """The scene (MJCF from the description), the simulated arm and plant,
        the hand's servo loop and the motion capture."""
        cfg = self.cfg
        xml = build_mjcf(self.robot, self.scene, timestep=1.0 / cfg.physics_hz)
        self.arm = SimArm(self.sim_config, mjcf=xml)
        self.model, self.data = self.arm.model, self.arm.data
        if abs(self.model.opt.timestep - 1.0 / cfg.physics_hz) > 1e-12:
            raise RuntimeError("scene timestep does not match physics_hz")
        self.index = SceneIndex.build(self.model, self.robot, cfg.objects)
        self._hand_act = [self.index.hand_actuators[k] for k in ("f1", "f2", "f3", "spread")]
        if self._hand_act != list(range(self._hand_act[0], self._hand_act[0] + 4)):
            raise RuntimeError("the hand's servos f1, f2, f3, spread must be consecutive actuators")
        self._hand_qpos = [self.index.hand_qpos[k] for k in HAND_JOINTS]
        self._hand_bodies = subtree(self.model, mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "palm"))
        # the hand's set-point loop runs in C++ beside the control ticks (wamctl.sim.run_frames)
        self.hand_servo = wamctl.sim.HandServo(self._hand_act[0], self._hand_qpos[:3],
                                               [cfg.finger_speed] * 3 + [cfg.spread_speed], cfg.finger_stall_lag)
        # nominal mass/inertia of every object, for the per-episode randomisation
        self._mass0 = {o: float(self.model.body_mass[self.index.object_body[o]]) for o in cfg.objects}
        self._inertia0 = {o: self.model.body_inertia[self.index.object_body[o]].copy() for o in cfg.objects}
        self.tracker = MarkerTracker(
            TrackerConfig(rate_hz=cfg.mocap_hz, marker_noise=cfg.marker_noise, marker_dropout=cfg.marker_dropout,
                          frame_dropout=cfg.frame_dropout, calibration_error=cfg.calibration_error),
            {o: self.index.object_markers[o] for o in cfg.objects})
        if self._loaded_calibration is not None:
            self.tracker.fixed_estimate = self._loaded_calibration.Tcamwam
        self._renderer = None
        self._viewer = None
        return self.arm.resolution

    # ------------------------------------------------------------------
    # pickling: an environment travels as its constructor arguments (the
    # MuJoCo model and the compiled controller are rebuilt); reset it after.
    def __getstate__(self) -> dict:
        return {"kwargs": self._kwargs, "render_mode": self.render_mode}

    def __setstate__(self, state: dict) -> None:
        self.__init__(render_mode=state["render_mode"], **state["kwargs"])

    # ------------------------------------------------------------------ objects
    def _place_object(self, name: str, position: np.ndarray, yaw: float) -> None:
        a = self.index.object_qpos[name]
        self.data.qpos[a:a + 3] = position
        self.data.qpos[a + 3:a + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        v = self.index.object_qvel[name]
        self.data.qvel[v:v + 6] = 0.0

    def _put_object(self, name: str | None, rng: np.random.Generator, pose: tuple | None = None, *,
                    mass: float | None = None, friction: float | None = None) -> None:
        """Put ``name`` in play (gravity, collisions, mass and friction drawn
        from its ranges), upright at a random place on the table
        (:func:`wam_description.scene.sample_placement`); park every other
        object."""
        for i, o in enumerate(self.cfg.objects):
            b, g = self.index.object_body[o], self.index.object_geoms[o]
            active = o == name
            self.model.body_gravcomp[b] = 0.0 if active else 1.0
            self.model.geom_contype[g] = self.model.geom_conaffinity[g] = 1 if active else 0
            if active:
                spec = OBJECTS[o]
                m, mu = rng.uniform(*spec.mass_range), rng.uniform(*spec.friction_range)   # drawn either way
                m, mu = m if mass is None else mass, mu if friction is None else friction
                self.model.body_mass[b] = m
                self.model.body_inertia[b] = self._inertia0[o] * (m / self._mass0[o])
                self.model.geom_friction[g, 0] = mu
            else:
                self._place_object(o, np.array(parking_position(self.robot, self.scene, i)), 0.0)
        self._object = name
        self._rest_box = None
        if name is not None:
            spec = OBJECTS[name]
            rest, yaw = sample_placement(spec, rng, self.table_z)     # drawn either way (the seed's stream)
            if pose is not None:
                rest, yaw = np.array([pose[0], pose[1], self.table_z + spec.half_height]), pose[2]
            self._place_object(name, rest, yaw)
            self._rest_box = resting_box(spec, rest, yaw)

    def _object_pose(self, info: dict) -> tuple[np.ndarray, np.ndarray]:
        """The object's true pose (R, p) in the base frame: a simulated task
        is judged by the ground truth."""
        a = self.index.object_qpos[self._object]
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, self.data.qpos[a + 3:a + 7])
        return R.reshape(3, 3), self.data.qpos[a:a + 3].copy()

    # ------------------------------------------------------------------ episode
    backend_reset_options = {"arm_q": "the arm's joints at the start (rad) instead of the ready pose ± start_noise "
                                      "(simulation only: a recorded episode re-simulated from where it began)"}

    def _start_q(self) -> np.ndarray:
        q = np.asarray(self._options["arm_q"], dtype=float)
        if q.shape != (self.n,) or not np.isfinite(q).all():
            raise EnvConfigError(f"reset(options=...): arm_q is {self.n} finite joint angles (rad), got "
                                 f"{np.asarray(self._options['arm_q']).tolist()}")
        bad = np.flatnonzero((q < self.ik.lower) | (q > self.ik.upper))
        if len(bad):
            j = int(bad[0])
            raise EnvConfigError(f"reset(options=...): arm_q J{j + 1} = {q[j]:.4f} rad is outside its limits "
                                 f"[{self.ik.lower[j]:.4f}, {self.ik.upper[j]:.4f}]")
        return q

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._options = self._check_reset_options(options)
        super().reset(seed=seed)
        rng = self.np_random
        cfg = self.cfg
        # a fresh controller per episode: block count and clock start at 1 (B.4.2)
        self.arm.controller = self.controller = wamctl.Controller(self.arm_model, self.ctrl_config)
        q0 = self.ready_q + rng.uniform(-cfg.start_noise, cfg.start_noise, self.n)   # drawn either way
        q0 = self._start_q() if "arm_q" in self._options else np.clip(q0, self.ik.lower, self.ik.upper)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:self.n] = q0
        self.data.ctrl[self._hand_act] = 0.0          # hand open, spread 0
        self.hand_servo.reset()
        self._reset_task(rng)                          # objects and goal
        mujoco.mj_forward(self.model, self.data)
        self.arm.plant.command(np.zeros(self.n))       # flush the one-tick torque latency
        self.arm.plant.command(np.zeros(self.n))
        q_meas = self.arm.plant.measure()
        self.controller.reset(q_meas)
        self.controller.set_obstacles(self._scene_obstacles + self._task_obstacles())
        self.tracker.start(rng)
        self._q_ref = q_meas.copy()
        self._q_meas, self._qd_est = q_meas, np.zeros(self.n)
        self._time = 0.0
        self._next_frames: int | None = None
        self._needs_reset = False
        self._cart_axis: int | None = None
        frames = self._track(np.array([0.0]), None)
        self._start_tracking(frames)
        obs = self._observe(frames)
        info = {"is_success": False, "tracking": frames, "ground_truth": self._ground_truth(),
                "hand": self._hand_sample()}
        self._add_contacts(info, 0.0)
        self._reset_info(info)
        info["experiment"] = self._experiment_info()
        self._last_obs = obs
        if self.render_mode == "human":
            self.render()
        return obs, info

    # ------------------------------------------------------------------ step
    def _command_arm(self, a: np.ndarray) -> str | None:
        """Hand one step's arm command to the controller. Returns the
        controller's refusal message, or None."""
        cfg = self.cfg
        try:
            if cfg.action_mode == "joint":
                self.controller.move_joints(*self._joint_action_move(a))
                self._cart_axis = None
            elif self.n < 6:
                # 4-DOF: tool position (3) + J3, the arm's one remaining freedom (§2.3.3):
                # clip to the workspace, ArmIK.position_joint (2 iterations), a
                # trapezoid covering the step (_trapezoid_limits), move_joints
                self._cart_axis = None
                return wamctl.command_position_joint(self.controller, self.ik.model, self.ik.data,
                                                     self._position_joint_action, self._q_ref, a)
            else:
                # 6-D Cartesian straight line in the controller (§2.3.3 with all six rows)
                p_ref, R_ref = self.ik.tool_pose(self._q_ref)
                dp = self._clip_workspace(p_ref + a[:3] * cfg.max_step) - p_ref
                dw = a[3:6] * cfg.max_rot_step
                R_t = matrix_from_rotation_vector(dw) @ R_ref
                # the step's "thirds" (App. A.2), shortened by the jerk ramps, within the tool bounds
                c = self.ctrl_config
                th, L = np.linalg.norm(dw), np.linalg.norm(dp)
                T = wamctl.fit_step(cfg.dt, max(L / c.tool_j_max, th / c.tool_rot_j_max))
                vl, al = min(max(1.5 * L / T, 1e-3), c.tool_v_max), min(max(4.5 * L / T ** 2, 1e-2), c.tool_a_max)
                vr, ar = min(max(1.5 * th / T, 1e-3), c.tool_w_max), min(max(4.5 * th / T ** 2, 1e-2), c.tool_alpha_max)
                self.controller.move_cartesian(p_ref + dp, rotation_vector_from_matrix(R_t), -1, vl, al, vr, ar)
                self._cart_axis = -1
        except wamctl.CommandRefused as e:
            return str(e)
        return None

    def step(self, action):
        p = self._begin_step(action)
        run = wamctl.sim.run_frames(self.controller, self.arm.plant, p.ticks_per_frame, p.frames, p.frame_dt,
                                    self.hand_servo, p.object_qpos)
        return self._end_step(p, run)

    def _begin_step(self, action) -> PendingStep:
        """The step up to its physics: the action checked, faults cleared,
        the hand's targets and the arm's move handed to the controller. The
        physics (``wamctl.sim.run_frames`` with :attr:`PendingStep`'s
        arguments) then runs, alone (:meth:`step`) or beside other worlds'
        (:class:`~wam_env.envs.vector.WAMVectorEnv`), and :meth:`_end_step`
        ends the step."""
        if self._needs_reset:
            raise ResetNeeded("call reset() before step() (first use, or the simulation diverged)")
        a = self._check_action(action)
        cfg = self.cfg
        cleared = 0
        if cfg.auto_clear_faults and self.controller.faults:
            cleared = int(self.controller.faults)
            self.controller.clear_faults()
        # hand: absolute targets (finger inner joints; spread), reached at the hand's speed
        self.hand_servo.command(0.5 * (a[-2] + 1.0) * self._closed, 0.5 * (a[-1] + 1.0) * self._spread_max)
        refused = self._command_arm(a)
        F = self._next_frames or cfg.ticks_per_step // cfg.ticks_per_frame
        self._next_frames = None
        qa = self.index.object_qpos[self._object] if self._object else -1
        return PendingStep(frames=F, ticks_per_frame=cfg.ticks_per_frame, frame_dt=1.0 / cfg.mocap_hz, object_qpos=qa,
                           command_refused=refused, faults_cleared=cleared)

    def _end_step(self, pending: PendingStep, run: dict) -> tuple[dict, float, bool, bool, dict]:
        """The step after its physics (``run``: what ``run_frames`` returned):
        tracking, observation, reward, info."""
        ticks, faults, frames, diverged = self._step_log(pending.frames, run)
        self._time += pending.frames / self.cfg.mocap_hz
        info: dict[str, Any] = {"controller_ticks": ControllerTicks(**ticks), "tracking": frames,
                                "command_refused": pending.command_refused,
                                "faults": int(np.bitwise_or.reduce(faults)) if len(faults) else 0,
                                "faults_cleared": pending.faults_cleared, "diverged": diverged,
                                "hand": self._hand_sample()}
        if diverged:
            warnings.warn(f"{type(self).__name__}: the MuJoCo simulation diverged at t = {self._time:.3f} s "
                          "(bad qpos/qvel/qacc); the episode is truncated, call reset()", RuntimeWarning,
                          stacklevel=3)
            self._needs_reset = True
            obs = {k: v.copy() for k, v in self._last_obs.items()}
        else:
            obs = self._observe(frames)
        info["ground_truth"] = self._ground_truth()
        # stamped as the step's record (the last tick's time: env_step.t)
        self._add_contacts(info, float(ticks["t"][-1]) if len(ticks["t"]) else self._time)
        reward, terminated = self._evaluate(obs, info)
        self._last_obs = obs
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, bool(diverged), info

    def set_next_step_duration(self, seconds: float) -> None:
        """The next step runs ``seconds`` of simulated time (whole mocap
        frames, at least one) instead of ``dt``; the task's own clock (the
        hold time) still counts it as one step. For a real episode's twin
        (:func:`wam_env.resim.resimulate`): a real step's move runs from its
        command until the next one comes, the host's time between steps
        included, and the hand closes over all of it."""
        if not np.isfinite(seconds) or seconds <= 0:
            raise ValueError(f"set_next_step_duration: seconds must be finite and positive, got {seconds!r}")
        self._next_frames = max(1, int(round(seconds * self.cfg.mocap_hz)))

    def _step_log(self, F: int, run: dict) -> tuple[dict, np.ndarray, TrackingFrames, bool]:
        """The step's control ticks, ``F`` mocap frames of them, as the C++
        step ran them (``run``: wamctl.sim.run_frames: measure, control,
        command, physics, cut at the frames so that the object's pose is taken
        at 100 Hz, with the hand's set-point loop between frames), under the
        thesis's names, and the motion capture of the object's poses."""
        cfg = self.cfg
        done = run["frames"]
        diverged = done < F
        ticks = self._merge_logs(run)
        if len(ticks["block"]):
            self._q_meas = ticks["q"][-1].copy()
            self._qd_est = ticks["qd"][-1].copy()
            # the next step adds to where this one's move comes to rest (its
            # target), not to where its reference has got to (blend_steps)
            self._q_ref = self._step_base(self._q_ref, np.asarray(self.controller.rest_target), ticks["qdes"][-1])
        t = self._time + (np.arange(done) + 1) / cfg.mocap_hz
        frames = self._track(t, run["object_pose"][:done] if self._object is not None else None)
        return ticks, run["faults"], frames, diverged

    def _merge_logs(self, log: dict) -> dict[str, np.ndarray]:
        """The step's controller ticks under the thesis's feedback names (B.4.2)."""
        w, wd = log["w_des"], log["wd_des"]
        if self.n < 6:
            # the thesis's 4 Cartesian values: the selected position axis + axis-angle (NaN outside Cartesian mode)
            if self._cart_axis is None:
                w, wd = np.full((len(w), 4), np.nan), np.full((len(w), 4), np.nan)
            else:
                sel = [self._cart_axis if self._cart_axis >= 0 else 0, 3, 4, 5]
                w, wd = w[:, sel], wd[:, sel]
        return {"t": log["t"], "block": log["block"], "mode": log["mode"], "q": log["q_meas"], "qd": log["qd_est"],
                "qdes": log["q_des"], "qddes": log["qd_des"], "wdes": w, "wddes": wd, "tau": log["tau"]}

    def _track(self, t: np.ndarray, pose: np.ndarray | None) -> TrackingFrames:
        """Motion capture (§3.1.2) of the object in play at its true poses
        ``pose`` (F, 12: position, R row-major); None: its current pose
        (the reset frame). Without an object, frames carry no markers.

        The record is the one the Grasp Acquisition Database stores (§3.4.2,
        B.3 trackables: mbase, mapos, mepos, merr, tpos, tqtr): marker base
        positions m_b, expected markers m_e = H T_base^object m_b (eq. 3.17),
        the raw markers matched to them (NaN when unmatched) and their
        distance (eq. 3.18); quaternion (w, x, y, z)."""
        F = len(t)
        name = self._object
        if name is None:
            return TrackingFrames(t=t, frame_updated=np.ones(F, bool), raw_markers=np.zeros((F, 0, 3)))
        tracker = self.tracker
        if pose is None:
            # the reset frame: an experiment starts once every trackable is
            # tracked, so repeat the frame until the fit succeeds
            a = self.index.object_qpos[name]
            pose = np.empty((1, 12))
            pose[0, :3] = self.data.qpos[a:a + 3]
            mujoco.mju_quat2Mat(pose[0, 3:], self.data.qpos[a + 3:a + 7])
            for _ in range(RESET_TRACKING_ATTEMPTS):
                frame_ok = tracker.draw_frames(1, self.np_random)
                r = tracker.observe_trackable(name, pose, self.np_random, frame_ok)
                if r["fit"][-1]:
                    break
            else:
                raise MotionCaptureError(f"the {name} was not tracked in {RESET_TRACKING_ATTEMPTS} camera frames at reset"
                                    f" (marker_dropout={self.cfg.marker_dropout}, frame_dropout="
                                    f"{self.cfg.frame_dropout}): lower the dropout rates")
        else:
            frame_ok = tracker.draw_frames(F, self.np_random)
            r = tracker.observe_trackable(name, pose, self.np_random, frame_ok)
        return TrackingFrames(
            t=t, frame_updated=np.ones(F, bool) if frame_ok is None else frame_ok, raw_markers=r["raw"],
            trackables=(TrackableTrack(name=name, marker_base=tracker.base[name], tracked=r["fit"],
                                       position=r["position"], quaternion=r["quaternion_wxyz"],
                                       marker_actual=r["actual"], marker_expected=r["expected"],
                                       marker_error=r["dist"]),))

    def _experiment_info(self) -> dict[str, Any]:
        """The base's description, and what the simulation alone knows: the
        physics rate, the plant's disturbances, the object's drawn mass and
        friction."""
        info = super()._experiment_info()
        info["source"] = "sim"
        rc = info["robot_config"]
        rc["rates_hz"]["physics"] = float(self.cfg.physics_hz)
        rc["disturbances"] = dataclasses.asdict(self.sim_config.disturbances)
        if self._object is not None:
            mass, friction = self._object_parameters()
            rc["object"].update(mass=mass, friction=friction)
        return info

    def _object_parameters(self) -> tuple[float, float]:
        """The episode's drawn mass (kg) and sliding friction of the object in play."""
        b, g = self.index.object_body[self._object], self.index.object_geoms[self._object]
        return float(self.model.body_mass[b]), float(self.model.geom_friction[g[0], 0])

    # ------------------------------------------------------------------ measurements
    def _hand_positions(self) -> np.ndarray:
        return self.data.qpos[self._hand_qpos].copy()

    def _hand_sample(self) -> HandSamples:
        """The hand's joints at the step's end (F1-F3 inner, spread; rad), as
        the real hand's position query gives them; the simulated hand has no
        strain gauges, and its rates are not measured (NaN)."""
        return HandSamples(t=np.array([self._time]), position=self._hand_positions()[None],
                           velocity=np.full((1, 4), np.nan), strain=np.full((1, 3), np.nan), command=(None,))

    def _ground_truth(self) -> dict[str, np.ndarray]:
        d = self.data
        s = self.index.tool_site
        gt = {"q": d.qpos[:self.n].copy(), "qd": d.qvel[:self.n].copy(), "tool_position": d.site_xpos[s].copy(),
              "time": float(self._time)}
        if self._object is not None:
            a = self.index.object_qpos[self._object]
            gt["object_position"] = d.qpos[a:a + 3].copy()
            gt["object_quaternion"] = d.qpos[[a + 4, a + 5, a + 6, a + 3]].copy()   # x, y, z, w
            gt["object_mass"], gt["object_friction"] = self._object_parameters()
        return gt

    def _add_contacts(self, info: dict[str, Any], t: float) -> None:
        """``info["contacts"]``: the hand's contacts with the object, MuJoCo's (exact)."""
        if self._object is not None:
            info["contacts"] = hand_object_contacts(self.model, self.data, self._hand_bodies,
                                                    self.index.object_geoms[self._object],
                                                    self.index.object_body[self._object],
                                                    OBJECTS[self._object].max_radius, t)

    # ------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array' or 'human' to make()")
            return None
        if self.render_mode == "rgb_array":
            if self._renderer is None:
                self._renderer = _offscreen_renderer(self.model, self.cfg.height, self.cfg.width)
            self._renderer.update_scene(self.data, camera=self.cfg.camera)
            return self._renderer.render()
        if self._viewer is None:
            self._viewer = _window_viewer(self.model, self.data)
        if self._viewer.is_running():
            self._viewer.sync()
        return None

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None


_GL_HELP = ("rendering needs OpenGL: on a headless Linux machine set MUJOCO_GL=egl (Debian: apt-get install "
            "libegl1 libegl-mesa0) or MUJOCO_GL=osmesa (apt-get install libosmesa6) before importing mujoco "
            "or wam_env; 'human' rendering needs a display (DISPLAY) and GLFW")


def _offscreen_renderer(model: mujoco.MjModel, height: int, width: int) -> "mujoco.Renderer":
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as e:  # GL context creation fails in many ways (ImportError, RuntimeError, OSError...)
        raise RenderUnavailable(f"offscreen rendering is not available (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}:"
                                f" {type(e).__name__}: {e}); {_GL_HELP}") from e


def _window_viewer(model: mujoco.MjModel, data: mujoco.MjData):
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        raise RenderUnavailable("render_mode='human' needs a display and none is set (DISPLAY is empty); use "
                                f"render_mode='rgb_array' on a headless machine; {_GL_HELP}")
    try:
        import mujoco.viewer
        return mujoco.viewer.launch_passive(model, data)
    except Exception as e:
        raise RenderUnavailable(f"could not open the MuJoCo viewer window ({type(e).__name__}: {e}); {_GL_HELP}") from e
