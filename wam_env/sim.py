"""The simulated arm under the compiled controller: one call builds the
MuJoCo model from the description, the controller from the description's
gains (thesis Table B.3) and the plant with a real WAM's disturbances.

>>> from wam_env.sim import SimArm
>>> arm = SimArm()                      # 4-DOF WAM + hand, 500 Hz control, 2 kHz physics
>>> arm.controller.move_joints(arm.home[None] + [[0.5, 0, 0, 0]], [0.5] * 4, [1.0] * 4)
>>> log = arm.run(1.0)                  # one second of ticks, all in C++
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

import wamctl
import wamctl.sim

from wam_description import Robot, load
from wam_description.geometry import collision_capsules
from wam_description.mjcf import to_mjcf
from wam_description.urdf import to_urdf


@dataclass
class Disturbances:
    """What the simulated WAM does to the controller (thesis §2.1, B.5.2)."""

    friction: bool = True              # joint Coulomb + viscous friction (wam.toml)
    encoder_quantization: bool = True  # motor encoder counts through the cable drive
    torque_quantization: bool = True   # 14-bit puck torque units through the drive
    latency: bool = True               # one control tick of torque latency

    @classmethod
    def none(cls) -> "Disturbances":
        return cls(False, False, False, False)


@dataclass
class SimConfig:
    arm: str = "wam4"
    with_hand: bool = True
    control_hz: float = 500.0     # thesis §2.1; 1 kHz and more selectable
    physics_hz: float = 2000.0    # MuJoCo steps per second (an integer multiple of control_hz)
    disturbances: Disturbances = field(default_factory=Disturbances)
    law: str = "pid_torque"       # pid_torque | computed_torque | impedance
    estimator: str = "backward_euler"  # the thesis's (eq. 2.18); moving_average | exponential | kalman
    friction_comp: bool = False
    coriolis_comp: bool = False
    gravity_comp: bool = True
    inertia_ff: bool = False      # M(q)·q̈_des feed-forward on the PID torque law

    def __post_init__(self) -> None:
        if self.control_hz <= 0 or self.physics_hz <= 0:
            raise ValueError("control_hz and physics_hz must be positive")
        ratio = self.physics_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"physics_hz ({self.physics_hz}) must be an integer multiple of control_hz ({self.control_hz})")


LAWS = {"pid_torque": wamctl.ControlLaw.PID_TORQUE, "computed_torque": wamctl.ControlLaw.COMPUTED_TORQUE,
        "impedance": wamctl.ControlLaw.IMPEDANCE}
ESTIMATORS = {"backward_euler": wamctl.Estimator.BACKWARD_EULER, "moving_average": wamctl.Estimator.MOVING_AVERAGE,
              "exponential": wamctl.Estimator.EXPONENTIAL, "kalman": wamctl.Estimator.KALMAN}


def controller_config(robot: Robot, cfg: SimConfig, resolution: np.ndarray | None = None) -> "wamctl.ControllerConfig":
    """Controller configuration from the description: Table B.3 gains, the
    friction shaping of §2.1.3 and the safety limits."""
    if cfg.law not in LAWS:
        raise ValueError(f"unknown control law {cfg.law!r} (one of {sorted(LAWS)})")
    if cfg.estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {cfg.estimator!r} (one of {sorted(ESTIMATORS)})")
    c = wamctl.ControllerConfig()
    c.dt = 1.0 / cfg.control_hz
    c.law = LAWS[cfg.law]
    g = robot.gains
    c.kp, c.ki, c.kd = g.kp, g.ki, g.kd
    c.pid_limit, c.integral_limit = g.pid_limit, g.integral_limit
    c.gravity_comp = cfg.gravity_comp
    c.friction_comp = cfg.friction_comp
    c.coriolis_comp = cfg.coriolis_comp
    c.inertia_ff = cfg.inertia_ff
    c.fc = np.array([l.coulomb for l in robot.links])
    c.fv = np.array([l.viscous for l in robot.links])
    c.friction_dead_zone = robot.friction_dead_zone
    c.friction_blend = robot.friction_blend
    est = wamctl.EstimatorConfig()
    est.kind = ESTIMATORS[cfg.estimator]
    if resolution is not None:
        est.meas_std = np.maximum(resolution / np.sqrt(12.0), 1e-7)
    c.estimator = est
    lim = robot.limits
    c.kp_max, c.ki_max, c.kd_max = (lim.gain_factor * x for x in (g.kp, g.ki, g.kd))
    c.a_max, c.j_max = lim.acceleration, lim.jerk
    c.tool_v_max, c.tool_a_max, c.tool_j_max = lim.tool_speed, lim.tool_acceleration, lim.tool_jerk
    c.tool_w_max, c.tool_alpha_max, c.tool_rot_j_max = lim.rotation_speed, lim.rotation_acceleration, lim.rotation_jerk
    c.tau_rate_max = np.full(robot.dof, lim.torque_rate)
    c.speed_governor_s = lim.speed_governor
    s = robot.safety
    c.vl1, c.vl2 = s["vl1"], s["vl2"]
    c.table_z, c.table_margin = s["table_z"], s["table_margin"]
    c.capsules = [wamctl.LinkCapsule(k.link, np.array(k.a), np.array(k.b), k.radius, k.hand)
                  for k in collision_capsules(robot)]
    c.obstacle_margin = s["obstacle_margin"]
    c.tracking_tolerance = s["tracking_tolerance"]
    return c


class SimArm:
    """MuJoCo arm + compiled controller + disturbance plant, stepped in C++."""

    def __init__(self, config: SimConfig | None = None, *, q0: np.ndarray | None = None,
                 mjcf: str | None = None):
        self.config = cfg = config or SimConfig()
        self.robot = load(cfg.arm, with_hand=cfg.with_hand)
        self.model = mujoco.MjModel.from_xml_string(mjcf or to_mjcf(self.robot, timestep=1.0 / cfg.physics_hz))
        self.data = mujoco.MjData(self.model)
        # the plant drives joints and actuators 0..dof-1: the arm must come first
        names = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(self.robot.dof)]
        if names != [f"j{i + 1}" for i in range(self.robot.dof)]:
            raise ValueError(f"the MJCF's first {self.robot.dof} joints must be the arm's j1..j{self.robot.dof}, "
                             f"got {names}: put other bodies after the robot in the worldbody")
        self.arm_model = wamctl.ArmModel.from_urdf_xml(to_urdf(self.robot))
        self.arm_data = wamctl.ArmData(self.arm_model)
        tr = self.robot.transmission
        pc = wamctl.sim.PlantConfig()
        pc.substeps = int(round(cfg.physics_hz / cfg.control_hz))
        d = cfg.disturbances
        pc.friction, pc.encoder_quantization = d.friction, d.encoder_quantization
        pc.torque_quantization, pc.latency = d.torque_quantization, d.latency
        tool = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "tool")
        self.plant = wamctl.sim.SimPlant(self.model._address, self.data._address, self.robot.dof,
                                     np.ascontiguousarray(tr.j2mp), tr.counts_per_rev.astype(float),
                                     tr.ipnm.astype(float), float(tr.puck_torque_max), pc, tool)
        self.resolution = self.plant.joint_resolution()
        self.controller = wamctl.Controller(self.arm_model, controller_config(self.robot, cfg, self.resolution))
        self.reset(self.home if q0 is None else q0)

    @property
    def home(self) -> np.ndarray:
        return self.robot.home.copy()

    @property
    def dof(self) -> int:
        return self.robot.dof

    @property
    def dt(self) -> float:
        return 1.0 / self.config.control_hz

    def reset(self, q: np.ndarray) -> None:
        """Put the arm at rest at q and re-initialise the controller there."""
        q = np.asarray(q, dtype=float)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[: self.dof] = q
        mujoco.mj_forward(self.model, self.data)
        self.plant.command(np.zeros(self.dof))
        self.plant.command(np.zeros(self.dof))
        self.controller.reset(self.plant.measure())

    def run(self, seconds: float) -> dict[str, np.ndarray]:
        """Run the closed loop for `seconds` (whole ticks) and return the log."""
        return wamctl.sim.run(self.controller, self.plant, int(round(seconds * self.config.control_hz)))

    def tool_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p, R, _ = wamctl.tool_kinematics(self.arm_model, self.arm_data, np.asarray(q, dtype=float))
        return p, R
