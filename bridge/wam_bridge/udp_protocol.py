"""The thesis's UDP packets (App. B.4), byte-exact, plus the new modes and a
versioned richer feedback packet beside them: codecs for both ends.

The packet tables (sizes, offsets, fields, units, the mode numbers, the
fault bits) are the specification in WIRE.md beside this file, which wamd's
``wire.hpp`` follows too. Every multi-byte field is little-endian.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import Sequence

from wamctl import WireMode

from .errors import (FieldValueError, MagicError, NonFiniteValueError, PacketSizeError,
                     PositionMaskError, ProtocolError, UnknownModeError, VersionError)

__all__ = [
    "ARM_COMMAND_SIZE", "ARM_FEEDBACK_SIZE", "HAND_COMMAND_SIZE", "RICH_FEEDBACK_SIZE",
    "WireMode", "Axis", "Fault", "RichFlags",
    "ArmCommand", "ArmFeedback", "HandCommand", "RichFeedback",
    "encode_arm_command", "decode_arm_command", "encode_arm_feedback", "decode_arm_feedback",
    "encode_hand_command", "decode_hand_command", "encode_rich_feedback", "decode_rich_feedback",
    "decode_feedback", "next_block", "block_delta", "command_id", "ProtocolError",
    "PARAM_REQUEST_SIZE", "PARAM_REPLY_SIZE", "ParamKind", "ParamRequest", "ParamReply",
    "encode_param_request", "decode_param_request", "encode_param_reply", "decode_param_reply",
]

# --------------------------------------------------------------------------
# Sizes and layouts

_ARM_COMMAND = struct.Struct("<13d")
_ARM_FEEDBACK = struct.Struct("<I28d")
ARM_COMMAND_SIZE = _ARM_COMMAND.size  # 104, Table B.4
ARM_FEEDBACK_SIZE = _ARM_FEEDBACK.size  # 228, Table B.5
HAND_COMMAND_SIZE = 32  # Table B.6
HAND_TEXT_SIZE = 31
CR = 13

RICH_MAGIC = b"WAMF"
RICH_VERSION = 1
RICH_MAX_DOF = 7
_RICH_HEADER = struct.Struct("<4sBBBBIIQIIIIII")
_RICH_BODY = struct.Struct("<63d")
RICH_FEEDBACK_SIZE = _RICH_HEADER.size + _RICH_BODY.size  # 48 + 504 = 552

BLOCK_MAX = 0xFFFFFFFF
THESIS_DOF = 4

_assert_sizes = (ARM_COMMAND_SIZE == 104, ARM_FEEDBACK_SIZE == 228, _RICH_HEADER.size == 48,
                 RICH_FEEDBACK_SIZE == 552)
assert all(_assert_sizes), _assert_sizes


class Axis(IntEnum):
    """Bits 3-4 of the arm-command id: the Cartesian position axis controlled
    by the fourth degree of freedom (B.4.1, §2.3.3)."""

    X = 1
    Y = 2
    Z = 3


class Fault(IntFlag):
    """Fault bits of the rich feedback (and of ``wamd``'s status)."""

    NONE = 0
    HEARTBEAT = 1 << 0  # safety module: position traffic stopped
    VELOCITY = 1 << 1  # safety module: VL2 exceeded
    TORQUE = 1 << 2  # safety module: TL2 exceeded
    VOLTAGE = 1 << 3  # safety module: bus voltage out of range
    ESTOP = 1 << 4  # safety module MODE = E-STOP
    CAN_BUS = 1 << 5  # CAN bus lost or puck replies missing
    COMMAND_TIMEOUT = 1 << 6  # command stream lost; holding position
    FIRMWARE = 1 << 7  # unexpected puck firmware
    NOT_HOME = 1 << 8  # arm not at home at start-up
    JOINT_LIMIT = 1 << 9  # a joint at or beyond its limit
    TORQUE_CLAMPED = 1 << 10  # warning: commanded torque clamped this tick
    VELOCITY_WARNING = 1 << 11  # warning: VL1 exceeded
    OVERRUN = 1 << 12  # this tick missed its deadline
    TABLE = 1 << 13  # controller: tool below the table plane
    TRAJECTORY = 1 << 14  # controller: a desired pose left the safe set mid-move
    BAD_MEASUREMENT = 1 << 15  # controller: NaN/inf encoder position, or one no joint could have reached
    OBSTACLE = 1 << 16  # warning: a stream was stopped at an obstacle's margin this tick
    TRACKING = 1 << 17  # controller: a planned move or hold strayed past its tracking tolerance


#: rich-feedback fault bits -> the controller's fault bits as the simulation
#: reports them (wamctl FAULT_*: bits 0-5), then wamd's and the safety
#: module's from bit 8 (what ArmLog.faults, describe_faults and the
#: environments' info["faults"] carry)
CONTROLLER_FAULTS: dict[int, int] = {
    Fault.BAD_MEASUREMENT: 1, Fault.JOINT_LIMIT: 2, Fault.VELOCITY: 4, Fault.TABLE: 8, Fault.TRAJECTORY: 16,
    Fault.TRACKING: 32,
    Fault.ESTOP: 1 << 8, Fault.CAN_BUS: 1 << 9, Fault.COMMAND_TIMEOUT: 1 << 10, Fault.HEARTBEAT: 1 << 11,
    Fault.TORQUE: 1 << 12, Fault.VOLTAGE: 1 << 13, Fault.FIRMWARE: 1 << 14, Fault.NOT_HOME: 1 << 15,
}
#: the names of those bits (controller.hpp's Fault, then the mapping above)
FAULT_NAMES = {1: "bad measurement", 2: "joint limit", 4: "velocity", 8: "table", 16: "trajectory", 32: "tracking",
               1 << 8: "E-stop (safety module)", 1 << 9: "CAN position traffic lost",
               1 << 10: "command stream lost (holding)", 1 << 11: "safety module heartbeat",
               1 << 12: "safety module torque", 1 << 13: "bus voltage", 1 << 14: "puck firmware",
               1 << 15: "not at home"}


def describe_faults(faults: int) -> str:
    """:data:`CONTROLLER_FAULTS` bits as names, e.g. "velocity, E-stop (safety module)"."""
    names = [name for bit, name in FAULT_NAMES.items() if faults & bit]
    return ", ".join(names) if names else f"0x{faults:x}"


#: warnings, not faults: a clamped torque, VL1, an overrun tick, an obstacle stop
FAULT_WARNINGS = Fault.TORQUE_CLAMPED | Fault.VELOCITY_WARNING | Fault.OVERRUN | Fault.OBSTACLE


def controller_faults(wire: int) -> int:
    """Rich-feedback fault bits -> :data:`CONTROLLER_FAULTS` bits (warnings dropped)."""
    out = 0
    for bit, mapped in CONTROLLER_FAULTS.items():
        if wire & bit:
            out |= mapped
    return out


_FAULT_MASK = sum(int(f) for f in Fault)   # every defined bit, and only those


class RichFlags(IntFlag):
    NONE = 0
    CARTESIAN_VALID = 1 << 0
    HAND_VALID = 1 << 1
    ARM_ACTIVE = 1 << 2
    HOLDING = 1 << 3
    # no complete position reply this tick (CAN lost): a status, the joint
    # fields repeat the last measured state
    STALE = 1 << 4


_FLAGS_MASK = 0x1F

# --------------------------------------------------------------------------
# Helpers


def _vec(name: str, values: Sequence[float] | None, n: int) -> tuple[float, ...]:
    if values is None:
        raise FieldValueError(f"{name}: missing")
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise FieldValueError(f"{name}: expected {n} numbers, got {values!r}") from None
    if len(out) != n:
        raise FieldValueError(f"{name}: expected {n} numbers, got {len(out)}")
    return out


def _finite(packet: str, name: str, values: Sequence[float]) -> None:
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise NonFiniteValueError(f"{packet}: {name}[{i}] = {v!r} is not finite")


def _size(packet: str, data: bytes, expected: int) -> None:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise PacketSizeError(f"{packet}: expected bytes, got {type(data).__name__}")
    if len(data) != expected:
        raise PacketSizeError(f"{packet}: {len(data)} bytes, expected exactly {expected}")


def command_id(mode: WireMode | int, axis: Axis | int | None = None) -> int:
    """The 8-bit command id: mode in bits 0-2, axis mask in bits 3-4 (B.4.1).
    ``command_id(CARTESIAN, Axis.X) == 9``, Y 17, Z 25."""
    mode = WireMode(mode)
    if mode is WireMode.CARTESIAN:
        if axis is None:
            raise PositionMaskError("arm command: Cartesian mode needs a position axis (x, y or z)")
        return int(mode) | (int(Axis(axis)) << 3)
    if axis not in (None, 0):
        raise PositionMaskError(f"arm command: position mask {axis!r} is only used in Cartesian mode, "
                                f"not in mode {mode.name}")
    return int(mode)


def next_block(block: int) -> int:
    """The block number after ``block``: counts from 1 and wraps 2**32-1 -> 1."""
    return 1 if block >= BLOCK_MAX else block + 1


def block_delta(newer: int, older: int) -> int:
    """Ticks from ``older`` to ``newer`` on the 1..2**32-1 cycle (0 = same)."""
    return (newer - older) % BLOCK_MAX


# --------------------------------------------------------------------------
# Arm command (Table B.4)


@dataclass(frozen=True)
class ArmCommand:
    """One arm command (B.4.1). Construct with the class methods, which check
    values the way the decoder does; ``pos``/``acc``/``vel`` are the thesis's
    slot names (meaning per mode in the module docstring)."""

    mode: WireMode
    pos: tuple[float, float, float, float]
    acc: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    vel: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    axis: Axis | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", WireMode(self.mode))
        if self.axis is not None:
            object.__setattr__(self, "axis", Axis(self.axis))
        for name in ("pos", "acc", "vel"):
            object.__setattr__(self, name, _vec(f"arm command {name}", getattr(self, name), THESIS_DOF))
        _validate_command(self)

    @property
    def id(self) -> int:
        return command_id(self.mode, self.axis)

    # Constructors, one per mode -------------------------------------------
    @classmethod
    def joint_move(cls, q: Sequence[float], vmax: Sequence[float], amax: Sequence[float]) -> "ArmCommand":
        """Mode 0: trapezoidal joint move to ``q`` [rad] within ``vmax`` [rad/s]
        and ``amax`` [rad/s^2] (B.4.1, §2.4)."""
        return cls(WireMode.JOINT, pos=tuple(q), acc=tuple(amax), vel=tuple(vmax))

    @classmethod
    def cartesian_move(cls, axis: Axis | str, position: float, axis_angle: Sequence[float],
                       v: float, omega: float, a: float, alpha: float) -> "ArmCommand":
        """Mode 1: move the tool along ``axis`` to ``position`` [m] with the
        orientation ``axis_angle`` (K*theta, base frame) [rad] (B.4.1, §2.3.3)."""
        if isinstance(axis, str):
            try:
                axis = Axis[axis.upper()]
            except KeyError:
                raise PositionMaskError(f"arm command: unknown axis {axis!r} (x, y or z)") from None
        k = _vec("arm command axis_angle", axis_angle, 3)
        return cls(WireMode.CARTESIAN, pos=(position, *k), acc=(a, alpha, 0.0, 0.0),
                   vel=(v, omega, 0.0, 0.0), axis=axis)

    @classmethod
    def impedance(cls, q0: Sequence[float], stiffness: Sequence[float], damping: Sequence[float]) -> "ArmCommand":
        """Mode 2: joint impedance about ``q0`` [rad], K [N·m/rad], D [N·m·s/rad]."""
        return cls(WireMode.JOINT_IMPEDANCE, pos=tuple(q0), acc=tuple(stiffness), vel=tuple(damping))

    @classmethod
    def torque(cls, tau: Sequence[float]) -> "ArmCommand":
        """Mode 3: joint torques [N·m] on top of gravity compensation."""
        return cls(WireMode.TORQUE, pos=tuple(tau))

    @classmethod
    def hold(cls) -> "ArmCommand":
        """Mode 4: hold the current joint angles."""
        return cls(WireMode.HOLD, pos=(0.0,) * 4)

    @classmethod
    def gravity_compensation(cls) -> "ArmCommand":
        """Mode 5: float with gravity compensation only."""
        return cls(WireMode.GRAVITY, pos=(0.0,) * 4)

    @classmethod
    def via_point(cls, q: Sequence[float], vmax: Sequence[float], amax: Sequence[float]) -> "ArmCommand":
        """Mode 6: a via point of a blended joint path."""
        return cls(WireMode.VIA_POINT, pos=tuple(q), acc=tuple(amax), vel=tuple(vmax))


def _validate_command(c: ArmCommand) -> None:
    P = "arm command"
    for name in ("pos", "acc", "vel"):
        _finite(P, name, getattr(c, name))
    if c.mode is WireMode.CARTESIAN:
        if c.axis is None:
            raise PositionMaskError(f"{P}: Cartesian mode (id bits 0-2 = 1) with position mask 00; "
                                    f"expected id 9 (x), 17 (y) or 25 (z)")
    elif c.axis is not None:
        raise PositionMaskError(f"{P}: position mask {int(c.axis):02b} set in {c.mode.name} mode "
                                f"(id {int(c.mode) | int(c.axis) << 3}); the mask is for Cartesian mode only")

    def positive(name: str, idx: range) -> None:
        vals = getattr(c, name)
        for i in idx:
            if not vals[i] > 0.0:
                raise FieldValueError(f"{P}: {c.mode.name} mode needs {name}[{i}] > 0, got {vals[i]!r}")

    def zero(name: str, idx: range, why: str) -> None:
        vals = getattr(c, name)
        for i in idx:
            if vals[i] != 0.0:
                raise FieldValueError(f"{P}: {c.mode.name} mode: {name}[{i}] = {vals[i]!r} must be 0 ({why})")

    if c.mode in (WireMode.JOINT, WireMode.VIA_POINT):
        positive("acc", range(4))
        positive("vel", range(4))
    elif c.mode is WireMode.CARTESIAN:
        positive("acc", range(2))
        positive("vel", range(2))
        zero("acc", range(2, 4), "unused in Cartesian mode, B.4.1")
        zero("vel", range(2, 4), "unused in Cartesian mode, B.4.1")
    elif c.mode is WireMode.JOINT_IMPEDANCE:
        for name in ("acc", "vel"):
            for i, v in enumerate(getattr(c, name)):
                if v < 0.0:
                    what = "stiffness" if name == "acc" else "damping"
                    raise FieldValueError(f"{P}: IMPEDANCE mode: {what} {name}[{i}] = {v!r} must be >= 0")
    elif c.mode is WireMode.TORQUE:
        zero("acc", range(4), "unused in TORQUE mode")
        zero("vel", range(4), "unused in TORQUE mode")
    else:  # HOLD, GRAVITY
        for name in ("pos", "acc", "vel"):
            zero(name, range(4), f"unused in {c.mode.name} mode")


def encode_arm_command(cmd: ArmCommand) -> bytes:
    """104 bytes, Table B.4."""
    return _ARM_COMMAND.pack(float(cmd.id), *cmd.pos, *cmd.acc, *cmd.vel)


def decode_arm_command(data: bytes) -> ArmCommand:
    """Strict inverse of ``encode_arm_command``. Raises PacketSizeError,
    NonFiniteValueError, FieldValueError (non-integral id, bad limits),
    UnknownModeError (mode 7 or bits 5-7 set) or PositionMaskError."""
    _size("arm command", data, ARM_COMMAND_SIZE)
    v = _ARM_COMMAND.unpack(data)
    raw = v[0]
    if not math.isfinite(raw):
        raise NonFiniteValueError(f"arm command: id = {raw!r} is not finite")
    if raw != math.floor(raw) or not 0 <= raw <= 255:
        raise FieldValueError(f"arm command: id = {raw!r} is not an 8-bit unsigned integer (B.4.1)")
    ident = int(raw)
    if ident & 0xE0:
        raise UnknownModeError(f"arm command: id {ident} (0b{ident:08b}) sets the unused bits 5-7")
    mode_bits, mask = ident & 0x07, (ident >> 3) & 0x03
    try:
        mode = WireMode(mode_bits)
    except ValueError:
        raise UnknownModeError(f"arm command: id {ident}: control mode {mode_bits} is not defined "
                               f"(0 joint ... 6 via point)") from None
    if mode is WireMode.CARTESIAN and mask == 0:
        raise PositionMaskError(f"arm command: id {ident}: Cartesian mode with position mask 00; "
                                f"expected 9 (x), 17 (y) or 25 (z)")
    if mode is not WireMode.CARTESIAN and mask != 0:
        raise PositionMaskError(f"arm command: id {ident}: position mask {mask:02b} set in "
                                f"{mode.name} mode; the mask is for Cartesian mode only")
    return ArmCommand(mode, pos=v[1:5], acc=v[5:9], vel=v[9:13],
                      axis=Axis(mask) if mode is WireMode.CARTESIAN else None)


# --------------------------------------------------------------------------
# Arm feedback (Table B.5)

_NAN4 = (math.nan,) * 4


@dataclass(frozen=True)
class ArmFeedback:
    """One controller tick (B.4.2). ``wdes``/``wddes`` are None outside
    Cartesian mode (NaN on the wire)."""

    block: int
    qdes: tuple[float, ...]
    qddes: tuple[float, ...]
    q: tuple[float, ...]
    qd: tuple[float, ...]
    tau: tuple[float, ...]
    wdes: tuple[float, ...] | None = None
    wddes: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.block, int) or isinstance(self.block, bool) or not 1 <= self.block <= BLOCK_MAX:
            raise FieldValueError(f"arm feedback: block number {self.block!r} outside 1..{BLOCK_MAX} (B.4.2)")
        for name in ("qdes", "qddes", "q", "qd", "tau"):
            vals = _vec(f"arm feedback {name}", getattr(self, name), THESIS_DOF)
            _finite("arm feedback", name, vals)
            object.__setattr__(self, name, vals)
        for name in ("wdes", "wddes"):
            raw = getattr(self, name)
            if raw is None:
                continue
            vals = _vec(f"arm feedback {name}", raw, THESIS_DOF)
            if all(math.isnan(x) for x in vals):
                object.__setattr__(self, name, None)
                continue
            _finite("arm feedback", name, vals)
            object.__setattr__(self, name, vals)

    @property
    def cartesian(self) -> bool:
        return self.wdes is not None


