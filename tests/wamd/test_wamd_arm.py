"""Joint impedance (UDP mode 2), run-time gains over UDP (packets 5/6) and the
identification procedures on wamd + the puck emulator through
``wam_bridge.arm.WamdArm`` (issue 8 item 5, issue 6, issue 13).

The controller core is checked through the Python binding; everything else
runs the whole real path on loopback: UDP -> wamd -> CAN (cannelloni) -> the
puck emulator's MuJoCo arm.
"""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

import wamctl
from wam_bridge import udp_protocol as up
from wam_bridge.arm import WamdArm, WamdArmConfig
from wam_bridge.errors import ArmFaultError, CommandRefusedError
from wam_lab.emulated_wamd import EmulatedWamd
from wam_description import load
from wam_description.urdf import to_urdf
from wam_env.identification import gains as gains_mod
from wam_env.identification import gravity
from wam_env.identification.errors import ControllerFaultError
from wam_env.identification.safety import GuardedArm, SafetyLimits
from wam_env.identification.workspace import Workspace
from wam_env.sim import SimArm, SimConfig

ROBOT = load("wam4")
Q_OUT = np.array([0.0, -0.9, 0.0, 2.2])        # out of the folded home pose, far from the table
# The host-side monitor's speed trip sits 2 rad/s above the 1 rad/s speed
# limit here: these tests check the procedures through wamd, on a shared
# 2-core machine where the Python puck emulator misses some of wamd's
# position deadlines. Those misses no longer read as speed spikes (see the
# stall test below: measured speed stays within 2.5x of the commanded one);
# the wide trip keeps a loaded CI machine from stopping a procedure over the
# rest (wamd's own velocity fault still applies). The monitor's trip itself
# is tested on the in-process arm (test_identification_interface.py).
FAST = SafetyLimits(speed_limit=1.0, move_speed=0.4, move_accel=2.0, trip_margin=2.0)


@pytest.fixture(scope="module")
def model():
    return wamctl.ArmModel.from_urdf_xml(to_urdf(ROBOT))


# ---------------------------------------------------------------- the controller core (binding)

def _controller(model, **cfg_fields):
    cfg = wamctl.ControllerConfig()
    cfg.kp, cfg.ki, cfg.kd = ROBOT.gains.kp, ROBOT.gains.ki, ROBOT.gains.kd
    for k, v in cfg_fields.items():
        setattr(cfg, k, v)
    c = wamctl.Controller(model, cfg)
    c.reset(Q_OUT)
    return c


def test_joint_impedance_is_gravity_plus_a_spring_and_a_damper(model):
    c = _controller(model)
    q0 = Q_OUT + np.array([0.1, -0.05, 0.2, 0.1])
    K, D = np.array([200.0, 400.0, 50.0, 30.0]), np.array([5.0, 8.0, 1.0, 0.5])
    c.set_joint_impedance(q0, K, D)
    data = wamctl.ArmData(model)
    for _ in range(3):                                  # a still arm: the velocity estimate is 0
        tau = c.tick(Q_OUT)
    assert c.mode == wamctl.Mode.JOINT_IMPEDANCE
    np.testing.assert_allclose(tau, wamctl.gravity(model, data, Q_OUT) + K * (q0 - Q_OUT), atol=1e-9)
    np.testing.assert_allclose(c.output["q_des"], q0)
    q1 = Q_OUT + 0.001                                  # moving: the damper acts on the velocity estimate
    tau = c.tick(q1)
    v = c.output["qd"]
    assert np.all(v > 0.1)
    np.testing.assert_allclose(tau, wamctl.gravity(model, data, q1) + K * (q0 - q1) - D * v, atol=1e-9)


@pytest.mark.parametrize("q0,K,D,why", [
    (Q_OUT + [3.0, 0, 0, 0], [1.0] * 4, [1.0] * 4, "outside the joint limits"),
    (Q_OUT, [-1.0, 1, 1, 1], [1.0] * 4, ">= 0"),
    (Q_OUT, [1.0] * 4, [np.nan, 1, 1, 1], "NaN"),
    (Q_OUT, [1e4, 1, 1, 1], [1.0] * 4, "stiffness above the configured maximum"),
    (Q_OUT, [1.0] * 4, [1.0, 1, 1, 1e3], "damping above the configured maximum"),
    ([0.0, 1.9, 0.0, 0.3], [1.0] * 4, [1.0] * 4, "below the table"),  # reaching down through the table
])
def test_an_unsafe_joint_impedance_is_refused_and_the_arm_holds(model, q0, K, D, why):
    c = _controller(model, kp_max=4 * ROBOT.gains.kp, kd_max=4 * ROBOT.gains.kd)
    c.tick(Q_OUT)
    with pytest.raises(wamctl.CommandRefused, match=why):
        c.set_joint_impedance(q0, K, D)
    assert c.mode == wamctl.Mode.HOLD


