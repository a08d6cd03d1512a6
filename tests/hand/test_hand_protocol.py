"""BarrettHand protocol pieces without a line: motor prefixes, ERR bitmask,
real-time block layouts (checked against bytes built with struct from
barrett_protocol.md §11), the thesis B.4.3 packet, units and the hand model."""

from __future__ import annotations

import math
import struct

import pytest

from wam_bridge.hand import (
    HandCommandRefused, HandErrorFlag, HandPacketError, HandUnits, LoopLayout, MotorLoopFlags, decode_hand_command_packet, describe_error, encode_hand_command_packet,
    parse_motors,
)
from wam_lab.hand.model import KinematicHandConfig, KinematicHandModel
from wam_bridge.hand.protocol import LoopHeader, MotorControl, MotorFeedback, LoopFeedback, motor_prefix, split_command


# ------------------------------------------------------------- motor prefixes

@pytest.mark.parametrize("spec, motors", [
    ("1", (1,)), ("2", (2,)), ("3", (3,)), ("4", (4,)), ("S", (4,)), ("G", (1, 2, 3)),
    ("123S", (1, 2, 3, 4)), ("1234", (1, 2, 3, 4)), ("13", (1, 3)), ("GS", (1, 2, 3, 4)), ("g", (1, 2, 3)),
    (None, (1, 2, 3, 4)), ("", (1, 2, 3, 4)), (2, (2,)), ((3, 1), (1, 3)), ([4, 4, 1], (1, 4)),
])
def test_motor_specs_name_the_motors(spec, motors):
    assert parse_motors(spec) == motors


@pytest.mark.parametrize("spec", ["5", "1X", "0", 7, (1, 5), [], (True,), 2.0])
def test_bad_motor_specs_are_refused_with_the_reason(spec):
    with pytest.raises(HandCommandRefused, match="motor"):
        parse_motors(spec)


def test_prefixes_sent_for_motor_sets():
    assert motor_prefix((1, 2, 3)) == "G"
    assert motor_prefix((4,)) == "S"
    assert motor_prefix((1, 2, 3, 4)) == "1234"
    assert motor_prefix((1, 3)) == "13"


def test_command_lines_split_into_prefix_name_and_arguments():
    c = split_command("123sfset dp 100 mt 500")
    assert (c.prefix, c.name, c.args) == ("123S", "FSET", ("DP", "100", "MT", "500"))
    assert split_command("SHOME").prefix == "S" and split_command("SHOME").name == "HOME"
    assert split_command("GO").name == "O"
    assert split_command("PSET BAUD 384").prefix == ""
    assert split_command("   ") is None


# ---------------------------------------------------------------- ERR bitmask

def test_every_err_bit_of_the_table_is_named():
    table = {1: "no motor board", 2: "no motor found", 4: "not initialised", 16: "could not reach position",
             32: "unknown command", 64: "unknown property", 128: "invalid value", 256: "read-only",
             1024: "too many arguments", 2048: "real-time header", 4096: "motor prefix",
             8192: "over temperature", 16384: "Ctrl-C"}
    assert {int(f) for f in HandErrorFlag} == set(table)
    for code, text in table.items():
        assert text in describe_error(code)


def test_combined_and_unknown_err_bits_are_all_reported():
    text = describe_error(4 | 16 | 512)
    assert "not initialised" in text and "could not reach position" in text and "unknown bits 0x200" in text


# ---------------------------------------------------------- real-time layouts

FULL = MotorLoopFlags(lcv=True, lcpg=True, lct=True, lfv=True, lfs=True, lfap=True, lfdp=True, lfbp=True, lfain=True)


def test_control_block_bytes_match_the_documented_layout():
    layout = LoopLayout((1, 4), {1: FULL, 4: MotorLoopFlags(lcv=True)})
    frame = layout.encode_control(LoopHeader.CONTROL_FEEDBACK,
                                  {1: MotorControl(velocity=-3, gain=200, torque=-1000), 4: MotorControl(velocity=127)})
    # header 'C'; motor 1: velocity int8, gain uint8, torque int16 BE; motor 4: velocity int8
    assert frame == b"C" + struct.pack(">bBh", -3, 200, -1000) + struct.pack(">b", 127)
    assert layout.control_size == 5
    assert layout.decode_control(frame[1:]) == {1: MotorControl(-3, 200, -1000), 4: MotorControl(127, 0, 0)}
    assert layout.encode_control(LoopHeader.FEEDBACK_ONLY, {}) == b"A"