def encode_arm_feedback(fb: ArmFeedback) -> bytes:
    """228 bytes, Table B.5."""
    return _ARM_FEEDBACK.pack(fb.block, *(fb.wdes or _NAN4), *(fb.wddes or _NAN4),
                              *fb.qdes, *fb.qddes, *fb.q, *fb.qd, *fb.tau)


def decode_arm_feedback(data: bytes) -> ArmFeedback:
    """Strict inverse of ``encode_arm_feedback``: block >= 1; wdes and wddes
    each all-NaN or all-finite; every other double finite; no infinities."""
    _size("arm feedback", data, ARM_FEEDBACK_SIZE)
    v = _ARM_FEEDBACK.unpack(data)
    block = v[0]
    if block == 0:
        raise FieldValueError("arm feedback: block number 0; block numbers count from 1 (B.4.2)")
    cart = []
    for k, name in enumerate(("wdes", "wddes")):
        vals = v[1 + 4 * k: 5 + 4 * k]
        nans = [math.isnan(x) for x in vals]
        if all(nans):
            cart.append(None)
        elif any(nans):
            raise NonFiniteValueError(f"arm feedback: {name} mixes NaN and numbers {vals}; it is all NaN "
                                      f"outside Cartesian mode and all finite in it (B.4.2)")
        else:
            _finite("arm feedback", name, vals)
            cart.append(vals)
    return ArmFeedback(block=block, wdes=cart[0], wddes=cart[1], qdes=v[9:13], qddes=v[13:17],
                       q=v[17:21], qd=v[21:25], tau=v[25:29])


