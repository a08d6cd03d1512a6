"""The BH8-280 over CAN: the driver against the emulated hand pucks over the
real cannelloni UDP tunnel on loopback (ephemeral ports), read as the spec
(barrett_protocol.md §10; thesis §2.6)."""

from __future__ import annotations

import json
import math
import socket
import time

import can
import numpy as np
import pytest

from wam_bridge.can_protocol import (Frame, Group, PuckMode, decode_packed_position, decode_property,
                                     encode_get, encode_set, host_to_group, host_to_node, reply_id)
from wam_bridge.cannelloni import open_pair
from wam_bridge.errors import FirmwareError, PuckError, PuckTimeoutError
from wam_bridge.hand import HandError, HandStateError, HandTimeoutError
from wam_bridge.hand.bh280 import CMD_CLOSE, CMD_HI, BH280Transmission
from wam_bridge.hand.can_driver import CanBarrettHand, CanHandConfig
from wam_lab.hand.can_emulator import CanHandEmulator, CanHandEmulatorConfig
from wam_bridge.hand.can_errors import (HandFirmwareError, HandPuckResetError, HandPuckRoleError,
                                        HandPuckTimeoutError)
from wam_bridge.hand.can_realtime import CanHandSample, CanRealtimeConfig
from wam_bridge.hand.errors import HandCommandRefused
from wam_bridge.property_table import PuckKind, table_for
from wam_env.cli import main as wam_main

MOTOR = table_for(PuckKind.MOTOR, 162)
TOL = 25   # counts: the emulator's arrival tolerance (20) plus the encoder's floor and last motion
# Short waits for tests; replies are generous so a loaded machine does not trip them.
FAST = CanHandConfig(wake_time_s=0.1, reply_timeout_s=0.5, init_timeout_s=20.0, move_timeout_s=20.0)


class Rig:
    """Host and emulated hand at the two ends of a loopback cannelloni tunnel;
    every frame the host sends is logged (its bus is wrapped, not replaced)."""

    def __init__(self, driver_config: CanHandConfig | None = FAST, connect: bool = True, **emu) -> None:
        self.host_bus, self.hand_bus = open_pair()
        emu.setdefault("wake_time_s", 0.05)
        emu.setdefault("time_scale", 4.0)
        self.emu = CanHandEmulator(self.hand_bus, CanHandEmulatorConfig(**emu)).start()
        self.sent: list[Frame] = []
        send = self.host_bus.send

        def logged(msg, timeout=None):
            if not (msg.is_extended_id or msg.is_remote_frame):   # the garbage test sends those
                self.sent.append(Frame.from_message(msg))
            return send(msg, timeout)

        self.host_bus.send = logged
        self.hand = CanBarrettHand(self.host_bus, driver_config, connect=connect) if driver_config else None

    def close(self) -> None:
        self.emu.stop()
        self.host_bus.shutdown()
        self.hand_bus.shutdown()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


@pytest.fixture
def ready():
    r = Rig()
    r.hand.initialize()
    yield r
    r.close()


def sets_of(frames, name):
    pid = MOTOR.id(name)
    out = []
    for f in frames:
        if f.data and f.data[0] == (0x80 | pid) and len(f.data) in (4, 6):
            out.append((f.address.to, decode_property(f.data).value))
    return out


# ---------------------------------------------------------------- start-up

def test_connect_wakes_pucks_11_to_14_one_at_a_time_and_checks_them(rig):
    wake = sets_of(rig.sent, "STAT")
    assert [n for n, v in wake] == [11, 12, 13, 14] and all(v == 2 for _, v in wake)
    assert set(rig.hand.pucks) == {11, 12, 13, 14}
    assert all(p.stat == 2 and p.role & 0x1F == 5 and p.vers == 162 and p.cts == 4096
               for p in rig.hand.pucks.values())
    assert all(s == 2 for s in rig.emu.snapshot().stat.values())


