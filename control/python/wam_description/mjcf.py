"""MJCF (MuJoCo) generated from the description: the same frames, masses and
inertias as the URDF (geometry.py), plus the hand's finger joints, couplings
and servos, joint friction and damping for the simulated plant, and arm torque
motors (gear 1, ctrl = joint torque in N·m).

``to_mjcf(robot)`` gives a model of the robot alone (base frame = world);
``scene`` adds bodies (a table, objects, lights) beside it.
"""

from __future__ import annotations

import numpy as np

from . import Robot
from .geometry import dh_constant, hand_bodies, hand_composite, link_inertial, mat_to_quat_wxyz, palm_inertial

ARM_RGBA = "0.78 0.78 0.80 1"
HAND_RGBA = "0.25 0.25 0.28 1"


def _f(x: float) -> str:
    return repr(float(x))


def _v(v) -> str:
    return " ".join(_f(x) for x in v)


def _inertial(mass, com, I) -> str:
    return (f'<inertial pos="{_v(com)}" mass="{_f(mass)}" fullinertia="{_f(I[0, 0])} {_f(I[1, 1])} '
            f'{_f(I[2, 2])} {_f(I[0, 1])} {_f(I[0, 2])} {_f(I[1, 2])}"/>')


def _pose(T: np.ndarray) -> str:
    return f'pos="{_v(T[:3, 3])}" quat="{_v(mat_to_quat_wxyz(T[:3, :3]))}"'


def _geom(g, cls: str) -> str:
    if g.fromto:
        return f'<geom class="{cls}" type="{g.type}" fromto="{_v(g.fromto)}" size="{_f(g.radius)}"/>'
    size = g.size if g.size else (g.radius,)
    return f'<geom class="{cls}" type="{g.type}" pos="{_v(g.pos)}" size="{_v(size)}"/>'


def robot_body(robot: Robot, *, base_pos=(0.0, 0.0, 0.0), hand: str = "full") -> str:
    """The ``<body name="base">`` tree of the robot. ``hand``: "full" (finger
    joints), "lumped" (one rigid body, as the controller's model) or "none"."""
    out = [f'<body name="base" pos="{_v(base_pos)}" childclass="wam">']
    out += [_geom(g, "wam_geom") for g in robot.geoms if g.link == "base"]
    T = np.eye(4)
    for i, L in enumerate(robot.links, start=1):
        com, I = link_inertial(L)
        out.append(f'<body name="{L.name}" {_pose(T)}>')
        out.append(_inertial(L.mass, com, I))
        out.append(f'<joint name="j{i}" class="wam_joint" range="{_f(L.lower)} {_f(L.upper)}" '
                   f'damping="{_f(L.viscous)}" frictionloss="{_f(L.coulomb)}" armature="{_f(L.armature)}"/>')
        out += [_geom(g, "wam_geom") for g in robot.geoms if g.link == L.name]
        C = dh_constant(L.a, L.d, L.alpha)
        out.append(f'<site name="frame{i}" {_pose(C)} size="0.005"/>')
        T = C
    T_tool = T @ dh_constant(0.0, robot.tool_d, 0.0)
    if robot.with_hand and hand != "none":
        out.append(f'<body name="tool" {_pose(T_tool)}>')
        out.append('<site name="tool" size="0.006" rgba="1 0 0 1"/>')
        out.extend(_hand(robot) if hand == "full" else _lumped_hand(robot))
        out.append("</body>")
    else:
        out.append(f'<site name="tool" {_pose(T_tool)} size="0.006" rgba="1 0 0 1"/>')
    out += ["</body>"] * (robot.dof + 1)
    return "\n".join(out)


def _lumped_hand(robot: Robot) -> list[str]:
    m, c, I = hand_composite(robot)
    h = robot.hand
    return [_inertial(m, c, I),
            f'<geom class="hand_geom" type="cylinder" pos="0 0 {_f(h.mount_z / 2)}" '
            f'size="{_f(h.palm_radius)} {_f(-h.mount_z / 2)}"/>']


def _hand(robot: Robot) -> list[str]:
    h = robot.hand
    palm = palm_inertial(robot)
    out = ['<body name="palm">', _inertial(palm.mass, palm.com, palm.inertia),
           f'<geom name="palm" class="hand_geom" type="cylinder" pos="0 0 {_f(h.mount_z / 2)}" '
           f'size="{_f(h.palm_radius)} {_f(-h.mount_z / 2)}"/>']
    bodies = hand_bodies(robot)
    children: dict[str, list] = {}
    for b in bodies:
        children.setdefault(b.parent, []).append(b)

    def emit(b) -> None:
        T = np.eye(4); T[:3, :3] = b.rot; T[:3, 3] = b.pos
        out.append(f'<body name="{b.name}" {_pose(T)}>')
        out.append(_inertial(b.mass, b.com, b.inertia))
        lo, hi = b.joint_range
        out.append(f'<joint name="{b.joint}" class="hand_joint" axis="{_v(b.axis)}" range="{_f(lo)} {_f(hi)}"/>')
        cls = "fingertip" if b.is_tip else "hand_geom"
        out.append(f'<geom name="{b.name}" class="{cls}" type="box" pos="{_v(b.box_center)}" size="{_v(b.box_half)}"/>')
        if b.is_tip:
            out.append(f'<site name="{b.name[:2]}_tip" pos="{_f(2 * b.box_center[0])} 0 0" size="0.004"/>')
        for c in children.get(b.name, []):
            emit(c)
        out.append("</body>")

    for b in children.get("palm", []):
        emit(b)
    out.append("</body>")
    return out


