"""The thesis's UDP packets byte by byte (App. B.4, Tables B.4-B.6), the new
modes, the rich feedback, and strict refusal of malformed packets."""

from __future__ import annotations

import math
import struct

import pytest

import wamctl
from wam_bridge.errors import (FieldValueError, MagicError, NonFiniteValueError, PacketSizeError,
                               PositionMaskError, ProtocolError, UnknownModeError, VersionError)
from wam_bridge.udp_protocol import (ARM_COMMAND_SIZE, ARM_FEEDBACK_SIZE, HAND_COMMAND_SIZE, RICH_FEEDBACK_SIZE,
                                     ArmCommand, ArmFeedback, Axis, WireMode, Fault, HandCommand, RichFeedback,
                                     RichFlags, block_delta, command_id, decode_arm_command, decode_arm_feedback,
                                     decode_feedback, decode_hand_command, decode_rich_feedback, encode_arm_command,
                                     encode_arm_feedback, encode_hand_command, encode_rich_feedback, next_block)


def doubles(*v: float) -> bytes:
    return struct.pack(f"<{len(v)}d", *v)


# --- Table B.4: arm command ---------------------------------------------------

def test_sizes_match_the_thesis_tables():
    assert ARM_COMMAND_SIZE == 13 * 8 == 104  # Table B.4
    assert ARM_FEEDBACK_SIZE == 4 + 28 * 8 == 228  # Table B.5
    assert HAND_COMMAND_SIZE == 32  # Table B.6
    assert RICH_FEEDBACK_SIZE == 552


def test_cartesian_ids_are_9_17_25():
    """'the first double value must be either 9 (01 001), 17 (10 001), or 25 (11 001)' (B.4.1)."""
    assert [command_id(WireMode.CARTESIAN, a) for a in (Axis.X, Axis.Y, Axis.Z)] == [9, 17, 25]
    assert command_id(WireMode.JOINT) == 0


def test_the_modes_are_defined_once_in_the_core():
    """The wire's mode ids and the controller's modes are the C++ core's
    (mode.hpp), with one table between them: a command's id puts the
    controller in its mode (a via point queues a joint move), and the id wamd
    reports for a mode leads back to it (Cartesian impedance reports as
    Cartesian: it is not commanded over UDP)."""
    M, W = wamctl.Mode, wamctl.WireMode
    assert [int(w) for w in W] == list(range(7))
    assert [wamctl.mode_of_wire(w) for w in W] == [M.JOINT, M.CARTESIAN, M.JOINT_IMPEDANCE, M.TORQUE, M.HOLD,
                                                   M.GRAVITY, M.JOINT]
    for m in M:
        back = wamctl.mode_of_wire(wamctl.wire_mode(m))
        assert back == (M.CARTESIAN if m is M.IMPEDANCE else m)
    assert ArmCommand.impedance((0.0,) * 4, (1.0,) * 4, (0.1,) * 4).mode is W.JOINT_IMPEDANCE


def test_joint_command_bytes():
    cmd = ArmCommand.joint_move(q=(0.1, -2.0, 0.0, 3.13), vmax=(1, 1, 1, 1), amax=(2, 2, 2, 2))
    data = encode_arm_command(cmd)
    # id (1) | pos (4) | acc (4) | vel (4), little-endian doubles
    assert data == doubles(0.0, 0.1, -2.0, 0.0, 3.13, 2, 2, 2, 2, 1, 1, 1, 1)
    assert data[:8] == bytes(8)  # "the first double value in the packet can always be set to zero"
    assert decode_arm_command(data) == cmd


def test_cartesian_command_bytes():
    cmd = ArmCommand.cartesian_move("y", 0.45, (0.0, math.pi / 2, 0.0), v=0.1, omega=0.5, a=0.2, alpha=1.0)
    data = encode_arm_command(cmd)
    assert data == doubles(17.0, 0.45, 0.0, math.pi / 2, 0.0, 0.2, 1.0, 0, 0, 0.1, 0.5, 0, 0)
    assert data[:8] == struct.pack("<d", 17.0) == bytes.fromhex("0000000000003140")
    back = decode_arm_command(data)
    assert back.mode is WireMode.CARTESIAN and back.axis is Axis.Y and back == cmd