def test_initialize_sends_hi_to_the_fingers_first_then_the_spread(rig):
    rig.sent.clear()
    after = rig.hand.initialize()
    hi = [(n, i) for i, (n, v) in enumerate(sets_of(rig.sent, "CMD")) if v == CMD_HI]
    assert [n for n, _ in hi] == [11, 12, 13, 14]
    # The spread's HI goes only after the fingers reported done (MODE polled in between).
    modes = [i for i, f in enumerate(rig.sent) if f.data == encode_get(MOTOR.id("MODE"))]
    cmd_frames = [i for i, f in enumerate(rig.sent) if f.data[:1] == bytes([0x80 | MOTOR.id("CMD")])]
    assert any(cmd_frames[2] < i < cmd_frames[3] for i in modes)
    # HI references the counts to the open stop: the power-on offsets are gone.
    assert all(abs(p) <= 2 for p in after.values())
    assert all(e == "initialized" for e in rig.emu.snapshot().last_end.values())


def test_moves_before_hi_are_refused_and_nothing_is_sent(rig):
    rig.sent.clear()
    with pytest.raises(HandStateError, match="initialize"):
        rig.hand.close_hand()
    with pytest.raises(HandStateError):
        rig.hand.move_to(1000, "G")
    assert rig.sent == []


# ---------------------------------------------------------------- motion

def test_close_reaches_ct_and_open_reaches_ot(ready):
    hand = ready.hand
    closed = hand.close_hand("G")
    ct = hand.units.finger_counts
    assert all(abs(closed[m] - ct) <= TOL for m in (1, 2, 3))
    assert [v for _, v in sets_of(ready.sent, "CMD")][-3:] == [CMD_CLOSE] * 3
    opened = hand.open_hand("G")
    assert all(abs(opened[m]) <= TOL for m in (1, 2, 3))


def test_trapezoidal_move_sets_e_then_mode_5_and_reaches_the_targets(ready):
    ready.sent.clear()
    target = {1: 100000, 2: 50000, 3: 150000, 4: 17920}
    got = ready.hand.move_to(target)
    assert sets_of(ready.sent, "E")[:4] == [(10 + m, t) for m, t in target.items()]
    first_mode = next(i for i, f in enumerate(ready.sent) if f.data[:1] == bytes([0x80 | MOTOR.id("MODE")]))
    last_e = max(i for i, f in enumerate(ready.sent) if f.data[:1] == bytes([0x80 | MOTOR.id("E")]))
    assert last_e < first_mode
    assert [v for _, v in sets_of(ready.sent, "MODE")][:4] == [PuckMode.TRAPEZOIDAL] * 4
    assert all(abs(got[m] - t) <= TOL for m, t in target.items())
    # The spread holds (HOLD = 1): done is MODE PID there, IDLE on the fingers.
    assert ready.emu.snapshot().mode == {11: 0, 12: 0, 13: 0, 14: PuckMode.PID}


def test_move_in_radians_goes_through_the_125_and_17_5_ratios(ready):
    got = ready.hand.move_to_rad({1: math.radians(60), 4: math.radians(90)})
    assert abs(got[1] - round(math.radians(60) * 4096 * 125 / (2 * math.pi))) <= TOL
    assert abs(got[4] - 17920) <= TOL
    angles = ready.hand.joint_angles()
    assert angles[1][0] == pytest.approx(math.radians(60), abs=1e-3)
    assert angles[1][1] == pytest.approx(math.radians(60) * 125 / 375, abs=1e-3)   # outer = inner/3, unbroken
    assert angles[4][0] == pytest.approx(math.radians(90), abs=2e-3)   # 20 counts of spread


def test_out_of_range_targets_are_refused_before_anything_is_sent(ready):
    ready.sent.clear()
    with pytest.raises(HandCommandRefused, match="outside 0..199111"):
        ready.hand.move_to(200000, "G")
    with pytest.raises(HandCommandRefused, match="outside 0..35840"):
        ready.hand.move_to({4: -1})
    assert ready.sent == []