def test_gains_change_at_run_time_within_their_maxima(model):
    c = _controller(model, kp_max=4 * ROBOT.gains.kp, ki_max=4 * ROBOT.gains.ki, kd_max=4 * ROBOT.gains.kd)
    c.tick(Q_OUT)
    c.move_joints(Q_OUT + 0.1, [0.5] * 4, [1.0] * 4)
    c.set_gains(2 * ROBOT.gains.kp, ROBOT.gains.ki, 0.5 * ROBOT.gains.kd)
    kp, ki, kd = c.gains
    np.testing.assert_array_equal(kp, 2 * ROBOT.gains.kp)
    np.testing.assert_array_equal(kd, 0.5 * ROBOT.gains.kd)
    assert c.mode == wamctl.Mode.JOINT                 # the move goes on under the new gains
    with pytest.raises(wamctl.CommandRefused, match="above its configured maximum"):
        c.set_gains(5 * ROBOT.gains.kp, ROBOT.gains.ki, ROBOT.gains.kd)
    with pytest.raises(wamctl.CommandRefused, match="negative"):
        c.set_gains(ROBOT.gains.kp, -ROBOT.gains.ki, ROBOT.gains.kd)
    np.testing.assert_array_equal(c.gains[0], 2 * ROBOT.gains.kp)   # a refused set changes nothing
    assert c.mode == wamctl.Mode.JOINT


def test_the_simulated_arm_settles_at_the_impedance_equilibrium():
    arm = SimArm(SimConfig(), q0=Q_OUT)
    q0 = Q_OUT + np.array([0.1, 0.1, -0.1, 0.1])
    K, D = np.array([200.0, 400.0, 100.0, 80.0]), np.array([15.0, 25.0, 4.0, 2.0])
    arm.controller.set_joint_impedance(q0, K, D)
    log = arm.run(2.0)
    assert np.all(log["faults"] == 0)
    # friction (f_c up to 1.2 N·m) against the spring leaves at most f_c/K of error
    fc = np.array([link.coulomb for link in ROBOT.links])
    assert np.all(np.abs(log["q_meas"][-1] - q0) <= fc / K + 2e-3), (log["q_meas"][-1] - q0, fc / K)


# ---------------------------------------------------------------- wamd + the puck emulator

# first, on its own rig, before the module's rig starts (two emulators would share 2 cores)
def test_guarded_arm_stops_cleanly_on_a_pendant_estop():
    with EmulatedWamd() as rig, WamdArm(WamdArmConfig(address=rig.address)) as arm:
        g = GuardedArm(arm, FAST)
        arm.move_joints(Q_OUT, [0.4] * 4, [1.0] * 4)            # out of home, as the fixture does
        arm.run(6.0)
        g.move_joints(arm.measure() + np.array([0.3, 0, 0, 0]), [0.2] * 4, [1.0] * 4)
        g.run(0.2)

        def estop_after_a_while(log):
            if len(log) > 50 and not estop_after_a_while.done:
                rig.emulator.pendant_estop()
                estop_after_a_while.done = True
            return False
        estop_after_a_while.done = False
        with pytest.raises(ControllerFaultError, match="E-stop") as e:
            g.run(3.0, until=estop_after_a_while)
        assert len(e.value.partial) > 50                       # what was recorded is kept
        assert e.value.faults & up.CONTROLLER_FAULTS[up.Fault.ESTOP]
        time.sleep(0.2)
        assert np.all(rig.emulator.snapshot().commanded_puck_torque == 0)   # torque output stopped
        with pytest.raises(ArmFaultError, match="not ACTIVE"):
            arm.clear_faults()                                  # nothing clears while the module is E-stopped


@pytest.fixture(scope="module")
def rig():
    with EmulatedWamd() as r:
        yield r


