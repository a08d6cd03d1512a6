"""NatNet message decoder (NatNet 3.0 - 4.x), pure functions over bytes.

Layouts follow NaturalPoint's NatNetClient.py depacketizer as summarised in
``shared/reference/ecosystem.md`` §5: little-endian, a 4-byte header
(``uint16 message_id, uint16 packet_size``), and from NatNet 4.1 an ``int32``
byte count after every section count of FRAMEOFDATA and after every dataset
type of MODELDEF.

Every read is bounds-checked: a short packet raises
:class:`~.errors.TruncatedPacketError`, a count that the remaining bytes
cannot hold raises :class:`~.errors.InvalidCountError`, and a 4.1+ section
whose parsed length differs from its declared byte count raises
:class:`~.errors.NatNetPacketSizeError`. The caller (the client's receive thread)
counts these and carries on; nothing here has side effects.

Sections the tracking client does not use (skeletons, assets, force plates,
devices) are skipped: by their byte count from 4.1 on, by walking their
counts before that.

This module deliberately shares no code with :mod:`.natnet_encoder` so that
tests of one against the other check two readings of the protocol.
"""

from __future__ import annotations

import struct

from .errors import (InvalidCountError, NatNetDecodeError, NatNetPacketSizeError, TruncatedPacketError,
                     UnknownMessageError, UnsupportedVersionError)
from .natnet_types import (DatasetType, Frame, FrameSuffix, LabeledMarker, MarkerSet, MarkerSetDescription, Message,
                           MessageId, MessageString, ModelDefinitions, NatNetVersion, OtherDescription, Request,
                           Response, RigidBody, RigidBodyDescription, ServerInfo, SkeletonDescription,
                           UnrecognizedRequest)

MIN_VERSION = NatNetVersion(3, 0)
MAX_MAJOR = 4

_I16 = struct.Struct("<h")
_U16 = struct.Struct("<H")
_I32 = struct.Struct("<i")
_U64 = struct.Struct("<Q")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
_VEC3 = struct.Struct("<3f")
_QUAT = struct.Struct("<4f")
_HEADER = struct.Struct("<HH")

# Smallest encoding of one record of each section (NatNet >= 3.0), used to
# reject absurd counts before looping over them.
_MIN_MARKER_SET = 1 + 4  # empty name + marker count
_RIGID_BODY = 4 + 12 + 16 + 4 + 2
_MIN_SKELETON = 4 + 4
_MIN_ASSET = 4 + 4 + 4
_LABELED_MARKER = 4 + 12 + 4 + 2 + 4
_MIN_FORCE_PLATE = 4 + 4
_MIN_DATASET = 4
_MIN_RB_DESCRIPTION = 1 + 4 + 4 + 12 + 4  # empty name, id, parent, offset, marker count


def check_version(version: NatNetVersion) -> None:
    if version < MIN_VERSION or version.major > MAX_MAJOR:
        raise UnsupportedVersionError(
            f"NatNet {version} is not supported: this decoder reads NatNet 3.0 to 4.x "
            f"(rigid bodies without inline markers, hi-res timestamps)")