def test_velocity_move_sets_v_in_counts_per_ms_then_mode_4_and_runs_to_the_stop(ready):
    ready.sent.clear()
    got = ready.hand.velocity_move(150, "G")
    v = sets_of(ready.sent, "V")
    assert v[:3] == [(11, 150), (12, 150), (13, 150)]
    assert [m for _, m in sets_of(ready.sent, "MODE")][:3] == [PuckMode.VELOCITY] * 3
    # It ran until the fingers stopped at the close stop, then V = 0 and MODE IDLE.
    assert all(got[m] >= ready.hand.units.finger_counts - 200 for m in (1, 2, 3))
    assert v[-3:] == [(11, 0), (12, 0), (13, 0)]
    assert [m for _, m in sets_of(ready.sent, "MODE")][-3:] == [PuckMode.IDLE] * 3


def test_torque_limited_close_stops_on_an_object_with_strain(ready):
    open_strain = ready.hand.strain("G")
    ready.emu.set_obstacle(2, math.radians(45))
    got = ready.hand.torque_close("G", max_torque=2000)
    assert sets_of(ready.sent, "MT")[-3:] == [(11, 2000), (12, 2000), (13, 2000)]
    snap = ready.emu.snapshot()
    # F2 stopped at the object, below the breakaway torque (MT 2000 of 8191 < 0.5): no breakaway.
    assert snap.inner_rad[1] == pytest.approx(math.radians(45), abs=1e-3)
    assert snap.breakaway_counts[1] is None
    assert got[2] < got[1] - 50000
    # F1 and F3 met nothing and stalled at the close stop (at MT, just past CT).
    assert all(got[m] >= ready.hand.units.finger_counts for m in (1, 3))
    assert all(snap.last_end[n] == "stalled" for n in (11, 12, 13))
    # The strain gauge of the blocked finger shows the load; it reads the same at the stops (same MT).
    sg = ready.hand.strain("G")
    assert sg[1] > open_strain[1] + 500


def test_a_blocked_finger_breaks_away_and_the_inner_encoder_shows_it(ready):
    ready.emu.set_obstacle(1, math.radians(40))
    ready.hand.close_hand((1,))                       # MT 6000 of 8191: above the breakaway torque
    snap = ready.emu.snapshot()
    assert snap.breakaway_counts[0] is not None
    (inner, outer), = [ready.hand.joint_angles((1,))[1]]
    assert inner == pytest.approx(math.radians(40), abs=2e-3)      # JP: the link stopped
    motor_inner = ready.hand.positions((1,))[0] / (4096 * 125 / (2 * math.pi))
    assert motor_inner > inner + 0.1                               # the motor went on
    assert outer > inner * 125 / 375 + 0.1                         # the tip curled (§10 formula)


def test_strain_limit_hsg_stops_a_closing_finger(ready):
    ready.emu.set_obstacle(3, math.radians(50))
    ready.hand.set_property("MCV", 20, (3,))          # a slow approach: the gauge is read every few ms
    ready.hand.torque_close((3,), max_torque=6000, strain_limit=1200)
    assert sets_of(ready.sent, "HSG")[-1] == (13, 1200)
    snap = ready.emu.snapshot()
    assert snap.last_end[13] == "strain"
    assert snap.breakaway_counts[2] is None            # stopped before the clutch would slip (at 1920)
    assert 1200 <= ready.hand.strain((3,))[0] < 1500


# ---------------------------------------------------------------- properties and bytes

