"""A small, real Gymnasium environment for the grasp-database tests.

``TickArmEnv`` is an n-joint arm of unit inertias under a joint PD
controller running at ``control_rate_hz`` with ``ticks_per_step`` control
ticks per environment step, so each ``step`` produces exactly what the
project's WAM environments will expose (see :mod:`wam_gad.gym_wrapper`):

* ``info["controller_ticks"]`` — t, block, mode, q, qd, qdes, qddes, wdes,
  wddes, tau of every tick of the step (wdes/wddes NaN unless
  ``cartesian=True``, B.4.2);
* ``info["tracking"]`` — one tracking frame per step: a 3-marker trackable
  "object" drifting on the table, its expected markers m_e = R m_b + p
  (eq. 3.17), measured markers with noise, errors (eq. 3.18), one stray raw
  marker, and every other frame not updated (values copied, §3.4.2);
* ``info["hand"]`` — one hand sample per step, the fingers closing after a
  "GC" (close) command at step 5;
* ``info["contacts"]`` — the hand on the "object" (a cylinder of radius
  ``CONTACT_RADIUS`` about its tracked position): nothing until step 6, then
  F3 alone, from step 7 F3 opposite F1 and F2 at ±60°, each pushing 2 N
  along its normal into the object (a dict of the fields, as any env may
  give); with ``touch=False``, never; with ``estimated=True``, as the real
  path's estimate gives them: 3 mm and 0.05 rad of uncertainty, the force
  not estimated (0 N, its sd NaN);
* ``info["is_success"]`` when the joints reach the goal.

The action is the joint target (n,). Everything random comes from
``self.np_random``, so a seed reproduces an episode exactly.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from wam_gad.records import cartesian_width

ENV_ID = "GadTest/TickArm-v0"

MARKER_BASE = np.array([[0.03, 0.0, 0.0], [-0.02, 0.025, 0.0], [-0.01, -0.03, 0.02]])
CONTACT_RADIUS = 0.04                                              # m
CONTACT_ANGLES = {"f3_outer": np.pi, "f1_outer": np.pi / 3, "f2_outer": -np.pi / 3}  # rad about the object's z


class TickArmEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, n_joints: int = 4, control_rate_hz: float = 1000.0, ticks_per_step: int = 10,
                 cartesian: bool = False, kp: float = 400.0, kd: float = 40.0, step_sleep_s: float = 0.0,
                 goal_tolerance: float = 0.02, touch: bool = True, estimated: bool = False):
        self.n = int(n_joints)
        self.rate = float(control_rate_hz)
        self.k = int(ticks_per_step)
        self.cartesian = bool(cartesian)
        self.kp, self.kd = float(kp), float(kd)
        self.step_sleep_s = float(step_sleep_s)
        self.tol = float(goal_tolerance)
        self.touch = bool(touch)
        self.estimated = bool(estimated)
        self.dt = self.k / self.rate
        self.action_space = spaces.Box(-2.0, 2.0, (self.n,), np.float64)
        self.observation_space = spaces.Box(-np.inf, np.inf, (2 * self.n,), np.float64)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        rng = self.np_random
        self.q = rng.uniform(-0.5, 0.5, self.n)
        self.qd = np.zeros(self.n)
        self.qdes = self.q.copy()
        self.goal = rng.uniform(-1.0, 1.0, self.n) if not (options and "goal" in options) \
            else np.asarray(options["goal"], float)
        self.block = 0
        self.t = 0.0
        self.steps = 0
        self.object_p = np.array([0.6, 0.0, 0.05]) + rng.normal(0, 0.01, 3)
        self.fingers = np.zeros(4)
        self.last_frame = None
        info = {"experiment": {"robot": "wam4" if self.n == 4 else "wam7", "dof": self.n, "with_hand": True,
                               "controller": "pd-test", "gains": {"kp": [self.kp] * self.n, "kd": [self.kd] * self.n},
                               "control_rate_hz": self.rate, "object": "mug"}}
        return self._obs(), info

    def step(self, action):
        target = np.clip(np.asarray(action, float), -2.0, 2.0)
        ticks = {key: [] for key in ("t", "block", "mode", "q", "qd", "qdes", "qddes", "wdes", "wddes", "tau")}
        h = 1.0 / self.rate
        for _ in range(self.k):
            self.block += 1
            self.t += h
            qdes_prev = self.qdes.copy()
            self.qdes = self.qdes + np.clip(target - self.qdes, -0.5 * h, 0.5 * h)  # 0.5 rad/s profile
            qddes = (self.qdes - qdes_prev) / h
            tau = self.kp * (self.qdes - self.q) + self.kd * (qddes - self.qd)
            self.qd = self.qd + h * (tau - 0.5 * self.qd)      # unit inertia, viscous friction
            self.q = self.q + h * self.qd                      # semi-implicit Euler
            c = cartesian_width(self.n)
            if self.cartesian:
                mode = 9  # Cartesian, x axis (B.4.1)
                wdes = [0.6 + 0.01 * np.sin(self.t), 0.1, 0.2, 0.3, 0.0, 0.0][:c]
                wddes = [0.01 * np.cos(self.t), 0.0, 0.0, 0.0, 0.0, 0.0][:c]
            else:
                mode, wdes, wddes = 0, [np.nan] * c, [np.nan] * c
            for key, v in (("t", self.t), ("block", self.block), ("mode", mode), ("q", self.q.copy()),
                           ("qd", self.qd.copy()), ("qdes", self.qdes.copy()), ("qddes", qddes),
                           ("wdes", wdes), ("wddes", wddes), ("tau", tau)):
                ticks[key].append(v)
        self.steps += 1
        if self.step_sleep_s:
            time.sleep(self.step_sleep_s)
        err = float(np.linalg.norm(self.q - self.goal))
        success = err < self.tol
        info = {"controller_ticks": {k: np.asarray(v) for k, v in ticks.items()},
                "tracking": self._tracking(), "hand": self._hand(), "contacts": self._contacts(),
                "is_success": success}
        return self._obs(), -err, success, False, info

    # ------------------------------------------------------------------ sensors
    def _obs(self) -> np.ndarray:
        return np.concatenate([self.q, self.qd])

    def _tracking(self) -> dict:
        rng = self.np_random
        updated = self.steps % 2 == 1 or self.last_frame is None
        if updated:
            self.object_p = self.object_p + np.array([0.001, 0.0, 0.0])
            yaw = 0.01 * self.steps
            R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
            quat = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
            expected = MARKER_BASE @ R.T + self.object_p                       # eq. 3.17
            actual = expected + rng.normal(0, 2e-4, expected.shape)
            stray = rng.uniform(-1, 1, (1, 3))
            self.last_frame = dict(position=self.object_p.copy(), quaternion=quat, marker_actual=actual,
                                   marker_expected=expected,
                                   marker_error=np.linalg.norm(actual - expected, axis=1),  # eq. 3.18
                                   raw=np.vstack([actual, stray]))
        f = {k: v.copy() for k, v in self.last_frame.items()}  # fresh arrays in every info
        return {"t": [self.t], "frame_updated": [updated], "raw_markers": [f["raw"]],
                "trackables": {"object": {
                    "marker_base": MARKER_BASE.copy(), "tracked": [True], "position": f["position"][None],
                    "quaternion": f["quaternion"][None], "marker_actual": f["marker_actual"][None],
                    "marker_expected": f["marker_expected"][None], "marker_error": f["marker_error"][None]}}}

    def _contacts(self) -> dict:
        links = [] if self.steps < 6 or not self.touch else ["f3_outer"] if self.steps == 6 else list(CONTACT_ANGLES)
        a = np.array([CONTACT_ANGLES[x] for x in links])
        out = np.column_stack([np.cos(a), np.sin(a), np.zeros(len(a))]).reshape(len(a), 3)
        c = len(links)
        out = {"t": np.full(c, self.t), "link": links, "position": self.object_p + CONTACT_RADIUS * out,
               "normal": -out, "force": -2.0 * out, "friction": np.full(c, 0.8), "torsion": np.full(c, 0.005),
               "center": np.repeat(self.object_p[None], c, 0), "length": np.full(c, 0.06)}
        if self.estimated:
            out.update(force=np.zeros((c, 3)), position_sd=np.full(c, 0.003), normal_sd=np.full(c, 0.05),
                       force_sd=np.full(c, np.nan))
        return out

    def _hand(self) -> dict:
        command = "GC" if self.steps == 5 else None
        vel = np.zeros(4)
        if self.steps >= 5:
            vel = np.array([1.0, 1.0, 1.0, 0.0])
            self.fingers = np.minimum(self.fingers + vel * self.dt, 2.4)
        return {"t": [self.t], "position": self.fingers[None].copy(), "velocity": vel[None],
                "strain": np.array([[10.0, 11.0, 12.0]]) * self.steps, "command": [command]}


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point="gad_testenv:TickArmEnv", max_episode_steps=40)