def defaults(robot: Robot) -> str:
    h = robot.hand
    return f"""<default>
  <default class="wam">
    <default class="wam_joint"><joint type="hinge" axis="0 0 1" limited="true"/></default>
    <default class="wam_geom"><geom rgba="{ARM_RGBA}" contype="1" conaffinity="1" group="2" density="0"/></default>
    <default class="hand_joint"><joint type="hinge" limited="true" damping="0.05" frictionloss="0.001" armature="0.001"/></default>
    <default class="hand_geom"><geom rgba="{HAND_RGBA}" contype="1" conaffinity="1" group="2" density="0" friction="{_f(h.finger_friction)} 0.01 0.001"/></default>
    <default class="fingertip"><geom rgba="0.15 0.15 0.15 1" contype="1" conaffinity="1" group="2" density="0" friction="{_f(h.finger_friction)} 0.02 0.002" condim="4"/></default>
    <site group="4" rgba="0 1 0 0.6"/>
  </default>
</default>"""


def actuators(robot: Robot, hand: str = "full") -> str:
    """Arm torque motors (ctrl = joint torque, N·m) and the hand's servos: one
    per finger motor (inner joint; the outer follows by the coupling) and one
    for the spread."""
    out = ["<actuator>"]
    for i, L in enumerate(robot.links, start=1):
        out.append(f'<motor name="m{i}" joint="j{i}" gear="1" ctrllimited="true" ctrlrange="{_f(-L.effort)} {_f(L.effort)}"/>')
    if robot.with_hand and hand == "full":
        h = robot.hand
        lo, hi = h.inner_range
        for i in (1, 2, 3):
            out.append(f'<position name="f{i}" joint="f{i}_inner" kp="{_f(h.motor_kp)}" ctrlrange="{_f(lo)} {_f(hi)}" '
                       f'forcerange="{_f(-h.motor_force)} {_f(h.motor_force)}"/>')
        slo, shi = h.spread_range
        out.append(f'<position name="spread" joint="f1_spread" kp="{_f(h.spread_kp)}" ctrlrange="{_f(slo)} {_f(shi)}" '
                   f'forcerange="{_f(-h.spread_force)} {_f(h.spread_force)}"/>')
    out.append("</actuator>")
    return "\n".join(out)


def equalities(robot: Robot, hand: str = "full") -> str:
    """Hand couplings: F2's spread mirrors F1's (one spread motor, thesis §1.3);
    each outer link follows its inner link by the BH8-280 ratio."""
    if not (robot.with_hand and hand == "full"):
        return ""
    r = robot.hand.outer_ratio
    out = ["<equality>",
           '<joint name="spread_coupling" joint1="f2_spread" joint2="f1_spread" polycoef="0 1 0 0 0" solref="0.005 1"/>']
    for i in (1, 2, 3):
        out.append(f'<joint name="f{i}_coupling" joint1="f{i}_outer" joint2="f{i}_inner" polycoef="0 {_f(r)} 0 0 0" solref="0.005 1"/>')
    out.append("</equality>")
    return "\n".join(out)


def contacts(robot: Robot) -> str:
    """Exclude the link pairs whose primitive envelopes overlap by construction
    (the upper arm inside the shoulder housing when J2 pitches; the forearm
    around the wrist links), which the real arm's shapes do not."""
    pairs = [("link1", "link3"), ("link2", "link4")]
    if robot.dof >= 7:
        pairs += [("link4", "link6"), ("link4", "link7"), ("link5", "link7")]
    rows = [f'<exclude body1="{a}" body2="{b}"/>' for a, b in pairs if a != b]
    return "<contact>" + "".join(rows) + "</contact>"


def to_mjcf(robot: Robot, *, timestep: float = 0.0005, hand: str = "full", base_pos=(0.0, 0.0, 0.0),
            worldbody_extra: str = "", asset_extra: str = "", name: str | None = None) -> str:
    """The whole MJCF document. ``timestep`` defaults to 2 kHz physics.
    ``worldbody_extra`` goes after the robot, so the arm's joints stay first
    (the simulated plant drives joints and actuators 0..dof-1)."""
    name = name or f"{robot.arm}{'_bh8' if robot.with_hand else ''}"
    return f"""<mujoco model="{name}">
<!-- Generated by wam_description from {robot.source.name}; do not edit. -->
<compiler angle="radian" autolimits="true"/>
<option timestep="{_f(timestep)}" gravity="0 0 {_f(-robot.gravity)}" integrator="implicitfast"/>
{defaults(robot)}
<asset>{asset_extra}</asset>
<worldbody>
{robot_body(robot, base_pos=base_pos, hand=hand)}
{worldbody_extra}
</worldbody>
{contacts(robot)}
{actuators(robot, hand)}
{equalities(robot, hand)}
</mujoco>
"""