def test_property_get_and_set_bytes_on_the_wire(ready):
    ready.sent.clear()
    ready.hand.set_property("MT", 3000, (2,))
    f = ready.sent[0]
    assert f.can_id == 12 and f.data == bytes([0x80 | 43, 0, 0xB8, 0x0B])      # MT = 3000, 16-bit form
    assert ready.sent[1] == Frame(12, bytes([5]))                              # blocking SET: GET STAT
    ready.sent.clear()
    assert ready.hand.get_property("MT") == {1: 6000, 2: 3000, 3: 6000, 4: 6000}
    assert ready.sent == [Frame(0x405, bytes([43]))]                           # one GET to group 5
    ready.hand.set_property("E", 123456, (1,))
    e = ready.sent[1]
    assert e.data == bytes([0x80 | 52, 0]) + (123456).to_bytes(4, "little")    # E is 32-bit: 6 bytes


def test_position_request_to_group_5_gets_packed_replies_with_the_breakaway_encoder(ready):
    ready.hand.move_to({1: 80000})
    ready.sent.clear()
    prim, sec = ready.hand.read_positions()
    assert ready.sent == [Frame(0x405, bytes([MOTOR.id("P")]))]
    assert abs(prim[1] - 80000) <= TOL
    k = 4096 * 50 / (4096 * 125)                                   # joint counts per motor count, unbroken
    assert sec[1] == pytest.approx(prim[1] * k, abs=2)
    assert sec[4] is None                                          # the spread has no breakaway encoder


def test_strain_is_one_get_to_group_5_answered_by_every_puck(ready):
    ready.sent.clear()
    sg = ready.hand.strain()
    assert ready.sent == [Frame(0x405, bytes([MOTOR.id("SG")]))]
    assert sg.shape == (3,) and all(0 <= s <= 4095 for s in sg)


def test_torque_mode_sends_mode_2_then_packed_t_to_group_5(ready):
    ready.emu.set_obstacle(1, math.radians(30))
    ready.hand.move_to({1: 40000})
    ready.sent.clear()
    ready.hand.set_torques([1500, 0, 0, 0])
    assert [m for _, m in sets_of(ready.sent, "MODE")] == [PuckMode.TORQUE] * 4
    packed = ready.sent[-1]
    assert packed.can_id == 0x405 and len(packed.data) == 8 and packed.data[0] == 0x80 | MOTOR.id("TORQ")
    deadline = time.monotonic() + 10
    while ready.emu.snapshot().inner_rad[0] < math.radians(30) - 1e-3 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert ready.emu.snapshot().inner_rad[0] == pytest.approx(math.radians(30), abs=1e-3)
    ready.hand.stop()
    assert ready.emu.snapshot().mode[11] == PuckMode.IDLE


# ---------------------------------------------------------------- the real-time loop

def test_realtime_velocity_loop_streams_positions_and_strain(ready):
    ready.emu.set_obstacle(1, math.radians(30))
    with ready.hand.realtime(CanRealtimeConfig(mode="velocity", motors="G")) as rt:
        rt.set_velocity([100000, 100000, 100000])
        samples = list(rt.iter_samples(400, timeout=2.0))
        with pytest.raises(HandStateError, match="real-time session"):
            ready.hand.positions()
    assert all(isinstance(s, CanHandSample) for s in samples)
    assert [s.cycle for s in samples] == list(range(400))
    last = samples[-1]
    assert last.position[1] > samples[0].position[1] + 10000        # F2 closed
    assert last.inner_rad[0] == pytest.approx(math.radians(30), abs=2e-3)   # F1 on the object
    assert last.strain[0] > samples[0].strain[0] + 500              # its gauge took the load
    assert last.command_velocity == (100000.0, 100000.0, 100000.0)
    assert rt.rate_hz > 0
    # Stopping leaves the fingers in IDLE with V = 0.
    assert ready.emu.snapshot().mode == {11: 0, 12: 0, 13: 0, 14: PuckMode.PID}
    rec = last.as_record()
    assert rec["kind"] == "hand_sample" and rec["joint_position"][0] is not None


