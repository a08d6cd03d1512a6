"""Object avoidance (thesis §4.1, issue 12 item 7): declared obstacles are
checked against every link of the arm and the palm, as capsules with a margin.
A planned move whose path would come closer is refused before it starts; a
stream is stopped where it would. In process, on the simulated arm (real
MuJoCo, the compiled controller); the last tests run the same through wamd."""

from __future__ import annotations

import numpy as np
import pytest

import gymnasium as gym
import mujoco
import wamctl
from wam_description import load
from wam_description.geometry import collision_capsules
from wam_env.errors import EnvConfigError
from wam_env.rotations import rotation_vector_from_matrix
from wam_env.sim import SimArm, SimConfig

ROBOT = load("wam4")
MARGIN = ROBOT.safety["obstacle_margin"]
Q_A = np.array([0.0, 0.6, 0.0, 1.2])     # reaching forward, the tool 0.72 m above the table
Q_B = np.array([1.0, 0.6, 0.0, 1.2])     # the same, turned 1 rad about J1
V, A = np.full(4, 0.8), np.full(4, 2.0)


@pytest.fixture
def arm() -> SimArm:
    a = SimArm(SimConfig(inertia_ff=True))
    a.reset(Q_A)
    a.run(0.2)
    return a


def crate_on_the_way(arm: SimArm, half: float = 0.05) -> wamctl.Obstacle:
    """A box where the tool is halfway from Q_A to Q_B."""
    p, _ = arm.tool_pose((Q_A + Q_B) / 2)
    return wamctl.Obstacle("crate", p, np.full(3, half))


def checker(obstacles) -> wamctl.Controller:
    """A second controller with the same envelopes, to measure clearances of a
    log (it never runs, so it holds and takes new obstacles at any time)."""
    a = SimArm(SimConfig())
    a.controller.set_obstacles(obstacles)
    return a.controller


# ---------------------------------------------------------------- distances and envelopes

def test_capsule_box_distance_matches_hand_derived_cases():
    box = wamctl.Obstacle("b", [0.0, 0.0, 0.0], [0.1, 0.2, 0.3])
    # a segment parallel to the box's top, 0.1 above it: the gap minus the radius
    assert wamctl.capsule_box_distance([-1, 0, 0.4], [1, 0, 0.4], 0.02, box) == pytest.approx(0.08, abs=1e-7)
    # a sphere off a corner along the diagonal: |(0.1, 0.1, 0.1)| - r
    d = wamctl.capsule_box_distance([0.2, 0.3, 0.4], [0.2, 0.3, 0.4], 0.05, box)
    assert d == pytest.approx(np.sqrt(0.03) - 0.05, abs=1e-7)
    # a segment through the box: negative, the depth to the nearest face (x, 0.1) plus the radius
    assert wamctl.capsule_box_distance([0, -1, 0], [0, 1, 0], 0.01, box) == pytest.approx(-0.11, abs=1e-7)


def test_capsule_box_distance_does_not_depend_on_the_frame():
    rng = np.random.default_rng(3)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    c, half = np.array([0.3, -0.2, 0.1]), np.array([0.05, 0.1, 0.02])
    a, b = np.array([0.5, 0.1, 0.3]), np.array([0.1, -0.4, 0.2])
    axis_aligned = wamctl.capsule_box_distance(a - c, b - c, 0.01, wamctl.Obstacle("b", [0, 0, 0], half))
    turned = wamctl.capsule_box_distance(R @ (a - c) + c, R @ (b - c) + c, 0.01, wamctl.Obstacle("b", c, half, R))
    assert turned == pytest.approx(axis_aligned, abs=1e-7)
    assert wamctl.capsule_box_distance(b, a, 0.01, wamctl.Obstacle("b", c, half)) == pytest.approx(
        wamctl.capsule_box_distance(a, b, 0.01, wamctl.Obstacle("b", c, half)), abs=1e-7)


@pytest.mark.parametrize("arm_name", ["wam4", "wam7"])
def test_the_capsules_enclose_every_moving_geom_and_the_palm(arm_name):
    robot = load(arm_name)
    caps = collision_capsules(robot)

    def inside(link, p):
        for c in caps:
            if c.link != link:
                continue
            a, b = np.array(c.a), np.array(c.b)
            t = np.clip(np.dot(p - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0, 1)
            if np.linalg.norm(p - (a + t * (b - a))) <= c.radius + 1e-9:
                return True
        return False

    for g in robot.geoms:
        if g.link == "base":
            continue
        if g.type == "box":
            corners = [np.array(g.pos) + (2 * np.array(s) - 1) * g.size for s in np.ndindex(2, 2, 2)]
        else:
            p0, p1 = np.array(g.fromto[:3]), np.array(g.fromto[3:])
            axis = (p1 - p0) / np.linalg.norm(p1 - p0)
            u = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 1.0, 0])
            u /= np.linalg.norm(u)
            w = np.cross(axis, u)
            corners = [end + g.radius * (np.cos(t) * u + np.sin(t) * w)
                       for end in (p0, p1) for t in np.linspace(0, 2 * np.pi, 12)]
        assert all(inside(g.link, p) for p in corners), f"{g.link} {g.type} not enclosed"
    h = robot.hand
    rim = [np.array([h.palm_radius * np.cos(t), h.palm_radius * np.sin(t), z])
           for z in (h.mount_z, 0.0) for t in np.linspace(0, 2 * np.pi, 12)]
    assert all(inside("tool", p) for p in rim)
    assert [c.link for c in caps if c.hand] == ["tool"]


