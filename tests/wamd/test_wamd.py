"""`wamd`, the real-time controller process: the thesis's UDP protocol in,
the Barrett puck protocol out over a real CAN transport (cannelloni on
loopback) to the puck emulator backed by the MuJoCo arm (issue 6)."""

from __future__ import annotations

import math
import random
import socket
import struct
import subprocess
import time

import numpy as np
import pytest

import wamctl
from wam_bridge import can_protocol as cp
from wam_bridge import cannelloni as cn
from wam_bridge import udp_protocol as up
from wam_lab.puck_emulator import EmulatorConfig
from wam_bridge.wamd import WamdConfig, WamdError, wamd_path

from wamd_support import HOME, Rig, wait as _wait



# ---------------------------------------------------------------- the C++ wire code speaks the Python reference's bytes

def test_cxx_command_parser_agrees_with_the_python_codec():
    data = up.encode_arm_command(up.ArmCommand.joint_move([0.1, 0.2, 0.3, 0.4], [0.5] * 4, [1.0] * 4))
    mode, mask, pos, acc, vel = wamctl.wire_parse_arm_command(data)
    assert (mode, mask) == (0, 0) and pos == pytest.approx([0.1, 0.2, 0.3, 0.4])
    assert acc == pytest.approx([1.0] * 4) and vel == pytest.approx([0.5] * 4)
    # thesis ids 9/17/25: Cartesian with the x/y/z mask
    for ident, mask_expected in ((9, 1), (17, 2), (25, 3)):
        raw = struct.pack("<13d", ident, 0.5, 0, 1, 0, 0.2, 0.3, 0, 0, 0.2, 0.3, 0, 0)
        assert wamctl.wire_parse_arm_command(raw)[:2] == (1, mask_expected)
        assert up.decode_arm_command(raw).id == ident


@pytest.mark.parametrize("raw,why", [
    (b"\0" * 103, "wrong size"),
    (struct.pack("<13d", 0, math.nan, *[0.0] * 11), "NaN"),
    (struct.pack("<13d", 0, math.inf, *[0.0] * 11), "NaN"),
    (struct.pack("<13d", 7, *[0.0] * 12), "unknown control mode"),
    (struct.pack("<13d", 32, *[0.0] * 12), "bits 5-7"),
    (struct.pack("<13d", 1.5, *[0.0] * 12), "integer"),
    (struct.pack("<13d", 1, *[0.0] * 12), "mask"),   # Cartesian without an axis
    (struct.pack("<13d", 8, *[0.0] * 12), "mask"),   # a mask in joint mode
])
def test_cxx_command_parser_refuses_what_the_python_codec_refuses(raw, why):
    with pytest.raises(ValueError, match=why):
        wamctl.wire_parse_arm_command(raw)
    from wam_bridge.errors import ProtocolError
    with pytest.raises(ProtocolError):
        up.decode_arm_command(raw)


def test_cxx_torque_packing_matches_the_python_codec():
    rng = np.random.default_rng(1)
    for _ in range(200):
        v = [int(x) for x in rng.integers(-9000, 9000, 4)]
        assert wamctl.wire_encode_torques(42, v) == cp.encode_packed_torques(42, v)


def test_cxx_puck_numbers_are_the_python_codecs():
    """wire.hpp's nodes, groups, STAT and MODE values (wamd's and the compiled
    emulator's one copy) are can_protocol's."""
    n = wamctl.wire_puck_numbers()
    assert (n["HOST"], n["SAFETY_MODULE"]) == (cp.HOST, cp.SAFETY_MODULE)
    for name in ("ALL_MOTORS", "TORQUE_LOWER", "TORQUE_UPPER", "POSITION_REPLY", "WAM", "HAND", "PROPERTY_REPLY"):
        assert n[name] == cp.Group[name], name
    assert (n["STATUS_RESET"], n["STATUS_READY"]) == (cp.STATUS_RESET, cp.STATUS_READY)
    assert (n["SAFETY_ESTOP"], n["SAFETY_IDLE"], n["SAFETY_ACTIVE"]) == tuple(cp.SafetyMode)
    assert (n["PUCK_IDLE"], n["PUCK_TORQUE"]) == (cp.PuckMode.IDLE, cp.PuckMode.TORQUE)
    assert n["MAX_PUCK_TORQUE"] == cp.MAX_PUCK_TORQUE


