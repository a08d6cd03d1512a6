"""Constructor arguments of the WAM environments (the ``gym.make`` kwargs),
validated in one place."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from ..errors import EnvConfigError
from wam_description.objects import OBJECTS
from wam_description.scene import BoxObstacle

ARMS = ("wam4", "wam7")
ACTION_MODES = ("cartesian", "joint")
REWARD_TYPES = ("sparse", "dense")
# the controller's settings by name (wam_env.sim.SimConfig fields): "wamd" is wamd's own defaults
# (`wam wamd`, the emulated lab's), which a real episode's twin needs to run as the arm did
CONTROLLERS = {
    "full": dict(estimator="moving_average", inertia_ff=True, friction_comp=True, coriolis_comp=True),
    "thesis": dict(estimator="backward_euler"),
    "wamd": dict(estimator="backward_euler", inertia_ff=True),
}


def _ratio(a: float, b: float, what: str) -> int:
    r = a / b
    if abs(r - round(r)) > 1e-9 or round(r) < 1:
        raise EnvConfigError(f"{what}: {a:g} Hz is not an integer multiple of {b:g} Hz")
    return int(round(r))


@dataclass(frozen=True)
class WAMEnvConfig:
    """Every environment argument. Units: Hz, m, rad, s."""

    arm: str = "wam4"
    action_mode: str = "cartesian"
    reward_type: str = "sparse"
    objects: tuple[str, ...] = ()
    # fixed boxes on or above the table (wam_description.scene.BoxObstacle, or dicts
    # with name, center, half[, yaw]): in the scene, and every link keeps the
    # description's obstacle_margin from them (§4.1 "Object Avoidance")
    obstacles: tuple = ()
    # rates: controller 500 Hz (thesis §2.1), physics an integer multiple of
    # it, the policy an integer divisor of the 100 Hz mocap (§3.1.2). Physics
    # at 1 kHz by default; physics_hz=500 (one 2 ms MuJoCo step per control
    # tick, MuJoCo's default timestep, as Gymnasium-Robotics' Fetch) runs
    # about 1.5x faster and the scripted grasp succeeds about as often (box,
    # cylinder, sphere 100/100/100 % against 100/99/100 %, 100 seeds each).
    control_hz: float = 500.0
    physics_hz: float = 1000.0
    policy_hz: float = 10.0
    mocap_hz: float = 100.0
    # simulated motion capture (wam_env.tracking)
    marker_noise: float = 0.0003
    marker_dropout: float = 0.02
    frame_dropout: float = 0.0
    calibration_error: tuple[float, float] = (0.001, 0.001)
    calibration: str | None = None     # a saved `wam calibrate` JSON: its T_base^camera is the estimate (replaces the drawn error)
    # plant and controller
    disturbances: bool = True          # friction, encoder/torque quantisation, latency (wam_env.sim.Disturbances)
    controller: str = "full"           # "full": moving-average velocity + inertial/friction/Coriolis feed-forward; "thesis": PID + gravity, backward Euler; "wamd": wamd's defaults (backward Euler + inertial feed-forward)
    # action scaling (per step)
    max_step: float = 0.03             # m, tool position change at |a| = 1
    max_rot_step: float = 0.10         # rad, J3 (4-DOF) / tool rotation (7-DOF) change at |a| = 1
    max_joint_step: float = 0.1        # rad, joint change at |a| = 1 (action_mode="joint")
    max_joint_accel: float = 40.0      # rad/s², cap of a step's trapezoid acceleration
    # True: a step's joint move lasts 1.5 steps (a half step each to accelerate,
    # cruise and decelerate) and the next step's move starts in its deceleration,
    # superposed (the controller's via-point blending, §4.1), so steps flow into
    # one motion; False: each step's move is rest to rest within the step
    blend_steps: bool = True
    # hand: the BarrettHand moves its motors at a set velocity (§2.6); the
    # set points ramp toward the commanded targets at 100 Hz
    finger_speed: float = 2.0          # rad/s of the inner joints (140° in about 1.2 s)
    spread_speed: float = 1.5          # rad/s
    finger_stall_lag: float = 0.15     # rad a closing finger's set point may lead the finger (squeeze ≤ kp·lag = the servo's 3 N·m)
    # start state
    start_noise: float = 0.05          # rad, uniform per joint around the ready pose
    # episode ends
    terminate_on_success: bool = False
    # the grasp: end the episode when the object falls off the table. Ended there, a
    # fall costs a learner less than a slow failure (the learned grasp's sphere
    # failures are falls); off, it costs the rest of the episode, but SAC + HER
    # then learned nothing in 100 000 steps (README, issue 17)
    terminate_on_fall: bool = True
    # the grasp: the fall that ends the episode also costs this (≥ 0; reward −1 − fall_penalty
    # there). At γ/(1 − γ) (19 at γ 0.95) it costs what failing on would: no cheap exit
    fall_penalty: float = 0.0
    auto_clear_faults: bool = True     # clear a latched controller fault at the next step
    # rendering
    width: int = 480
    height: int = 480
    camera: str = "overview"

    def __post_init__(self) -> None:
        if self.arm not in ARMS:
            raise EnvConfigError(f"arm must be one of {ARMS}, got {self.arm!r}")
        if self.action_mode not in ACTION_MODES:
            raise EnvConfigError(f"action_mode must be one of {ACTION_MODES}, got {self.action_mode!r}")
        if isinstance(self.fall_penalty, bool) or not isinstance(self.fall_penalty, (int, float)) \
                or not (self.fall_penalty >= 0.0 and math.isfinite(self.fall_penalty)):
            raise EnvConfigError(f"fall_penalty must be a finite number ≥ 0, got {self.fall_penalty!r}")
        if self.fall_penalty > 0.0 and not self.terminate_on_fall:
            raise EnvConfigError("fall_penalty is paid at the fall that ends the episode: it needs "
                                 "terminate_on_fall=True (off, a fallen object costs −1 a step already)")
        if self.reward_type not in REWARD_TYPES:
            raise EnvConfigError(f"reward_type must be one of {REWARD_TYPES}, got {self.reward_type!r}")
        if self.controller not in CONTROLLERS:
            raise EnvConfigError(f"controller must be one of {tuple(CONTROLLERS)}, got {self.controller!r}")
        objs = (self.objects,) if isinstance(self.objects, str) else tuple(self.objects)
        object.__setattr__(self, "objects", objs)
        for o in objs:
            if o not in OBJECTS:
                raise EnvConfigError(f"unknown object {o!r}; known objects: {sorted(OBJECTS)}")
        if len(set(objs)) != len(objs):
            raise EnvConfigError(f"an object is listed twice in objects={objs}")
        try:
            obstacles = tuple(BoxObstacle.of(o) for o in self.obstacles)
        except (TypeError, ValueError) as e:
            raise EnvConfigError(f"obstacles: {e}") from None
        if len({o.name for o in obstacles}) != len(obstacles):
            raise EnvConfigError(f"obstacle names must differ: {[o.name for o in obstacles]}")
        object.__setattr__(self, "obstacles", obstacles)
        for name in ("control_hz", "physics_hz", "policy_hz", "mocap_hz", "max_step", "max_rot_step",
                     "max_joint_step", "max_joint_accel", "finger_speed", "spread_speed", "finger_stall_lag"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0 and v < float("inf")):
                raise EnvConfigError(f"{name} must be a positive number, got {v!r}")
        _ = (self.substeps, self.ticks_per_step, self.ticks_per_frame)   # each raises on a bad rate ratio
        if self.ticks_per_step % self.ticks_per_frame:
            raise EnvConfigError(f"policy_hz ({self.policy_hz:g}) must divide mocap_hz ({self.mocap_hz:g})")
        for name in ("marker_noise", "start_noise"):
            if getattr(self, name) < 0:
                raise EnvConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("marker_dropout", "frame_dropout"):
            p = getattr(self, name)
            if not 0 <= p < 1:
                raise EnvConfigError(f"{name} must be in [0, 1), got {p}")
        if len(self.calibration_error) != 2 or min(self.calibration_error) < 0:
            raise EnvConfigError(f"calibration_error must be (metres, radians) >= 0, got {self.calibration_error}")
        object.__setattr__(self, "calibration_error", tuple(float(x) for x in self.calibration_error))
        if self.calibration is not None:
            import os
            if not isinstance(self.calibration, (str, os.PathLike)) or not str(self.calibration):
                raise EnvConfigError(f"calibration must be the path of a saved calibration JSON, got {self.calibration!r}")
            object.__setattr__(self, "calibration", str(self.calibration))
        if not (16 <= int(self.width) <= 1280 and 16 <= int(self.height) <= 1024):
            raise EnvConfigError(f"width/height must be within 16..1280 x 16..1024, got {self.width}x{self.height}")

    @property
    def substeps(self) -> int:
        return _ratio(self.physics_hz, self.control_hz, "physics_hz / control_hz")

    @property
    def ticks_per_step(self) -> int:
        return _ratio(self.control_hz, self.policy_hz, "control_hz / policy_hz")

    @property
    def ticks_per_frame(self) -> int:
        return _ratio(self.control_hz, self.mocap_hz, "control_hz / mocap_hz")

    @property
    def dt(self) -> float:
        """Seconds of simulated time per environment step."""
        return 1.0 / self.policy_hz

    @property
    def step_profile_s(self) -> float:
        """Seconds a step's joint move lasts (before its jerk ramps): 1.5
        steps when they blend (``blend_steps``), else one."""
        return (1.5 if self.blend_steps else 1.0) * self.dt

    @classmethod
    def from_kwargs(cls, defaults: dict, kwargs: dict) -> "WAMEnvConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise EnvConfigError(f"unknown environment argument(s) {unknown}; valid: {sorted(names)}")
        return cls(**{**defaults, **kwargs})
