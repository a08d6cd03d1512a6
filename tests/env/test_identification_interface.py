"""The arm behind the identification procedures (issue 8, item 5): the
simulated arm through the one arm contract (wam_bridge.arm.ArmInterface), and the safety layer every procedure
uses — refusals before anything moves, trips and controller faults that hold
the arm and keep what was recorded."""

from __future__ import annotations

import numpy as np
import pytest

import wamctl
from wam_bridge.arm import ArmInterface, ArmLog
from wam_bridge.errors import CommandRefusedError
from wam_env.identification import (ControllerFaultError, GuardedArm, SafetyLimits, SafetyTripError,
                                    UnsafeCommandError, guard)
from wam_env.identification.workspace import Workspace
from wam_env.sim import SimArm
from wam_env.simulated_arm import SimulatedArm

Q_MID = np.array([0.0, 0.6, 0.0, 1.6])


@pytest.fixture
def arm() -> SimulatedArm:
    a = SimulatedArm(SimArm(q0=Q_MID))
    return a


def test_the_simulated_arm_implements_the_protocol(arm):
    assert isinstance(arm, ArmInterface)
    assert isinstance(GuardedArm(arm), ArmInterface)
    assert arm.dof == 4 and arm.dt == pytest.approx(0.002)
    log = arm.run(0.1)
    assert len(log) == 50 and log.q.shape == (50, 4) and log.truth is not None
    # the encoders are quantised: measured and true positions differ by less than a count
    assert np.all(np.abs(log.q - log.truth["q"]) <= arm.arm.resolution + 1e-12)


def test_hold_right_after_a_reset_holds_where_the_arm_is(arm):
    """Controller::reset leaves the previous tick's q in its output, so a bare
    hold() straight after a reset would hold q = 0; the interface's does not."""
    arm.hold()
    log = arm.run(0.5)
    assert np.max(np.abs(log.truth["q"] - Q_MID)) < 1e-3


def test_targets_outside_the_limits_less_the_margin_are_refused_before_anything_moves(arm):
    g = GuardedArm(arm, SafetyLimits(joint_margin=0.1))
    bad = Q_MID.copy()
    bad[2] = arm.upper[2] - 0.05  # inside the limit, inside the margin
    with pytest.raises(UnsafeCommandError, match="joint 3"):
        g.move_joints(bad)
    with pytest.raises(UnsafeCommandError, match="NaN"):
        g.move_joints(np.array([0.0, np.nan, 0.0, 1.6]))
    with pytest.raises(UnsafeCommandError, match="rows of 4"):
        g.move_joints(np.zeros(3))
    assert arm.arm.controller.mode == wamctl.Mode.HOLD
    log = arm.run(0.2)
    assert np.max(np.abs(log.truth["q"] - Q_MID)) < 1e-3


def test_speeds_above_the_speed_limit_are_refused(arm):
    g = GuardedArm(arm, SafetyLimits(speed_limit=0.5))
    target = Q_MID + [0.2, 0, 0, 0]
    with pytest.raises(UnsafeCommandError, match="speed limit"):
        g.move_joints(target, v_max=[0.6, 0.5, 0.5, 0.5])
    with pytest.raises(UnsafeCommandError, match="acceleration"):
        g.move_joints(target, v_max=0.5, a_max=10.0)
    with pytest.raises(UnsafeCommandError, match="torque"):
        g.set_torque([0.0, 0.0, 0.0, 1e3])
    # a streamed reference is checked whole, before the first tick
    t = np.arange(200) * arm.dt
    q = np.tile(Q_MID, (200, 1))
    q[:, 0] = 0.7 * t  # 0.7 rad/s
    qd = np.zeros_like(q)
    qd[:, 0] = 0.7
    with pytest.raises(UnsafeCommandError, match="joint 1 speed"):
        g.follow(q, qd, np.zeros_like(q))
    assert arm.arm.controller.mode == wamctl.Mode.HOLD


def test_a_measured_speed_above_the_trip_speed_holds_the_arm_and_keeps_the_log(arm):
    g = GuardedArm(arm, SafetyLimits(speed_limit=0.5))
    g.set_torque([4.0, 0.0, 0.0, 0.0])  # joint 1 accelerates freely
    with pytest.raises(SafetyTripError, match="joint 1 measured speed") as e:
        g.run(5.0)
    log = e.value.partial
    assert isinstance(log, ArmLog) and 0 < len(log) < 2500
    assert np.max(np.abs(log.qd[:, 0])) > 1.25 * 0.5
    assert arm.arm.controller.mode == wamctl.Mode.HOLD
    after = arm.run(1.0)
    assert abs(after.truth["qd"][-1, 0]) < 1e-2  # stopped and held