@pytest.fixture(scope="module")
def arm(rig):
    a = WamdArm(WamdArmConfig(address=rig.address))
    # out of home (J2 rests on its lower limit there) under wamd's safety
    # alone: the guard's limit-margin check would read encoder noise at the
    # stop as motion into the limit
    a.move_joints(Q_OUT, [0.4] * 4, [1.0] * 4)
    a.run(6.0)
    assert np.abs(a.measure() - Q_OUT).max() < 0.02
    yield a
    a.close()


def test_wamd_streams_rich_feedback_on_request_and_reports_its_rate(arm):
    assert arm.dt == pytest.approx(1 / 500)
    log = arm.run(0.2)
    assert 0 < len(log) <= 100 and np.all(np.diff(log.t) > 0)  # ticks in order on wamd's clock
    assert arm.client.stats().rich.missing == 0                # every packet wamd sent arrived
    assert np.all(log.faults == 0)


def test_mode_2_through_wamd_settles_at_q0_with_the_commanded_stiffness(arm, model):
    g = GuardedArm(arm, FAST)
    g.move_and_settle(Q_OUT, settle=0.3)
    K, D = np.array([200.0, 400.0, 100.0, 80.0]), np.array([15.0, 25.0, 5.0, 4.0])   # about critical damping
    q0 = Q_OUT + np.array([0.08, -0.08, 0.05, 0.05])
    arm._commands([up.ArmCommand.impedance(q0, K, D)])
    log = g.run(2.0)
    data = wamctl.ArmData(model)
    G = np.array([wamctl.gravity(model, data, q) for q in log.q])
    # wamd's torque every tick is the mode-2 law on its own measurement, once the
    # step's torque has been slewed in (torque_rate, a streaming mode's bound)
    law = G + K * (q0 - log.q) - D * log.qd
    step = np.abs(np.diff(log.tau, axis=0)).max()
    assert step <= ROBOT.limits.torque_rate / 500.0 + 1e-6
    after = log.t >= log.t[0] + 0.2
    np.testing.assert_allclose(log.tau[after], law[after], atol=1e-6)
    np.testing.assert_allclose(log.q_des, np.broadcast_to(q0, log.q_des.shape))
    fc = np.array([link.coulomb for link in ROBOT.links])
    assert np.all(np.abs(log.q[-1] - q0) <= fc / K + 5e-3)     # at q0, up to friction against the spring
    arm.hold()


def test_gains_over_udp_are_confirmed_and_refused_above_the_maxima(arm):
    kp, ki, kd = arm.gains()
    np.testing.assert_array_equal(kp, ROBOT.gains.kp)
    arm.set_gains(1.5 * kp, ki, 0.8 * kd)
    np.testing.assert_array_equal(arm.gains()[0], 1.5 * kp)
    with pytest.raises(CommandRefusedError, match="above its configured maximum"):
        arm.set_gains(5 * kp, ki, kd)                            # wamd's default maximum is 4 x Table B.3
    np.testing.assert_array_equal(arm.gains()[0], 1.5 * kp)     # unchanged
    with pytest.raises(CommandRefusedError, match="must be >= 0"):
        arm.set_gains(-kp, ki, kd)                               # refused before anything is sent
    arm.set_gains(kp, ki, kd)


def test_a_read_after_a_command_is_that_long_of_wamds_time_under_it_whenever_the_host_comes(arm):
    """ticks(after_command_s): the ticks since the last read, up to 0.1 s of
    wamd's time after the first tick under the last command, however long the
    host took to come back (the real environment's step); the later ones are
    the next read's, none lost, none twice."""
    arm.ticks()
    arm.hold()
    time.sleep(0.25)                                            # the host busy past the step
    log = arm.ticks(0.1)
    start = (arm._commanded - arm._t0_ns) * 1e-9                # half a tick before the hold's first, on the log's clock
    end = start + 0.1                                            # the window (ticks jitter about their grid)
    under = log.t >= start
    assert log.t[-1] < end and log.t[-1] - start >= 0.1 - 2.5 * arm.dt, log.t[-1] - start   # a tick may be missed
    assert 45 <= under.sum() <= 50
    rest = arm.ticks()
    assert rest.t[0] >= end and rest.t[-1] - start > 0.2       # the rest of the 0.25 s the host slept
    assert np.all(np.diff(np.concatenate([log.block, rest.block])) >= 1)   # none twice, in order
    with pytest.raises(CommandRefusedError, match="after_command_s must be finite and positive"):
        arm.ticks(0.0)