def test_cxx_cannelloni_decoder_matches_the_python_encoder():
    frames = [cn.TunnelFrame(0x400, bytes([171, 0, 160, 15])), cn.TunnelFrame(0x463, bytes([0x80, 1, 2]))]
    data = cn.encode_packet(frames, 7)
    assert wamctl.wire_decode_cannelloni(data) == [(0x400, bytes([171, 0, 160, 15])), (0x463, bytes([0x80, 1, 2]))]
    with pytest.raises(ValueError):
        wamctl.wire_decode_cannelloni(data[:-1])


def test_cxx_can_decoding_matches_the_python_codec():
    for counts in (0, 1, -1, 123456, -2097152, 2097151):
        data = cp.encode_packed_position(counts)
        assert wamctl.wire_decode_can(cp.reply_id(2, 3), data)[3:] == (True, counts)
    is_prop, prop, value, *_ = wamctl.wire_decode_can(cp.reply_id(1, 6), cp.encode_set(43, 4000, width=16))
    assert (is_prop, prop, value) == (True, 43, 4000)


def test_the_cxx_parsers_survive_random_input():
    """A bounded random run in the suite; scripts/fuzz_wamd.py runs libFuzzer for 1e6+ inputs per parser."""
    rng = np.random.default_rng(0)
    for _ in range(20000):
        n = int(rng.integers(0, 140))
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        for f in (wamctl.wire_parse_arm_command, wamctl.wire_decode_cannelloni):
            try:
                f(data)
            except ValueError:
                pass
        assert wamctl.wire_parse_hand_command(data) in range(-1, 32)
        wamctl.wire_decode_can(0x463, data[:8])


# ---------------------------------------------------------------- the process

def test_wamd_help_explains_every_option_and_bad_options_fail_clearly():
    out = subprocess.run([str(wamd_path()), "--help"], capture_output=True, text=True, timeout=10)
    assert out.returncode == 0
    for opt in ("--can", "--rate", "--listen", "--peers", "--realtime", "--command-timeout", "--override-home",
                "--override-firmware", "--hand-port", "--urdf"):
        assert opt in out.stdout
    bad = subprocess.run([str(wamd_path()), "--no-such-option", "1"], capture_output=True, text=True, timeout=10)
    assert bad.returncode == 2 and "unknown option --no-such-option" in bad.stderr
    missing = subprocess.run([str(wamd_path())], capture_output=True, text=True, timeout=10)
    assert missing.returncode == 1 and "--urdf is required" in missing.stderr


def test_a_joint_move_through_wamd_over_can_arrives(rig):
    c = rig.connect()
    target = HOME + np.array([0.5, 0.6, 0.3, -0.6])
    c.send_arm_command(up.ArmCommand.joint_move(target, [0.5] * 4, [1.0] * 4))
    assert _wait(lambda: np.abs(np.array(rig.feedback().q) - target).max() < 0.01, 20.0), \
        (rig.feedback(), rig.wamd.stderr_lines[-3:], rig.emu.snapshot().events[-3:])
    fb = rig.feedback()
    assert fb.wdes is None                                  # joint mode: Cartesian fields NaN (B.4.2)
    assert np.abs(rig.emu.snapshot().q - target).max() < 0.01  # the emulated arm itself is there
    stats = rig.close()
    assert stats["commands"]["accepted"] >= 2 and stats["controller_faults"] == 0 and stats["daemon_faults"] == 0


