"""The Barrett puck CAN protocol codec against the thesis (App. B.2.2) and
libbarrett's frame layouts (barrett_protocol.md §1-§6)."""

from __future__ import annotations

import numpy as np
import pytest

from wam_bridge import can_protocol as cp
from wam_bridge.errors import CanFrameError, CanIdError, PacketSizeError, ProtocolError, UnsupportedPropertyError
from wam_bridge.property_table import PuckKind, kind_from_status, load_tables, table_for
from wam_description import load

MOTOR = table_for(PuckKind.MOTOR, 162)
SAFETY = table_for(PuckKind.SAFETY, 162)


# --- identifiers (B.2.2) ---------------------------------------------------

def test_thesis_identifiers():
    # "a message identifier of 1024 (1 00000 00000) corresponds to a group
    # broadcast (1) from the host (0) to all motors (0)"
    assert cp.host_to_group(cp.Group.ALL_MOTORS) == 1024
    # "To send a message to the safety module, we use the message identifier 10 (0 00000 01010)"
    assert cp.host_to_node(cp.SAFETY_MODULE) == 10
    a = cp.decode_id(1024)
    assert (a.is_group, a.from_node, a.to) == (True, 0, 0)


def test_reply_identifiers():
    assert cp.host_to_group(cp.Group.WAM) == 0x404
    assert cp.reply_id(3, cp.Group.POSITION_REPLY) == 0x400 | 3 << 5 | 3 == 0x463
    assert cp.reply_id(10, cp.Group.PROPERTY_REPLY) == 0x546
    a = cp.decode_id(0x463)
    assert (a.is_group, a.from_node, a.to) == (True, 3, 3)


@pytest.mark.parametrize("bad", [-1, 0x800, 2**29])
def test_identifier_outside_11_bits_is_refused(bad):
    with pytest.raises(CanIdError):
        cp.decode_id(bad)
    with pytest.raises(CanIdError):
        cp.Frame(bad, b"")


# --- property frames (B.2.2) -------------------------------------------------

def test_thesis_max_torque_example():
    """MT = 4000 to all motors is id 1024 with data [171 0 160 15] (B.2.2)."""
    assert MOTOR.id("MT") == 43  # "the property identifier for MT is 43 (0101011)"
    data = cp.encode_set(MOTOR.id("MT"), 4000, width=16)
    assert list(data) == [171, 0, 160, 15]
    assert 171 == 0b10101011 and 160 == 0b10100000 and 4000 == 15 * 256 + 160
    op = cp.decode_property(data)
    assert op == cp.PropertySet(prop=43, value=4000, width=16)


def test_libbarrett_six_byte_set_carries_the_same_value():
    data = cp.encode_set(43, 4000)
    assert list(data) == [171, 0, 160, 15, 0, 0]
    assert cp.decode_property(data) == cp.PropertySet(43, 4000, 32)


def test_set_values_are_little_endian_and_sign_extended():
    assert cp.encode_set(48, -1) == bytes([0x80 | 48, 0, 0xFF, 0xFF, 0xFF, 0xFF])
    assert cp.decode_property(bytes([0x80 | 48, 0, 0xFF, 0xFF, 0xFF, 0xFF])).value == -1
    assert cp.decode_property(bytes([0x80 | 5, 0, 0xFF, 0xFF])).value == -1  # 16-bit reply sign-extends
    assert cp.decode_property(cp.encode_set(48, 0x12345678)).value == 0x12345678
    with pytest.raises(CanFrameError, match="does not fit"):
        cp.encode_set(43, 70000, width=16)


def test_get_is_one_byte_with_bit7_clear():
    assert cp.encode_get(MOTOR.id("P")) == bytes([48])
    assert cp.decode_property(bytes([48])) == cp.PropertyGet(48)


@pytest.mark.parametrize("data, err", [
    (b"", PacketSizeError), (bytes([5, 0]), PacketSizeError), (bytes([0x85, 0, 1]), PacketSizeError),
    (bytes([0x85, 1, 2, 0]), CanFrameError), (bytes([0x85, 0, 1, 2, 3]), PacketSizeError),
])
def test_malformed_property_frames(data, err):
    with pytest.raises(err):
        cp.decode_property(data)


# --- packed positions ---------------------------------------------------------

@pytest.mark.parametrize("v", [0, 1, -1, 4096, -36832, 2**21 - 1, -(2**21)])
def test_packed_position_round_trip(v):
    data = cp.encode_packed_position(v)
    assert len(data) == 3 and data[0] & 0xC0 == 0x80
    assert cp.decode_packed_position(data) == (v, None)


def test_packed_position_bytes():
    # 22-bit two's complement, MSB first, SET bit in byte 0 (LB twentyTwoBit2)
    assert list(cp.encode_packed_position(0x12345)) == [0x80 | 0x01, 0x23, 0x45]
    assert list(cp.encode_packed_position(-1)) == [0x80 | 0x3F, 0xFF, 0xFF]
    assert cp.decode_packed_position(bytes([0xA0, 0, 0])) == (-(2**21), None)  # sign = bit 21
    assert cp.decode_packed_position(cp.encode_packed_position(5, -7)) == (5, -7)


