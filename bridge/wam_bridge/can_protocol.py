"""The Barrett puck CAN protocol: identifiers, property GET/SET frames,
packed position replies, packed torque frames, the motor <-> joint
transmission and the start-up sequences (thesis App. B.2.2;
barrett_protocol.md §1-§8, after libbarrett (LB) and OWD).

Transport-independent: frames are ``Frame(can_id, data)`` values;
``Frame.to_message()`` / ``Frame.from_message()`` convert to python-can.

Identifier (11-bit standard id, 1 Mbit/s; B.2.2, LB puck.h)
===========================================================

======= ======= ==========================================================
bit     mask    meaning
======= ======= ==========================================================
10      0x400   group flag: bits 4-0 are a group number, not a node
9-5     0x3E0   FROM node (5 bits); the host is node 0
4-0     0x01F   TO node, or group number
======= ======= ==========================================================

Host -> node n: id ``n`` (the safety module, node 10: id 10 = 0 00000 01010,
B.2.2). Host -> group g: ``0x400 | g`` (all motor pucks: 1024 = 1 00000 00000,
B.2.2). Puck p replying to group g: ``0x400 | p << 5 | g``.

Groups: 0 all motor pucks (not the safety module), 1 packed torques pucks
1-4, 2 packed torques pucks 5-7, 3 position replies, 4 the whole WAM (where
position requests go), 5 the hand, 6 property replies, 7 secondary encoder.

Property frames (B.2.2, LB puck-inl.h)
======================================

GET, 1 byte::

    byte 0: 0ppppppp      p = property id (0..127), bit 7 = 0

SET, 4 bytes (16-bit value; the thesis's form) or 6 bytes (32-bit; LB's)::

    byte 0: 1ppppppp      bit 7 = 1 (set), p = property id
    byte 1: 0x00          always zero
    byte 2: value bits 7..0
    byte 3: value bits 15..8
    byte 4: value bits 23..16    (6-byte form only)
    byte 5: value bits 31..24    (6-byte form only)

The thesis's example, MT = 4000 to all motors: id 1024, data
``[171, 0, 160, 15]`` (171 = 0x80 | 43, 4000 = 15 * 256 + 160). LB always sends
the 6-byte form ``[171, 0, 160, 15, 0, 0]``; pucks accept both. A reply to a
GET has the SET layout (4 or 6 bytes) and goes to group 6; its value is
sign-extended from its top byte (LB).

Packed position reply (to a GET P sent to group 4; reply on group 3)
====================================================================

3 bytes (motor encoder) or 6 bytes (motor, then secondary encoder), each a
22-bit two's-complement count, most significant byte first::

    byte 0: 1 0 v21..v16      bit 7 set (SET-style), bit 6 zero
    byte 1: v15..v8
    byte 2: v7..v0            sign = bit 21

(LB motor_puck-inl.h ``twentyTwoBit2``: reads the low 6 bits of byte 0.)

Packed torque frame (to group 1 or 2), 8 bytes (LB motor_puck.cpp)
==================================================================

::

    byte:  0        1        2        3        4        5        6        7
    bits:  1TTTTTTT AAAAAAAA AAAAAABB BBBBBBBB BBBBCCCC CCCCCCCC CCDDDDDD DDDDDDDD

T = the TORQ property id (42 on motor firmware >= 61), A..D = four 14-bit
two's-complement puck torques for slots 1-4 (PIDX), each clamped to +-8191.
Puck torque units = IPNM x motor torque [N·m].

Transmission (LB low_level_wam-inl.h)
=====================================

motor angle = j2mp · joint angle; counts = CTS/2π · motor angle; so
j2pp = diag(CTS/2π) j2mp and p2jp = j2pp^-1. Motor torque = j2mt · joint
torque with j2mt = m2jp^T; puck torque = diag(IPNM) j2mt · joint torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Callable, Iterable, Mapping, Sequence, TypeVar

import numpy as np

from .errors import CanFrameError, CanIdError, PacketSizeError
from .property_table import PropertyTable

Node = TypeVar("Node")

# --------------------------------------------------------------------------
# Nodes and groups

HOST = 0
WAM_PUCKS = (1, 2, 3, 4, 5, 6, 7)
FORCE_TORQUE = 8
SAFETY_MODULE = 10  # B.2.2: "obtained by contacting Barrett technical support"
HAND_PUCKS = (11, 12, 13, 14)
MAX_NODE = 31

GROUP_FLAG = 0x400
FROM_MASK = 0x3E0
TO_MASK = 0x01F
MAX_STD_ID = 0x7FF

SET_FLAG = 0x80
PROPERTY_MASK = 0x7F

MAX_PUCK_TORQUE = 8191  # 14-bit packed slot limit (LB MotorPuck::MAX_PUCK_TORQUE)
PUCKS_PER_TORQUE_GROUP = 4
POSITION_BITS = 22
VELOCITY_SCALE = 4096  # VL1/VL2 are m/s x 4096 (LB safety_module.cpp)

STATUS_RESET, STATUS_ERR, STATUS_READY = 0, 1, 2  # STAT values (LB puck.h)


class Group(IntEnum):
    """Group numbers (LB puck_group.h)."""

    ALL_MOTORS = 0
    TORQUE_LOWER = 1  # packed torques, pucks 1-4
    TORQUE_UPPER = 2  # packed torques, pucks 5-7
    POSITION_REPLY = 3
    WAM = 4  # position requests
    HAND = 5
    PROPERTY_REPLY = 6
    SECONDARY_POSITION = 7


class SafetyMode(IntEnum):
    """Safety module MODE (LB safety_module.h)."""

    ESTOP = 0
    IDLE = 1
    ACTIVE = 2


class PuckMode(IntEnum):
    """Motor puck MODE (LB motor_puck.h)."""

    IDLE = 0
    DUTY = 1
    TORQUE = 2
    PID = 3
    VELOCITY = 4
    TRAPEZOIDAL = 5


# --------------------------------------------------------------------------
# Identifiers


@dataclass(frozen=True)
class CanAddress:
    """A decoded 11-bit id: ``to`` is a node, or a group when ``is_group``."""

    is_group: bool
    from_node: int
    to: int


def encode_id(from_node: int, to: int, *, group: bool) -> int:
    if not 0 <= from_node <= MAX_NODE:
        raise CanIdError(f"CAN id: FROM node {from_node} outside 0..{MAX_NODE}")
    if not 0 <= to <= MAX_NODE:
        raise CanIdError(f"CAN id: TO {'group' if group else 'node'} {to} outside 0..{MAX_NODE}")
    return (GROUP_FLAG if group else 0) | (from_node << 5) | to


def decode_id(can_id: int) -> CanAddress:
    if not isinstance(can_id, int) or not 0 <= can_id <= MAX_STD_ID:
        raise CanIdError(f"CAN id {can_id!r} is not an 11-bit standard identifier")
    return CanAddress(bool(can_id & GROUP_FLAG), (can_id & FROM_MASK) >> 5, can_id & TO_MASK)


def host_to_node(node: int) -> int:
    return encode_id(HOST, node, group=False)


def host_to_group(group: int) -> int:
    return encode_id(HOST, group, group=True)


def reply_id(node: int, group: int) -> int:
    return encode_id(node, group, group=True)


# --------------------------------------------------------------------------
# Frames


@dataclass(frozen=True)
class Frame:
    """A classic CAN 2.0A data frame of the puck protocol."""

    can_id: int
    data: bytes

    def __post_init__(self) -> None:
        decode_id(self.can_id)
        if not isinstance(self.data, (bytes, bytearray)):
            raise CanFrameError(f"CAN frame 0x{self.can_id:03x}: data must be bytes")
        object.__setattr__(self, "data", bytes(self.data))
        if len(self.data) > 8:
            raise PacketSizeError(f"CAN frame 0x{self.can_id:03x}: {len(self.data)} data bytes, at most 8")

    @property
    def address(self) -> CanAddress:
        return decode_id(self.can_id)

    def to_message(self):
        import can
        return can.Message(arbitration_id=self.can_id, data=self.data, is_extended_id=False)

    @classmethod
    def from_message(cls, msg) -> "Frame":
        """From a python-can Message; refuses extended, remote, error and FD
        frames, which the puck protocol never uses."""
        if msg.is_error_frame:
            raise CanFrameError("CAN error frame")
        if msg.is_extended_id:
            raise CanIdError(f"CAN id 0x{msg.arbitration_id:x} is extended (29-bit); pucks use 11-bit ids")
        if msg.is_remote_frame:
            raise CanFrameError(f"CAN frame 0x{msg.arbitration_id:03x}: remote frames are not used by pucks")
        if getattr(msg, "is_fd", False):
            raise CanFrameError(f"CAN frame 0x{msg.arbitration_id:03x}: CAN FD is not used by pucks")
        return cls(msg.arbitration_id, bytes(msg.data[: msg.dlc]))

    def __repr__(self) -> str:
        a = self.address
        dest = f"g{a.to}" if a.is_group else f"n{a.to}"
        return f"Frame(0x{self.can_id:03x} n{a.from_node}->{dest} [{' '.join(str(b) for b in self.data)}])"


def host_frame_targets(msg, nodes: Mapping[int, Node], listening: Callable[[Node], bool],
                       groups_of: Callable[[Node], Iterable[int]]) -> tuple[Frame, list[Node]]:
    """What an emulated bus segment does with one received message: the frame,
    and which of ``nodes`` (node id -> node) it is for -- the one addressed,
    or every member of the addressed group -- among those ``listening``.
    Only the host's frames are for anyone (other nodes' traffic is their
    replies). Raises :class:`~wam_bridge.errors.ProtocolError` for a frame
    the puck protocol does not use."""
    frame = Frame.from_message(msg)
    addr = frame.address
    if addr.from_node != HOST:
        return frame, []
    if addr.is_group:
        return frame, [n for n in nodes.values() if listening(n) and addr.to in groups_of(n)]
    n = nodes.get(addr.to)
    return frame, [n] if n is not None and listening(n) else []


# --------------------------------------------------------------------------
# Property GET / SET


@dataclass(frozen=True)
class PropertyGet:
    prop: int


@dataclass(frozen=True)
class PropertySet:
    """A SET, or a reply to a GET (same layout). ``width`` is 16 or 32."""

    prop: int
    value: int
    width: int


def _check_prop(prop: int) -> None:
    if not isinstance(prop, int) or not 0 <= prop <= PROPERTY_MASK:
        raise CanFrameError(f"property id {prop!r} outside 0..127")


def encode_get(prop: int) -> bytes:
    """1 byte: the property id with bit 7 clear."""
    _check_prop(prop)
    return bytes([prop])


def encode_set(prop: int, value: int, *, width: int = 32) -> bytes:
    """A SET frame's data: 6 bytes for ``width`` 32 (LB), 4 bytes for 16 (the
    thesis's B.2.2 form). ``value`` may be signed or unsigned in the width."""
    _check_prop(prop)
    if width not in (16, 32):
        raise CanFrameError(f"SET width {width!r}: 16 or 32")
    value = int(value)
    if not -(1 << (width - 1)) <= value < (1 << width):
        raise CanFrameError(f"SET property {prop}: value {value} does not fit in {width} bits")
    raw = value & ((1 << width) - 1)
    return bytes([prop | SET_FLAG, 0]) + raw.to_bytes(width // 8, "little")


def decode_property(data: bytes) -> PropertyGet | PropertySet:
    """Parse a GET (1 byte) or a SET / GET reply (4 or 6 bytes, value
    sign-extended from its top byte as LB does)."""
    data = bytes(data)
    n = len(data)
    if n == 0:
        raise PacketSizeError("property frame: empty")
    b0 = data[0]
    if not b0 & SET_FLAG:
        if n != 1:
            raise PacketSizeError(f"property GET: {n} bytes, expected 1")
        return PropertyGet(b0 & PROPERTY_MASK)
    if n not in (4, 6):
        raise PacketSizeError(f"property SET/reply: {n} bytes, expected 4 or 6")
    if data[1] != 0:
        raise CanFrameError(f"property SET/reply: byte 1 is {data[1]}, must be 0 (B.2.2)")
    value = int.from_bytes(data[2:], "little", signed=True)
    return PropertySet(b0 & PROPERTY_MASK, value, 8 * (n - 2))


# --------------------------------------------------------------------------
# Packed positions (22-bit)

_P_MIN, _P_MAX = -(1 << (POSITION_BITS - 1)), (1 << (POSITION_BITS - 1)) - 1


def _pack22(v: int) -> bytes:
    v = int(v)
    if not _P_MIN <= v <= _P_MAX:
        raise CanFrameError(f"packed position {v} outside the 22-bit range {_P_MIN}..{_P_MAX}")
    raw = v & 0x3FFFFF
    return bytes([SET_FLAG | (raw >> 16), (raw >> 8) & 0xFF, raw & 0xFF])


def _unpack22(b: bytes) -> int:
    raw = ((b[0] & 0x3F) << 16) | (b[1] << 8) | b[2]
    return raw - (1 << POSITION_BITS) if raw & (1 << (POSITION_BITS - 1)) else raw


def encode_packed_position(primary: int, secondary: int | None = None) -> bytes:
    """3 bytes, or 6 with a secondary (joint) encoder count."""
    out = _pack22(primary)
    if secondary is not None:
        out += _pack22(secondary)
    return out


def decode_packed_position(data: bytes) -> tuple[int, int | None]:
    """(motor counts, secondary counts or None). Strict: 3 or 6 bytes, and
    bit 7 set / bit 6 clear in each value's first byte."""
    data = bytes(data)
    if len(data) not in (3, 6):
        raise PacketSizeError(f"packed position: {len(data)} bytes, expected 3 or 6")
    for k in range(0, len(data), 3):
        if data[k] & 0xC0 != 0x80:
            raise CanFrameError(f"packed position: byte {k} = 0x{data[k]:02x}: bits 7-6 must be 10")
    primary = _unpack22(data[:3])
    return primary, (_unpack22(data[3:]) if len(data) == 6 else None)


def position_mod22(counts: int) -> int:
    """A 32-bit puck position as the 22-bit packed reply carries it (wraps)."""
    raw = int(counts) & 0x3FFFFF
    return raw - (1 << POSITION_BITS) if raw & (1 << (POSITION_BITS - 1)) else raw


# --------------------------------------------------------------------------
# Packed torques (14-bit x 4)


def clamp_puck_torque(units: float) -> int:
    """floor(saturate(units, 8191)), as LB sendPackedTorques."""
    if not math.isfinite(units):
        raise CanFrameError(f"puck torque {units!r} is not finite")
    return int(math.floor(max(-MAX_PUCK_TORQUE, min(MAX_PUCK_TORQUE, units))))


def encode_packed_torques(torq_prop: int, units: Sequence[float]) -> bytes:
    """8 bytes: TORQ | 0x80, then up to 4 clamped 14-bit slots MSB first;
    missing slots are 0."""
    _check_prop(torq_prop)
    if len(units) > PUCKS_PER_TORQUE_GROUP:
        raise CanFrameError(f"packed torques: {len(units)} values, at most {PUCKS_PER_TORQUE_GROUP}")
    slots = [clamp_puck_torque(u) for u in units] + [0] * (PUCKS_PER_TORQUE_GROUP - len(units))
    word = 0
    for s in slots:
        word = (word << 14) | (s & 0x3FFF)
    return bytes([torq_prop | SET_FLAG]) + word.to_bytes(7, "big")


def decode_packed_torques(data: bytes) -> tuple[int, tuple[int, int, int, int]]:
    """(TORQ property id, four signed slots)."""
    data = bytes(data)
    if len(data) != 8:
        raise PacketSizeError(f"packed torques: {len(data)} bytes, expected 8")
    if not data[0] & SET_FLAG:
        raise CanFrameError(f"packed torques: byte 0 = 0x{data[0]:02x} lacks the SET bit")
    word = int.from_bytes(data[1:], "big")
    slots = []
    for k in range(PUCKS_PER_TORQUE_GROUP):
        raw = (word >> (14 * (3 - k))) & 0x3FFF
        slots.append(raw - (1 << 14) if raw & (1 << 13) else raw)
    return data[0] & PROPERTY_MASK, tuple(slots)  # type: ignore[return-value]


# --------------------------------------------------------------------------
# Transmission


@dataclass(frozen=True)
class PuckTransmission:
    """Joint <-> puck conversions for one arm (LB low_level_wam-inl.h),
    built from ``wam_description.load(arm).transmission``; CTS and IPNM
    may be overridden by the values read from the pucks."""

    j2mp: np.ndarray
    cts: np.ndarray
    ipnm: np.ndarray

    @classmethod
    def from_description(cls, transmission, *, cts: Sequence[float] | None = None,
                         ipnm: Sequence[float] | None = None) -> "PuckTransmission":
        j2mp = np.asarray(transmission.j2mp, dtype=float)
        c = np.asarray(cts if cts is not None else transmission.counts_per_rev, dtype=float)
        i = np.asarray(ipnm if ipnm is not None else transmission.ipnm, dtype=float)
        n = j2mp.shape[0]
        if c.shape != (n,) or i.shape != (n,):
            raise ValueError(f"transmission: CTS {c.shape} and IPNM {i.shape} must have {n} entries")
        if np.any(c <= 0) or np.any(i <= 0):
            raise ValueError("transmission: CTS and IPNM must be positive")
        return cls(j2mp, c, i)

    @property
    def dof(self) -> int:
        return self.j2mp.shape[0]

    @property
    def m2jp(self) -> np.ndarray:
        return np.linalg.inv(self.j2mp)

    @property
    def j2pp(self) -> np.ndarray:
        """Joint angle [rad] -> puck counts."""
        return np.diag(self.cts / (2 * np.pi)) @ self.j2mp

    @property
    def p2jp(self) -> np.ndarray:
        """Puck counts -> joint angle [rad] (m2jp · diag(2π/CTS))."""
        return self.m2jp @ np.diag(2 * np.pi / self.cts)

    @property
    def j2pt(self) -> np.ndarray:
        """Joint torque [N·m] -> puck torque units (diag(IPNM) · m2jp^T)."""
        return np.diag(self.ipnm) @ self.m2jp.T

    def joint_to_counts(self, q: Sequence[float]) -> np.ndarray:
        return self.j2pp @ np.asarray(q, dtype=float)

    def counts_to_joint(self, counts: Sequence[float]) -> np.ndarray:
        return self.p2jp @ np.asarray(counts, dtype=float)

    def joint_torque_to_puck(self, tau: Sequence[float]) -> np.ndarray:
        """Unclamped puck torques (floats)."""
        return self.j2pt @ np.asarray(tau, dtype=float)

    def puck_to_joint_torque(self, units: Sequence[float]) -> np.ndarray:
        """Joint torques [N·m] a set of puck torques produce: tau = j2mp^T ·
        (units / IPNM) (power balance tau·qdot = tau_m·motor-velocity)."""
        return self.j2mp.T @ (np.asarray(units, dtype=float) / self.ipnm)

    def torque_frames(self, torq_prop: int, tau: Sequence[float]) -> tuple[list[Frame], np.ndarray]:
        """Packed torque frames for joint torques ``tau`` and the clamped puck
        torques they carry (what is actually sent)."""
        units = self.joint_torque_to_puck(tau)
        sent = np.array([clamp_puck_torque(u) for u in units], dtype=int)
        frames = []
        for g, start in ((Group.TORQUE_LOWER, 0), (Group.TORQUE_UPPER, 4)):
            chunk = sent[start:start + PUCKS_PER_TORQUE_GROUP]
            if len(chunk):
                frames.append(Frame(host_to_group(g), encode_packed_torques(torq_prop, chunk.tolist())))
        return frames, sent


def torque_group_slot(node: int) -> tuple[int, int]:
    """(group, PIDX slot 1..4) a WAM puck reads its packed torque from (OWD)."""
    if 1 <= node <= 4:
        return Group.TORQUE_LOWER, node
    if 5 <= node <= 7:
        return Group.TORQUE_UPPER, node - 4
    raise CanFrameError(f"node {node} is not a WAM joint puck (1..7)")


# --------------------------------------------------------------------------
# Safety units


def velocity_to_property(v_mps: float) -> int:
    """VL1/VL2 value for a speed in m/s (fixed point x 4096)."""
    if not math.isfinite(v_mps) or v_mps < 0:
        raise ValueError(f"velocity limit {v_mps!r} m/s must be finite and >= 0")
    return int(round(v_mps * VELOCITY_SCALE))


def property_to_velocity(value: int) -> float:
    return value / VELOCITY_SCALE


# --------------------------------------------------------------------------
# Sequences


@dataclass(frozen=True)
class Step:
    """One frame of a start-up sequence and how long to wait after it."""

    frame: Frame
    wait_s: float = 0.0
    why: str = ""


def wake_sequence(nodes: Iterable[int], table: PropertyTable, *, gap_s: float = 0.01,
                  wake_time_s: float = 1.0) -> list[Step]:
    """SET STAT=2 to each puck in turn, ``gap_s`` apart, then wait
    ``wake_time_s`` (LB Puck::wake: one puck at a time because traffic while a
    transceiver goes off or comes on can put the host bus-off; LB waits 1 s,
    OWD 1.2 s). The host then reads STAT back and expects 2."""
    stat = table.id("STAT")
    nodes = list(nodes)
    steps = []
    for k, n in enumerate(nodes):
        last = k == len(nodes) - 1
        steps.append(Step(Frame(host_to_node(n), encode_set(stat, STATUS_READY)),
                          wake_time_s if last else gap_s, f"wake puck {n}"))
    return steps


def thesis_initialisation(safety: PropertyTable, motor: PropertyTable, *, vl1_mps: float, vl2_mps: float,
                          max_torque: int, wake_time_s: float = 1.0, compact: bool = True) -> list[Step]:
    """The thesis's CAN Setup block (B.2.2), in its required order: VL1 and
    VL2 to the safety module (node 10), STAT = READY to all motors (id 1024),
    MT to all motors (id 1024). "It is very important that these be sent in
    the order listed here, or the WAM will not be initialized properly."

    ``compact`` uses the thesis's 4-byte SET (16-bit values, so MT = 4000 is
    [171 0 160 15]); otherwise LB's 6-byte form. The wait after STAT lets the
    pucks' firmware come up before MT, which the monitor firmware would not
    understand. ``motor`` must be the table of the *awake* motor firmware.
    """
    if vl2_mps < vl1_mps:
        raise ValueError(f"VL2 (fault, {vl2_mps} m/s) below VL1 (warning, {vl1_mps} m/s)")
    width = 16 if compact else 32
    if not 0 <= max_torque <= MAX_PUCK_TORQUE:
        raise ValueError(f"MT {max_torque} outside 0..{MAX_PUCK_TORQUE}")
    all_motors = host_to_group(Group.ALL_MOTORS)
    return [
        Step(Frame(host_to_node(SAFETY_MODULE), encode_set(safety.id("VL1"), velocity_to_property(vl1_mps),
                                                          width=width)), 0.0, "velocity warning limit VL1"),
        Step(Frame(host_to_node(SAFETY_MODULE), encode_set(safety.id("VL2"), velocity_to_property(vl2_mps),
                                                          width=width)), 0.0, "velocity fault limit VL2"),
        # STAT is id 5 in every table, the monitor firmware's included.
        Step(Frame(all_motors, encode_set(motor.id("STAT"), STATUS_READY, width=width)), wake_time_s,
             "STAT = READY: wake every motor puck"),
        Step(Frame(all_motors, encode_set(motor.id("MT"), max_torque, width=width)), 0.0,
             "MT: maximum motor torque of every puck"),
    ]