@pytest.mark.parametrize("make, ident", [
    (lambda: ArmCommand.impedance((0, -1, 0, 1), (50, 50, 20, 10), (2, 2, 1, 1)), 2),
    (lambda: ArmCommand.torque((0.5, -1, 0, 0.25)), 3),
    (lambda: ArmCommand.hold(), 4),
    (lambda: ArmCommand.gravity_compensation(), 5),
    (lambda: ArmCommand.via_point((0, -1, 0, 1), (1, 1, 1, 1), (2, 2, 2, 2)), 6),
])
def test_new_modes_use_the_free_ids(make, ident):
    cmd = make()
    data = encode_arm_command(cmd)
    assert struct.unpack_from("<d", data)[0] == ident
    assert decode_arm_command(data) == cmd


@pytest.mark.parametrize("data, err, match", [
    (bytes(103), PacketSizeError, "103 bytes"),
    (bytes(105), PacketSizeError, "105 bytes"),
    (doubles(7, *[1.0] * 12), UnknownModeError, "mode 7"),
    (doubles(32, *[1.0] * 12), UnknownModeError, "bits 5-7"),
    (doubles(128 + 9, *[1.0] * 12), UnknownModeError, "bits 5-7"),
    (doubles(8, *[1.0] * 12), PositionMaskError, "JOINT"),  # mask 01 in joint mode
    (doubles(1, *[1.0] * 12), PositionMaskError, "mask 00"),  # Cartesian without an axis
    (doubles(0.5, *[1.0] * 12), FieldValueError, "8-bit"),
    (doubles(-1, *[1.0] * 12), FieldValueError, "8-bit"),
    (doubles(256, *[1.0] * 12), FieldValueError, "8-bit"),
    (doubles(math.nan, *[1.0] * 12), NonFiniteValueError, "id"),
    (doubles(0, 0, 0, math.nan, 0, *[1.0] * 8), NonFiniteValueError, r"pos\[2\]"),
    (doubles(0, 0, 0, 0, 0, 1, 1, 1, math.inf, *[1.0] * 4), NonFiniteValueError, r"acc\[3\]"),
    (doubles(0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 0, 1, 1), FieldValueError, r"vel\[1\] > 0"),
    (doubles(9, 0.4, 0, 0, 0, 1, 1, 0, 0, 1, 1, 0, 0.5), FieldValueError, "unused in Cartesian"),
    (doubles(4, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1e-9), FieldValueError, "HOLD"),
    (doubles(2, 0, 0, 0, 0, 1, 1, -1, 1, 1, 1, 1, 1), FieldValueError, "stiffness"),
    (doubles(3, 1, 1, 1, 1, 0, 0, 0, 1, 0, 0, 0, 0), FieldValueError, "TORQUE"),
])
def test_malformed_arm_commands_are_refused(data, err, match):
    with pytest.raises(err, match=match):
        decode_arm_command(data)


def test_constructors_refuse_what_the_decoder_refuses():
    with pytest.raises(NonFiniteValueError):
        ArmCommand.joint_move((0, 0, math.inf, 0), (1,) * 4, (1,) * 4)
    with pytest.raises(FieldValueError):
        ArmCommand.joint_move((0, 0, 0), (1,) * 4, (1,) * 4)
    with pytest.raises(PositionMaskError):
        ArmCommand(WireMode.JOINT, pos=(0,) * 4, acc=(1,) * 4, vel=(1,) * 4, axis=Axis.X)
    with pytest.raises(PositionMaskError):
        ArmCommand.cartesian_move("w", 0, (0, 0, 0), 1, 1, 1, 1)


# --- Table B.5: arm feedback ------------------------------------------------------

def _fb(**kw) -> ArmFeedback:
    base = dict(block=1, qdes=(0.0, -2.0, 0.0, 3.13), qddes=(0,) * 4, q=(0.01, -2.0, 0.0, 3.1),
                qd=(0.1, 0, 0, 0), tau=(0.0, 12.2, 0.0, -5.2))
    base.update(kw)
    return ArmFeedback(**base)