def test_a_late_cycle_is_missed_and_a_hand_gone_silent_ends_the_loop_naming_it(ready):
    import dataclasses
    with pytest.raises(HandPuckTimeoutError, match="13"):
        with ready.hand.realtime(CanRealtimeConfig(mode="none", strain=False, cycle_timeout_s=0.02,
                                                   max_missed_cycles=3)) as rt:
            rt.get(timeout=2.0)                                      # the loop runs
            ready.emu.config = dataclasses.replace(ready.emu.config, silent=frozenset({13}))
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                rt.get(timeout=2.0)                                  # raises once 3 cycles in a row are missed
    assert rt.missed >= 3


def test_realtime_position_streaming_is_mode_3_then_set_p(ready):
    with ready.hand.realtime(mode="position", motors=(2,), strain=False) as rt:
        rt.set_position([60000])
        deadline = time.monotonic() + 10
        while True:
            s = rt.get(timeout=2.0)
            if abs(s.position[0] - 60000) <= 50 or time.monotonic() > deadline:
                break
    assert abs(s.position[0] - 60000) <= 50
    ps = sets_of(ready.sent, "P")
    assert ps and all(n == 12 and v == 60000 for n, v in ps[-5:])
    assert (12, PuckMode.PID) in sets_of(ready.sent, "MODE")


def test_realtime_refuses_unsafe_commands(ready):
    with ready.hand.realtime(mode="velocity") as rt:
        with pytest.raises(HandCommandRefused):
            rt.set_velocity([1e7, 0, 0, 0])
        with pytest.raises(HandStateError):
            rt.set_position([0, 0, 0, 0])
    with pytest.raises(HandCommandRefused):
        CanRealtimeConfig(mode="duty")


# ---------------------------------------------------------------- faults

def test_a_puck_that_never_answers_is_a_clear_timeout_naming_it():
    r = Rig(driver_config=None, silent=frozenset({13}))
    try:
        with pytest.raises(HandPuckTimeoutError, match=r"13 \(F3\).*GET STAT") as e:
            CanBarrettHand(r.host_bus, CanHandConfig(wake_time_s=0.05, reply_timeout_s=0.1))
        assert e.value.pucks == (13,)
        assert isinstance(e.value, HandTimeoutError) and isinstance(e.value, PuckTimeoutError)
        assert "termination" in str(e.value)
    finally:
        r.close()


def test_a_puck_stuck_in_reset_is_named():
    r = Rig(driver_config=None, stuck_in_reset=frozenset({12}))
    try:
        with pytest.raises(HandPuckResetError, match=r"puck 12 \(F2\) is still in RESET") as e:
            CanBarrettHand(r.host_bus, CanHandConfig(wake_time_s=0.1, reply_timeout_s=0.3))
        assert e.value.puck == 12 and isinstance(e.value, PuckError)
    finally:
        r.close()


def test_a_puck_with_the_wrong_role_or_firmware_is_refused():
    r = Rig(driver_config=None, roles={14: 0})
    try:
        with pytest.raises(HandPuckRoleError, match=r"puck 14 has ROLE 0 \(TATER"):
            CanBarrettHand(r.host_bus, FAST)
    finally:
        r.close()
    r = Rig(driver_config=None, versions={11: 120}, start_awake=True)
    try:
        with pytest.raises(HandFirmwareError, match="puck 11: firmware VERS 120") as e:
            CanBarrettHand(r.host_bus, FAST)
        assert isinstance(e.value, FirmwareError) and isinstance(e.value, HandError)
    finally:
        r.close()


