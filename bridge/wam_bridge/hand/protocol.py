"""BarrettHand BH8-262 serial protocol: the facts both the driver and the
emulator rely on (barrett_protocol.md §11, from Barrett's BHAPI
``BHandSerialDriver.cpp``, the BHD driver and IJS's ``bh262``).

Supervisory mode (thesis §2.6, B.4.3): ASCII commands ending in CR; the hand
echoes every character, answers the CR with ``\\n\\r``-separated lines (data, or
``ERR <n>``) and ends with the prompt ``\\n\\r=> ``::

    host:  1FGET P\\r
    hand:  1FGET P\\n\\r1234\\n\\r=>\\x20

Real-time mode (``<m>LOOP``): the hand answers ``*``; then every cycle the host
sends a header byte and the control data of each loop motor, and the hand
answers ``*`` and the feedback of each loop motor (see :class:`LoopLayout`).
Ctrl-C (0x03) in place of a header leaves the loop and brings the prompt back.
"""

from __future__ import annotations

import enum
import re
import struct
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence, Union

from .errors import (HandAbortedError, HandCommandError, HandCommandRefused, HandNotInitializedError,
                     HandOverTemperatureError, HandPositionError)

# --------------------------------------------------------------------------
# Framing (§11 "Framing")

CR = b"\r"
CTRL_C = b"\x03"
PROMPT = b"\n\r=> "          # LF, CR, '=>', space: the end of every supervisory reply
LINE_SEPARATOR = b"\n\r"      # separates the echo, data lines and ERR lines
LOOP_ACK = b"*"               # the answer to LOOP, and the first byte of every RT block
BANNER_TEXT = b"BarrettHand Firmware"   # contained in the banner after RESET

DEFAULT_BAUD = 9600           # the hand's rate after power-up and after RESET
BAUD_RATES = (600, 1200, 2400, 4800, 9600, 19200, 38400)  # PSET BAUD takes baud/100


BITS_PER_BYTE = 10            # 8N1 presumably (start, 8 data, stop); BHAPI sets only the rate


# --------------------------------------------------------------------------
# Motors and prefixes (§11 "Motor prefix")

FINGERS = (1, 2, 3)
SPREAD = 4
ALL_MOTORS = (1, 2, 3, 4)
PREFIX_CHARS = "1234SG"      # 'S' = 4 (spread); 'G' = 1, 2, 3 (the fingers)

MotorSpec = Union[str, int, Iterable[int], None]
"""How callers name motors: ``"G"``, ``"S"``, ``"123S"``, ``"1234"``, ``2``,
``(1, 3)``; ``None`` or ``""`` mean the whole hand."""


def parse_motors(spec: MotorSpec) -> tuple[int, ...]:
    """Motor numbers (ascending, unique) named by ``spec``.

    Raises :class:`HandCommandRefused` naming what was wrong."""
    if spec is None or spec == "":
        return ALL_MOTORS
    if isinstance(spec, bool):
        raise HandCommandRefused(f"motor spec must be a prefix string or motor numbers, not {spec!r}")
    if isinstance(spec, int):
        spec = (spec,)
    if isinstance(spec, str):
        out: set[int] = set()
        for ch in spec.upper():
            if ch == "G":
                out.update(FINGERS)
            elif ch == "S":
                out.add(SPREAD)
            elif ch in "1234":
                out.add(int(ch))
            else:
                raise HandCommandRefused(
                    f"bad motor prefix {spec!r}: {ch!r} is not one of 1, 2, 3, 4, S (spread), G (fingers)")
        return tuple(sorted(out))
    try:
        items = list(spec)
    except TypeError:
        raise HandCommandRefused(f"motor spec must be a prefix string or motor numbers, not {spec!r}") from None
    out = set()
    for m in items:
        if isinstance(m, bool) or not isinstance(m, int) or m not in ALL_MOTORS:
            raise HandCommandRefused(f"bad motor {m!r} in {spec!r}: motors are 1, 2, 3 (fingers) and 4 (spread)")
        out.add(m)
    if not out:
        raise HandCommandRefused("empty motor list")
    return tuple(sorted(out))


def motor_prefix(motors: Sequence[int]) -> str:
    """The prefix the driver sends for ``motors``: ``G`` for the three fingers,
    ``S`` for the spread alone, else the digits (``1234`` as BHD sends, ``13``)."""
    ms = tuple(sorted(set(motors)))
    if ms == FINGERS:
        return "G"
    if ms == (SPREAD,):
        return "S"
    return "".join(str(m) for m in ms)