# --------------------------------------------------------------------------
# Hand command (Table B.6)


@dataclass(frozen=True)
class HandCommand:
    """A BarrettHand supervisory-mode command line, at most 31 characters of
    printable ASCII (B.4.3, §2.6)."""

    text: str

    def __post_init__(self) -> None:
        t = self.text
        if not isinstance(t, str):
            raise FieldValueError(f"hand command: expected text, got {type(t).__name__}")
        if len(t) > HAND_TEXT_SIZE:
            raise FieldValueError(f"hand command: {len(t)} characters, at most {HAND_TEXT_SIZE} (B.4.3)")
        for i, ch in enumerate(t):
            if not 0x20 <= ord(ch) <= 0x7E:
                raise FieldValueError(f"hand command: character {i} ({ch!r}) is not printable ASCII")
        if t != t.rstrip(" "):
            raise FieldValueError("hand command: trailing spaces are padding on the wire; strip them")


def encode_hand_command(cmd: HandCommand | str) -> bytes:
    """32 bytes: the command padded with spaces to 31 bytes, then CR."""
    if isinstance(cmd, str):
        cmd = HandCommand(cmd)
    return cmd.text.encode("ascii").ljust(HAND_TEXT_SIZE, b" ") + bytes([CR])


def decode_hand_command(data: bytes) -> HandCommand:
    _size("hand command", data, HAND_COMMAND_SIZE)
    data = bytes(data)
    if data[-1] != CR:
        raise FieldValueError(f"hand command: last byte is {data[-1]}, expected carriage return 13 (B.4.3)")
    for i, b in enumerate(data[:-1]):
        if not 0x20 <= b <= 0x7E:
            raise FieldValueError(f"hand command: byte {i} = {b} is not printable ASCII")
    return HandCommand(data[:-1].decode("ascii").rstrip(" "))


