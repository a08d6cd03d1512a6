"""NatNet message encoder, written from the protocol description alone.

Builds NatNet 3.0, 3.1, 4.0, 4.1 and 4.2 datagrams with :mod:`struct` from the
layout table of ``shared/reference/ecosystem.md`` §5 (NaturalPoint's
NatNetClient.py / NatNetTypes.h). It is used by the server emulator and by the
tests, and on purpose imports nothing from :mod:`.natnet_decoder` or
:mod:`.natnet_types` (not even the message ids): a layout slip in one is then
caught by the other instead of being shared.

Every section is built as bytes first and then prefixed by its record count
and, for NatNet >= 4.1, its byte count; that is a different shape of code
from the decoder's cursor, which is the point.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Sequence

# Message ids (NatNetTypes.h)
NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

# MODELDEF dataset types
DS_MARKERSET, DS_RIGIDBODY, DS_SKELETON, DS_FORCEPLATE, DS_DEVICE, DS_CAMERA, DS_ASSET = range(7)

SUPPORTED_VERSIONS = ((3, 0), (3, 1), (4, 0), (4, 1), (4, 2))

Vec3 = Sequence[float]


def _version(v: tuple[int, int] | str) -> tuple[int, int]:
    if isinstance(v, str):
        major, minor = (int(x) for x in v.split(".")[:2])
        v = (major, minor)
    v = (int(v[0]), int(v[1]))
    if v not in SUPPORTED_VERSIONS:
        raise ValueError(f"encoder supports NatNet {', '.join('%d.%d' % s for s in SUPPORTED_VERSIONS)}; got {v}")
    return v


def _sized(v: tuple[int, int]) -> bool:
    return v >= (4, 1)


def _cstr(s: str) -> bytes:
    b = s.encode("utf-8")
    if b"\0" in b:
        raise ValueError(f"NatNet strings cannot contain NUL: {s!r}")
    return b + b"\0"


def _section(v: tuple[int, int], records: list[bytes]) -> bytes:
    body = b"".join(records)
    head = struct.pack("<i", len(records))
    if _sized(v):
        head += struct.pack("<i", len(body))
    return head + body


def _datagram(message_id: int, payload: bytes) -> bytes:
    if len(payload) > 0xFFFF:
        raise ValueError(f"NatNet payload of {len(payload)} bytes exceeds the 16-bit packet size")
    return struct.pack("<HH", message_id, len(payload)) + payload


# --------------------------------------------------------------------------
# Frame content


@dataclass
class EncRigidBody:
    id: int
    position: Vec3
    orientation: Sequence[float]  # x, y, z, w
    mean_error: float = 0.0
    tracking_valid: bool = True
    extra_params: int = 0

    def pack(self) -> bytes:
        params = (0x01 if self.tracking_valid else 0) | self.extra_params
        return struct.pack("<i3f4ffh", self.id, *self.position, *self.orientation, self.mean_error, params)


@dataclass
class EncMarker:
    """A labelled marker (also the marker record of an asset)."""

    model_id: int
    marker_index: int
    position: Vec3
    size: float = 0.014
    params: int = 0
    residual: float = 0.0

    def pack(self) -> bytes:
        raw_id = ((self.model_id & 0xFFFF) << 16) | (self.marker_index & 0xFFFF)
        return struct.pack("<I3ffhf", raw_id, *self.position, self.size, self.params, self.residual)


@dataclass
class EncMarkerSet:
    name: str
    markers: Sequence[Vec3]

    def pack(self) -> bytes:
        return _cstr(self.name) + struct.pack("<i", len(self.markers)) + b"".join(
            struct.pack("<3f", *m) for m in self.markers)


@dataclass
class EncSkeleton:
    id: int
    rigid_bodies: Sequence[EncRigidBody]

    def pack(self) -> bytes:
        return struct.pack("<ii", self.id, len(self.rigid_bodies)) + b"".join(rb.pack() for rb in self.rigid_bodies)


@dataclass
class EncAsset:
    id: int
    rigid_bodies: Sequence[EncRigidBody]
    markers: Sequence[EncMarker]

    def pack(self) -> bytes:
        return (struct.pack("<ii", self.id, len(self.rigid_bodies)) + b"".join(rb.pack() for rb in self.rigid_bodies)
                + struct.pack("<i", len(self.markers)) + b"".join(m.pack() for m in self.markers))


@dataclass
class EncChannelData:
    """A force plate or device: per channel a list of float samples."""

    id: int
    channels: Sequence[Sequence[float]]

    def pack(self) -> bytes:
        out = struct.pack("<ii", self.id, len(self.channels))
        for ch in self.channels:
            out += struct.pack(f"<i{len(ch)}f", len(ch), *ch)
        return out


@dataclass
class FrameSpec:
    frame_number: int
    marker_sets: Sequence[EncMarkerSet] = ()
    unlabeled_markers: Sequence[Vec3] = ()
    rigid_bodies: Sequence[EncRigidBody] = ()
    skeletons: Sequence[EncSkeleton] = ()
    assets: Sequence[EncAsset] = ()  # streamed from 4.1 only
    labeled_markers: Sequence[EncMarker] = ()
    force_plates: Sequence[EncChannelData] = ()
    devices: Sequence[EncChannelData] = ()
    timecode: int = 0
    timecode_sub: int = 0
    timestamp: float = 0.0
    stamp_camera_mid_exposure: int = 0
    stamp_data_received: int = 0
    stamp_transmit: int = 0
    precision_timestamp_secs: int = 0
    precision_timestamp_frac: int = 0
    params: int = 0


def encode_frame(spec: FrameSpec, version: tuple[int, int] | str) -> bytes:
    """A complete FRAMEOFDATA datagram (header included)."""
    v = _version(version)
    parts = [struct.pack("<i", spec.frame_number)]
    parts.append(_section(v, [ms.pack() for ms in spec.marker_sets]))
    parts.append(_section(v, [struct.pack("<3f", *m) for m in spec.unlabeled_markers]))
    parts.append(_section(v, [rb.pack() for rb in spec.rigid_bodies]))
    parts.append(_section(v, [sk.pack() for sk in spec.skeletons]))
    if v >= (4, 1):
        parts.append(_section(v, [a.pack() for a in spec.assets]))
    elif spec.assets:
        raise ValueError(f"NatNet {v[0]}.{v[1]} frames carry no assets (4.1+)")
    parts.append(_section(v, [m.pack() for m in spec.labeled_markers]))
    parts.append(_section(v, [fp.pack() for fp in spec.force_plates]))
    parts.append(_section(v, [d.pack() for d in spec.devices]))
    suffix = struct.pack("<iidQQQ", spec.timecode, spec.timecode_sub, spec.timestamp,
                         spec.stamp_camera_mid_exposure, spec.stamp_data_received, spec.stamp_transmit)
    if v >= (4, 1):
        suffix += struct.pack("<ii", spec.precision_timestamp_secs, spec.precision_timestamp_frac)
    suffix += struct.pack("<h", spec.params)
    parts.append(suffix)
    return _datagram(NAT_FRAMEOFDATA, b"".join(parts))


# --------------------------------------------------------------------------
# Model definitions


@dataclass
class EncRigidBodyDesc:
    name: str
    id: int
    marker_offsets: Sequence[Vec3]
    parent_id: int = -1
    offset: Vec3 = (0.0, 0.0, 0.0)
    orientation_offset: Sequence[float] = (0.0, 0.0, 0.0, 1.0)  # streamed from 4.2
    marker_labels: Sequence[int] | None = None
    marker_names: Sequence[str] | None = None

    def pack(self, v: tuple[int, int]) -> bytes:
        n = len(self.marker_offsets)
        labels = list(self.marker_labels) if self.marker_labels is not None else list(range(1, n + 1))
        names = list(self.marker_names) if self.marker_names is not None else [
            f"{self.name}_{i + 1}" for i in range(n)]
        out = _cstr(self.name) + struct.pack("<ii3f", self.id, self.parent_id, *self.offset)
        if v >= (4, 2):
            out += struct.pack("<4f", *self.orientation_offset)
        out += struct.pack("<i", n)
        out += b"".join(struct.pack("<3f", *m) for m in self.marker_offsets)
        out += struct.pack(f"<{n}i", *labels)
        if v >= (4, 0):
            out += b"".join(_cstr(s) for s in names)
        return out


@dataclass
class EncMarkerSetDesc:
    name: str
    marker_names: Sequence[str]

    def pack(self, v: tuple[int, int]) -> bytes:
        return _cstr(self.name) + struct.pack("<i", len(self.marker_names)) + b"".join(
            _cstr(s) for s in self.marker_names)


@dataclass
class EncSkeletonDesc:
    name: str
    id: int
    rigid_bodies: Sequence[EncRigidBodyDesc]

    def pack(self, v: tuple[int, int]) -> bytes:
        return _cstr(self.name) + struct.pack("<ii", self.id, len(self.rigid_bodies)) + b"".join(
            rb.pack(v) for rb in self.rigid_bodies)


@dataclass
class EncForcePlateDesc:
    id: int
    serial: str
    channel_names: Sequence[str] = ("Fx", "Fy", "Fz")

    def pack(self, v: tuple[int, int]) -> bytes:
        out = struct.pack("<i", self.id) + _cstr(self.serial)
        out += struct.pack("<ff3f", 0.6, 0.4, 0.0, 0.0, 0.0)  # width, length, origin
        out += struct.pack("<144f", *([0.0] * 144))  # 12x12 calibration matrix
        out += struct.pack("<12f", *([0.0] * 12))  # 4 corners
        out += struct.pack("<ii", 1, 0)  # plate type, channel data type
        out += struct.pack("<i", len(self.channel_names)) + b"".join(_cstr(c) for c in self.channel_names)
        return out


@dataclass
class EncDeviceDesc:
    id: int
    name: str
    serial: str = "SN0"
    channel_names: Sequence[str] = ("ch0",)

    def pack(self, v: tuple[int, int]) -> bytes:
        out = struct.pack("<i", self.id) + _cstr(self.name) + _cstr(self.serial) + struct.pack("<ii", 0, 0)
        out += struct.pack("<i", len(self.channel_names)) + b"".join(_cstr(c) for c in self.channel_names)
        return out


@dataclass
class EncCameraDesc:
    name: str
    position: Vec3 = (0.0, 0.0, 0.0)
    orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0)

    def pack(self, v: tuple[int, int]) -> bytes:
        return _cstr(self.name) + struct.pack("<3f4f", *self.position, *self.orientation)


@dataclass
class EncAssetMarkerDesc:
    name: str
    id: int
    position: Vec3
    size: float = 0.014
    params: int = 0


@dataclass
class EncAssetDesc:
    name: str
    id: int
    asset_type: int = 0
    rigid_bodies: Sequence[EncRigidBodyDesc] = ()
    markers: Sequence[EncAssetMarkerDesc] = ()

    def pack(self, v: tuple[int, int]) -> bytes:
        out = _cstr(self.name) + struct.pack("<iii", self.asset_type, self.id, len(self.rigid_bodies))
        out += b"".join(rb.pack(v) for rb in self.rigid_bodies)
        out += struct.pack("<i", len(self.markers))
        for m in self.markers:
            out += _cstr(m.name) + struct.pack("<i3ffh", m.id, *m.position, m.size, m.params)
        return out


_DATASET_TYPE = {
    EncMarkerSetDesc: DS_MARKERSET, EncRigidBodyDesc: DS_RIGIDBODY, EncSkeletonDesc: DS_SKELETON,
    EncForcePlateDesc: DS_FORCEPLATE, EncDeviceDesc: DS_DEVICE, EncCameraDesc: DS_CAMERA, EncAssetDesc: DS_ASSET,
}


def encode_model_definitions(datasets: Sequence[object], version: tuple[int, int] | str) -> bytes:
    """A complete MODELDEF datagram of the given descriptions, in order."""
    v = _version(version)
    out = [struct.pack("<i", len(datasets))]
    for ds in datasets:
        body = ds.pack(v)  # type: ignore[attr-defined]
        out.append(struct.pack("<i", _DATASET_TYPE[type(ds)]))
        if _sized(v):
            out.append(struct.pack("<i", len(body)))
        out.append(body)
    return _datagram(NAT_MODELDEF, b"".join(out))


# --------------------------------------------------------------------------
# Command channel


@dataclass
class ServerInfoSpec:
    application_name: str = "Motive"
    application_version: tuple[int, int, int, int] = (3, 1, 0, 0)
    natnet_version: tuple[int, int, int, int] = (4, 1, 0, 0)
    high_res_clock_frequency: int = 1_000_000_000
    data_port: int = 1511
    multicast: bool = True
    multicast_address: str = "239.255.42.99"
    extended: bool = True  # append clock/port/multicast fields (NatNet >= 3.0 servers)


def encode_server_info(spec: ServerInfoSpec) -> bytes:
    name = spec.application_name.encode("utf-8")[:255]
    payload = name + b"\0" * (256 - len(name))
    payload += struct.pack("<4B4B", *spec.application_version, *spec.natnet_version)
    if spec.extended:
        addr = [int(x) for x in spec.multicast_address.split(".")]
        payload += struct.pack("<QHB4B", spec.high_res_clock_frequency, spec.data_port, int(spec.multicast), *addr)
    return _datagram(NAT_SERVERINFO, payload)


def encode_connect(requested_version: tuple[int, int, int, int] | None = (4, 1, 0, 0)) -> bytes:
    """CONNECT as NaturalPoint's 4.x client sends it: "Ping" padded to 270
    bytes, the requested version in bytes 265-268, then a NUL."""
    body = bytearray(270)
    body[0:4] = b"Ping"
    if requested_version is not None:
        body[265:269] = bytes(requested_version)
    return _datagram(NAT_CONNECT, bytes(body) + b"\0")


def encode_request(command: str) -> bytes:
    return _datagram(NAT_REQUEST, _cstr(command))


def encode_simple(message_id: int) -> bytes:
    """A message without payload: REQUEST_MODELDEF, KEEPALIVE, DISCONNECT, REQUEST_FRAMEOFDATA,
    UNRECOGNIZED_REQUEST."""
    return _datagram(message_id, b"")


def encode_response_code(code: int) -> bytes:
    return _datagram(NAT_RESPONSE, struct.pack("<i", code))


def encode_response_text(text: str) -> bytes:
    return _datagram(NAT_RESPONSE, _cstr(text))


def encode_message_string(text: str) -> bytes:
    return _datagram(NAT_MESSAGESTRING, _cstr(text))
