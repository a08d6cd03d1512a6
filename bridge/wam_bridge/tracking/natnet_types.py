"""Decoded NatNet messages: value types returned by :mod:`.natnet_decoder`.

Units are the stream's: metres, quaternions in NatNet order **x, y, z, w**
(ecosystem.md §5), coordinates in the frame the server streams (Motive:
right-handed Y-up by default; the thesis's Tracking Tools: left-handed).
Conversion to the robot base happens in :mod:`.frames`, never here.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from functools import total_ordering

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # x, y, z, w


class MessageId(enum.IntEnum):
    """NatNet message ids (NatNetTypes.h; ecosystem.md §5)."""

    CONNECT = 0
    SERVERINFO = 1
    REQUEST = 2
    RESPONSE = 3
    REQUEST_MODELDEF = 4
    MODELDEF = 5
    REQUEST_FRAMEOFDATA = 6
    FRAMEOFDATA = 7
    MESSAGESTRING = 8
    DISCONNECT = 9
    KEEPALIVE = 10
    UNRECOGNIZED_REQUEST = 100


class DatasetType(enum.IntEnum):
    """Types of the data descriptions inside a MODELDEF message."""

    MARKER_SET = 0
    RIGID_BODY = 1
    SKELETON = 2
    FORCE_PLATE = 3
    DEVICE = 4
    CAMERA = 5
    ASSET = 6


@total_ordering
@dataclass(frozen=True)
class NatNetVersion:
    """A NatNet bitstream version (major.minor[.build.revision])."""

    major: int
    minor: int
    build: int = 0
    revision: int = 0

    @classmethod
    def parse(cls, text: str | tuple[int, ...] | "NatNetVersion") -> "NatNetVersion":
        """``"4.1"``, ``"3.1.0.0"``, ``(4, 1)`` or a version."""
        if isinstance(text, NatNetVersion):
            return text
        if isinstance(text, tuple):
            parts = [int(p) for p in text]
        else:
            try:
                parts = [int(p) for p in str(text).strip().split(".")]
            except ValueError:
                raise ValueError(f"NatNet version {text!r}: expected 'major.minor', e.g. '4.1'") from None
        if not 2 <= len(parts) <= 4 or any(p < 0 or p > 255 for p in parts):
            raise ValueError(f"NatNet version {text!r}: expected 2-4 numbers 0..255, e.g. '4.1'")
        return cls(*parts)

    def at_least(self, major: int, minor: int = 0) -> bool:
        return (self.major, self.minor) >= (major, minor)

    @property
    def has_section_sizes(self) -> bool:
        """NatNet 4.1 (Motive 3.1) added a byte count after every section count."""
        return self.at_least(4, 1)

    def __lt__(self, other: "NatNetVersion") -> bool:
        return (self.major, self.minor, self.build, self.revision) < (
            other.major, other.minor, other.build, other.revision)

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}" + (f".{self.build}.{self.revision}" if self.build or self.revision else "")


# --------------------------------------------------------------------------
# FRAMEOFDATA


@dataclass(frozen=True)
class RigidBody:
    """One rigid body of a frame (NatNet >= 3.0 record)."""

    id: int
    position: Vec3  # m, stream frame
    orientation: Quat  # x, y, z, w, stream frame
    mean_error: float  # m, mean marker error of the solve
    params: int  # bit 0x01: tracking valid

    @property
    def tracking_valid(self) -> bool:
        return bool(self.params & 0x01)


@dataclass(frozen=True)
class MarkerSet:
    """A named marker set (rigid bodies and skeletons appear here too; the
    reserved name ``"all"`` lists every labelled marker)."""

    name: str
    markers: tuple[Vec3, ...]


class MarkerParams(enum.IntFlag):
    """Labelled-marker ``params`` bits (ecosystem.md §5)."""

    OCCLUDED = 0x01
    POINT_CLOUD_SOLVED = 0x02
    MODEL_SOLVED = 0x04
    HAS_MODEL = 0x08
    UNLABELED = 0x10
    ACTIVE = 0x20


@dataclass(frozen=True)
class LabeledMarker:
    """A labelled marker. ``id`` is the raw 32-bit id: the high 16 bits are the
    model (asset / rigid body) id, the low 16 the marker's index in it."""

    id: int
    position: Vec3
    size: float  # m
    params: int
    residual: float  # m (NaturalPoint's sample multiplies by 1000 for display)

    @property
    def model_id(self) -> int:
        return (self.id >> 16) & 0xFFFF

    @property
    def marker_id(self) -> int:
        return self.id & 0xFFFF

    @property
    def occluded(self) -> bool:
        return bool(self.params & MarkerParams.OCCLUDED)

    @property
    def unlabeled(self) -> bool:
        return bool(self.params & MarkerParams.UNLABELED)