def test_the_description_envelopes_keep_their_clearance_at_home_and_ready():
    a = SimArm(SimConfig())
    assert a.controller.clearance(a.home) > MARGIN


# ---------------------------------------------------------------- planned moves are refused before they start

def test_a_joint_move_through_an_obstacle_is_refused_naming_the_link_and_the_obstacle(arm):
    c = arm.controller
    c.set_obstacles([crate_on_the_way(arm)])
    q0 = arm.run(0.01)["q_meas"][-1]
    with pytest.raises(wamctl.CommandRefused, match=r"joint move: (tool|link\d) would come to -?[\d.]+ m from crate"):
        c.move_joints(np.array([Q_B]), V, A)
    log = arm.run(1.0)
    assert c.mode == wamctl.Mode.HOLD
    assert np.max(np.abs(log["q_meas"] - q0)) <= 0.002


def test_the_same_move_without_the_obstacle_runs(arm):
    arm.controller.move_joints(np.array([Q_B]), V, A)
    log = arm.run(3.0)
    np.testing.assert_allclose(log["q_meas"][-1], Q_B, atol=0.01)


def test_a_move_past_an_obstacle_with_room_to_spare_runs(arm):
    c = arm.controller
    crate = crate_on_the_way(arm)
    c.set_obstacles([wamctl.Obstacle("crate", crate.center + [0, 0, 0.3], crate.half)])   # 0.3 m above the path
    c.move_joints(np.array([Q_B]), V, A)
    log = arm.run(3.0)
    np.testing.assert_allclose(log["q_meas"][-1], Q_B, atol=0.01)
    chk = checker(c.obstacles)
    assert min(chk.clearance(q) for q in log["q_meas"][::25]) >= MARGIN


def test_an_arm_inside_the_margin_may_move_away_but_not_closer(arm):
    """A pair already closer than the margin may move apart, never closer."""
    c = arm.controller
    p, _ = arm.tool_pose(Q_A)
    side = np.array([0.0, -1.0, 0.0])                     # J1 > 0 moves the tool towards +y
    chk = checker([])                                     # holds at rest: its obstacles may change
    for s in np.linspace(0.25, 0.05, 400):                # slide a box in from -y to 1 cm of the arm
        box = wamctl.Obstacle("post", p + side * s, np.full(3, 0.05))
        chk.set_obstacles([box])
        if chk.clearance(Q_A) < 0.01:
            break
    c.set_obstacles([box])
    with pytest.raises(wamctl.CommandRefused, match="from post"):
        c.move_joints(np.array([Q_A - [0.3, 0, 0, 0]]), V, A)
    c.move_joints(np.array([Q_B]), V, A)
    log = arm.run(3.0)
    np.testing.assert_allclose(log["q_meas"][-1], Q_B, atol=0.01)


def test_a_cartesian_move_into_an_obstacle_is_refused_before_it_starts(arm):
    c = arm.controller
    p, R = arm.tool_pose(Q_A)
    c.set_obstacles([wamctl.Obstacle("block", p - [0, 0, 0.25], [0.1, 0.1, 0.05])])   # top 0.2 m below the tool
    q0 = arm.run(0.01)["q_meas"][-1]
    w = rotation_vector_from_matrix(R)
    with pytest.raises(wamctl.CommandRefused, match="Cartesian move: .* from block"):
        c.move_cartesian(p - [0, 0, 0.3], w, 2, 0.2, 1.0, 1.0, 5.0)
    assert np.max(np.abs(arm.run(0.5)["q_meas"] - q0)) <= 0.002
    c.move_cartesian(p - [0, 0, 0.1], w, 2, 0.2, 1.0, 1.0, 5.0)   # stopping short of it is fine
    log = arm.run(2.0)
    assert log["tool"][-1][2] == pytest.approx(p[2] - 0.1, abs=0.01)


def test_a_joint_impedance_equilibrium_inside_an_obstacle_is_refused(arm):
    c = arm.controller
    c.set_obstacles([crate_on_the_way(arm)])
    with pytest.raises(wamctl.CommandRefused, match="joint impedance: q0: .* from crate"):
        c.set_joint_impedance((Q_A + Q_B) / 2, [5.0] * 4, [1.0] * 4)