def test_feedback_bytes_outside_cartesian_mode():
    fb = _fb(block=1)
    data = encode_arm_feedback(fb)
    assert len(data) == 228
    assert data[:4] == bytes([1, 0, 0, 0])  # uint32 LE block number, counting from 1
    wdes = struct.unpack_from("<8d", data, 4)
    assert all(math.isnan(x) for x in wdes)  # B.4.2: NaN outside Cartesian mode
    assert struct.unpack_from("<4d", data, 4 + 16 * 8) == fb.q  # num | wdes | wddes | qdes | qddes | q
    assert struct.unpack_from("<4d", data, 4 + 24 * 8) == fb.tau
    back = decode_arm_feedback(data)
    assert back == fb and not back.cartesian


def test_feedback_in_cartesian_mode():
    fb = _fb(block=123456, wdes=(0.4, 0, 3.1, 0), wddes=(0.01, 0.2, 0, 0))
    data = encode_arm_feedback(fb)
    assert struct.unpack_from("<I", data)[0] == 123456
    assert struct.unpack_from("<4d", data, 4) == (0.4, 0, 3.1, 0)
    assert decode_arm_feedback(data) == fb


@pytest.mark.parametrize("mutate, err", [
    (lambda b: b[:-1], PacketSizeError),
    (lambda b: bytes(4) + b[4:], FieldValueError),  # block 0
    (lambda b: b[:4] + doubles(0.4, math.nan, 0, 0) + b[36:], NonFiniteValueError),  # mixed NaN in wdes
    (lambda b: b[:132] + doubles(math.nan) + b[140:], NonFiniteValueError),  # NaN q
    (lambda b: b[:4] + doubles(math.inf) * 4 + b[36:], NonFiniteValueError),
    (lambda b: b[:-8] + doubles(-math.inf), NonFiniteValueError),
])
def test_malformed_feedback_is_refused(mutate, err):
    with pytest.raises(err):
        decode_arm_feedback(mutate(encode_arm_feedback(_fb(block=7))))


def test_block_numbers_wrap_from_the_largest_to_one():
    assert next_block(1) == 2 and next_block(2**32 - 1) == 1
    assert block_delta(1, 2**32 - 1) == 1 and block_delta(5, 5) == 0
    # thesis fn. 25: 2**32 / 500 Hz ~ 99.42 days before the wrap
    assert 2**32 / 500 / 86400 == pytest.approx(99.42, abs=0.01)


# --- Table B.6: hand command ---------------------------------------------------------

def test_hand_command_bytes():
    data = encode_hand_command("GM 1000")
    assert len(data) == 32 and data[-1] == 13  # "The final byte must be the carriage return character (13)"
    assert data == b"GM 1000" + b" " * 24 + b"\r"
    assert decode_hand_command(data) == HandCommand("GM 1000")
    assert encode_hand_command("x" * 31)[:31] == b"x" * 31


@pytest.mark.parametrize("data, err", [
    (b"GO" + b" " * 29 + b"\n", FieldValueError),
    (b"GO" + b" " * 28 + b"\r", PacketSizeError),
    (b"G\x00" + b" " * 29 + b"\r", FieldValueError),
    (b"G\r" + b" " * 29 + b"\r", FieldValueError),
    ("GO".encode() + bytes([0xC3]) + b" " * 28 + b"\r", FieldValueError),
])
def test_malformed_hand_commands_are_refused(data, err):
    with pytest.raises(err):
        decode_hand_command(data)


def test_hand_command_text_limits():
    with pytest.raises(FieldValueError, match="31"):
        HandCommand("x" * 32)
    with pytest.raises(FieldValueError, match="ASCII"):
        HandCommand("GO\r")
    with pytest.raises(FieldValueError, match="ASCII"):
        HandCommand("é")


# --- rich feedback ---------------------------------------------------------------------

def _rich(**kw) -> RichFeedback:
    base = dict(block=42, dof=7, mode=WireMode.JOINT_IMPEDANCE, q=tuple(0.1 * i for i in range(7)), qd=(0.0,) * 7,
                tau=(1.0,) * 7, qdes=(0.2,) * 7, qddes=(0.0,) * 7, x=(0.5, 0, 0.3, 0, 3.1, 0),
                xd=(0.01,) * 6, hand_q=(0.5, 0.5, 0.5, 0.0), flags=RichFlags.ARM_ACTIVE,
                faults=Fault.TORQUE_CLAMPED | Fault.VELOCITY_WARNING, time_ns=123_456_789_000,
                period_ns=2_000_013, compute_ns=150_000, overruns=3, commands_accepted=10, commands_rejected=2)
    base.update(kw)
    return RichFeedback(**base)