# --------------------------------------------------------------------------
# ERR codes (§11, BHD barrett_error.h): a bitmask


class HandErrorFlag(enum.IntFlag):
    """The bits of an ``ERR <n>`` answer."""

    NO_MOTOR_BOARD = 1
    NO_MOTOR = 2
    MOTOR_NOT_INITIALIZED = 4
    POSITION_NOT_REACHED = 16
    UNKNOWN_COMMAND = 32
    UNKNOWN_PROPERTY = 64
    INVALID_VALUE = 128
    WRITE_READ_ONLY = 256
    TOO_MANY_ARGUMENTS = 1024
    BAD_REALTIME_HEADER = 2048
    BAD_MOTOR_PREFIX = 4096
    OVER_TEMPERATURE = 8192
    CTRL_C_ABORT = 16384


ERROR_TEXT: Mapping[HandErrorFlag, str] = {
    HandErrorFlag.NO_MOTOR_BOARD: "no motor board found",
    HandErrorFlag.NO_MOTOR: "no motor found",
    HandErrorFlag.MOTOR_NOT_INITIALIZED: "motor not initialised (send HI first)",
    HandErrorFlag.POSITION_NOT_REACHED: "could not reach position",
    HandErrorFlag.UNKNOWN_COMMAND: "unknown command",
    HandErrorFlag.UNKNOWN_PROPERTY: "unknown property",
    HandErrorFlag.INVALID_VALUE: "invalid value",
    HandErrorFlag.WRITE_READ_ONLY: "write to a read-only property",
    HandErrorFlag.TOO_MANY_ARGUMENTS: "too many arguments",
    HandErrorFlag.BAD_REALTIME_HEADER: "bad real-time header byte",
    HandErrorFlag.BAD_MOTOR_PREFIX: "bad motor prefix",
    HandErrorFlag.OVER_TEMPERATURE: "over temperature",
    HandErrorFlag.CTRL_C_ABORT: "aborted by Ctrl-C",
}

KNOWN_ERROR_BITS = sum(int(f) for f in HandErrorFlag)


def describe_error(code: int) -> str:
    """Human text for an ERR code, naming every bit, unknown bits included."""
    parts = [f"{ERROR_TEXT[f]} ({int(f)})" for f in HandErrorFlag if code & int(f)]
    unknown = code & ~KNOWN_ERROR_BITS
    if unknown:
        parts.append(f"unknown bits 0x{unknown:x}")
    return "; ".join(parts) if parts else "no error bits set"


def error_class(code: int) -> type[HandCommandError]:
    """The exception of an ERR code: its most specific flag's class (§11 "Errors")."""
    for flag, cls in ((HandErrorFlag.OVER_TEMPERATURE, HandOverTemperatureError),
                      (HandErrorFlag.CTRL_C_ABORT, HandAbortedError),
                      (HandErrorFlag.MOTOR_NOT_INITIALIZED, HandNotInitializedError),
                      (HandErrorFlag.POSITION_NOT_REACHED, HandPositionError)):
        if code & flag:
            return cls
    return HandCommandError


_ERR_LINE = re.compile(rb"ERR (\d{1,6})")


def parse_err_line(line: bytes) -> int | None:
    """The code of an ``ERR <n>`` line, or None if ``line`` is not one."""
    m = _ERR_LINE.fullmatch(line.strip())
    return int(m.group(1)) if m else None


# --------------------------------------------------------------------------
# Commands (§11 "Commands")

# Commands that block until the motion is finished (BHAPI's long timeouts).
BLOCKING_COMMANDS = frozenset({"HI", "C", "O", "TC", "TO", "M", "IC", "IO", "HOME"})
MOTOR_COMMANDS = BLOCKING_COMMANDS | {"T", "FSET", "FGET", "FDEF", "FLOAD", "FSAVE", "LOOP"}
GLOBAL_COMMANDS = frozenset({"PSET", "PGET", "RESET"})

_COMMAND = re.compile(r"\s*([0-9SG]*)([A-Z]+)\s*(.*?)\s*", re.S)


@dataclass(frozen=True)
class ParsedCommand:
    """A supervisory command line split into prefix, name and arguments."""

    prefix: str
    name: str
    args: tuple[str, ...]

    @property
    def text(self) -> str:
        return " ".join((self.prefix + self.name, *self.args))


