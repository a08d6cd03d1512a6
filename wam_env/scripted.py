"""A scripted grasp for ``WAMGrasp-v0``: approach above the tracked object,
descend, close the hand, lift, hold.

It sees only what a policy sees: the observation (encoder tool position,
tracked object pose, hand joints) and the object's name from ``info``, which
gives its geometry (the experimenter knows the objects' geometry, §3.3; the
tracker gives only a pose). It works with the Cartesian action of either
arm: its rotation entries keep the approach as close to straight down as
the arm allows (4-DOF: J3 driven to 0, the planar arm; 7-DOF: the tool z
axis turned to −z).

>>> env = gym.make("WAMGrasp-v0", objects="box")
>>> policy = ScriptedGrasp(env)
>>> obs, info = env.reset(seed=0); policy.reset(info)
>>> while True:
...     obs, r, term, trunc, info = env.step(policy(obs, info))
...     if term or trunc: break
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import gymnasium as gym
import numpy as np
from scipy.spatial.transform import Rotation

from .errors import EnvConfigError
from wam_description.objects import FAMILIES, OBJECTS


@dataclass
class ScriptParameters:
    """Heights are of the tool point (the palm centre, 1 cm in front of the
    palm surface) relative to the top of the object, except
    ``min_tool_height`` (above the table); times in seconds. A table's keys
    are shape families (``wam_description.objects.FAMILIES``) or objects, an
    object's entry before its family's."""

    approach_height: float = 0.10     # m above the object's top
    # Each step commands gain × the remaining error, saturated at the full
    # action, and nothing of the last `deadband` of it: the measured tool
    # trails the (blended) reference, so correcting the whole error each step
    # overshoots and the action flips sign every step (a 5 Hz chatter)
    gain: float = 0.5
    deadband: float = 0.001           # m of tool position error left uncorrected
    rotation_gain: float = 0.5        # the same for J3 (4-DOF) / the approach's tilt (7-DOF)
    rotation_deadband: float = 0.002  # rad
    grasp_height: dict | None = None  # per family or object, m relative to the top (default below)
    position_tolerance: float = 0.008  # m: close enough to the approach point to descend
    grasp_tolerance: float = 0.003    # m: close enough to the grasp point to close the hand
    hold_at_grasp_point: bool = True  # close the hand holding the grasp point (False: where the tool was, as before issue 15)
    align_tolerance: float = 0.002    # m, horizontal alignment required before closing
    stall_steps: int = 3              # steps without progress that end the descent (the hand rests on the object)
    close_time: float = 1.2           # s with the hand closing before lifting (at least)
    lift: float = 0.16                # m to raise the object
    lift_speed: float = 0.3           # fraction of the full action while lifting (gentle accelerations)
    tilt_gain: float = 0.5            # m/s of inward motion per rad of outward approach tilt while lifting
    max_approach_time: float = 4.0    # s: give up aligning and descend anyway
    spread: dict | None = None        # per family or object, spread action (default below)
    preshape: dict | None = None      # per family or object, grasp action while approaching (default below)
    offset: dict | None = None        # per family or object, m along the hand's y axis (towards the thumb, finger 3)
    squeeze: dict | None = None       # per family or object, see squeeze_margin
    stall_rate: float = 0.1           # rad/s: fingers slower than this while closing rest on the object
    # per family or object, m above the table the tool point stays while
    # grasping (default below): the open fingertips reach about 0.11 m below
    # it, so a low object is grasped from there, not from its top
    min_tool_height: dict | None = None

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        """Every table's keys are families or objects (a misspelt key would be
        ignored); the gains are in (0, 1], the deadbands and tolerances >= 0."""
        for name in ("gain", "rotation_gain"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"ScriptParameters.{name} must be in (0, 1], got {getattr(self, name)!r}")
        for name in ("deadband", "rotation_deadband", "position_tolerance", "grasp_tolerance"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"ScriptParameters.{name} must be >= 0, got {getattr(self, name)!r}")
        known = set(FAMILIES) | set(OBJECTS)
        for f in fields(self):
            table = getattr(self, f.name)
            if isinstance(table, dict):
                bad = sorted(set(table) - known)
                if bad:
                    raise ValueError(f"ScriptParameters.{f.name}: unknown key(s) {', '.join(bad)}; a key is a "
                                     f"family ({', '.join(FAMILIES)}) or an object (wam objects)")

    # Each table is by the object's family (the cross-section the fingers
    # meet); an override may name a family or one object.
    def _pick(self, name: str, table: dict, override: dict | None):
        family = OBJECTS[name].family
        if override:
            if name in override:
                return override[name]
            if family in override:
                return override[family]
        return table[family]

    def height(self, name: str) -> float:
        # the palm's face is at the tool point: stop just above the top; the
        # ball is lower than the open fingers are long (0.10 m): stop higher so
        # that the closing tips pass under its equator before the table
        return self._pick(name, {"flat": 0.003, "round": 0.003, "ball": 0.035, "bar": 0.003}, self.grasp_height)

    def floor(self, name: str) -> float:
        # measured (5 seeds each): a cube, a bar of soap, a D cell 1-4/5 at
        # 0.10 m, 5/5 at 0.115 m; a lying bar is pinched lower, its round
        # side below the fingertips (screwdriver, hammer 0/6 at 0.115 m, 3-4/6 at 0.105 m)
        return self._pick(name, {"flat": 0.115, "round": 0.115, "ball": 0.115, "bar": 0.105}, self.min_tool_height)

    def spread_action(self, name: str, across_hand_y: bool = True) -> float:
        # fingers 1 and 2 side by side opposite the thumb (a two-sided squeeze
        # along the hand's y axis); a bar lying along the hand's y axis is
        # squeezed along its x instead, between fingers 1 and 2 spread to π
        bar = -1.0 if across_hand_y else 1.0
        return self._pick(name, {"flat": -1.0, "round": -1.0, "ball": -1.0, "bar": bar}, self.spread)

    def squeeze_margin(self, name: str) -> float | None:
        """rad the finger target is set past the contact once the fingers
        have stopped on the object (None: keep closing at full force). A
        light squeeze for round sides: a finger pushing hard slides its tip
        along the curved side and squeezes the bottle out."""
        return self._pick(name, {"flat": None, "round": 0.05, "ball": None, "bar": None}, self.squeeze)

    def contact_depth(self, name: str) -> float:
        # m below the tool point where the closing fingers meet the object
        return min({"flat": 0.07, "round": 0.085, "ball": 0.075, "bar": 0.085}[OBJECTS[name].family], 2 * OBJECTS[name].half_height)

    def offset_y(self, name: str) -> float:
        return self._pick(name, {"flat": 0.0, "round": 0.0, "ball": 0.0, "bar": 0.0}, self.offset)

    def shape(self, name: str) -> float:
        # fingers open flat while approaching
        return self._pick(name, {"flat": -1.0, "round": -1.0, "ball": -1.0, "bar": -1.0}, self.preshape)


class ScriptedGrasp:
    """Callable policy ``action = policy(obs, info)``; call ``reset(info)``
    with the reset's info at the start of every episode."""

    #: the name the grasp database records its episodes under
    name = "scripted"

    def __init__(self, env: gym.Env, params: ScriptParameters | None = None):
        base = env.unwrapped
        if base.cfg.action_mode != "cartesian":
            raise EnvConfigError("the scripted grasp needs action_mode='cartesian'")
        self.n = base.n
        self.dt = base.cfg.dt
        self.max_step = base.cfg.max_step
        self.max_rot = base.cfg.max_rot_step
        self._rotation = np.zeros(env.action_space.shape[0] - 5)
        self.k = env.action_space.shape[0]
        self.table_z = base.table_z
        self.closed = base.hand_closed
        self.p = params or ScriptParameters()
        # the recording wrapper, if any, records episodes as this policy's
        env.set_wrapper_attr("policy_name", self.name)
        self.reset({})

    def reset(self, info: dict) -> None:
        self.phase = "approach"
        self.t_phase = 0.0
        self.name = info.get("object")
        self.lift_z: float | None = None
        self.grasp = 1.0
        self._across_hand_y = True

    def _move(self, tool: np.ndarray, target: np.ndarray, grasp: float, speed: float = 1.0) -> np.ndarray:
        a = np.zeros(self.k, dtype=np.float32)
        a[:3] = np.clip(self.p.gain * _dead(target - tool, self.p.deadband) / self.max_step, -speed, speed)
        a[3:self.k - 2] = self._rotation
        a[-2] = grasp
        a[-1] = self.p.spread_action(self.name, self._across_hand_y)
        return a

    def __call__(self, obs: dict, info: dict) -> np.ndarray:
        if self.name is None:
            self.name = info.get("object")
            if self.name is None:
                raise ValueError("ScriptedGrasp needs info['object'] (call reset(info) with the reset's info)")
        o = obs["observation"]
        n = self.n
        tool = o[2 * n:2 * n + 3]
        if n < 6:   # J3 towards 0: the planar arm, approach nearest vertical
            turn = np.array([-o[2]])
        else:       # turn the approach (tool z) to -z, about the axis z × (-z_base)
            z = o[2 * n + 6:2 * n + 9]
            w = np.cross(z, [0.0, 0.0, -1.0])
            s = np.linalg.norm(w)
            turn = w / s * np.arctan2(s, -z[2]) if s > 1e-9 else np.zeros(3)
        turn = self.p.rotation_gain * _dead(turn, self.p.rotation_deadband)
        self._rotation = np.clip(turn / self.max_rot, -1.0, 1.0)
        obj = o[2 * n + 13:2 * n + 16]
        top = obj[2] + OBJECTS[self.name].top
        # the hand's y axis (fingers 1, 2 at -y, the thumb at +y) from its x and z axes
        approach = o[2 * n + 6:2 * n + 9]
        hand_y = np.cross(approach, o[2 * n + 3:2 * n + 6])
        spec = OBJECTS[self.name]
        if spec.family == "bar":
            # a bar lies along its body x axis: squeeze across it (chosen
            # until the fingers close), centred on its centre of mass
            x, y, z, w = o[2 * n + 16:2 * n + 20]
            R = Rotation.from_quat([x, y, z, w]).as_matrix()
            if self.phase in ("approach", "descend"):
                axis = R[:, 0]
                self._across_hand_y = abs(axis @ o[2 * n + 3:2 * n + 6]) >= abs(axis @ hand_y)
            obj = obj + np.append((R @ spec.mass_properties[1])[:2], 0.0)
        # centre the fingers' contact depth, not the palm, on the object's
        # axis: the approach is tilted a few degrees (§2.3.3)
        depth = self.p.contact_depth(self.name)
        centre = obj[:2] - self.p.offset_y(self.name) * hand_y[:2] - depth * approach[:2] / max(-approach[2], 0.5)
        above = np.array([centre[0], centre[1], top + self.p.approach_height])
        grasp_at = np.array([centre[0], centre[1],
                             max(top + self.p.height(self.name), self.table_z + self.p.floor(self.name))])
        self.t_phase += self.dt
        shape = self.p.shape(self.name)
        if self.phase == "approach":
            a = self._move(tool, above, shape)
            if np.linalg.norm(tool - above) < self.p.position_tolerance or self.t_phase > self.p.max_approach_time:
                self._next("descend")
                self._best = np.inf
                self._stalled = 0
            return a
        if self.phase == "descend":
            a = self._move(tool, grasp_at, shape)
            d = float(np.linalg.norm(tool - grasp_at))
            d_xy = float(np.linalg.norm(tool[:2] - grasp_at[:2]))
            self._stalled = self._stalled + 1 if d > self._best - 1e-3 else 0
            self._best = min(self._best, d)
            stalled = self._stalled >= self.p.stall_steps and d < 0.02
            aligned = d_xy < self.p.align_tolerance
            reached = d < self.p.grasp_tolerance and aligned
            if reached or (stalled and aligned) or self.t_phase > self.p.max_approach_time:
                self._next("close")
                # hold at the grasp point when the tool reached it; where the hand rests on
                # the object (stalled) or the descent timed out, where the tool is
                self._hold_at = grasp_at.copy() if reached and self.p.hold_at_grasp_point else tool.copy()
                self._fingers_prev = o[2 * n + 9:2 * n + 12].copy()
                self._unread = 0
            return a
        if self.phase == "close":
            # close: the hand stops each finger on the object (the env's
            # hand loop, like the BH8 firmware's stall stop); then set the
            # squeeze (the env maps the grasp action -1..1 to 0..closed rad)
            fingers = o[2 * n + 9:2 * n + 12]
            margin = self.p.squeeze_margin(self.name)
            # judged from two readings of the hand: a step that brought none (the real hand's
            # blocking moves, read back when they end; info without "hand") says nothing of its motion
            self._unread += 1
            if "hand" in info:
                since = self._unread * self.dt          # steps since the last reading (in simulation: one)
                if margin is not None and self.grasp == 1.0 and self.t_phase > 3 * self.dt:
                    if np.all(np.abs(fingers - self._fingers_prev) / since < self.p.stall_rate):
                        target = float(np.mean(fingers)) + margin
                        self.grasp = float(np.clip(2.0 * target / self.closed - 1.0, -1.0, 1.0))
                self._fingers_prev, self._unread = fingers.copy(), 0
            a = self._move(tool, self._hold_at, self.grasp)
            if self.t_phase >= self.p.close_time:
                self._next("lift")
                self.lift_z = self._hold_at[2] + self.p.lift
                self._lift_xy = self._hold_at[:2].copy()
            return a
        # lift and hold: raise the hand, drawing it towards the base as it
        # rises so that the approach stays near vertical (for the 4-DOF arm
        # the approach pitch is set by the tool position, §2.3.3)
        approach = o[2 * n + 6:2 * n + 9]
        radial = np.array([tool[0], tool[1], 0.0])
        radial /= max(np.linalg.norm(radial), 1e-6)
        tilt = float(np.arctan2(approach @ radial, -approach[2]))
        self._lift_xy = self._lift_xy - self.p.tilt_gain * tilt * radial[:2] * self.dt
        target = np.array([self._lift_xy[0], self._lift_xy[1], self.lift_z])
        return self._move(tool, target, self.grasp, self.p.lift_speed)

    def _next(self, phase: str) -> None:
        self.phase = phase
        self.t_phase = 0.0


def _dead(error: np.ndarray, band: float) -> np.ndarray:
    """``error`` shortened by ``band`` (zero inside it): a deadband with no
    jump at its edge."""
    size = float(np.linalg.norm(error))
    return error * (1.0 - band / size) if size > band else np.zeros_like(error)


def run_episode(env: gym.Env, policy, seed: int | None = None, options: dict | None = None) -> dict:
    """One whole episode of ``policy`` (``policy.reset(info)`` at the start,
    ``policy(obs, info)`` each step, as :class:`ScriptedGrasp` and
    :class:`wam_env.bc.BCPolicy`); returns the last step's ``info``."""
    obs, info = env.reset(seed=seed, options=options)
    policy.reset(info)
    while True:
        obs, _, terminated, truncated, info = env.step(policy(obs, info))
        if terminated or truncated:
            return info