@dataclass(frozen=True)
class FrameSuffix:
    """Timing and state that end every frame."""

    timecode: int
    timecode_sub: int
    timestamp: float  # s since the server started streaming
    stamp_camera_mid_exposure: int  # high-resolution clock ticks (>= 3.0)
    stamp_data_received: int
    stamp_transmit: int
    precision_timestamp_secs: int | None  # (>= 4.1), None before
    precision_timestamp_frac: int | None
    params: int

    @property
    def is_recording(self) -> bool:
        return bool(self.params & 0x01)

    @property
    def tracked_models_changed(self) -> bool:
        """The server's model definitions changed: request MODELDEF again."""
        return bool(self.params & 0x02)


@dataclass(frozen=True)
class Frame:
    """One FRAMEOFDATA message. Sections the client does not use (skeletons,
    assets, force plates, devices) are skipped; only their counts are kept."""

    version: NatNetVersion
    frame_number: int
    marker_sets: tuple[MarkerSet, ...]
    unlabeled_markers: tuple[Vec3, ...]  # the legacy "other markers" section
    rigid_bodies: tuple[RigidBody, ...]
    labeled_markers: tuple[LabeledMarker, ...]
    suffix: FrameSuffix
    skeleton_count: int = 0
    asset_count: int = 0
    force_plate_count: int = 0
    device_count: int = 0

    def rigid_body(self, rb_id: int) -> RigidBody | None:
        for rb in self.rigid_bodies:
            if rb.id == rb_id:
                return rb
        return None


# --------------------------------------------------------------------------
# MODELDEF


@dataclass(frozen=True)
class RigidBodyDescription:
    """A trackable's definition: its marker base positions (thesis §3.3.1,
    'marker base positions' m_b) in the rigid body's own frame."""

    name: str
    id: int
    parent_id: int
    offset: Vec3  # position offset relative to the parent
    orientation_offset: Quat | None  # (>= 4.2) x, y, z, w; None before
    marker_offsets: tuple[Vec3, ...]  # m, in the rigid-body frame
    marker_labels: tuple[int, ...]  # active labels
    marker_names: tuple[str, ...]  # (>= 4.0); empty strings before


@dataclass(frozen=True)
class MarkerSetDescription:
    name: str
    marker_names: tuple[str, ...]


@dataclass(frozen=True)
class SkeletonDescription:
    name: str
    id: int
    rigid_bodies: tuple[RigidBodyDescription, ...]


@dataclass(frozen=True)
class OtherDescription:
    """A dataset this client does not interpret (force plate, device, camera,
    asset), kept by type and, where cheaply known, name."""

    type: int
    name: str


@dataclass(frozen=True)
class ModelDefinitions:
    version: NatNetVersion
    marker_sets: tuple[MarkerSetDescription, ...] = ()
    rigid_bodies: tuple[RigidBodyDescription, ...] = ()
    skeletons: tuple[SkeletonDescription, ...] = ()
    others: tuple[OtherDescription, ...] = ()

    def rigid_body(self, key: int | str) -> RigidBodyDescription | None:
        for rb in self.rigid_bodies:
            if (isinstance(key, str) and rb.name == key) or (not isinstance(key, str) and rb.id == key):
                return rb
        return None


# --------------------------------------------------------------------------
# Command channel


@dataclass(frozen=True)
class ServerInfo:
    """SERVERINFO, the answer to CONNECT."""

    application_name: str
    application_version: tuple[int, int, int, int]
    natnet_version: NatNetVersion
    high_res_clock_frequency: int | None = None  # ticks/s (>= 3.0 servers)
    data_port: int | None = None
    multicast: bool | None = None
    multicast_address: str | None = None


@dataclass(frozen=True)
class Response:
    """RESPONSE to a REQUEST: an int32 code or a string."""

    code: int | None = None
    text: str | None = None


@dataclass(frozen=True)
class MessageString:
    text: str


@dataclass(frozen=True)
class Request:
    """A client-to-server message (what the emulator receives)."""

    message_id: MessageId
    text: str = ""  # REQUEST command string
    requested_version: NatNetVersion | None = None  # CONNECT (4.x clients)


@dataclass(frozen=True)
class UnrecognizedRequest:
    pass


Message = Frame | ModelDefinitions | ServerInfo | Response | MessageString | Request | UnrecognizedRequest


@dataclass
class DecodeStats:
    """Counters kept by the client's receive thread."""

    packets: int = 0
    frames: int = 0
    malformed: int = 0
    frames_before_version: int = 0
    out_of_order: int = 0  # frames older than the newest one, arrived after it (not taken)
    last_error: str = ""
    unknown_rigid_body_ids: set[int] = field(default_factory=set)
    by_message: dict[str, int] = field(default_factory=dict)
