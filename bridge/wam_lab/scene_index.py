"""Ids into a compiled test-bed scene (:func:`wam_description.scene.build_mjcf`),
looked up once by name: the arm's joints and motors, the hand's joints and
actuators, each object's body, geoms, free joint and markers, the table."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from wam_description import Robot
from wam_description.objects import OBJECTS


#: the hand's measured joints, in the order its position reading gives them
#: (F1-F3 inner, spread; BH8-262 "FGET P", the records' HandSamples.position)
HAND_JOINTS = ("f1_inner", "f2_inner", "f3_inner", "f1_spread")


@dataclass
class SceneIndex:
    """Ids into the compiled scene, looked up once."""

    arm_joints: np.ndarray
    hand_qpos: dict[str, int]        # f1_spread, f1_inner, ... -> qpos address
    hand_actuators: dict[str, int]   # f1, f2, f3, spread -> actuator id
    tool_site: int
    object_body: dict[str, int]
    object_geoms: dict[str, np.ndarray]   # every geom of the object's body (its convex parts)
    object_qpos: dict[str, int]      # free joint qpos address (7 values)
    object_qvel: dict[str, int]      # free joint dof address (6 values)
    object_markers: dict[str, np.ndarray]  # (k, 3) marker base positions in the body frame
    table_geom: int

    @classmethod
    def build(cls, model: mujoco.MjModel, robot: Robot, objects: tuple[str, ...]) -> "SceneIndex":
        n = robot.dof
        names = [model.joint(j).name for j in range(n)]
        if names != [f"j{i}" for i in range(1, n + 1)]:
            raise RuntimeError(f"the arm's joints must come first in the scene, got {names}")
        if [model.actuator(a).name for a in range(n)] != [f"m{i}" for i in range(1, n + 1)]:
            raise RuntimeError("the arm's torque motors must be the scene's first actuators")
        jid = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)  # noqa: E731
        hand_q = {}
        for name in ("f1_spread", "f2_spread", "f1_inner", "f2_inner", "f3_inner", "f1_outer", "f2_outer", "f3_outer"):
            j = jid(name)
            if j >= 0:
                hand_q[name] = int(model.jnt_qposadr[j])
        hand_a = {}
        for name in ("f1", "f2", "f3", "spread"):
            a = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
            if a >= 0:
                hand_a[name] = a
        ob, og, oq, ov, om = {}, {}, {}, {}, {}
        for o in objects:
            b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, o)
            ob[o] = b
            og[o] = np.flatnonzero(model.geom_bodyid == b)
            j = jid(f"{o}_free")
            oq[o] = int(model.jnt_qposadr[j])
            ov[o] = int(model.jnt_dofadr[j])
            sites = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"{o}_marker{k}")
                     for k in range(len(OBJECTS[o].markers))]
            om[o] = np.array([model.site_pos[s] for s in sites])
        return cls(np.arange(n), hand_q, hand_a, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tool"),
                   ob, og, oq, ov, om, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table"))