# --------------------------------------------------------------------------
# Rich feedback v1 (new)


def _zeros(n: int) -> tuple[float, ...]:
    return (0.0,) * n


@dataclass(frozen=True)
class RichFeedback:
    """The versioned feedback packet (layout in the module docstring). Joint
    arrays have ``dof`` entries here; the wire pads them to 7 with zeros."""

    block: int
    dof: int
    mode: WireMode
    q: tuple[float, ...]
    qd: tuple[float, ...]
    tau: tuple[float, ...]
    qdes: tuple[float, ...]
    qddes: tuple[float, ...]
    x: tuple[float, ...] = _zeros(6)
    xd: tuple[float, ...] = _zeros(6)
    xdes: tuple[float, ...] | None = None
    xddes: tuple[float, ...] | None = None
    hand_q: tuple[float, ...] | None = None
    flags: RichFlags = RichFlags.NONE  # ARM_ACTIVE and HOLDING; the VALID bits follow the optional fields
    faults: Fault = Fault.NONE
    time_ns: int = 0
    period_ns: int = 0
    compute_ns: int = 0
    overruns: int = 0
    commands_accepted: int = 0
    commands_rejected: int = 0

    def __post_init__(self) -> None:
        P = "rich feedback"
        if not isinstance(self.dof, int) or not 1 <= self.dof <= RICH_MAX_DOF:
            raise FieldValueError(f"{P}: dof {self.dof!r} outside 1..{RICH_MAX_DOF}")
        if not isinstance(self.block, int) or not 1 <= self.block <= BLOCK_MAX:
            raise FieldValueError(f"{P}: block number {self.block!r} outside 1..{BLOCK_MAX}")
        try:
            object.__setattr__(self, "mode", WireMode(self.mode))
        except ValueError:
            raise UnknownModeError(f"{P}: control mode {self.mode!r} is not defined (0..6)") from None
        for name in ("q", "qd", "tau", "qdes", "qddes"):
            vals = _vec(f"{P} {name}", getattr(self, name), self.dof)
            _finite(P, name, vals)
            object.__setattr__(self, name, vals)
        for name in ("x", "xd"):
            vals = _vec(f"{P} {name}", getattr(self, name), 6)
            _finite(P, name, vals)
            object.__setattr__(self, name, vals)
        for name, n in (("xdes", 6), ("xddes", 6), ("hand_q", 4)):
            raw = getattr(self, name)
            if raw is not None:
                vals = _vec(f"{P} {name}", raw, n)
                _finite(P, name, vals)
                object.__setattr__(self, name, vals)
        if (self.xdes is None) != (self.xddes is None):
            raise FieldValueError(f"{P}: xdes and xddes are valid together or not at all")
        flags = int(self.flags)
        if flags & ~_FLAGS_MASK:
            raise FieldValueError(f"{P}: flags 0x{flags:02x} set undefined bits")
        flags &= ~int(RichFlags.CARTESIAN_VALID | RichFlags.HAND_VALID)
        if self.xdes is not None:
            flags |= RichFlags.CARTESIAN_VALID
        if self.hand_q is not None:
            flags |= RichFlags.HAND_VALID
        object.__setattr__(self, "flags", RichFlags(flags))
        faults = int(self.faults)
        if faults & ~_FAULT_MASK:
            raise FieldValueError(f"{P}: fault bits 0x{faults:08x} set undefined bits")
        object.__setattr__(self, "faults", Fault(faults))
        for name, hi in (("time_ns", 2**64 - 1), ("period_ns", BLOCK_MAX), ("compute_ns", BLOCK_MAX),
                         ("overruns", BLOCK_MAX), ("commands_accepted", BLOCK_MAX),
                         ("commands_rejected", BLOCK_MAX)):
            val = getattr(self, name)
            if not isinstance(val, int) or not 0 <= val <= hi:
                raise FieldValueError(f"{P}: {name} {val!r} outside 0..{hi}")