def test_a_refused_command_raises_and_the_arm_holds(arm):
    q = arm.measure()
    with pytest.raises(CommandRefusedError, match="refused"):
        arm.move_joints(q + np.array([3.0, 0, 0, 0]), [0.5] * 4, [1.0] * 4)   # past joint 1's limit
    log = arm.run(0.2)
    assert np.abs(log.q[-1] - q).max() < 0.01


def test_a_streamed_reference_tracks_through_wamd(arm):
    g = GuardedArm(arm, FAST)
    g.move_and_settle(Q_OUT, settle=0.3)
    t = np.arange(1000) * arm.dt                                # 2 s, one row per tick, from rest
    w = 2 * np.pi / 2.0
    amp = np.array([0.1, 0.08, 0.1, 0.1])
    q = Q_OUT + amp * (1 - np.cos(w * t))[:, None]
    qd = amp * w * np.sin(w * t)[:, None]
    qdd = amp * w * w * np.cos(w * t)[:, None]
    log = g.follow(q, qd, qdd)
    assert len(log) >= 900 and np.all(log.faults == 0)
    err = np.abs(log.q - log.q_des)
    assert err.max() < 0.01, err.max(axis=0)                   # within 10 mrad on every joint at 0.3 rad/s


def test_a_stalled_emulator_process_does_not_read_as_a_speed_spike(rig, arm):
    """The emulated arm runs in a Python process that a loaded machine may
    deschedule for tens of ms. wamd gets no replies meanwhile and skips those
    ticks; the emulator must not then run the arm open loop for the whole
    stall, nor answer requests wamd has given up on, or wamd reads the jump
    as a speed spike (before: a 30 ms stall of a 0.4 rad/s move read as
    about 6 rad/s). Here the monitor's trip (3 rad/s) would stop the move."""
    g = GuardedArm(arm, FAST)
    g.move_and_settle(Q_OUT, settle=0.3)
    late_before = rig.emulator.snapshot().late_requests
    stalls = []

    def stall_the_emulator():
        for _ in range(5):
            time.sleep(0.2)
            os.kill(rig.emulator.pid, signal.SIGSTOP)
            time.sleep(0.03)
            os.kill(rig.emulator.pid, signal.SIGCONT)
            stalls.append(1)
    staller = threading.Thread(target=stall_the_emulator)
    target = Q_OUT + np.array([0.3, 0.3, 0.3, -0.3])
    g.move_joints(target, [0.4] * 4, [2.0] * 4)
    staller.start()
    try:
        log = g.run(1.6)
    finally:
        staller.join()
    assert len(stalls) == 5
    assert np.all(log.faults == 0)
    assert np.abs(log.qd).max() < 1.0, np.abs(log.qd).max(axis=0)        # 0.4 rad/s commanded
    assert rig.emulator.snapshot().late_requests > late_before          # the stalls left requests unanswered
    assert np.abs(log.q[-1] - target).max() < 0.01
    g.move_and_settle(Q_OUT, settle=0.2)


def test_gravity_identification_through_wamd(arm):
    ws = Workspace(ROBOT, limits=FAST)
    configs = gravity.design_configurations(3, workspace=ws, rng=0)
    samples = gravity.measure_holding_torques(arm, configs, limits=FAST, settle=0.6, window=0.3, speed=0.4,
                                              workspace=ws)
    est = gravity.estimate(samples, ROBOT)
    # the emulator's arm is the description's: C1..C6 come back close to the model
    rel = np.abs(est.C - est.C_model) / np.abs(est.C_model).max()
    assert rel.max() < 0.05, (est.C, est.C_model)


def test_a_gain_step_response_report_through_wamd(arm):
    results, logs = gains_mod.step_report(arm, (ROBOT.gains.kp, ROBOT.gains.ki, ROBOT.gains.kd), joints=[0],
                                          amplitude=0.05, duration=1.0,
                                          limits=SafetyLimits(speed_limit=1.0, accel_limit=20.0, move_speed=0.4,
                                                              trip_margin=2.0))
    m = results[0]
    assert m.stable and np.isfinite(m.rise_time) and m.rise_time > 0
    assert abs(m.steady_state_error) < 0.005
    t = logs[0].t
    assert t[-1] - t[0] == pytest.approx(1.0, abs=0.01) and 0 < len(t) <= 500   # 1 s of ticks on wamd's clock
    np.testing.assert_array_equal(arm.gains()[0], ROBOT.gains.kp)   # the original gains are back