class _Reader:
    """Bounds-checked little-endian reader over one datagram."""

    __slots__ = ("buf", "pos", "end", "section")

    def __init__(self, buf: bytes | memoryview, pos: int, end: int):
        self.buf = buf
        self.pos = pos
        self.end = end
        self.section = "header"

    @property
    def remaining(self) -> int:
        return self.end - self.pos

    def _need(self, n: int, what: str) -> int:
        if self.pos + n > self.end:
            raise TruncatedPacketError(
                f"{what}: needs {n} bytes, {max(self.remaining, 0)} left", section=self.section, offset=self.pos)
        p = self.pos
        self.pos += n
        return p

    def unpack(self, st: struct.Struct, what: str) -> tuple:
        return st.unpack_from(self.buf, self._need(st.size, what))

    def i16(self, what: str) -> int:
        return self.unpack(_I16, what)[0]

    def i32(self, what: str) -> int:
        return self.unpack(_I32, what)[0]

    def u64(self, what: str) -> int:
        return self.unpack(_U64, what)[0]

    def f32(self, what: str) -> float:
        return self.unpack(_F32, what)[0]

    def f64(self, what: str) -> float:
        return self.unpack(_F64, what)[0]

    def vec3(self, what: str) -> tuple[float, float, float]:
        return self.unpack(_VEC3, what)

    def quat(self, what: str) -> tuple[float, float, float, float]:
        return self.unpack(_QUAT, what)

    def skip(self, n: int, what: str) -> None:
        self._need(n, what)

    def cstr(self, what: str) -> str:
        """A NUL-terminated UTF-8 string; the NUL must lie inside the packet."""
        try:
            nul = bytes(self.buf[self.pos:self.end]).index(b"\0")
        except ValueError:
            raise TruncatedPacketError(f"{what}: string without terminating NUL",
                                       section=self.section, offset=self.pos) from None
        raw = bytes(self.buf[self.pos:self.pos + nul])
        self.pos += nul + 1
        return raw.decode("utf-8", errors="replace")

    def count(self, what: str, min_record: int) -> int:
        """A non-negative int32 count whose records can fit in the remaining bytes."""
        at = self.pos
        n = self.i32(what)
        if n < 0 or n * min_record > self.remaining:
            raise InvalidCountError(
                f"{what} = {n}: impossible with {self.remaining} bytes left "
                f"(each record takes at least {min_record})", section=self.section, offset=at)
        return n

    def byte_count(self, what: str) -> int:
        at = self.pos
        n = self.i32(what)
        if n < 0 or n > self.remaining:
            raise NatNetPacketSizeError(f"{what} = {n} bytes but {self.remaining} remain",
                                  section=self.section, offset=at)
        return n


class _Section:
    """Count [+ 4.1 byte count] of one FRAMEOFDATA section; checks on exit
    that exactly the declared bytes were parsed."""

    def __init__(self, r: _Reader, version: NatNetVersion, name: str, min_record: int):
        self.r = r
        self.name = name
        r.section = name
        self.count = r.count(f"{name} count", min_record)
        self.size = r.byte_count(f"{name} byte count") if version.has_section_sizes else None
        self.start = r.pos

    def skip(self) -> None:
        """Skip the section's records by its 4.1+ byte count."""
        assert self.size is not None
        self.r.skip(self.size, f"{self.name} records")

    def done(self) -> None:
        if self.size is not None and self.r.pos - self.start != self.size:
            raise NatNetPacketSizeError(
                f"{self.name}: declared {self.size} bytes, records took {self.r.pos - self.start}",
                section=self.name, offset=self.start)


# --------------------------------------------------------------------------
# FRAMEOFDATA


def _rigid_body(r: _Reader) -> RigidBody:
    rb_id = r.i32("rigid body id")
    pos = r.vec3("rigid body position")
    rot = r.quat("rigid body orientation")
    err = r.f32("rigid body mean marker error")
    params = r.i16("rigid body params")
    return RigidBody(rb_id, pos, rot, err, params)


def _skip_skeleton(r: _Reader) -> None:
    r.i32("skeleton id")
    n = r.count("skeleton rigid body count", _RIGID_BODY)
    r.skip(n * _RIGID_BODY, "skeleton rigid bodies")


def _skip_asset(r: _Reader) -> None:
    r.i32("asset id")
    n_rb = r.count("asset rigid body count", _RIGID_BODY)
    r.skip(n_rb * _RIGID_BODY, "asset rigid bodies")  # same record as a rigid body
    n_m = r.count("asset marker count", _LABELED_MARKER)
    r.skip(n_m * _LABELED_MARKER, "asset markers")  # id, pos, size, params, residual


def _skip_channels(r: _Reader, what: str) -> None:
    r.i32(f"{what} id")
    n_ch = r.count(f"{what} channel count", 4)
    for _ in range(n_ch):
        n = r.count(f"{what} channel frame count", 4)
        r.skip(4 * n, f"{what} channel values")