def test_packed_position_is_strict():
    with pytest.raises(PacketSizeError):
        cp.decode_packed_position(b"\x80\x00")
    with pytest.raises(CanFrameError, match="bits 7-6"):
        cp.decode_packed_position(b"\x40\x00\x00")
    with pytest.raises(CanFrameError, match="22-bit"):
        cp.encode_packed_position(2**21)
    assert cp.position_mod22(2**21) == -(2**21) and cp.position_mod22(-5) == -5


# --- packed torques -------------------------------------------------------------

def test_packed_torque_layout():
    """ATPPPPPP AAAAAAaa aaaaaaBB BBBBbbbb bbbbCCCC CCcccccc ccDDDDDD dddddddd (LB)."""
    data = cp.encode_packed_torques(MOTOR.id("TORQ"), [1, -1, 8191, -8191])
    assert data[0] == 0x80 | 42 == 170
    word = int.from_bytes(data[1:], "big")
    assert [(word >> s) & 0x3FFF for s in (42, 28, 14, 0)] == [1, 0x3FFF, 0x1FFF, 0x2001]
    assert list(data) == [170, 0, 7, 255, 247, 255, 224, 1]
    assert cp.decode_packed_torques(data) == (42, (1, -1, 8191, -8191))


def test_packed_torques_clamp_to_14_bits_and_pad():
    data = cp.encode_packed_torques(42, [9000.0, -9000.0, 0.7])
    assert cp.decode_packed_torques(data) == (42, (8191, -8191, 0, 0))  # floor(0.7) = 0, slot 4 empty
    assert cp.clamp_puck_torque(-0.5) == -1  # floor, as LB
    with pytest.raises(CanFrameError):
        cp.encode_packed_torques(42, [1, 2, 3, 4, 5])
    with pytest.raises(CanFrameError):
        cp.clamp_puck_torque(float("nan"))


# --- transmission ------------------------------------------------------------------

@pytest.mark.parametrize("arm", ["wam4", "wam7"])
def test_transmission_round_trips(arm):
    r = load(arm)
    t = cp.PuckTransmission.from_description(r.transmission)
    q = np.linspace(-0.8, 1.1, r.dof)
    assert np.allclose(t.counts_to_joint(t.joint_to_counts(q)), q)
    tau = np.linspace(-5, 7, r.dof)
    assert np.allclose(t.puck_to_joint_torque(t.joint_torque_to_puck(tau)), tau)
    # power balance: joint power = motor power
    qd = np.linspace(0.3, -0.4, r.dof)
    motor_v = r.transmission.j2mp @ qd
    motor_tau = t.joint_torque_to_puck(tau) / t.ipnm
    assert np.dot(tau, qd) == pytest.approx(np.dot(motor_tau, motor_v))


def test_transmission_matches_the_thesis_ratios():
    t = cp.PuckTransmission.from_description(load("wam4").transmission)
    # J1 alone turns motor 1 by -42 (N1 = 42), J4 motor 4 by -18
    c = t.joint_to_counts([1.0, 0, 0, 0])
    assert c[0] == pytest.approx(-42 * 4096 / (2 * np.pi)) and np.allclose(c[1:], 0)
    # J2 drives motors 2 and 3 differentially (28.25), J3 in common mode (28.25 / 1.68)
    c = t.joint_to_counts([0, 1.0, 0, 0])
    assert c[1] == pytest.approx(-c[2]) == pytest.approx(28.25 * 4096 / (2 * np.pi))
    c = t.joint_to_counts([0, 0, 1.0, 0])
    assert c[1] == pytest.approx(c[2]) == pytest.approx(-28.25 / 1.68 * 4096 / (2 * np.pi), rel=1e-4)


def test_torque_frames_split_into_groups():
    t = cp.PuckTransmission.from_description(load("wam7").transmission)
    frames, sent = t.torque_frames(42, np.array([1, 2, 3, 4, 0.1, 0.2, 0.05]))
    assert [f.can_id for f in frames] == [0x401, 0x402]
    _, slots = cp.decode_packed_torques(frames[1].data)
    assert slots[:3] == tuple(sent[4:]) and slots[3] == 0
    assert cp.torque_group_slot(1) == (1, 1) and cp.torque_group_slot(7) == (2, 3)


# --- property tables -------------------------------------------------------------------

