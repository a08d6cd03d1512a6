"""NatNet decoding against packets built independently of the decoder.

Three readings of the protocol meet here: packets spelled out field by field
with ``struct`` in this file (from the layout table of ecosystem.md §5), the
encoder module used by the emulator, and the decoder. The hand-built packets
must decode to the values written and must equal the encoder's bytes.
"""

from __future__ import annotations

import random
import struct

import pytest

from wam_bridge.tracking import natnet_encoder as E
from wam_bridge.tracking.errors import (InvalidCountError, NatNetDecodeError, NatNetPacketSizeError, TruncatedPacketError,
                                        UnknownMessageError, UnsupportedVersionError)
from wam_bridge.tracking.natnet_decoder import decode_message
from wam_bridge.tracking.natnet_types import (DatasetType, Frame, MessageId, ModelDefinitions, NatNetVersion,
                                              Request, Response, ServerInfo)

V31, V41, V42 = NatNetVersion(3, 1), NatNetVersion(4, 1), NatNetVersion(4, 2)


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def f32s(v):
    return tuple(f32(x) for x in v)


# --------------------------------------------------------------------------
# Hand-built packets


def hand_frame(sized: bool) -> bytes:
    """One frame, every field written out: frame 1234; marker set 'cup' with
    2 markers; 1 legacy unlabelled marker; rigid body 7; one skeleton with one
    bone; (4.1) one asset; 2 labelled markers; one force plate (2 channels);
    one device (1 channel); suffix."""

    def section(count: int, body: bytes) -> bytes:
        return struct.pack("<i", count) + (struct.pack("<i", len(body)) if sized else b"") + body

    out = struct.pack("<i", 1234)
    out += section(1, b"cup\0" + struct.pack("<i", 2) + struct.pack("<3f", 0.1, 0.2, 0.3)
                   + struct.pack("<3f", 0.4, 0.5, 0.6))
    out += section(1, struct.pack("<3f", -1.0, -2.0, -3.0))
    rb = struct.pack("<i", 7) + struct.pack("<3f", 1.0, 2.0, 3.0) + struct.pack("<4f", 0.0, 0.0, 0.6, 0.8) \
        + struct.pack("<f", 0.00025) + struct.pack("<h", 1)
    out += section(1, rb)
    bone = struct.pack("<i", 21) + struct.pack("<3f", 9, 9, 9) + struct.pack("<4f", 0, 0, 0, 1) + struct.pack("<fh", 0, 1)
    out += section(1, struct.pack("<ii", 5, 1) + bone)
    if sized:
        asset_marker = struct.pack("<i3ffhf", (3 << 16) | 1, 5, 5, 5, 0.01, 0, 0.0)
        out += section(1, struct.pack("<ii", 3, 1) + bone + struct.pack("<i", 1) + asset_marker)
    lm1 = struct.pack("<i", (7 << 16) | 2) + struct.pack("<3f", 1.1, 2.1, 3.1) + struct.pack("<f", 0.014) \
        + struct.pack("<h", 0x04 | 0x08) + struct.pack("<f", 0.0003)
    lm2 = struct.pack("<i", 5) + struct.pack("<3f", 0.7, 0.8, 0.9) + struct.pack("<f", 0.012) \
        + struct.pack("<h", 0x10) + struct.pack("<f", 0.0)
    out += section(2, lm1 + lm2)
    out += section(1, struct.pack("<ii", 1, 2) + struct.pack("<i3f", 3, 1, 2, 3) + struct.pack("<i", 0))
    out += section(1, struct.pack("<ii", 2, 1) + struct.pack("<i2f", 2, 4.0, 5.0))
    out += struct.pack("<ii", 11, 12) + struct.pack("<d", 12.5) + struct.pack("<QQQ", 100, 200, 300)
    if sized:
        out += struct.pack("<ii", 1700000000, 123456)
    out += struct.pack("<h", 0x02)
    return struct.pack("<HH", 7, len(out)) + out