def test_feedback_block_bytes_match_the_documented_layout():
    layout = LoopLayout((2, 3), {2: FULL, 3: MotorLoopFlags(lfap=True)}, lft=True)
    # '*'; motor 2: velocity int8, strain uint8, position int16 BE (high byte signed), delta int8,
    # breakaway int16 BE, analog uint8; motor 3: position; then temperature int8
    block = b"*" + struct.pack(">bBhbhB", -20, 250, 17000, -7, 9000, 3) + struct.pack(">h", -12) + struct.pack(">b", 41)
    assert layout.feedback_size == len(block) == 1 + 8 + 2 + 1
    fb = layout.decode_feedback(block)
    assert fb.motors[2] == MotorFeedback(velocity=-20, strain=250, position=17000, delta_position=-7,
                                         breakaway=9000, analog=3)
    assert fb.motors[3].position == -12 and fb.motors[3].velocity is None
    assert fb.temperature == 41
    assert layout.encode_feedback(fb) == block


def test_malformed_feedback_blocks_are_rejected():
    layout = LoopLayout((1,), {1: MotorLoopFlags(lfap=True)})
    with pytest.raises(ValueError, match="expected 3"):
        layout.decode_feedback(b"*\x00")
    with pytest.raises(ValueError, match="starts with"):
        layout.decode_feedback(b"\nER")


def test_control_values_outside_their_bytes_are_refused():
    layout = LoopLayout((1,), {1: MotorLoopFlags(lcv=True)})
    with pytest.raises(HandCommandRefused, match="velocity of motor 1 200 outside -128..127"):
        layout.encode_control(LoopHeader.CONTROL_FEEDBACK, {1: MotorControl(velocity=200)})


def test_feedback_encoding_saturates_to_the_byte_ranges():
    layout = LoopLayout((1,), {1: MotorLoopFlags(lfv=True, lfs=True)})
    block = layout.encode_feedback(LoopFeedback({1: MotorFeedback(velocity=500, strain=-4)}))
    assert block == b"*" + struct.pack(">bB", 127, 0)


# ------------------------------------------------------------ B.4.3 packets

def test_b43_packet_is_31_ascii_bytes_and_a_carriage_return():
    packet = encode_hand_command_packet("GM 9000")
    assert len(packet) == 32 and packet[-1] == 13 and packet.startswith(b"GM 9000 ")
    assert decode_hand_command_packet(packet) == "GM 9000"
    assert decode_hand_command_packet(b"123SC" + b"\x00" * 26 + b"\r") == "123SC"   # NUL padding
    assert decode_hand_command_packet(b" " * 31 + b"\r") == ""                       # a bare CR


@pytest.mark.parametrize("packet, reason", [
    (b"GC" + b" " * 28 + b"\r", "31 bytes"),
    (b"GC" + b" " * 30 + b"\r", "33 bytes"),
    (b"GC" + b" " * 30, "carriage return"),
    (b"GC" + b" " * 29 + b"\n", "carriage return"),
    (b"GM 9\xe900" + b" " * 24 + b"\r", "not ASCII"),
    (b"GC\rGO" + b" " * 26 + b"\r", "control character 0x0d"),
    (b"GC\x03" + b" " * 28 + b"\r", "control character 0x03"),
    ("GC".ljust(31) + "\r", "must be bytes"),
])
def test_malformed_b43_packets_are_refused(packet, reason):
    with pytest.raises(HandPacketError, match=reason):
        decode_hand_command_packet(packet)


def test_b43_encoder_refuses_what_does_not_fit():
    with pytest.raises(HandPacketError, match="at most 31"):
        encode_hand_command_packet("1234FSET LCV 1 LCVC 1 LFV 1 LFS 1")
    with pytest.raises(HandPacketError, match="not ASCII"):
        encode_hand_command_packet("GM 9000°")


# --------------------------------------------------------------------- units