def test_property_ids_agree_with_the_thesis_and_reference():
    assert MOTOR.id("MT") == 43 and MOTOR.id("P") == 48 and MOTOR.id("TORQ") == 42 == MOTOR.id("T")
    assert MOTOR.id("STAT") == 5 and SAFETY.id("VL1") == 45 and SAFETY.id("VL2") == 46
    assert SAFETY.id("TL1") == 47 and SAFETY.id("TL2") == 48 and SAFETY.id("PEN") == 43
    assert SAFETY.id("ZERO") == 42 and SAFETY.id("IFAULT") == 55
    legacy = table_for(PuckKind.MOTOR, 55)
    assert legacy.id("MT") == 16 and legacy.id("P") == 26  # firmware-dependent
    assert table_for(PuckKind.MOTOR, 130).id("HOLD") == 94 and table_for(PuckKind.MOTOR, 140).id("HOLD") == 77
    assert table_for(PuckKind.MOTOR, 44).column == "motor_vers_44"
    assert len(load_tables()) == 33


def test_unsupported_property_names_the_firmware():
    with pytest.raises(UnsupportedPropertyError, match="safety firmware VERS >= 61"):
        SAFETY.id("MT")
    assert kind_from_status(0, 0) is PuckKind.MONITOR
    assert kind_from_status(2, 2) is PuckKind.SAFETY and kind_from_status(2, 0x100) is PuckKind.MOTOR


# --- sequences ----------------------------------------------------------------------------

def test_thesis_initialisation_order_and_bytes():
    steps = cp.thesis_initialisation(SAFETY, MOTOR, vl1_mps=1.5, vl2_mps=2.0, max_torque=4000)
    assert [s.why.split()[0] for s in steps][:2] == ["velocity", "velocity"]
    assert [(s.frame.can_id, list(s.frame.data)) for s in steps] == [
        (10, [0x80 | 45, 0, 0x00, 0x18]),  # VL1 = 1.5 m/s x 4096 = 6144
        (10, [0x80 | 46, 0, 0x00, 0x20]),  # VL2 = 8192
        (1024, [0x80 | 5, 0, 2, 0]),  # STAT = READY to all motors
        (1024, [171, 0, 160, 15]),  # MT = 4000 (B.2.2)
    ]
    assert steps[2].wait_s > 0  # the pucks need time to wake before MT
    long = cp.thesis_initialisation(SAFETY, MOTOR, vl1_mps=1.5, vl2_mps=2.0, max_torque=4000, compact=False)
    assert list(long[3].frame.data) == [171, 0, 160, 15, 0, 0]
    with pytest.raises(ValueError, match="VL2"):
        cp.thesis_initialisation(SAFETY, MOTOR, vl1_mps=2.0, vl2_mps=1.0, max_torque=4000)


def test_wake_sequence_wakes_one_puck_at_a_time():
    steps = cp.wake_sequence([1, 2, 3], MOTOR, gap_s=0.01, wake_time_s=1.0)
    assert [s.frame.can_id for s in steps] == [1, 2, 3]
    assert all(s.frame.data == bytes([0x85, 0, 2, 0, 0, 0]) for s in steps)
    assert [s.wait_s for s in steps] == [0.01, 0.01, 1.0]


def test_frame_conversion_refuses_non_puck_frames():
    import can
    with pytest.raises(CanIdError):
        cp.Frame.from_message(can.Message(arbitration_id=0x400, is_extended_id=True, data=b""))
    with pytest.raises(CanFrameError):
        cp.Frame.from_message(can.Message(arbitration_id=0x400, is_extended_id=False, is_remote_frame=True))
    f = cp.Frame.from_message(can.Message(arbitration_id=0x400, is_extended_id=False, data=[171, 0, 160, 15]))
    assert f == cp.Frame(1024, bytes([171, 0, 160, 15])) and "n0->g0" in repr(f)
    assert isinstance(CanFrameError("x"), ProtocolError)


def test_an_emulated_segment_hands_a_host_frame_to_the_addressed_node_or_group():
    import can
    from wam_bridge.can_protocol import HOST, host_frame_targets, host_to_group, host_to_node, encode_id
    nodes = {1: ("puck1", {4, 1}), 2: ("puck2", {4, 2}), 3: ("puck3", {4, 3})}
    listening = lambda n: n[0] != "puck3"                      # puck 3 is asleep
    groups_of = lambda n: n[1]

    def targets(can_id, data=b"\x08"):
        _, t = host_frame_targets(can.Message(arbitration_id=can_id, data=data, is_extended_id=False),
                                  nodes, listening, groups_of)
        return [n[0] for n in t]
    assert targets(host_to_group(4)) == ["puck1", "puck2"]     # a group: every listening member
    assert targets(host_to_group(2)) == ["puck2"]
    assert targets(host_to_node(1)) == ["puck1"]               # a node: that node only
    assert targets(host_to_node(3)) == []                      # asleep
    assert targets(host_to_node(9)) == []                      # nobody there
    assert targets(encode_id(1, HOST, group=False)) == []      # another node's reply is for no one
    with pytest.raises(ProtocolError):
        host_frame_targets(can.Message(arbitration_id=0x1FFFFFFF, data=b"", is_extended_id=True),
                           nodes, listening, groups_of)       # the pucks use 11-bit ids only