def test_garbage_frames_and_datagrams_are_ignored(ready):
    bus = ready.host_bus
    # Frames that are not puck-protocol frames, to the hand's group and nodes:
    for msg in (can.Message(arbitration_id=0x405, data=b"\x80\x01", is_extended_id=False),        # SET, 2 bytes
                can.Message(arbitration_id=0x405, data=b"\xff" * 8, is_extended_id=False),        # packed T, bad id
                can.Message(arbitration_id=11, data=bytes([0x80 | 8, 1, 5, 0]), is_extended_id=False),  # byte1 ≠ 0
                can.Message(arbitration_id=0x1234567, data=b"\x05", is_extended_id=True),
                can.Message(arbitration_id=0x405, is_remote_frame=True, dlc=1, is_extended_id=False)):
        bus.send(msg)
    # ... and UDP datagrams that are not cannelloni packets at all.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for junk in (b"", b"\x02", b"hello world", b"\x02\x00\x00\x00\x05garbage"):
            s.sendto(junk, ready.hand_bus.local_address)
    # A reply-looking frame from another node on the bus goes to the host, which must skip it.
    ready.hand_bus.send(Frame(reply_id(11, Group.POSITION_REPLY), b"\xff\xff").to_message())
    assert abs(ready.hand.move_to({2: 30000})[2] - 30000) <= TOL
    snap = ready.emu.snapshot()
    assert snap.malformed >= 3
    assert snap.mode[11] == 0 and snap.mode[14] == PuckMode.PID       # nothing was changed by the garbage


def test_an_unfinished_move_times_out_naming_the_busy_pucks(ready):
    ready.hand.config = CanHandConfig(**{**FAST.__dict__, "move_timeout_s": 0.05})
    with pytest.raises(HandPuckTimeoutError, match=r"move: not done after 0.05 s: 11 \(F1\) MODE 5"):
        ready.hand.move_to({1: 199000})


def test_shares_a_bus_with_the_arm_pucks():
    """On one python-can bus (the ``virtual`` interface: every instance on a
    channel sees the others' frames) the arm's puck emulator and the hand's
    answer side by side, and the arm host finds both."""
    from wam_lab.puck_emulator import EmulatorConfig, PuckEmulator
    from wam_bridge.puck_host import PuckHost
    ch = f"handcan-{time.monotonic_ns()}"
    arm_bus, hand_bus, host_bus = (can.Bus(interface="virtual", channel=ch) for _ in range(3))
    arm = PuckEmulator(arm_bus, EmulatorConfig(wake_time_s=0.05)).start()
    hand_emu = CanHandEmulator(hand_bus, CanHandEmulatorConfig(wake_time_s=0.05, time_scale=4.0)).start()
    try:
        found = PuckHost(host_bus).enumerate()
        assert {1, 2, 3, 4, 10, 11, 12, 13, 14} <= set(found)
        hand = CanBarrettHand(host_bus, FAST)
        hand.initialize()
        assert abs(hand.move_to({3: 50000})[3] - 50000) <= TOL
        assert arm.snapshot().puck_stat[1] == 0              # the arm pucks were not woken by the hand's driver
    finally:
        hand_emu.stop()
        arm.stop()
        for b in (arm_bus, hand_bus, host_bus):
            b.shutdown()


def test_transmission_ranges_follow_the_ratios():
    tx = BH280Transmission()
    assert tx.finger_counts == 199111 and tx.spread_counts == 35840
    u = tx.units()
    assert u.to_rad(1, 199111) == pytest.approx(math.radians(140), abs=1e-5)
    assert u.to_rad(4, 35840) == pytest.approx(math.pi)
    assert u.outer_ratio == pytest.approx(1 / 3)


# ---------------------------------------------------------------- command line

def _cli(*argv: str) -> int:
    return wam_main(list(argv))


