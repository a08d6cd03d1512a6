"""The parameter request (packet 5, "WAMP") and reply (packet 6, "WAMA") of
udp_protocol: byte layout against the docstring table, strict decoding, and
wamd's C++ parser and encoder agreeing with the Python codec."""

from __future__ import annotations

import math
import struct

import pytest

import wamctl
from wam_bridge import udp_protocol as up
from wam_bridge.errors import (FieldValueError, MagicError, NonFiniteValueError, PacketSizeError,
                               ProtocolError, VersionError)

KP, KI, KD = (900.0, 2500.0, 600.0, 500.0), (1250.0, 2500.0, 1250.0, 250.0), (10.0, 20.0, 10.0, 2.5)


def _raw_request(kind=1, dof=4, reserved=0, seq=7, arg=0, kp=KP, ki=KI, kd=KD, magic=b"WAMP", version=1):
    pad = lambda v: tuple(v) + (0.0,) * (7 - len(v))  # noqa: E731
    return struct.pack("<4sBBBBII21d", magic, version, kind, dof, reserved, seq, arg, *pad(kp), *pad(ki), *pad(kd))


def test_set_gains_request_is_byte_exact_to_the_table():
    data = up.encode_param_request(up.ParamRequest.set_gains(KP, KI, KD, seq=7))
    assert len(data) == up.PARAM_REQUEST_SIZE == 184
    assert data == _raw_request()
    assert data[:4] == b"WAMP" and data[4] == 1 and data[5] == 1 and data[6] == 4 and data[7] == 0
    assert struct.unpack_from("<II", data, 8) == (7, 0)
    assert struct.unpack_from("<7d", data, 16) == KP + (0.0,) * 3          # kp at 16
    assert struct.unpack_from("<7d", data, 72) == KI + (0.0,) * 3          # ki at 72
    assert struct.unpack_from("<7d", data, 128) == KD + (0.0,) * 3         # kd at 128
    assert up.decode_param_request(data) == up.ParamRequest.set_gains(KP, KI, KD, seq=7)


def test_the_other_request_kinds_carry_no_gains():
    for req, kind, arg in ((up.ParamRequest.query_gains(seq=1), 2, 0), (up.ParamRequest.rich_feedback(True, 2), 3, 1),
                           (up.ParamRequest.rich_feedback(False, 3), 3, 0), (up.ParamRequest.clear_faults(4), 4, 0)):
        data = up.encode_param_request(req)
        assert data == _raw_request(kind=kind, dof=0, seq=req.seq, arg=arg, kp=(), ki=(), kd=())
        assert up.decode_param_request(data) == req


@pytest.mark.parametrize("raw,error", [
    (_raw_request()[:-1], PacketSizeError),
    (_raw_request() + b"\0", PacketSizeError),
    (_raw_request(magic=b"WAMQ"), MagicError),
    (_raw_request(version=2), VersionError),
    (_raw_request(reserved=1), FieldValueError),
    (_raw_request(kind=0), FieldValueError),
    (_raw_request(kind=5), FieldValueError),
    (_raw_request(dof=8), FieldValueError),
    (_raw_request(dof=0), FieldValueError),                     # set gains for no joints
    (_raw_request(arg=1), FieldValueError),                     # arg is for kind 3
    (_raw_request(kind=3, dof=0, arg=2, kp=(), ki=(), kd=()), FieldValueError),
    (_raw_request(kind=2, dof=4), FieldValueError),             # a query carries no gains
    (_raw_request(kp=(900, -1.0, 600, 500)), FieldValueError),  # negative gain
    (_raw_request(kd=(10, 20, math.nan, 2.5)), NonFiniteValueError),
    (_raw_request(ki=(1, 2, 3, math.inf)), NonFiniteValueError),
    (_raw_request(kp=KP + (1.0,)), FieldValueError),            # slot 4 of a 4-DOF set is not 0
])
def test_malformed_requests_are_refused_by_python_and_by_wamds_parser(raw, error):
    with pytest.raises(error):
        up.decode_param_request(raw)
    with pytest.raises(ValueError):
        wamctl.wire_parse_param_request(raw)