def spec_of_hand_frame(sized: bool) -> E.FrameSpec:
    """The same frame for the encoder."""
    bone = E.EncRigidBody(21, (9, 9, 9), (0, 0, 0, 1), 0.0, True)
    return E.FrameSpec(
        frame_number=1234, marker_sets=[E.EncMarkerSet("cup", [(0.1, 0.2, 0.3), (0.4, 0.5, 0.6)])],
        unlabeled_markers=[(-1.0, -2.0, -3.0)],
        rigid_bodies=[E.EncRigidBody(7, (1.0, 2.0, 3.0), (0.0, 0.0, 0.6, 0.8), 0.00025, True)],
        skeletons=[E.EncSkeleton(5, [bone])],
        assets=[E.EncAsset(3, [bone], [E.EncMarker(3, 1, (5, 5, 5), 0.01, 0, 0.0)])] if sized else [],
        labeled_markers=[E.EncMarker(7, 2, (1.1, 2.1, 3.1), 0.014, 0x0C, 0.0003),
                         E.EncMarker(0, 5, (0.7, 0.8, 0.9), 0.012, 0x10, 0.0)],
        force_plates=[E.EncChannelData(1, [[1, 2, 3], []])], devices=[E.EncChannelData(2, [[4.0, 5.0]])],
        timecode=11, timecode_sub=12, timestamp=12.5, stamp_camera_mid_exposure=100, stamp_data_received=200,
        stamp_transmit=300, precision_timestamp_secs=1700000000, precision_timestamp_frac=123456, params=0x02)


@pytest.mark.parametrize("version", [V31, V41])
def test_hand_built_frame_decodes_to_the_written_values(version):
    sized = version.has_section_sizes
    f = decode_message(hand_frame(sized), version)
    assert isinstance(f, Frame) and f.frame_number == 1234
    assert f.marker_sets[0].name == "cup"
    assert f.marker_sets[0].markers == (f32s((0.1, 0.2, 0.3)), f32s((0.4, 0.5, 0.6)))
    assert f.unlabeled_markers == ((-1.0, -2.0, -3.0),)
    rb = f.rigid_bodies[0]
    assert (rb.id, rb.position, rb.orientation, rb.tracking_valid) == (7, (1.0, 2.0, 3.0), f32s((0, 0, 0.6, 0.8)), True)
    assert rb.mean_error == pytest.approx(0.00025)
    # the sections after the skipped skeletons/assets still line up
    assert (f.skeleton_count, f.asset_count) == (1, 1 if sized else 0)
    lm = f.labeled_markers
    assert [(m.model_id, m.marker_id) for m in lm] == [(7, 2), (0, 5)]
    assert lm[0].position == f32s((1.1, 2.1, 3.1)) and lm[0].size == pytest.approx(0.014)
    assert lm[0].params == 0x0C and lm[0].residual == pytest.approx(0.0003) and not lm[0].occluded
    assert lm[1].unlabeled
    assert (f.force_plate_count, f.device_count) == (1, 1)
    s = f.suffix
    assert (s.timecode, s.timecode_sub, s.timestamp) == (11, 12, 12.5)
    assert (s.stamp_camera_mid_exposure, s.stamp_data_received, s.stamp_transmit) == (100, 200, 300)
    assert (s.precision_timestamp_secs, s.precision_timestamp_frac) == ((1700000000, 123456) if sized else (None, None))
    assert s.tracked_models_changed and not s.is_recording


@pytest.mark.parametrize("version", ["3.1", "4.1"])
def test_encoder_writes_the_hand_built_bytes(version):
    v = NatNetVersion.parse(version)
    assert E.encode_frame(spec_of_hand_frame(v.has_section_sizes), version) == hand_frame(v.has_section_sizes)


def test_4_1_section_byte_count_that_disagrees_is_rejected_naming_the_section():
    pkt = bytearray(hand_frame(True))
    # the rigid-body section: after prefix(4) + marker sets + legacy markers
    ms = 4 + 4 + (4 + 4 + 12 * 2)
    legacy = 4 + 4 + 12
    rb_size_at = 4 + 4 + ms + legacy + 4
    assert struct.unpack_from("<i", pkt, rb_size_at)[0] == 38
    struct.pack_into("<i", pkt, rb_size_at, 36)
    with pytest.raises(NatNetPacketSizeError, match="rigid bodies"):
        decode_message(bytes(pkt), V41)