def test_rich_feedback_layout():
    fb = _rich()
    data = encode_rich_feedback(fb)
    assert len(data) == 552
    assert data[:8] == b"WAMF" + bytes([1, 7, 2, int(RichFlags.ARM_ACTIVE | RichFlags.HAND_VALID)])
    assert struct.unpack_from("<IIQIIIIII", data, 8) == (42, int(fb.faults), 123_456_789_000, 2_000_013,
                                                         150_000, 3, 10, 2, 0)
    assert struct.unpack_from("<7d", data, 352) == fb.q
    assert struct.unpack_from("<4d", data, 520) == fb.hand_q
    assert decode_rich_feedback(data) == fb
    assert decode_feedback(data) == fb


def test_rich_feedback_for_a_4dof_arm_pads_with_zeros():
    fb = _rich(dof=4, q=(1, 2, 3, 4), qd=(0,) * 4, tau=(0,) * 4, qdes=(0,) * 4, qddes=(0,) * 4, hand_q=None,
               xdes=(0.4, 0, 0.1, 0, 0, 0), xddes=(0,) * 6)
    data = encode_rich_feedback(fb)
    assert struct.unpack_from("<7d", data, 352) == (1, 2, 3, 4, 0, 0, 0)
    back = decode_rich_feedback(data)
    assert back.q == (1, 2, 3, 4) and back.flags & RichFlags.CARTESIAN_VALID and back.hand_q is None


@pytest.mark.parametrize("mutate, err", [
    (lambda b: b"WAMX" + b[4:], MagicError),
    (lambda b: b[:4] + bytes([2]) + b[5:], VersionError),
    (lambda b: b[:-1], PacketSizeError),
    (lambda b: b[:5] + bytes([8]) + b[6:], FieldValueError),  # dof 8
    (lambda b: b[:5] + bytes([0]) + b[6:], FieldValueError),  # dof 0
    (lambda b: b[:6] + bytes([7]) + b[7:], UnknownModeError),
    (lambda b: b[:7] + bytes([0x20 | b[7]]) + b[8:], FieldValueError),  # undefined flag bit (5)
    (lambda b: b[:8] + bytes(4) + b[12:], FieldValueError),  # block 0
    (lambda b: b[:12] + struct.pack("<I", 1 << 20) + b[16:], FieldValueError),  # undefined fault bit
    (lambda b: b[:44] + struct.pack("<I", 1) + b[48:], FieldValueError),  # reserved
    (lambda b: b[:352] + doubles(math.nan) + b[360:], NonFiniteValueError),
    (lambda b: b[:520] + doubles(1.0) + b[528:], FieldValueError),  # hand values while not flagged valid
])
def test_malformed_rich_feedback_is_refused(mutate, err):
    data = encode_rich_feedback(_rich(hand_q=None))
    with pytest.raises(err):
        decode_rich_feedback(mutate(data))


def test_version_error_names_both_versions():
    data = encode_rich_feedback(_rich())
    with pytest.raises(VersionError, match="version 9, this side speaks version 1") as e:
        decode_rich_feedback(data[:4] + bytes([9]) + data[5:])
    assert (e.value.got, e.value.expected) == (9, 1)


def test_unused_joint_slots_must_be_zero():
    data = bytearray(encode_rich_feedback(_rich(dof=4, q=(1, 2, 3, 4), qd=(0,) * 4, tau=(0,) * 4,
                                                qdes=(0,) * 4, qddes=(0,) * 4)))
    data[352 + 5 * 8: 352 + 6 * 8] = doubles(0.5)
    with pytest.raises(FieldValueError, match="slots 4..6"):
        decode_rich_feedback(bytes(data))


def test_feedback_dispatch_refuses_other_sizes():
    with pytest.raises(PacketSizeError, match="neither"):
        decode_feedback(bytes(100))
    assert all(issubclass(e, ProtocolError) for e in (PacketSizeError, MagicError, VersionError, FieldValueError))