def decode_frame(payload: bytes | memoryview, version: NatNetVersion, *, start: int = 0,
                 end: int | None = None) -> Frame:
    """Decode a FRAMEOFDATA payload (the bytes after the 4-byte header)."""
    check_version(version)
    r = _Reader(payload, start, len(payload) if end is None else end)
    r.section = "prefix"
    frame_number = r.i32("frame number")

    s = _Section(r, version, "marker sets", _MIN_MARKER_SET)
    marker_sets = []
    for _ in range(s.count):
        name = r.cstr("marker set name")
        n = r.count(f"marker set {name!r} marker count", 12)
        marker_sets.append(MarkerSet(name, tuple(r.vec3("marker") for _ in range(n))))
    s.done()

    s = _Section(r, version, "unlabeled markers", 12)
    unlabeled = tuple(r.vec3("unlabeled marker") for _ in range(s.count))
    s.done()

    s = _Section(r, version, "rigid bodies", _RIGID_BODY)
    rigid_bodies = tuple(_rigid_body(r) for _ in range(s.count))
    s.done()

    s = _Section(r, version, "skeletons", _MIN_SKELETON)
    skeleton_count = s.count
    if s.size is not None:
        s.skip()
    else:
        for _ in range(s.count):
            _skip_skeleton(r)
    s.done()

    asset_count = 0
    if version.at_least(4, 1):
        s = _Section(r, version, "assets", _MIN_ASSET)
        asset_count = s.count
        s.skip()  # assets exist only with section sizes
        s.done()

    s = _Section(r, version, "labeled markers", _LABELED_MARKER)
    labeled = []
    for _ in range(s.count):
        mid = r.i32("labeled marker id")
        pos = r.vec3("labeled marker position")
        size = r.f32("labeled marker size")
        params = r.i16("labeled marker params")
        residual = r.f32("labeled marker residual")
        labeled.append(LabeledMarker(mid & 0xFFFFFFFF, pos, size, params & 0xFFFF, residual))
    s.done()

    counts = []
    for name in ("force plates", "devices"):
        s = _Section(r, version, name, _MIN_FORCE_PLATE)
        counts.append(s.count)
        if s.size is not None:
            s.skip()
        else:
            for _ in range(s.count):
                _skip_channels(r, name[:-1])
        s.done()

    r.section = "suffix"
    timecode = r.i32("timecode")
    timecode_sub = r.i32("timecode sub")
    timestamp = r.f64("timestamp")
    mid_exposure = r.u64("camera mid-exposure stamp")
    received = r.u64("data received stamp")
    transmit = r.u64("transmit stamp")
    prec_s = prec_f = None
    if version.at_least(4, 1):
        prec_s = r.i32("precision timestamp seconds")
        prec_f = r.i32("precision timestamp fraction")
    params = r.i16("frame params")
    suffix = FrameSuffix(timecode, timecode_sub, timestamp, mid_exposure, received, transmit, prec_s, prec_f,
                         params & 0xFFFF)
    return Frame(version, frame_number, tuple(marker_sets), unlabeled, rigid_bodies, tuple(labeled), suffix,
                 skeleton_count=skeleton_count, asset_count=asset_count,
                 force_plate_count=counts[0], device_count=counts[1])


# --------------------------------------------------------------------------
# MODELDEF


def _rigid_body_description(r: _Reader, version: NatNetVersion) -> RigidBodyDescription:
    name = r.cstr("rigid body name")
    rb_id = r.i32("rigid body id")
    parent = r.i32("rigid body parent id")
    offset = r.vec3("rigid body offset")
    orientation = r.quat("rigid body orientation offset") if version.at_least(4, 2) else None
    n = r.count(f"rigid body {name!r} marker count", 12 + 4)
    offsets = tuple(r.vec3("marker offset") for _ in range(n))
    labels = tuple(r.i32("marker active label") for _ in range(n))
    names = tuple(r.cstr("marker name") for _ in range(n)) if version.major >= 4 else ("",) * n
    return RigidBodyDescription(name, rb_id, parent, offset, orientation, offsets, labels, names)


def _marker_set_description(r: _Reader) -> MarkerSetDescription:
    name = r.cstr("marker set name")
    n = r.count(f"marker set {name!r} marker count", 1)
    return MarkerSetDescription(name, tuple(r.cstr("marker name") for _ in range(n)))


def _skeleton_description(r: _Reader, version: NatNetVersion) -> SkeletonDescription:
    name = r.cstr("skeleton name")
    sk_id = r.i32("skeleton id")
    n = r.count(f"skeleton {name!r} rigid body count", _MIN_RB_DESCRIPTION)
    return SkeletonDescription(name, sk_id, tuple(_rigid_body_description(r, version) for _ in range(n)))