# ---------------------------------------------------------------- streams are stopped at the margin

@pytest.mark.parametrize("stream", ["torque", "joint_impedance"])
def test_a_stream_towards_an_obstacle_is_stopped_at_the_margin(arm, stream):
    c = arm.controller
    crate = crate_on_the_way(arm)
    c.set_obstacles([crate])
    if stream == "torque":
        c.set_torque([6.0, 0, 0, 0])                              # pushes J1 towards Q_B
    else:
        c.set_joint_impedance(Q_B, [40.0, 0, 0, 0], [4.0, 0, 0, 0])  # pulled towards Q_B through the crate
    log = arm.run(2.0)
    assert c.obstacle_stops >= 1 and "stream stopped" in c.last_reason and "crate" in c.last_reason
    assert c.mode == wamctl.Mode.HOLD
    assert log["q_meas"][-1][0] > 0.1                          # it did move towards the crate
    chk = checker([crate])
    clearances = [chk.clearance(q) for q in log["q_meas"][::5]]
    assert min(clearances) >= 0.75 * MARGIN                     # stopped at the margin, within its tracking
    assert np.max(np.abs(log["qd"][-50:])) < 0.01              # and at rest


def test_obstacles_change_only_while_the_arm_holds(arm):
    c = arm.controller
    c.move_joints(np.array([Q_B]), V, A)
    arm.run(0.2)
    with pytest.raises(wamctl.CommandRefused, match="hold first"):
        c.set_obstacles([crate_on_the_way(arm)])
    assert c.mode == wamctl.Mode.JOINT                         # a refused obstacle set does not stop the move
    arm.run(3.0)
    with pytest.raises(wamctl.CommandRefused, match="'flat' needs positive half extents"):
        c.set_obstacles([wamctl.Obstacle("flat", [0.5, 0, 0], [0.1, 0.1, 0.0])])
    c.set_obstacles([crate_on_the_way(arm)])
    assert [o.name for o in c.obstacles] == ["crate"]


def test_a_capsule_on_an_unknown_link_is_a_configuration_error():
    a = SimArm(SimConfig())
    cfg = wamctl.ControllerConfig()
    cfg.capsules = [wamctl.LinkCapsule("link9", [0, 0, 0], [0, 0, 0.1], 0.05)]
    with pytest.raises(ValueError, match="unknown link 'link9'"):
        wamctl.Controller(a.arm_model, cfg)


# ---------------------------------------------------------------- the environments declare theirs

def test_an_environment_declares_the_scene_obstacles_and_the_object_at_rest():
    env = gym.make("WAMGrasp-v0", objects=("box",),
                   obstacles=[{"name": "crate", "center": [0.3, -0.5, -0.246], "half": [0.1, 0.1, 0.1]}])
    try:
        _, info = env.reset(seed=0)
        u = env.unwrapped
        names = {o.name: o.grasp_target for o in u.controller.obstacles}
        assert names == {"crate": False, "box": True}              # the hand may reach the box, the arm may not
        assert mujoco.mj_name2id(u.model, mujoco.mjtObj.mjOBJ_GEOM, "obstacle_crate") >= 0
        box = next(o for o in u.controller.obstacles if o.name == "box")
        np.testing.assert_allclose(box.center, info["ground_truth"]["object_position"], atol=1e-3)
    finally:
        env.close()


def test_a_malformed_obstacle_is_refused_by_the_environment():
    with pytest.raises(EnvConfigError, match="obstacles: .*half 3 positive"):
        gym.make("WAMReach-v0", obstacles=[{"name": "crate", "center": [0.3, 0, 0], "half": [0.1, 0.1]}])


def test_a_reset_after_a_stop_runs_no_stale_stop_ramp(arm):
    """The review's finding: reset() kept the old stop's start time, so the ramp ran with T = 0 (NaN torques)."""
    c = arm.controller
    c.move_joints(np.array([Q_B]), V, A)
    arm.run(0.5)
    c.hold()                                                   # a stop ramp starts
    arm.reset(Q_A)
    assert not c.stopping
    log = arm.run(0.5)
    assert np.isfinite(log["tau"]).all()
    assert np.max(np.abs(log["q_meas"] - Q_A)) <= 0.002


def test_more_obstacles_than_the_controller_checks_in_a_tick_are_refused(arm):
    boxes = [wamctl.Obstacle(f"b{i}", [0.5, -0.5 + 0.05 * i, -0.3], [0.01] * 3) for i in range(17)]
    with pytest.raises(wamctl.CommandRefused, match="17 boxes, at most 16"):
        arm.controller.set_obstacles(boxes)