def _pad7(vals: tuple[float, ...]) -> tuple[float, ...]:
    return vals + _zeros(RICH_MAX_DOF - len(vals))


def encode_rich_feedback(fb: RichFeedback) -> bytes:
    """552 bytes, rich feedback v1."""
    head = _RICH_HEADER.pack(RICH_MAGIC, RICH_VERSION, fb.dof, int(fb.mode), int(fb.flags), fb.block,
                             int(fb.faults), fb.time_ns, fb.period_ns, fb.compute_ns, fb.overruns,
                             fb.commands_accepted, fb.commands_rejected, 0)
    body = _RICH_BODY.pack(*(fb.xdes or _zeros(6)), *(fb.xddes or _zeros(6)), *fb.x, *fb.xd,
                           *_pad7(fb.qdes), *_pad7(fb.qddes), *_pad7(fb.q), *_pad7(fb.qd), *_pad7(fb.tau),
                           *(fb.hand_q or _zeros(4)))
    return head + body


def decode_rich_feedback(data: bytes) -> RichFeedback:
    P = "rich feedback"
    if isinstance(data, (bytes, bytearray, memoryview)) and len(data) >= 5:
        if bytes(data[:4]) != RICH_MAGIC:
            raise MagicError(f"{P}: starts with {bytes(data[:4])!r}, expected magic {RICH_MAGIC!r}")
        if data[4] != RICH_VERSION:
            raise VersionError(P, data[4], RICH_VERSION)
    _size(P, data, RICH_FEEDBACK_SIZE)
    (_, _, dof, mode, flags, block, faults, time_ns, period_ns, compute_ns, overruns,
     accepted, rejected, reserved) = _RICH_HEADER.unpack_from(data, 0)
    if reserved != 0:
        raise FieldValueError(f"{P}: reserved word is {reserved}, must be 0")
    if not 1 <= dof <= RICH_MAX_DOF:
        raise FieldValueError(f"{P}: dof {dof} outside 1..{RICH_MAX_DOF}")
    if mode > max(WireMode):
        raise UnknownModeError(f"{P}: control mode {mode} is not defined (0..6)")
    if flags & ~_FLAGS_MASK:
        raise FieldValueError(f"{P}: flags 0x{flags:02x} set undefined bits 5-7")
    if block == 0:
        raise FieldValueError(f"{P}: block number 0; block numbers count from 1")
    v = _RICH_BODY.unpack_from(data, _RICH_HEADER.size)
    _finite(P, "body", v)
    xdes, xddes, x, xd = v[0:6], v[6:12], v[12:18], v[18:24]
    joints = [v[24 + 7 * k: 31 + 7 * k] for k in range(5)]
    hand = v[59:63]
    names = ("qdes", "qddes", "q", "qd", "tau")
    for name, arr in zip(names, joints):
        if any(arr[dof:]):
            raise FieldValueError(f"{P}: {name} slots {dof}..6 must be 0 for a {dof}-DOF arm, got {arr[dof:]}")
    cart_valid = bool(flags & RichFlags.CARTESIAN_VALID)
    hand_valid = bool(flags & RichFlags.HAND_VALID)
    if not cart_valid and (any(xdes) or any(xddes)):
        raise FieldValueError(f"{P}: xdes/xddes non-zero while flagged not valid")
    if not hand_valid and any(hand):
        raise FieldValueError(f"{P}: hand angles non-zero while flagged not valid")
    if faults & ~_FAULT_MASK:
        raise FieldValueError(f"{P}: fault bits 0x{faults:08x} set undefined bits")
    jd = {name: arr[:dof] for name, arr in zip(names, joints)}
    return RichFeedback(block=block, dof=dof, mode=WireMode(mode), x=x, xd=xd,
                        xdes=xdes if cart_valid else None, xddes=xddes if cart_valid else None,
                        hand_q=hand if hand_valid else None, flags=RichFlags(flags), faults=Fault(faults),
                        time_ns=time_ns, period_ns=period_ns, compute_ns=compute_ns, overruns=overruns,
                        commands_accepted=accepted, commands_rejected=rejected, **jd)