def test_a_cartesian_move_through_wamd_arrives(rig):
    c = rig.connect()
    out = np.array([0.0, -0.9, 0.0, 2.2])                    # out of the folded pose, J1 = J3 = 0: far from singular
    c.send_arm_command(up.ArmCommand.joint_move(out, [0.6] * 4, [1.0] * 4))
    assert _wait(lambda: np.abs(np.array(rig.feedback().q) - out).max() < 0.01, 20.0), rig.wamd.stderr_lines[-3:]
    time.sleep(0.5)
    model = wamctl.ArmModel.from_urdf_xml((rig.wamd.workdir / "wam4.urdf").read_text())
    data = wamctl.ArmData(model)

    def tool():
        return wamctl.tool_kinematics(model, data, np.array(rig.feedback().q))

    p, R, _ = tool()
    from scipy.spatial.transform import Rotation
    w = Rotation.from_matrix(R).as_rotvec()
    x_target = p[0] + 0.1
    c.send_arm_command(up.ArmCommand.cartesian_move("x", x_target, w, v=0.1, omega=0.5, a=0.2, alpha=0.5))
    assert _wait(lambda: rig.feedback().wdes is not None, 5.0), rig.wamd.stderr_lines[-3:]  # Cartesian fields
    assert p[0] - 1e-3 <= rig.feedback().wdes[0] <= x_target + 1e-3   # the desired x runs from start to target
    assert _wait(lambda: abs(tool()[0][0] - x_target) < 2e-3, 15.0), (tool()[0], x_target, rig.wamd.stderr_lines[-3:])
    R_end = tool()[1]
    assert Rotation.from_matrix(R_end @ R.T).magnitude() < 0.01         # orientation held


def test_every_feedback_packet_is_captured_at_500_hz(rig):
    c = rig.connect()
    time.sleep(2.0)
    s = c.stats().thesis
    assert s.missing == 0 and s.captured_pct == 100.0


def test_a_command_is_in_effect_at_the_first_tick_after_it_arrives(rig):
    """wamd reads the commands that came while it slept at its tick's start
    (issue 15, item 3), so the first torque frame sent after a
    command carries it: one tick of waiting, not two. Counted on the wire:
    the puck emulator logs each torque frame with the kernel's arrival time,
    on the monotonic clock this test sends by. A command that lands between
    the read and the frame waits a tick, and a tick missing a position reply
    resends the last torques (the Python emulator, descheduled), so a quarter,
    not all, are asked for (before: none of them)."""
    c = rig.connect()
    rng = random.Random(0)
    sent = []
    for k in range(12):
        time.sleep(rng.uniform(0.02, 0.05))        # a random phase against wamd's 500 Hz ticks
        tau = np.array([0.5 if k % 2 == 0 else -0.5, 0.0, 0.0, 0.0])
        sent.append(time.monotonic())
        c.send_arm_command(up.ArmCommand.torque(tau))
    time.sleep(0.05)
    c.send_arm_command(up.ArmCommand.hold())
    frames = rig.emu.torque_frames()
    j1 = frames[frames[:, 1] == 1]
    waited = []
    for t0 in sent:
        before, after = j1[j1[:, 0] < t0], j1[j1[:, 0] >= t0]
        changed = np.flatnonzero(after[:, 2] != before[-1, 2])
        assert len(changed), "the command never reached the puck"
        waited.append(int(changed[0]))             # frames sent after the command, before its torque
    assert sum(w == 0 for w in waited) >= len(sent) // 4, waited


