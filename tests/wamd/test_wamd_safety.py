"""The safety case through wamd and the puck emulator (issue 12): each finding
of the issue, reproduced on the real path (UDP -> wamd -> CAN over cannelloni
-> the emulated pucks and safety module). The controller's own side, with a
property test, is tests/control/test_controller_safety.py."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from wam_bridge import udp_protocol as up
from wam_description.scene import BoxObstacle
from wam_env.sim import SimArm, SimConfig

from wamd_support import HOME, OUT, Rig, measured_q as _q, move_out as _move_out, wait


def test_a_refusal_after_joint_impedance_holds_where_the_arm_is(rig):
    """The finding: a refused packet after mode 2 about q + 0.5 rad lunged J1 0.17-0.25 rad at 3.3 rad/s."""
    _move_out(rig)
    c = rig.client
    q = _q(rig)
    c.send_arm_command(up.ArmCommand.impedance(q + [0.5, 0, 0, 0], (1.0, 1.0, 1.0, 1.0), (0.5,) * 4))
    assert wait(lambda: np.abs(np.array(rig.feedback().qdes) - (q + [0.5, 0, 0, 0])).max() < 1e-9, 5.0)
    q_refused = _q(rig)
    c.send_arm_command(up.ArmCommand.joint_move(q + [3.0, 0, 0, 0], [0.5] * 4, [1.0] * 4))  # past J1's limit
    assert wait(lambda: any("command refused" in l for l in rig.wamd.stderr_lines), 5.0)
    start = c.received_count()
    assert c.wait_for(start + 500, 10.0)                  # one second of feedback after the refusal
    after = [r.packet for r in c.drain() if r.packet.block > 0]
    moved = max(np.abs(np.array(p.q) - q_refused).max() for p in after[-500:])
    assert moved <= 0.002, moved
    assert np.abs(np.array(rig.emu.snapshot().q) - q_refused).max() <= 0.002


def test_a_move_above_the_acceleration_bound_is_refused_and_the_arm_stays(rig):
    _move_out(rig)
    q = _q(rig)
    rig.client.send_arm_command(up.ArmCommand.joint_move(q + [1.0, 0, 0, 0], [1.0] * 4, [1e6] * 4))
    assert wait(lambda: any("acceleration of J1 1e+06 above its limit 40" in l for l in rig.wamd.stderr_lines), 5.0)
    time.sleep(0.3)
    assert np.abs(_q(rig) - q).max() <= 0.002


def test_a_path_with_a_refused_point_runs_no_part_of_it(rig):
    """The finding: the 16th of 20 via points was refused and points 17-20 then ran."""
    _move_out(rig)
    c, q = rig.client, _q(rig)
    points = [q + [0.0, 0.0, 0.0, -0.01 * k] for k in range(1, 21)]
    for p in points[:-1]:
        c.send_arm_command(up.ArmCommand.via_point(p, [0.5] * 4, [1.0] * 4))
    c.send_arm_command(up.ArmCommand.joint_move(points[-1], [0.5] * 4, [1.0] * 4))
    assert wait(lambda: any("final point of a refused path" in l for l in rig.wamd.stderr_lines), 5.0)
    time.sleep(0.5)
    assert np.abs(_q(rig) - q).max() <= 0.002
    stats = rig.close()
    assert stats["paths_refused"] == 4                     # points 17-19 and the final point, after the 16th


_TORQUE_CLIENT = """
import sys, time
from wam_bridge import udp_protocol as up
from wam_bridge.client import ClientConfig, WamUdpClient
c = WamUdpClient(ClientConfig(controller=(sys.argv[1], int(sys.argv[2])))).start()
print("streaming", flush=True)
while True:
    c.send_arm_command(up.ArmCommand.torque((1.6, 0.0, 0.0, 0.0)))
    time.sleep(0.01)