def decode_feedback(data: bytes) -> ArmFeedback | RichFeedback | ParamReply:
    """Any controller -> host packet, told apart by size and magic: 228 bytes
    is the thesis's; "WAMF" is rich feedback, "WAMA" a parameter reply."""
    if isinstance(data, (bytes, bytearray, memoryview)):
        if len(data) == ARM_FEEDBACK_SIZE:
            return decode_arm_feedback(data)
        if len(data) >= 4 and bytes(data[:4]) == RICH_MAGIC:
            return decode_rich_feedback(data)
        if len(data) >= 4 and bytes(data[:4]) == PARAM_REPLY_MAGIC:
            return decode_param_reply(data)
        raise PacketSizeError(f"feedback: {len(data)} bytes is neither the thesis packet "
                              f"({ARM_FEEDBACK_SIZE}) nor rich feedback (magic {RICH_MAGIC!r}, "
                              f"{RICH_FEEDBACK_SIZE} bytes) nor a parameter reply (magic "
                              f"{PARAM_REPLY_MAGIC!r}, {PARAM_REPLY_SIZE} bytes)")
    raise PacketSizeError(f"feedback: expected bytes, got {type(data).__name__}")


# --------------------------------------------------------------------------
# Parameter request and reply v1 (new)

PARAM_REQUEST_MAGIC = b"WAMP"
PARAM_REPLY_MAGIC = b"WAMA"
PARAM_VERSION = 1
_PARAM_HEADER = struct.Struct("<4sBBBBII")
_GAINS = struct.Struct("<21d")
_REASON_SIZE = 48
PARAM_REQUEST_SIZE = _PARAM_HEADER.size + _GAINS.size  # 16 + 168 = 184
PARAM_REPLY_SIZE = PARAM_REQUEST_SIZE + _REASON_SIZE  # 232
assert (PARAM_REQUEST_SIZE, PARAM_REPLY_SIZE) == (184, 232)


class ParamKind(IntEnum):
    """What a parameter request asks for (packet 5)."""

    SET_GAINS = 1
    QUERY_GAINS = 2
    RICH_FEEDBACK = 3
    CLEAR_FAULTS = 4
    KEEP_ALIVE = 5      # refreshes wamd's command watchdog without changing the motion; no reply
    OPEN_SESSION = 6    # arg 0: own the arm (commands and feedback); arg 1: observe (feedback copies)
    CLOSE_SESSION = 7   # give the arm up