def split_command(text: str) -> ParsedCommand | None:
    """Split ``"123SFSET DP 100"`` into (``"123S"``, ``"FSET"``, (``"DP"``, ``"100"``)).

    The firmware is case-insensitive (IJS sends ``t``), so the text is
    upper-cased. Returns None if there is no command word."""
    m = _COMMAND.fullmatch(text.upper())
    if not m:
        return None
    prefix, name, rest = m.groups()
    return ParsedCommand(prefix, name, tuple(rest.split()))


# --------------------------------------------------------------------------
# Real-time LOOP (§11 "Real-time LOOP protocol")

# Per-motor flags (FSET) and global flags (PSET) that shape the loop blocks.
LOOP_MOTOR_FLAGS = ("LCV", "LCVC", "LCPG", "LCT", "LFV", "LFVC", "LFS", "LFAP",
                    "LFDP", "LFDPC", "LFBP", "LFAIN")
LOOP_GLOBAL_FLAGS = ("LFT", "LFDPD")


class LoopHeader(bytes, enum.Enum):
    """The header byte the host sends each real-time cycle."""

    CONTROL_FEEDBACK = b"C"    # control data follows; the hand answers with feedback
    CONTROL_ONLY = b"c"        # control data follows; no feedback
    FEEDBACK_ONLY = b"A"       # no control data; the hand answers with feedback
    NEITHER = b"a"             # no control data, no feedback

    @property
    def has_control(self) -> bool:
        return self in (LoopHeader.CONTROL_FEEDBACK, LoopHeader.CONTROL_ONLY)

    @property
    def has_feedback(self) -> bool:
        return self in (LoopHeader.CONTROL_FEEDBACK, LoopHeader.FEEDBACK_ONLY)


@dataclass(frozen=True)
class MotorLoopFlags:
    """One motor's loop flags (the FSET properties of the same names)."""

    lcv: bool = False    # control block carries a velocity: int8
    lcpg: bool = False   # control block carries a proportional gain: uint8
    lct: bool = False    # control block carries a torque: int16 big-endian
    lfv: bool = False    # feedback carries a velocity: int8
    lfs: bool = False    # feedback carries strain: uint8
    lfap: bool = False   # feedback carries the absolute position: int16 big-endian (high byte signed)
    lfdp: bool = False   # feedback carries a delta position: int8
    lfbp: bool = False   # feedback carries the breakaway position: int16 big-endian
    lfain: bool = False  # feedback carries the analog input: uint8

    @property
    def control_size(self) -> int:
        return int(self.lcv) + int(self.lcpg) + 2 * int(self.lct)

    @property
    def feedback_size(self) -> int:
        return int(self.lfv) + int(self.lfs) + 2 * int(self.lfap) + int(self.lfdp) + 2 * int(self.lfbp) + int(self.lfain)

    @classmethod
    def from_properties(cls, props: Mapping[str, int]) -> "MotorLoopFlags":
        """From a motor's property values (FGET names, non-zero = set)."""
        return cls(**{f: bool(props.get(f.upper(), 0)) for f in cls.__dataclass_fields__})


@dataclass(frozen=True)
class MotorControl:
    """One motor's control data in a real-time block (raw protocol units)."""

    velocity: int = 0   # int8, ×LCVC
    gain: int = 0       # uint8
    torque: int = 0     # int16


@dataclass(frozen=True)
class MotorFeedback:
    """One motor's feedback in a real-time block (raw protocol units); a field
    whose flag is off is None."""

    velocity: int | None = None      # int8, ×LFVC
    strain: int | None = None        # uint8
    position: int | None = None      # int16, counts
    delta_position: int | None = None  # int8, ×LFDPC counts
    breakaway: int | None = None     # int16, counts
    analog: int | None = None        # uint8


@dataclass(frozen=True)
class LoopFeedback:
    motors: Mapping[int, MotorFeedback]
    temperature: int | None = None   # int8, °C (LFT)