"""


def test_a_killed_torque_client_loses_its_torque_within_the_watchdog():
    """The finding: with the watchdog off a killed client's torque stayed applied (J1 drifted 1.35 rad in 3 s)."""
    r = Rig(command_timeout_s=0.1)                          # wamd's default watchdog
    try:
        obs = r.connect()
        obs.close_session()                                 # the test watches; the child owns the arm
        host, port = r.wamd.config.listen_address
        child = subprocess.Popen([sys.executable, "-c", _TORQUE_CLIENT, host, str(port)], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        try:
            line = child.stdout.readline().strip()
            assert line == "streaming", (child.wait(5), child.stderr.read())
            assert wait(lambda: abs(r.emu.snapshot().qd[0]) > 0.05, 10.0)   # the torque turns J1
            child.kill()
            q_kill = r.emu.snapshot().q
        finally:
            child.kill()
            child.wait()
        assert wait(lambda: any("no packet from the owner" in l for l in r.wamd.stderr_lines), 5.0)
        assert wait(lambda: abs(r.emu.snapshot().qd[0]) < 0.01, 5.0)
        assert abs(r.emu.snapshot().q[0] - q_kill[0]) <= 0.05
    finally:
        r.close()


def test_a_live_clients_long_move_runs_to_its_end_with_the_watchdog_on():
    r = Rig(command_timeout_s=0.1)
    try:
        c = r.connect()
        c.config.keepalive_s = 0.0                          # a thesis-only client: one packet, then silence
        target = HOME + np.array([0.8, 0.6, 0.0, -0.6])
        c.send_arm_command(up.ArmCommand.joint_move(target, [0.3] * 4, [1.0] * 4))   # about 3 s
        assert wait(lambda: np.abs(_q(r) - target).max() < 0.01, 20.0), r.wamd.stderr_lines[-3:]
        assert not any("no packet from the owner" in l for l in r.wamd.stderr_lines)
    finally:
        r.close()


def test_another_sockets_hold_neither_moves_the_arm_nor_takes_the_feedback(rig):
    """The finding: one hold packet from another socket took the 228-byte stream away (484 -> 1 packet/s)."""
    c = rig.connect()
    c.send_arm_command(up.ArmCommand.joint_move(HOME + [0.6, 0, 0, 0], [0.3] * 4, [1.0] * 4))
    time.sleep(0.3)
    c.drain()
    first = c.stats().thesis.newest
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(up.encode_arm_command(up.ArmCommand.hold()), rig.wamd.config.listen_address)
        s.settimeout(0.5)
        got_any = _recv_any(s)
    assert c.wait_for(c.received_count() + 1000, 10.0)     # two more seconds of feedback, all of it
    st = c.stats().thesis
    assert st.newest - first >= 1000 and st.missing == 0
    assert not got_any                                     # the other socket got no feedback
    assert wait(lambda: np.abs(_q(rig) - (HOME + [0.6, 0, 0, 0])).max() < 0.01, 10.0)   # the move went on
    stats = rig.close()
    assert stats["dropped"]["not_owner"] == 1


def _recv_any(s: socket.socket) -> bool:
    try:
        s.recvfrom(2048)
        return True
    except socket.timeout:
        return False


def test_a_flood_from_another_socket_delays_none_of_the_owners_parameter_replies(rig):
    """The finding: under a flood from another local socket 8 of 24 parameter queries were answered."""
    c = rig.connect()
    stop = threading.Event()
    bad = up.encode_arm_command(up.ArmCommand.hold())

    def flood() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            end = time.monotonic() + 20.0                  # bounded in time as well as by the test
            while not stop.is_set() and time.monotonic() < end:
                for _ in range(200):
                    s.sendto(bad, rig.wamd.config.listen_address)

    t = threading.Thread(target=flood, daemon=True)
    t.start()
    try:
        answered = 0
        for _ in range(24):
            seq = c.next_seq()
            c.send_param_request(up.ParamRequest.query_gains(seq=seq))
            answered += c.wait_param_reply(seq, 2.0) is not None
    finally:
        stop.set()
        t.join()
    assert answered == 24
    stats = rig.close()
    assert stats["dropped"]["rate"] + stats["dropped"]["not_owner"] > 0   # the flood was there, and dropped


@pytest.mark.parametrize("outage_s", [1.0, 3.0])
def test_a_lost_bus_is_reported_every_tick_and_survived_without_a_restart(outage_s):
    """The finding: while the bus was lost wamd sent nothing, stopped torque for good and had to be restarted."""
    r = Rig()
    try:
        c = r.connect()
        c.send_param_request(up.ParamRequest.rich_feedback(True, seq=c.next_seq()))
        assert wait(lambda: any(isinstance(x.packet, up.RichFeedback) for x in c.drain()), 5.0)
        r.emu.unplug_bus()
        t0 = time.monotonic()
        assert wait(lambda: any("lost CAN position traffic" in l for l in r.wamd.stderr_lines), 5.0)
        while time.monotonic() - t0 < outage_s:
            time.sleep(0.05)
        c.drain()
        t1 = time.monotonic()
        time.sleep(0.2)
        stale = [x.packet for x in c.drain() if isinstance(x.packet, up.RichFeedback)]
        span = time.monotonic() - t1
        # a status every tick (the block stays: no controller tick runs without positions)
        assert len(stale) >= 0.5 * span * 500, (len(stale), span)
        assert all(p.flags & up.RichFlags.STALE for p in stale)
        assert all(p.faults & up.Fault.CAN_BUS for p in stale)
        r.emu.plug_bus()
        r.emu.pendant_idle()                               # Shift+Idle: wamd re-initialises the pucks
        assert wait(lambda: any("pucks re-initialised" in l for l in r.wamd.stderr_lines), 10.0), \
            r.wamd.stderr_lines[-5:]
        r.emu.pendant_activate()                           # Shift+Activate: holding where the arm is
        assert wait(lambda: any("arm active again" in l for l in r.wamd.stderr_lines), 10.0), r.wamd.stderr_lines[-5:]
        target = HOME + np.array([0.3, 0.3, 0.0, -0.3])
        c.send_arm_command(up.ArmCommand.joint_move(target, [0.5] * 4, [1.0] * 4))
        assert wait(lambda: np.abs(_q(r) - target).max() < 0.01, 20.0), r.wamd.stderr_lines[-5:]
    finally:
        stats = r.close()
    assert stats["recoveries"] == 1 and stats["status_sent"] > 0


def test_a_move_through_a_declared_obstacle_is_refused_by_wamd_and_the_arm_stays():
    """Object avoidance on the real path: wamd gets the description's capsules and the declared boxes."""
    reach = np.array([0.0, 0.6, 0.0, 1.2])
    p, _ = SimArm(SimConfig()).tool_pose((OUT + reach) / 2)
    r = Rig(obstacles=(BoxObstacle("crate", tuple(p), (0.05, 0.05, 0.05)),))
    try:
        _move_out(r)
        q = _q(r)
        r.client.send_arm_command(up.ArmCommand.joint_move(reach, [0.8] * 4, [2.0] * 4))
        assert wait(lambda: any("would come to" in l and "from crate" in l for l in r.wamd.stderr_lines), 5.0), \
            r.wamd.stderr_lines[-3:]
        start = r.client.received_count()
        assert r.client.wait_for(start + 250, 10.0)           # half a second of feedback after the refusal
        assert np.abs(_q(r) - q).max() <= 0.002
    finally:
        stats = r.close()
    assert stats["commands"]["refused"] >= 1 and stats["obstacle_stops"] == 0