_KIND_NAMES = ", ".join(f"{k.value} {k.name.lower().replace('_', ' ')}" for k in ParamKind)


def _gains(P: str, name: str, values, dof: int) -> tuple[float, ...]:
    vals = _vec(f"{P} {name}", values, dof)
    _finite(P, name, vals)
    for i, v in enumerate(vals):
        if v < 0.0:
            raise FieldValueError(f"{P}: {name}[{i}] = {v!r} must be >= 0")
    return vals


def _check_u32(P: str, name: str, val) -> None:
    if not isinstance(val, int) or isinstance(val, bool) or not 0 <= val <= BLOCK_MAX:
        raise FieldValueError(f"{P}: {name} {val!r} outside 0..{BLOCK_MAX}")


@dataclass(frozen=True)
class ParamRequest:
    """A parameter request (packet 5). Use the class methods; the gains have
    ``dof`` entries here (the wire pads them to 7 with zeros)."""

    kind: ParamKind
    seq: int = 0
    dof: int = 0
    arg: int = 0
    kp: tuple[float, ...] = ()
    ki: tuple[float, ...] = ()
    kd: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        P = "parameter request"
        try:
            object.__setattr__(self, "kind", ParamKind(self.kind))
        except ValueError:
            raise FieldValueError(f"{P}: kind {self.kind!r} is not defined ({_KIND_NAMES})") from None
        _check_u32(P, "seq", self.seq)
        if self.kind is ParamKind.SET_GAINS:
            if not isinstance(self.dof, int) or not 1 <= self.dof <= RICH_MAX_DOF:
                raise FieldValueError(f"{P}: dof {self.dof!r} outside 1..{RICH_MAX_DOF}")
            for name in ("kp", "ki", "kd"):
                object.__setattr__(self, name, _gains(P, name, getattr(self, name), self.dof))
            if self.arg != 0:
                raise FieldValueError(f"{P}: arg {self.arg!r} must be 0 for kind SET_GAINS")
        else:
            if self.dof != 0 or any(len(tuple(getattr(self, n))) for n in ("kp", "ki", "kd")):
                raise FieldValueError(f"{P}: kind {self.kind.name} carries no gains (dof 0, gains empty)")
            for name in ("kp", "ki", "kd"):
                object.__setattr__(self, name, ())
            allowed = (0, 1) if self.kind in (ParamKind.RICH_FEEDBACK, ParamKind.OPEN_SESSION) else (0,)
            if self.arg not in allowed:
                raise FieldValueError(f"{P}: arg {self.arg!r} must be one of {allowed} for kind {self.kind.name}")

    @classmethod
    def set_gains(cls, kp, ki, kd, seq: int = 0) -> "ParamRequest":
        """Kind 1: the joint PID gains (eq. 2.24), one entry per joint."""
        kp = tuple(float(x) for x in kp)
        return cls(ParamKind.SET_GAINS, seq=seq, dof=len(kp), kp=kp, ki=tuple(ki), kd=tuple(kd))

    @classmethod
    def query_gains(cls, seq: int = 0) -> "ParamRequest":
        """Kind 2: ask for the gains in effect (the reply carries them)."""
        return cls(ParamKind.QUERY_GAINS, seq=seq)

    @classmethod
    def rich_feedback(cls, on: bool = True, seq: int = 0) -> "ParamRequest":
        """Kind 3: start (or stop) the rich feedback (packet 4) every tick."""
        return cls(ParamKind.RICH_FEEDBACK, seq=seq, arg=1 if on else 0)

    @classmethod
    def clear_faults(cls, seq: int = 0) -> "ParamRequest":
        """Kind 4: clear the latched faults (refused while their cause lasts)."""
        return cls(ParamKind.CLEAR_FAULTS, seq=seq)

    @classmethod
    def keep_alive(cls, seq: int = 0) -> "ParamRequest":
        """Kind 5: refresh the command watchdog of a streaming mode; changes nothing, gets no reply."""
        return cls(ParamKind.KEEP_ALIVE, seq=seq)

    @classmethod
    def open_session(cls, observer: bool = False, seq: int = 0) -> "ParamRequest":
        """Kind 6: own the arm (refused while another client owns it), or observe it (feedback copies)."""
        return cls(ParamKind.OPEN_SESSION, seq=seq, arg=1 if observer else 0)

    @classmethod
    def close_session(cls, seq: int = 0) -> "ParamRequest":
        """Kind 7: give the arm (or the observer's copies) up."""
        return cls(ParamKind.CLOSE_SESSION, seq=seq)


def _gain_body(g: ParamRequest | "ParamReply") -> bytes:
    return _GAINS.pack(*_pad7(g.kp), *_pad7(g.ki), *_pad7(g.kd))


def encode_param_request(req: ParamRequest) -> bytes:
    """184 bytes, packet 5."""
    return _PARAM_HEADER.pack(PARAM_REQUEST_MAGIC, PARAM_VERSION, int(req.kind), req.dof, 0, req.seq,
                              req.arg) + _gain_body(req)