def test_a_controller_fault_stops_the_procedure_with_the_fault_bits(arm):
    # a trip factor so high that the controller's own speed fault comes first; the
    # fault at 0.3 x v_max, below the speed the streaming governor allows (issue 12)
    arm.configure(joint_speed_factor=0.3)
    try:
        g = GuardedArm(arm, SafetyLimits(speed_limit=2.0, trip_factor=10.0))
        g.set_torque([12.0, 0.0, 0.0, 0.0])
        with pytest.raises(ControllerFaultError, match="velocity") as e:
            g.run(5.0)
        assert e.value.faults & 4  # kFaultVelocity
        assert len(e.value.partial) > 0
        with pytest.raises(ControllerFaultError, match="latched"):
            g.run(0.1)  # nothing runs while the fault is latched
        arm.clear_faults()
        assert len(g.run(0.1)) == 50
    finally:
        arm.configure(joint_speed_factor=1.5)


def test_follow_streams_a_reference_and_tracks_it(arm):
    g = guard(arm)
    t = np.arange(1000) * arm.dt
    w = 2 * np.pi / 2.0
    q = np.tile(Q_MID, (1000, 1))
    q[:, 0] += 0.2 * (1 - np.cos(w * t))
    qd = np.zeros_like(q)
    qd[:, 0] = 0.2 * w * np.sin(w * t)
    qdd = np.zeros_like(q)
    qdd[:, 0] = 0.2 * w * w * np.cos(w * t)
    log = g.follow(q, qd, qdd)
    assert len(log) == 1000
    assert np.max(np.abs(log.q[:, 0] - q[:, 0])) < 0.01
    assert arm.arm.controller.mode == wamctl.Mode.HOLD


def test_configure_loads_controller_fields_and_rejects_bad_ones(arm):
    arm.configure(fc=np.full(4, 0.5), fv=np.full(4, 0.2), friction_comp=True)
    assert len(arm.run(0.1)) == 50
    with pytest.raises(CommandRefusedError, match="configuration"):
        arm.configure(friction_dead_zone=1.0, friction_blend=0.5)


def test_safety_limits_are_validated():
    with pytest.raises(ValueError, match="speed_limit"):
        SafetyLimits(speed_limit=0.0)
    with pytest.raises(ValueError, match="trip_factor"):
        SafetyLimits(trip_factor=0.9)
    with pytest.raises(ValueError, match="joint_margin"):
        SafetyLimits(joint_margin=-0.1)


def test_the_workspace_rejects_table_self_collision_and_light_joints():
    ws = Workspace()
    assert ws.usable(Q_MID)
    assert "bodies" in ws.why_not(np.array([0.0, -1.499, 2.235, 2.743]))   # the hand folds into the base
    assert "inertia" in ws.why_not(np.array([0.0, 0.3, 0.5, 0.1]))         # joint 3 nearly weightless
    assert "table" in ws.why_not(np.array([0.0, 1.9, 0.0, 1.5]))           # reaching down
    assert "limits" in ws.why_not(np.array([0.0, 0.0, 0.0, 3.1]))
    # from home (on the stops, elbow folded) the path first unfolds the elbow with joint 3 still
    path = ws.transit(np.array([0.0, -2.0, 0.0, 3.13]), np.array([0.0, 0.0, -2.0, 1.2]))
    assert path[0][2] == 0.0 and ws.well_loaded(path[0])
    assert np.allclose(path[-1], [0.0, 0.0, -2.0, 1.2])


def test_the_simulated_arm_arrives_as_the_arm_behind_wamd_does():
    """move_to (wam_bridge.arm.move_to): there and still, at the end of its
    plan; a move the controller refuses raises at once (test_arm_move_to.py
    is the same on wamd)."""
    arm = SimulatedArm(SimArm())
    target = arm.arm.home + np.array([0.3, 0.4, 0.0, -0.4])
    log = arm.move_to(target, [1.0] * 4, [3.0] * 4)
    assert np.abs(log.q[-1] - target).max() < 0.003 and np.abs(log.qd[-1]).max() < 0.02
    assert log.q_des[-1] == pytest.approx(target)
    with pytest.raises(CommandRefusedError, match="refused"):
        arm.move_to(target + np.array([0.0, 0.0, 0.0, 10.0]), [1.0] * 4, [3.0] * 4)


def test_gains_above_the_controllers_maxima_are_refused_and_the_old_ones_kept(arm):
    """As wamd refuses them (tests/wamd/test_wamd_arm.py): 4 x Table B.3 by default."""
    kp, ki, kd = arm.gains()
    with pytest.raises(CommandRefusedError, match="refused the gains"):
        arm.set_gains(kp, ki, 5 * kd)
    np.testing.assert_array_equal(arm.gains()[2], kd)
    assert len(arm.run(0.05)) == 25