def test_units_follow_the_hand_ranges_and_the_description():
    from wam_description import load
    robot = load()
    u = HandUnits.from_description(robot)
    assert u.finger_range_rad == pytest.approx(robot.hand.inner_range[1])
    assert u.outer_ratio == pytest.approx(robot.hand.outer_ratio) == pytest.approx(1 / 3)
    assert u.to_rad(1, 17500) == pytest.approx(math.radians(140), abs=1e-3)     # ≈ 140°
    assert u.to_rad(4, 3150) == pytest.approx(math.pi)                          # spread 180°
    assert u.to_counts(2, u.to_rad(2, 8000)) == 8000
    assert u.outer_rad(17500) == pytest.approx(u.to_rad(1, 17500) / 3)
    with pytest.raises(HandCommandRefused, match="outside 0..3150"):
        u.check_counts(4, 3151)


def test_velocity_bytes_round_trip_and_saturation_is_reported():
    u = HandUnits()
    b, sat = u.velocity_to_byte(3000.0, coefficient=2)
    assert not sat and u.byte_to_velocity(b, 2) == pytest.approx(3000.0, abs=u.rt_command_counts_per_s)
    assert u.velocity_to_byte(1e6)[1] is True
    assert u.feedback_velocity(u.feedback_velocity_byte(-2500.0)) == pytest.approx(-2500.0)


# ---------------------------------------------------------------- the model

def _model(**kw) -> KinematicHandModel:
    return KinematicHandModel(KinematicHandConfig.from_description(**kw))


def _drive(model, motor_index: int, velocity: float, seconds: float, torque: float = 1.0):
    v = [0.0] * 4
    v[motor_index] = velocity
    model.step(seconds, v, [torque] * 4)
    return model.state()


def test_free_finger_couples_outer_to_inner_by_the_description_ratio():
    m = _model()
    st = _drive(m, 0, 5000.0, 1.0)
    assert st.counts[0] == pytest.approx(5000.0, rel=0.02)
    assert st.outer_rad[0] == pytest.approx(st.inner_rad[0] / 3)
    assert st.strain[0] == m.config.strain_offset and not st.stalled[0]


def test_obstacle_stops_the_inner_link_and_the_torque_switch_lets_the_tip_close():
    m = _model(inner_obstacle_rad=(None, math.radians(60), None))
    st = _drive(m, 1, 8000.0, 3.0)
    assert st.inner_rad[1] == pytest.approx(math.radians(60))
    assert st.breakaway_counts[1] is not None                       # the clutch slipped
    assert st.outer_rad[1] == pytest.approx(m.config.outer_limit_rad)  # the tip closed to its limit
    assert st.outer_rad[1] > st.inner_rad[1] / 3
    assert st.stalled[1] and st.torque[1] == pytest.approx(1.0)
    assert st.strain[1] > st.strain[0]


def test_torque_below_breakaway_stalls_at_the_object_without_breakaway():
    m = _model(inner_obstacle_rad=(math.radians(50), None, None))
    st = _drive(m, 0, 8000.0, 3.0, torque=0.3)
    touch = m.units.to_counts(1, math.radians(50))
    assert st.counts[0] == pytest.approx(touch + 0.3 * m.config.contact_compliance_counts, abs=1.0)
    assert st.breakaway_counts[0] is None
    assert st.outer_rad[0] == pytest.approx(st.inner_rad[0] / 3)
    assert st.torque[0] == pytest.approx(0.3, abs=0.01)
    assert st.stalled[0]


def test_fingertip_contact_first_stalls_the_whole_finger():
    m = _model(outer_obstacle_rad=(None, None, math.radians(20)))
    st = _drive(m, 2, 8000.0, 3.0)
    assert st.outer_rad[2] == pytest.approx(math.radians(20))
    assert st.inner_rad[2] == pytest.approx(3 * math.radians(20))
    assert st.breakaway_counts[2] is None and st.stalled[2]


def test_spread_stays_within_its_range_and_has_no_gauge():
    m = _model()
    st = _drive(m, 3, 5000.0, 2.0)
    assert st.counts[3] == pytest.approx(3150.0) and st.stalled[3]
    assert st.spread_rad == pytest.approx(math.pi)
    st = _drive(m, 3, -5000.0, 2.0)
    assert st.counts[3] == 0.0
    assert st.strain[3] == m.config.strain_offset