def _skip_named_channels(r: _Reader, what: str) -> None:
    n = r.count(f"{what} channel count", 1)
    for _ in range(n):
        r.cstr(f"{what} channel name")


def _force_plate_description(r: _Reader) -> OtherDescription:
    r.i32("force plate id")
    serial = r.cstr("force plate serial")
    r.skip(4 + 4 + 12 + 12 * 12 * 4 + 12 * 4 + 4 + 4,
           "force plate dimensions, origin, calibration matrix, corners, types")
    _skip_named_channels(r, "force plate")
    return OtherDescription(DatasetType.FORCE_PLATE, serial)


def _device_description(r: _Reader) -> OtherDescription:
    r.i32("device id")
    name = r.cstr("device name")
    r.cstr("device serial")
    r.skip(8, "device type, channel data type")
    _skip_named_channels(r, "device")
    return OtherDescription(DatasetType.DEVICE, name)


def _camera_description(r: _Reader) -> OtherDescription:
    name = r.cstr("camera name")
    r.skip(12 + 16, "camera position, orientation")
    return OtherDescription(DatasetType.CAMERA, name)


def _asset_description(r: _Reader, version: NatNetVersion) -> OtherDescription:
    name = r.cstr("asset name")
    r.skip(8, "asset type, id")
    n_rb = r.count(f"asset {name!r} rigid body count", _MIN_RB_DESCRIPTION)
    for _ in range(n_rb):
        _rigid_body_description(r, version)
    n_m = r.count(f"asset {name!r} marker count", 1 + 4 + 12 + 4 + 2)
    for _ in range(n_m):
        r.cstr("asset marker name")
        r.skip(4 + 12 + 4 + 2, "asset marker id, position, size, params")
    return OtherDescription(DatasetType.ASSET, name)


def decode_model_definitions(payload: bytes | memoryview, version: NatNetVersion, *, start: int = 0,
                             end: int | None = None) -> ModelDefinitions:
    """Decode a MODELDEF payload: the rigid-body descriptions (with their
    marker base positions) and marker sets; other datasets are skipped."""
    check_version(version)
    r = _Reader(payload, start, len(payload) if end is None else end)
    r.section = "model definitions"
    n = r.count("dataset count", _MIN_DATASET)
    marker_sets, rigid_bodies, skeletons, others = [], [], [], []
    for i in range(n):
        r.section = f"dataset {i}"
        dtype = r.i32("dataset type")
        size = r.byte_count("dataset byte count") if version.has_section_sizes else None
        begin = r.pos
        if dtype == DatasetType.MARKER_SET:
            marker_sets.append(_marker_set_description(r))
        elif dtype == DatasetType.RIGID_BODY:
            rigid_bodies.append(_rigid_body_description(r, version))
        elif dtype == DatasetType.SKELETON:
            skeletons.append(_skeleton_description(r, version))
        elif size is not None:
            # 4.1+: whatever the type, its byte count lets us step over it.
            r.skip(size, f"dataset type {dtype}")
            known = dtype in DatasetType._value2member_map_
            others.append(OtherDescription(DatasetType(dtype) if known else dtype, ""))
        elif dtype == DatasetType.FORCE_PLATE:
            others.append(_force_plate_description(r))
        elif dtype == DatasetType.DEVICE:
            others.append(_device_description(r))
        elif dtype == DatasetType.CAMERA:
            others.append(_camera_description(r))
        elif dtype == DatasetType.ASSET:
            others.append(_asset_description(r, version))
        else:
            raise NatNetDecodeError(f"dataset type {dtype} is unknown and NatNet {version} has no "
                                    f"byte count to skip it", section=r.section, offset=begin - 4)
        if size is not None and r.pos - begin != size:
            raise NatNetPacketSizeError(f"dataset type {dtype}: declared {size} bytes, description took {r.pos - begin}",
                                  section=r.section, offset=begin)
    return ModelDefinitions(version, tuple(marker_sets), tuple(rigid_bodies), tuple(skeletons), tuple(others))