def test_wamds_parser_reads_the_python_encoders_fields():
    req = up.ParamRequest.set_gains((1.5, 2.5, 3.5), (0.0, 0.1, 0.2), (4.0, 5.0, 6.0), seq=0xFFFFFFFF)
    assert wamctl.wire_parse_param_request(up.encode_param_request(req)) == (
        1, 3, 0xFFFFFFFF, 0, [1.5, 2.5, 3.5], [0.0, 0.1, 0.2], [4.0, 5.0, 6.0])
    assert wamctl.wire_parse_param_request(up.encode_param_request(up.ParamRequest.rich_feedback(True, 9)))[:4] == \
        (3, 0, 9, 1)


def test_the_python_encoder_refuses_unsafe_gains_before_anything_is_sent():
    with pytest.raises(FieldValueError, match="must be >= 0"):
        up.ParamRequest.set_gains((1, -2, 3, 4), KI, KD)
    with pytest.raises(NonFiniteValueError):
        up.ParamRequest.set_gains((1, 2, 3, math.nan), KI, KD)
    with pytest.raises(FieldValueError, match="expected 4 numbers"):
        up.ParamRequest.set_gains(KP, KI[:3], KD)


def test_wamds_reply_decodes_in_python_field_for_field():
    data = wamctl.wire_encode_param_reply(1, 42, True, 1234, list(KP), list(KI), list(KD), "")
    assert len(data) == up.PARAM_REPLY_SIZE == 232 and data[:4] == b"WAMA"
    rep = up.decode_param_reply(data)
    assert rep == up.ParamReply(kind=up.ParamKind.SET_GAINS, seq=42, dof=4, accepted=True, block=1234,
                                kp=KP, ki=KI, kd=KD)
    assert up.encode_param_reply(rep) == data
    refused = up.decode_param_reply(
        wamctl.wire_encode_param_reply(1, 43, False, 9, list(KP), list(KI), list(KD), "gains: a gain is above its "
                                                                                      "configured maximum"))
    assert not refused.accepted and refused.reason == "gains: a gain is above its configured maximum"
    assert up.decode_feedback(data) == rep          # the client tells it from the feedback by its magic


@pytest.mark.parametrize("offset,value,error", [
    (7, 2, FieldValueError),          # status 2 undefined
    (6, 0, FieldValueError),          # dof 0
    (12, 0, FieldValueError),         # block 0
    (184, 0x01, FieldValueError),     # a control character in the reason
    (200, ord("x"), FieldValueError),  # accepted with a reason
])
def test_malformed_replies_are_refused(offset, value, error):
    data = bytearray(wamctl.wire_encode_param_reply(1, 1, True, 5, list(KP), list(KI), list(KD), ""))
    if offset == 12:
        data[12:16] = b"\0\0\0\0"
    else:
        data[offset] = value
    with pytest.raises(error):
        up.decode_param_reply(bytes(data))


def test_a_reason_with_a_nul_inside_is_refused():
    data = bytearray(wamctl.wire_encode_param_reply(1, 1, False, 5, list(KP), list(KI), list(KD), "abc def"))
    data[187] = 0
    with pytest.raises(ProtocolError, match="NUL"):
        up.decode_param_reply(bytes(data))


def test_new_fault_bits_decode_and_old_packets_are_unchanged():
    fb = up.RichFeedback(block=3, dof=4, mode=up.WireMode.JOINT_IMPEDANCE, q=(0,) * 4, qd=(0,) * 4, tau=(0,) * 4,
                         qdes=(0,) * 4, qddes=(0,) * 4, faults=up.Fault.TABLE | up.Fault.ESTOP)
    assert up.decode_rich_feedback(up.encode_rich_feedback(fb)).faults == up.Fault.TABLE | up.Fault.ESTOP
    data = bytearray(up.encode_rich_feedback(fb))
    data[12:16] = struct.pack("<I", up.Fault.TRACKING)
    assert up.decode_rich_feedback(bytes(data)).faults == up.Fault.TRACKING
    data[12:16] = struct.pack("<I", 1 << 18)       # still undefined
    with pytest.raises(FieldValueError, match="undefined bits"):
        up.decode_rich_feedback(bytes(data))