def test_bad_packets_are_dropped_and_counted_and_the_arm_holds(rig):
    c = rig.connect()
    q0 = np.array(rig.feedback().q)
    host, port = rig.wamd.config.listen_address
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(b"\0" * 50, (host, port))                                      # wrong size
        s.sendto(struct.pack("<13d", 0, math.nan, *[0.0] * 11), (host, port))   # NaN
        s.sendto(struct.pack("<13d", 39, *[0.0] * 12), (host, port))            # unknown mode bits (7)
        s.sendto(struct.pack("<13d", 200, *[0.0] * 12), (host, port))           # bits 5-7
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:                 # not a configured peer
        s.bind(("127.0.0.2", 0))
        s.sendto(up.encode_arm_command(up.ArmCommand.joint_move(HOME + 0.3, [0.5] * 4, [1] * 4)), (host, port))
    time.sleep(0.5)
    assert np.abs(np.array(rig.feedback().q) - q0).max() < 0.01
    stats = rig.close()
    d = stats["dropped"]
    assert (d["size"], d["nonfinite"], d["peer"]) == (1, 1, 1) and d["mode"] + d["id"] == 2
    assert stats["commands"]["accepted"] == 1   # only the client's hold


def test_an_unsafe_command_is_refused_and_the_arm_holds(rig):
    c = rig.connect()
    q0 = np.array(rig.feedback().q)
    c.send_arm_command(up.ArmCommand.joint_move(HOME + np.array([3.0, 0, 0, 0]), [0.5] * 4, [1] * 4))  # past J1's limit
    time.sleep(0.5)
    assert np.abs(np.array(rig.feedback().q) - q0).max() < 0.01
    assert any("command refused: joint move: target outside the joint limits" in l for l in rig.wamd.stderr_lines)


def test_losing_the_can_bus_stops_torque_and_reports_the_fault():
    r = Rig()
    try:
        r.connect()
        r.emu.stop()                                   # the pucks go silent
        assert _wait(lambda: any("lost CAN position traffic" in l for l in r.wamd.stderr_lines), 5.0)
    finally:
        stats = r.close()
    assert stats["daemon_faults"] & (1 << 16)


def test_a_puck_fault_stops_torque_output():
    r = Rig()
    try:
        r.connect()
        r.emu.pendant_estop()                           # the safety module faults (E-STOP)
        assert _wait(lambda: any("E-STOP" in l for l in r.wamd.stderr_lines), 5.0)
        time.sleep(0.2)
        assert np.all(r.emu.snapshot().commanded_puck_torque == 0)
    finally:
        stats = r.close()
    assert stats["daemon_faults"] & (1 << 17)


def test_wamd_refuses_unexpected_firmware():
    r = Rig(EmulatorConfig(auto_activate=True, motor_vers=40, held_until_active=True))
    try:
        with pytest.raises(WamdError, match="firmware VERS 40 unexpected"):
            r.wamd.wait_running(40)
    finally:
        r.close()


def test_wamd_refuses_to_start_away_from_home_unless_overridden():
    away = EmulatorConfig(auto_activate=True, zeroed=True, initial_q=HOME + np.array([0.4, 0, 0, 0]),
                          held_until_active=True)
    r = Rig(away)
    try:
        with pytest.raises(WamdError, match="not at home"):
            r.wamd.wait_running(40)
    finally:
        r.close()
    r = Rig(away, override_home=True)
    try:
        r.connect()
        assert any("--override-home" in l for l in r.wamd.stderr_lines)
    finally:
        r.close()


# ---------------------------------------------------------------- the controller's model from a file

def test_wamd_takes_an_identified_gravity_model_and_names_an_unusable_one(tmp_path):
    from wam_bridge.wamd import write_config
    from wam_env import thesis
    from wam_description import load
    from wam_env.identification.gravity import adjusted_urdf
    robot = load("wam4")
    adjusted = tmp_path / "gravity_adjusted.urdf"
    adjusted.write_text(adjusted_urdf(robot, 1.05 * thesis.gravity_coefficients(robot)))
    conf = write_config(WamdConfig(urdf=str(adjusted)), tmp_path / "a")
    assert f"urdf = {adjusted.resolve()}" in conf.read_text()
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'>")
    with pytest.raises(WamdError, match="bad.urdf: not a usable robot URDF"):
        write_config(WamdConfig(urdf=str(bad)), tmp_path / "b")
    with pytest.raises(WamdError, match="missing.urdf"):
        write_config(WamdConfig(urdf=str(tmp_path / "missing.urdf")), tmp_path / "c")