# --------------------------------------------------------------------------
# Command-channel messages


def decode_server_info(payload: bytes | memoryview, *, start: int = 0, end: int | None = None) -> ServerInfo:
    """SERVERINFO: ``char name[256]``, ``uint8 app_version[4]``,
    ``uint8 natnet_version[4]``; servers >= 3.0 append ``uint64
    high_res_clock_freq``, ``uint16 data_port``, ``bool multicast``,
    ``uint8 multicast_addr[4]``, which are read when present."""
    r = _Reader(payload, start, len(payload) if end is None else end)
    r.section = "server info"
    at = r.pos
    r.skip(256, "application name")
    raw = bytes(payload[at:at + 256])
    name = raw.split(b"\0", 1)[0].decode("utf-8", errors="replace")
    app = tuple(r.unpack(struct.Struct("<4B"), "application version"))
    nn = r.unpack(struct.Struct("<4B"), "NatNet version")
    info = dict(application_name=name, application_version=app, natnet_version=NatNetVersion(*nn))
    if r.remaining >= 8 + 2 + 1 + 4:
        info["high_res_clock_frequency"] = r.u64("clock frequency")
        info["data_port"] = r.unpack(_U16, "data port")[0]
        info["multicast"] = bool(r.unpack(struct.Struct("<B"), "multicast flag")[0])
        info["multicast_address"] = ".".join(str(b) for b in r.unpack(struct.Struct("<4B"), "multicast address"))
    return ServerInfo(**info)


def _text(payload: bytes | memoryview, start: int, end: int) -> str:
    return bytes(payload[start:end]).split(b"\0", 1)[0].decode("utf-8", errors="replace")


def decode_header(data: bytes | memoryview) -> tuple[int, int]:
    """(message id, packet size) of a datagram; checks the size against the
    bytes received."""
    if len(data) < 4:
        raise TruncatedPacketError(f"datagram of {len(data)} bytes is shorter than the 4-byte header",
                                   section="header", offset=0)
    msg_id, size = _HEADER.unpack_from(data, 0)
    if size > len(data) - 4:
        raise NatNetPacketSizeError(f"header declares {size} payload bytes, datagram carries {len(data) - 4}",
                              section="header", offset=2)
    return msg_id, size


def decode_message(data: bytes | memoryview, version: NatNetVersion | None) -> Message:
    """Decode one datagram. ``version`` is the stream version (from
    SERVERINFO); FRAMEOFDATA and MODELDEF need it, the rest do not.

    Raises a :class:`~.errors.NatNetDecodeError` subclass for malformed data
    and :class:`~.errors.UnsupportedVersionError` when a version-dependent
    message arrives without a usable version.
    """
    msg_id, size = decode_header(data)
    end = 4 + size
    try:
        mid = MessageId(msg_id)
    except ValueError:
        raise UnknownMessageError(f"message id {msg_id} is not a NatNet message", section="header",
                                  offset=0) from None
    if mid in (MessageId.FRAMEOFDATA, MessageId.MODELDEF):
        if version is None:
            raise UnsupportedVersionError(f"{mid.name} received before the stream version is known "
                                          f"(no SERVERINFO yet and none configured)")
        if mid is MessageId.FRAMEOFDATA:
            return decode_frame(data, version, start=4, end=end)
        return decode_model_definitions(data, version, start=4, end=end)
    if mid is MessageId.SERVERINFO:
        return decode_server_info(data, start=4, end=end)
    if mid is MessageId.RESPONSE:
        if size == 4:
            return Response(code=_I32.unpack_from(data, 4)[0])
        return Response(text=_text(data, 4, end))
    if mid is MessageId.MESSAGESTRING:
        return MessageString(_text(data, 4, end))
    if mid is MessageId.UNRECOGNIZED_REQUEST:
        return UnrecognizedRequest()
    if mid is MessageId.CONNECT:
        requested = None
        if size >= 269:  # 4.x clients: "Ping" padded, requested version in bytes 265-268
            v = struct.unpack_from("<4B", data, 4 + 265)
            if v[0]:
                requested = NatNetVersion(*v)
        return Request(mid, _text(data, 4, end), requested)
    return Request(mid, _text(data, 4, end) if size else "")
