"""Forward kinematics and gravity of one arm three ways: the thesis's own
formulas (``wam_env.thesis``), Pinocchio (``wam_env.kinematics``) and MuJoCo
(the MJCF that ``wam_description.mjcf.to_mjcf`` generates, hand bodies and
finger joints included).

Used by scripts/check_model.py (the table and the JSON line) and by the tests,
so that both check exactly the same thing.

MuJoCo side: arm joints j1..jN are qpos[0:N]; the hand joints follow and are
held at 0 (fingers open, spread 0), where the hand's bodies sum to the
thesis's 1.2 kg at [0, 0, -0.04] m in the tool frame (wam.toml D4). The tool
frame is the site ``tool``; frame i is the site ``frame{i}``. Gravity is
``qfrc_bias`` at zero velocity, which MuJoCo defines with the sign of a torque
to be applied against the load, the same as Pinocchio's and the thesis's G.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from . import thesis
from wam_description import Robot
from wam_description.mjcf import to_mjcf
from .kinematics import Kinematics


class MujocoArm:
    """The generated MJCF of ``robot`` loaded in MuJoCo, with accessors for
    the thesis's frames and the gravity torques of the arm joints."""

    def __init__(self, robot: Robot, *, hand: str = "full"):
        self.robot = robot
        self.n = robot.dof
        self.model = mujoco.MjModel.from_xml_string(to_mjcf(robot, hand=hand))
        self.data = mujoco.MjData(self.model)
        for i in range(1, self.n + 1):
            jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, f"j{i}")
            if self.model.jnt_qposadr[jid] != i - 1 or self.model.jnt_dofadr[jid] != i - 1:
                raise RuntimeError(f"MJCF joint j{i} is not at qpos[{i - 1}]")
        self._sites = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, f"frame{i}")
                       for i in range(1, self.n + 1)]
        self._sites.append(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "tool"))
        if min(self._sites) < 0:
            raise RuntimeError("MJCF lacks a frame site")

    def _set(self, q) -> None:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n,):
            raise ValueError(f"q must have shape ({self.n},), got {q.shape}")
        self.data.qpos[:] = 0.0
        self.data.qpos[: self.n] = q
        self.data.qvel[:] = 0.0

    def frame_transforms(self, q) -> np.ndarray:
        """(n+2, 4, 4): T_0^i for i = 0 (the base body, at the world origin) .. n+1."""
        self._set(q)
        mujoco.mj_kinematics(self.model, self.data)
        out = [np.eye(4)]
        for s in self._sites:
            T = np.eye(4)
            T[:3, :3] = self.data.site_xmat[s].reshape(3, 3)
            T[:3, 3] = self.data.site_xpos[s]
            out.append(T)
        return np.array(out)

    def tool_transform(self, q) -> np.ndarray:
        return self.frame_transforms(q)[-1]

    def gravity(self, q) -> np.ndarray:
        """qfrc_bias of the arm joints at zero velocity (N·m)."""
        self._set(q)
        mujoco.mj_forward(self.model, self.data)
        return self.data.qfrc_bias[: self.n].copy()


@dataclass
class ErrorStats:
    """Max and mean of one comparison over the configurations."""

    name: str
    unit: str
    values: list[float] = field(default_factory=list)

    def add(self, err: float) -> None:
        self.values.append(float(err))

    @property
    def max(self) -> float:
        return max(self.values) if self.values else float("nan")

    @property
    def mean(self) -> float:
        return float(np.mean(self.values)) if self.values else float("nan")


@dataclass
class ArmComparison:
    arm: str
    n_configs: int
    fk: list[ErrorStats]  # position (m) and rotation (matrix entries) per pair
    gravity: list[ErrorStats]  # N·m per pair

    def max_position_error(self) -> float:
        return max(s.max for s in self.fk if s.unit == "m")

    def max_gravity_error(self) -> float:
        return max(s.max for s in self.gravity)


def compare_arm(robot: Robot, configs: np.ndarray, *, progress=None) -> ArmComparison:
    """Compare FK (all frames 1..n+1, position and rotation) and gravity over
    ``configs`` between the thesis formulas, Pinocchio and MuJoCo. The
    closed-form gravity of App. B.1.3 exists only for the 4-DOF arm; App.
    C.1's definition (``thesis.gravity_c1``) is used for every arm.

    ``progress`` wraps the configuration iterator (e.g. tqdm).
    """
    kin = Kinematics(robot)
    mj = MujocoArm(robot)
    fk_pairs = [("thesis D-H (eq. 2.2)", "Pinocchio"), ("thesis D-H (eq. 2.2)", "MuJoCo"), ("Pinocchio", "MuJoCo")]
    fk = []
    for a, b in fk_pairs:
        fk.append(ErrorStats(f"FK position {a} vs {b}", "m"))
        fk.append(ErrorStats(f"FK rotation {a} vs {b}", "1"))
    g_sources = ["Pinocchio", "MuJoCo", "thesis App. C.1 (Σ g m ∂z/∂q)"]
    if robot.dof == 4:
        g_sources.insert(0, "thesis App. B.1.3 closed form")
    g_pairs = [(g_sources[i], g_sources[j]) for i in range(len(g_sources)) for j in range(i + 1, len(g_sources))]
    grav = [ErrorStats(f"gravity {a} vs {b}", "N·m") for a, b in g_pairs]
    it = configs if progress is None else progress(configs)
    for q in it:
        frames = {"thesis D-H (eq. 2.2)": thesis.dh_frames(robot, q)[1:],
                  "Pinocchio": kin.frame_transforms(q)[1:],
                  "MuJoCo": mj.frame_transforms(q)[1:]}
        for k, (a, b) in enumerate(fk_pairs):
            Ta, Tb = frames[a], frames[b]
            fk[2 * k].add(np.max(np.linalg.norm(Ta[:, :3, 3] - Tb[:, :3, 3], axis=1)))
            fk[2 * k + 1].add(np.max(np.abs(Ta[:, :3, :3] - Tb[:, :3, :3])))
        g = {"Pinocchio": kin.gravity(q), "MuJoCo": mj.gravity(q),
             "thesis App. C.1 (Σ g m ∂z/∂q)": thesis.gravity_c1(robot, q)}
        if robot.dof == 4:
            g["thesis App. B.1.3 closed form"] = thesis.gravity_closed_form(robot, q)
        for s, (a, b) in zip(grav, g_pairs):
            s.add(np.max(np.abs(g[a] - g[b])))
    return ArmComparison(robot.arm, len(configs), fk, grav)


__all__ = ["MujocoArm", "ErrorStats", "ArmComparison", "compare_arm"]