def _decode_param_header(P: str, data, magic: bytes, size: int):
    if isinstance(data, (bytes, bytearray, memoryview)) and len(data) >= 5:
        if bytes(data[:4]) != magic:
            raise MagicError(f"{P}: starts with {bytes(data[:4])!r}, expected magic {magic!r}")
        if data[4] != PARAM_VERSION:
            raise VersionError(P, data[4], PARAM_VERSION)
    _size(P, data, size)
    return _PARAM_HEADER.unpack_from(data, 0)


def _decode_gains(P: str, data, dof: int) -> dict[str, tuple[float, ...]]:
    v = _GAINS.unpack_from(data, _PARAM_HEADER.size)
    out = {}
    for k, name in enumerate(("kp", "ki", "kd")):
        arr = v[7 * k: 7 * k + 7]
        _finite(P, name, arr)
        if any(arr[dof:]):
            raise FieldValueError(f"{P}: {name} slots {dof}..6 must be 0, got {arr[dof:]}")
        out[name] = arr[:dof]
    return out


def decode_param_request(data: bytes) -> ParamRequest:
    """Strict inverse of ``encode_param_request`` (MagicError, VersionError,
    PacketSizeError, NonFiniteValueError, FieldValueError)."""
    P = "parameter request"
    _, _, kind, dof, reserved, seq, arg = _decode_param_header(P, data, PARAM_REQUEST_MAGIC, PARAM_REQUEST_SIZE)
    if reserved != 0:
        raise FieldValueError(f"{P}: reserved byte is {reserved}, must be 0")
    if kind not in tuple(ParamKind):
        raise FieldValueError(f"{P}: kind {kind} is not defined ({_KIND_NAMES})")
    if dof > RICH_MAX_DOF:
        raise FieldValueError(f"{P}: dof {dof} outside 0..{RICH_MAX_DOF}")
    g = _decode_gains(P, data, dof)
    if kind != ParamKind.SET_GAINS and dof != 0:
        raise FieldValueError(f"{P}: kind {ParamKind(kind).name} carries no gains: dof must be 0, got {dof}")
    return ParamRequest(ParamKind(kind), seq=seq, dof=dof, arg=arg, **g)


@dataclass(frozen=True)
class ParamReply:
    """The controller's answer to a parameter request (packet 6)."""

    kind: ParamKind
    seq: int
    dof: int
    accepted: bool
    block: int
    kp: tuple[float, ...]
    ki: tuple[float, ...]
    kd: tuple[float, ...]
    reason: str = ""

    def __post_init__(self) -> None:
        P = "parameter reply"
        try:
            object.__setattr__(self, "kind", ParamKind(self.kind))
        except ValueError:
            raise FieldValueError(f"{P}: kind {self.kind!r} is not defined (1..4)") from None
        if not isinstance(self.dof, int) or not 1 <= self.dof <= RICH_MAX_DOF:
            raise FieldValueError(f"{P}: dof {self.dof!r} outside 1..{RICH_MAX_DOF}")
        _check_u32(P, "seq", self.seq)
        if not isinstance(self.block, int) or not 1 <= self.block <= BLOCK_MAX:
            raise FieldValueError(f"{P}: block number {self.block!r} outside 1..{BLOCK_MAX}")
        for name in ("kp", "ki", "kd"):
            object.__setattr__(self, name, _gains(P, name, getattr(self, name), self.dof))
        r = self.reason
        if not isinstance(r, str) or len(r) > _REASON_SIZE or any(not 0x20 <= ord(ch) <= 0x7E for ch in r):
            raise FieldValueError(f"{P}: reason must be at most {_REASON_SIZE} printable ASCII characters")
        if self.accepted and r:
            raise FieldValueError(f"{P}: an accepted request carries no reason")
        if not self.accepted and not r:
            raise FieldValueError(f"{P}: a refused request says why (reason is empty)")
        object.__setattr__(self, "accepted", bool(self.accepted))

    @property
    def gains(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        return self.kp, self.ki, self.kd


def encode_param_reply(rep: ParamReply) -> bytes:
    """232 bytes, packet 6."""
    head = _PARAM_HEADER.pack(PARAM_REPLY_MAGIC, PARAM_VERSION, int(rep.kind), rep.dof,
                              0 if rep.accepted else 1, rep.seq, rep.block)
    return head + _gain_body(rep) + rep.reason.encode("ascii").ljust(_REASON_SIZE, b"\0")


def decode_param_reply(data: bytes) -> ParamReply:
    """Strict inverse of ``encode_param_reply``."""
    P = "parameter reply"
    _, _, kind, dof, status, seq, block = _decode_param_header(P, data, PARAM_REPLY_MAGIC, PARAM_REPLY_SIZE)
    if status > 1:
        raise FieldValueError(f"{P}: status {status} is not defined (0 accepted, 1 refused)")
    if not 1 <= dof <= RICH_MAX_DOF:
        raise FieldValueError(f"{P}: dof {dof} outside 1..{RICH_MAX_DOF}")
    if block == 0:
        raise FieldValueError(f"{P}: block number 0; block numbers count from 1")
    g = _decode_gains(P, data, dof)
    raw = bytes(data[PARAM_REQUEST_SIZE:])
    text = raw.rstrip(b"\0")
    if b"\0" in text:
        raise FieldValueError(f"{P}: reason has a NUL before its end (NUL is padding only)")
    if any(not 0x20 <= b <= 0x7E for b in text):
        raise FieldValueError(f"{P}: reason is not printable ASCII")
    return ParamReply(kind=kind, seq=seq, dof=dof, accepted=status == 0, block=block, reason=text.decode("ascii"), **g)