def test_4_1_skipped_sections_are_stepped_over_by_their_byte_count():
    """A skeleton section whose records this client never parses: any content
    of the declared length is stepped over (here, bytes that would not parse)."""
    spec = spec_of_hand_frame(True)
    spec.skeletons = []
    base = bytearray(E.encode_frame(spec, "4.1"))
    # header, frame number, marker sets (8 + 32), legacy markers (8 + 12), rigid bodies (8 + 38)
    at = 4 + 4 + 40 + 20 + 46
    assert struct.unpack_from("<ii", base, at) == (0, 0)  # skeleton count 0, byte count 0
    junk = b"\xff" * 13
    pkt = base[:at] + struct.pack("<ii", 3, len(junk)) + junk + base[at + 8:]
    struct.pack_into("<H", pkt, 2, len(pkt) - 4)
    f = decode_message(bytes(pkt), V41)
    assert f.skeleton_count == 3 and f.rigid_bodies[0].id == 7 and len(f.labeled_markers) == 2


# --------------------------------------------------------------------------
# Encoder <-> decoder round trips


@pytest.mark.parametrize("version", ["3.0", "3.1", "4.0", "4.1", "4.2"])
def test_frame_round_trip_every_version(version):
    v = NatNetVersion.parse(version)
    spec = spec_of_hand_frame(v.has_section_sizes)
    spec.skeletons = [E.EncSkeleton(5, [E.EncRigidBody(i, (i, 0, 0), (0, 0, 0, 1)) for i in range(3)]),
                      E.EncSkeleton(6, [])]
    spec.rigid_bodies = [E.EncRigidBody(i, (0.1 * i, 0.2, 0.3), (0.0, 0.6, 0.0, 0.8), 0.001 * i, i % 2 == 0)
                         for i in range(1, 6)]
    f = decode_message(E.encode_frame(spec, version), v)
    assert [rb.id for rb in f.rigid_bodies] == [1, 2, 3, 4, 5]
    assert [rb.tracking_valid for rb in f.rigid_bodies] == [False, True, False, True, False]
    assert f.rigid_bodies[2].position == f32s((0.3, 0.2, 0.3))
    assert f.skeleton_count == 2 and len(f.labeled_markers) == 2 and f.suffix.timestamp == 12.5
    assert (f.suffix.precision_timestamp_secs is not None) == v.has_section_sizes


def model_datasets():
    return [
        E.EncMarkerSetDesc("cup", ["cup_1", "cup_2", "cup_3"]),
        E.EncRigidBodyDesc("cup", 7, [(0.03, 0.0, 0.0), (-0.015, 0.026, 0.0), (0.0, 0.0, 0.05)], parent_id=-1,
                           offset=(0.0, 0.01, 0.0), orientation_offset=(0.0, 0.0, 0.6, 0.8),
                           marker_labels=[11, 12, 13], marker_names=["a", "b", "c"]),
        E.EncSkeletonDesc("body", 5, [E.EncRigidBodyDesc("hip", 1, [(0, 0, 0)]),
                                      E.EncRigidBodyDesc("knee", 2, [])]),
        E.EncForcePlateDesc(1, "FP-0042"),
        E.EncDeviceDesc(2, "nidaq", "SN9", ["ai0", "ai1"]),
        E.EncCameraDesc("Prime 13 #1", (1, 2, 3), (0, 0, 0, 1)),
        E.EncAssetDesc("prop", 9, 0, [E.EncRigidBodyDesc("prop_rb", 30, [(0, 0, 0)])],
                       [E.EncAssetMarkerDesc("m1", 1, (0, 0, 0))]),
        E.EncRigidBodyDesc("plate", 8, [(0.1, 0, 0), (0, 0.1, 0), (0, 0, 0.1), (0.1, 0.1, 0)]),
    ]