def test_cli_drives_the_emulated_hand_over_cannelloni(tmp_path, capsys):
    """``wam hand-can``: each run opens its own host end of the tunnel; the
    emulator end is bound first and learns the host's address."""
    from wam_bridge.cannelloni import CannelloniBus
    emu_bus = CannelloniBus("127.0.0.1:0")
    emu = CanHandEmulator(emu_bus, CanHandEmulatorConfig(wake_time_s=0.05, time_scale=4.0)).start()
    port = emu_bus.local_address[1]
    out = tmp_path / "hand.jsonl"
    try:
        bus = f"cannelloni:127.0.0.1:0:127.0.0.1:{port}"
        base = ["hand-can", "--bus", bus, "--wake-time", "0.1", "--reply-timeout", "0.5"]
        # One host end per emulator (it accepts one peer): one run does HI, then a stream.
        assert _cli(*base, "init", "--yes") == 0
        assert capsys.readouterr().out.split() == ["0", "0", "0", "0"]
    finally:
        emu.stop()
        emu_bus.shutdown()
    emu_bus = CannelloniBus("127.0.0.1:0")
    emu = CanHandEmulator(emu_bus, CanHandEmulatorConfig(wake_time_s=0.05, time_scale=4.0, start_awake=True,
                                                         initialized=True)).start()
    try:
        bus = f"cannelloni:127.0.0.1:0:127.0.0.1:{emu_bus.local_address[1]}"
        base = ["hand-can", "--bus", bus, "--reply-timeout", "0.5"]
        # Awake pucks: the earlier HI is trusted, so the stream may command velocities.
        assert _cli(*base, "stream", "--samples", "50", "--velocity", "20000", "--motors", "G",
                    "--out", str(out), "--quiet", "--yes") == 0
    finally:
        emu.stop()
        emu_bus.shutdown()
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(lines) == 50 and lines[-1]["motors"] == [1, 2, 3]
    assert lines[-1]["position"][0] > lines[0]["position"][0]


def test_cli_refuses_motion_without_yes_and_reports_a_silent_hand(capsys):
    from wam_bridge.cannelloni import CannelloniBus
    quiet = CannelloniBus("127.0.0.1:0")              # nobody answers here
    try:
        bus = f"cannelloni:127.0.0.1:0:127.0.0.1:{quiet.local_address[1]}"
        assert _cli("hand-can", "--bus", bus, "close") == 1
        assert _cli("hand-can", "--bus", bus, "--reply-timeout", "0.05", "info") == 2
        err = capsys.readouterr().err
        assert "refusing to move the hand (close) without --yes" in err
        assert "no reply to GET STAT" in err and "11 (F1)" in err
    finally:
        quiet.shutdown()


@pytest.mark.parametrize("action", ["info", "init", "open", "close", "torque-close", "torque-open", "move",
                                    "velocity", "stop", "positions", "strain", "get", "set", "stream"])
def test_every_hand_can_action_has_help(action, capsys):
    with pytest.raises(SystemExit) as e:
        _cli("hand-can", "--bus", "virtual:x", action, "--help")
    assert e.value.code == 0 and "usage:" in capsys.readouterr().out


# ---------------------------------------------------------------- in the real environment

def test_the_real_environments_hand_worker_drives_the_bh280_as_it_drives_the_serial_hand(ready):
    """WAMGraspReal-v0 drives its hand through any HandDriver (backend
    hand_bus=INTERFACE:CHANNEL for the BH8-280): targets in radians become
    finger and spread moves, the positions read back are the hand's, and
    its 12-bit strain gauges are read with them (the contact estimate's load)."""
    from wam_env.envs.real import _HandWorker
    assert ready.hand.is_initialized()
    worker = _HandWorker(ready.hand)
    try:
        worker.set_target(1.2, 0.8)                       # fingers' inner links, spread (rad)
        assert worker.wait_idle(60.0) and worker.error is None
        rad = worker.positions()
        assert rad[:3] == pytest.approx([1.2] * 3, abs=2e-3) and rad[3] == pytest.approx(0.8, abs=2e-3)
        samples = worker.take_samples()
        commands = [c for *_, c in samples if c]
        assert commands == [f"GM {ready.hand.units.to_counts(1, 1.2)}; SM {ready.hand.units.to_counts(4, 0.8)}"]
        strain = np.array([s for _, _, s, _ in samples])
        assert strain.shape == (len(samples), 3) and np.all((0 <= strain) & (strain <= ready.hand.strain_max))
        assert ready.hand.strain_max == 4095
    finally:
        worker.stop()