def _check_range(name: str, value: int, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise HandCommandRefused(f"real-time {name} must be an integer, got {value!r}")
    if not lo <= value <= hi:
        raise HandCommandRefused(f"real-time {name} {value} outside {lo}..{hi}")
    return value


@dataclass(frozen=True)
class LoopLayout:
    """The byte layout of the real-time blocks for one LOOP session.

    ``motors`` are the loop's motors in motor order (the ``<m>LOOP`` prefix);
    each has its own :class:`MotorLoopFlags`; ``lft`` adds the temperature byte.
    Control block: header, then per motor velocity (int8) | gain (uint8) |
    torque (int16 BE). Feedback block: ``*``, then per motor velocity (int8) |
    strain (uint8) | position (int16 BE) | delta (int8) | breakaway (int16 BE)
    | analog (uint8), then temperature (int8) if LFT.
    """

    motors: tuple[int, ...]
    flags: Mapping[int, MotorLoopFlags]
    lft: bool = False

    def __post_init__(self) -> None:
        missing = [m for m in self.motors if m not in self.flags]
        if missing:
            raise HandCommandRefused(f"loop layout has no flags for motors {missing}")

    @property
    def control_size(self) -> int:
        """Bytes after the header of a control block."""
        return sum(self.flags[m].control_size for m in self.motors)

    @property
    def feedback_size(self) -> int:
        """Bytes of a feedback block, the leading ``*`` included."""
        return 1 + sum(self.flags[m].feedback_size for m in self.motors) + int(self.lft)

    @property
    def has_control(self) -> bool:
        return self.control_size > 0

    # -- host side ----------------------------------------------------------
    def encode_control(self, header: LoopHeader, controls: Mapping[int, MotorControl]) -> bytes:
        """The bytes the host sends for one cycle."""
        out = bytearray(header.value)
        if header.has_control:
            for m in self.motors:
                f, c = self.flags[m], controls.get(m, MotorControl())
                if f.lcv:
                    out += struct.pack(">b", _check_range(f"velocity of motor {m}", c.velocity, -128, 127))
                if f.lcpg:
                    out += struct.pack(">B", _check_range(f"gain of motor {m}", c.gain, 0, 255))
                if f.lct:
                    out += struct.pack(">h", _check_range(f"torque of motor {m}", c.torque, -32768, 32767))
        return bytes(out)

    def decode_feedback(self, block: bytes) -> LoopFeedback:
        """Parse a feedback block (``*`` included). Raises ValueError if the size
        or the leading byte is wrong."""
        if len(block) != self.feedback_size:
            raise ValueError(f"feedback block of {len(block)} bytes, expected {self.feedback_size}")
        if block[:1] != LOOP_ACK:
            raise ValueError(f"feedback block starts with {block[:1]!r}, expected {LOOP_ACK!r}")
        i = 1
        motors: dict[int, MotorFeedback] = {}

        def take(fmt: str) -> int:
            nonlocal i
            (v,) = struct.unpack_from(fmt, block, i)
            i += struct.calcsize(fmt)
            return v

        for m in self.motors:
            f = self.flags[m]
            motors[m] = MotorFeedback(
                velocity=take(">b") if f.lfv else None,
                strain=take(">B") if f.lfs else None,
                position=take(">h") if f.lfap else None,
                delta_position=take(">b") if f.lfdp else None,
                breakaway=take(">h") if f.lfbp else None,
                analog=take(">B") if f.lfain else None,
            )
        temperature = take(">b") if self.lft else None
        return LoopFeedback(motors, temperature)

    # -- hand side (emulator) -----------------------------------------------
    def decode_control(self, data: bytes) -> dict[int, MotorControl]:
        """Parse the control data that follows a control header."""
        if len(data) != self.control_size:
            raise ValueError(f"control data of {len(data)} bytes, expected {self.control_size}")
        i = 0
        out: dict[int, MotorControl] = {}
        for m in self.motors:
            f = self.flags[m]
            v = g = t = 0
            if f.lcv:
                (v,) = struct.unpack_from(">b", data, i); i += 1
            if f.lcpg:
                (g,) = struct.unpack_from(">B", data, i); i += 1
            if f.lct:
                (t,) = struct.unpack_from(">h", data, i); i += 2
            out[m] = MotorControl(v, g, t)
        return out

    def encode_feedback(self, feedback: LoopFeedback) -> bytes:
        """The hand's feedback block; values are saturated to their byte ranges."""
        out = bytearray(LOOP_ACK)

        def sat(v: int | None, lo: int, hi: int) -> int:
            return max(lo, min(hi, int(v or 0)))

        for m in self.motors:
            f, fb = self.flags[m], feedback.motors.get(m, MotorFeedback())
            if f.lfv:
                out += struct.pack(">b", sat(fb.velocity, -128, 127))
            if f.lfs:
                out += struct.pack(">B", sat(fb.strain, 0, 255))
            if f.lfap:
                out += struct.pack(">h", sat(fb.position, -32768, 32767))
            if f.lfdp:
                out += struct.pack(">b", sat(fb.delta_position, -128, 127))
            if f.lfbp:
                out += struct.pack(">h", sat(fb.breakaway, -32768, 32767))
            if f.lfain:
                out += struct.pack(">B", sat(fb.analog, 0, 255))
        if self.lft:
            out += struct.pack(">b", sat(feedback.temperature, -128, 127))
        return bytes(out)