@pytest.mark.parametrize("version", ["3.0", "3.1", "4.0", "4.1", "4.2"])
def test_model_definitions_every_version(version):
    v = NatNetVersion.parse(version)
    md = decode_message(E.encode_model_definitions(model_datasets(), version), v)
    assert isinstance(md, ModelDefinitions)
    assert [rb.name for rb in md.rigid_bodies] == ["cup", "plate"]  # after skeleton/plate/device/camera/asset
    cup = md.rigid_body("cup")
    assert cup is md.rigid_body(7) and cup.id == 7 and cup.parent_id == -1
    assert cup.offset == f32s((0.0, 0.01, 0.0))
    assert cup.marker_offsets == (f32s((0.03, 0, 0)), f32s((-0.015, 0.026, 0)), f32s((0, 0, 0.05)))
    assert cup.marker_labels == (11, 12, 13)
    assert cup.marker_names == (("a", "b", "c") if v.major >= 4 else ("", "", ""))
    assert cup.orientation_offset == (f32s((0, 0, 0.6, 0.8)) if v.at_least(4, 2) else None)
    assert len(md.rigid_body("plate").marker_offsets) == 4
    assert md.marker_sets[0].marker_names == ("cup_1", "cup_2", "cup_3")
    assert md.skeletons[0].name == "body" and [b.name for b in md.skeletons[0].rigid_bodies] == ["hip", "knee"]
    assert [o.type for o in md.others] == [DatasetType.FORCE_PLATE, DatasetType.DEVICE, DatasetType.CAMERA,
                                           DatasetType.ASSET]


def test_hand_built_4_2_rigid_body_description():
    body = (b"cup\0" + struct.pack("<ii", 7, -1) + struct.pack("<3f", 0, 0, 0)
            + struct.pack("<4f", 0.0, 0.0, 0.6, 0.8)  # 4.2: orientation offset
            + struct.pack("<i", 2) + struct.pack("<6f", 0.1, 0, 0, 0, 0.1, 0) + struct.pack("<2i", 1, 2)
            + b"m1\0m2\0")
    payload = struct.pack("<i", 1) + struct.pack("<ii", 1, len(body)) + body
    pkt = struct.pack("<HH", 5, len(payload)) + payload
    rb = decode_message(pkt, V42).rigid_bodies[0]
    assert rb.orientation_offset == f32s((0, 0, 0.6, 0.8)) and rb.marker_names == ("m1", "m2")
    assert pkt == E.encode_model_definitions([E.EncRigidBodyDesc(
        "cup", 7, [(0.1, 0, 0), (0, 0.1, 0)], orientation_offset=(0, 0, 0.6, 0.8), marker_labels=[1, 2],
        marker_names=["m1", "m2"])], "4.2")
    # decoded as 4.1 the same bytes disagree with their dataset byte count
    with pytest.raises(NatNetDecodeError):
        decode_message(pkt, V41)


def test_modeldef_4_1_skips_an_unknown_dataset_type_by_its_byte_count():
    body = b"\x01\x02\x03"
    payload = struct.pack("<i", 2) + struct.pack("<ii", 42, len(body)) + body
    rb = E.EncRigidBodyDesc("cup", 7, [(0, 0, 0)]).pack((4, 1))
    payload += struct.pack("<ii", 1, len(rb)) + rb
    md = decode_message(struct.pack("<HH", 5, len(payload)) + payload, V41)
    assert md.rigid_bodies[0].name == "cup" and md.others[0].type == 42
    # 3.x has no byte count to step over an unknown type: a clear error
    payload3 = struct.pack("<i", 1) + struct.pack("<i", 42) + body
    with pytest.raises(NatNetDecodeError, match="dataset type 42"):
        decode_message(struct.pack("<HH", 5, len(payload3)) + payload3, V31)


# --------------------------------------------------------------------------
# Command channel


def test_server_info_connect_and_responses():
    info = decode_message(E.encode_server_info(E.ServerInfoSpec(
        application_name="Motive", application_version=(3, 1, 2, 0), natnet_version=(4, 1, 0, 0),
        data_port=1511, multicast=True, multicast_address="239.255.42.99")), None)
    assert isinstance(info, ServerInfo)
    assert (info.application_name, info.application_version, info.natnet_version) == (
        "Motive", (3, 1, 2, 0), NatNetVersion(4, 1))
    assert (info.data_port, info.multicast, info.multicast_address) == (1511, True, "239.255.42.99")
    short = decode_message(E.encode_server_info(E.ServerInfoSpec(natnet_version=(3, 1, 0, 0), extended=False)), None)
    assert short.natnet_version == V31 and short.data_port is None

    connect = decode_message(E.encode_connect((4, 1, 0, 0)), None)
    assert isinstance(connect, Request) and connect.message_id is MessageId.CONNECT
    assert connect.text == "Ping" and connect.requested_version == V41
    assert decode_message(E.encode_response_code(0), None) == Response(code=0)
    assert decode_message(E.encode_response_text("Bitstream,4.1"), None) == Response(text="Bitstream,4.1")
    req = decode_message(E.encode_request("Bitstream,3.1"), None)
    assert req.message_id is MessageId.REQUEST and req.text == "Bitstream,3.1"


# --------------------------------------------------------------------------
# Malformed packets


@pytest.mark.parametrize("version", [V31, V41])
def test_every_truncation_raises_a_decode_error(version):
    pkt = hand_frame(version.has_section_sizes)
    for n in range(len(pkt)):
        cut = bytearray(pkt[:n])
        if n >= 4:  # keep the header honest so the body itself runs short
            struct.pack_into("<H", cut, 2, n - 4)
        with pytest.raises(NatNetDecodeError):
            decode_message(bytes(cut), version)


def test_header_declaring_more_than_the_datagram_holds():
    pkt = bytearray(hand_frame(False))
    struct.pack_into("<H", pkt, 2, len(pkt))  # 4 more than present
    with pytest.raises(NatNetPacketSizeError, match="header declares"):
        decode_message(bytes(pkt), V31)


@pytest.mark.parametrize("count", [-1, 1 << 30])
def test_absurd_counts(count):
    pkt = bytearray(E.encode_frame(E.FrameSpec(frame_number=1, rigid_bodies=[E.EncRigidBody(1, (0, 0, 0), (0, 0, 0, 1))]),
                                   "3.1"))
    struct.pack_into("<i", pkt, 4 + 4 + 4 + 4, count)  # rigid body count
    with pytest.raises(InvalidCountError, match="rigid bodies count"):
        decode_message(bytes(pkt), V31)


def test_unterminated_string_unknown_id_and_unsupported_version():
    payload = struct.pack("<ii", 1, 1) + b"cup" * 4  # frame 1, one marker set, name without NUL
    with pytest.raises(TruncatedPacketError, match="NUL"):
        decode_message(struct.pack("<HH", 7, len(payload)) + payload, V31)
    with pytest.raises(UnknownMessageError):
        decode_message(struct.pack("<HH", 77, 0), V31)
    with pytest.raises(UnsupportedVersionError):
        decode_message(E.encode_frame(E.FrameSpec(1), "3.1"), NatNetVersion(2, 10))
    with pytest.raises(UnsupportedVersionError, match="before the stream version"):
        decode_message(E.encode_frame(E.FrameSpec(1), "3.1"), None)


def test_random_garbage_only_ever_raises_decode_errors():
    rnd = random.Random(7)
    good = hand_frame(True)
    for _ in range(2000):
        if rnd.random() < 0.5:
            data = bytes(rnd.getrandbits(8) for _ in range(rnd.randrange(0, 120)))
            data = struct.pack("<HH", rnd.choice([5, 7]), len(data)) + data
        else:  # flip a few bytes of a valid frame
            b = bytearray(good)
            for _ in range(rnd.randrange(1, 4)):
                b[rnd.randrange(4, len(b))] = rnd.getrandbits(8)
            data = bytes(b)
        try:
            decode_message(data, V41)
        except NatNetDecodeError:
            pass
