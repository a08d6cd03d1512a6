"""Faults injected at the emulated arm (issue 15): one API for tests and
benchmarks.

A fault is a frozen dataclass; ``PuckEmulator.inject(fault)`` starts it and
returns its id, ``clear_fault(id)`` or ``clear_faults()`` end it (a
:class:`ResetPuck` happens once and has nothing to end). Through the process
proxy the same calls work on an emulator in its child process: the
dataclasses pickle.

Each fault class says in ``expect`` what the safety case promises when it
happens and in ``test`` which test holds that promise (``tests/wamd/
test_wamd_faults.py``, through wamd, the real path). Frame faults act where
the wire does: on what the arm sends the host (``"replies"``), on what the
host sends the arm (``"commands"``), or on both. On a CAN bus the CRC covers
a frame's length and data, so a damaged frame is dropped there
(:class:`DropFrames`); over a tunnel (cannelloni on UDP) or from a faulty
puck a frame can arrive short (:class:`CorruptFrames`), and a well-formed
wrong position is an :class:`EncoderGlitch`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal, Union

import numpy as np

Direction = Literal["replies", "commands", "both"]
_DIRECTIONS = ("replies", "commands", "both")


def _check_rate(name: str, rate: float) -> None:
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {rate!r}")


def _check_puck(puck: int) -> None:
    if not 1 <= puck <= 7:
        raise ValueError(f"puck must be a motor puck 1..7, got {puck!r}")


@dataclass(frozen=True)
class DropFrames:
    """Frames lost on the wire: at each frame a burst of ``burst`` frames
    starts with probability ``rate``."""

    rate: float
    burst: int = 1
    direction: Direction = "replies"
    seed: int = 0
    expect: ClassVar[str] = ("a lost reply is a skipped tick (the last torques are sent again, the estimator does "
                             "not difference across it): the arm holds with no fault while a run of losses stays "
                             "under wamd's CAN timeout")
    test: ClassVar[str] = "test_dropped_replies_skip_ticks_and_the_arm_holds"

    def __post_init__(self) -> None:
        _check_rate("rate", self.rate)
        if self.burst < 1:
            raise ValueError(f"burst must be >= 1 frame, got {self.burst!r}")
        if self.direction not in _DIRECTIONS:
            raise ValueError(f"direction must be one of {_DIRECTIONS}, got {self.direction!r}")


@dataclass(frozen=True)
class DelayFrames:
    """The arm's replies held back by ``delay_s`` (with probability ``rate``
    per reply datagram)."""

    delay_s: float
    rate: float = 1.0
    seed: int = 0
    expect: ClassVar[str] = ("a reply later than its tick is a skipped tick (wamd drops what is queued when a tick "
                             "starts): the arm holds with no fault. Known limit: a packed position carries no "
                             "sequence number, so one landing inside a later tick's window passes for that tick's "
                             "(on a CAN bus no frame is a period late; over a tunnel one can be)")
    test: ClassVar[str] = "test_late_replies_skip_ticks_and_the_arm_holds"

    def __post_init__(self) -> None:
        _check_rate("rate", self.rate)
        if not 0.0 < self.delay_s <= 1.0:
            raise ValueError(f"delay_s must be in (0, 1] s, got {self.delay_s!r}")


@dataclass(frozen=True)
class CorruptFrames:
    """The arm's replies cut one byte short with probability ``rate`` per frame."""

    rate: float
    seed: int = 0
    expect: ClassVar[str] = ("a reply of the wrong length is refused by the host's decoder and its tick is skipped: "
                             "the arm holds, no fault while runs stay under the CAN timeout")
    test: ClassVar[str] = "test_corrupt_replies_are_refused_and_the_arm_holds"

    def __post_init__(self) -> None:
        _check_rate("rate", self.rate)


@dataclass(frozen=True)
class StallPuck:
    """A puck's firmware hangs: it answers nothing and keeps applying its last
    torque command (the worst case) until the safety module idles it."""

    puck: int
    expect: ClassVar[str] = ("every tick misses that puck's reply: after wamd's CAN timeout torque output stops and "
                             "the safety module is asked to idle the arm, which brakes every motor, the hung one too")
    test: ClassVar[str] = "test_a_stalled_puck_idles_the_arm"

    def __post_init__(self) -> None:
        _check_puck(self.puck)


@dataclass(frozen=True)
class ResetPuck:
    """A puck resets (a brown-out): back in its monitor firmware (STAT RESET),
    unpowered and braking, silent to position requests. Happens once."""

    puck: int
    expect: ClassVar[str] = ("as a stalled puck: the arm is idled; the pendant's Shift+Idle lets wamd wake and "
                             "re-initialise the pucks, Shift+Activate holds where the arm is, and moves work again")
    test: ClassVar[str] = "test_a_reset_puck_idles_the_arm_and_the_pendant_recovers_it"

    def __post_init__(self) -> None:
        _check_puck(self.puck)


@dataclass(frozen=True)
class EncoderGlitch:
    """A puck's position reads ``counts`` encoder counts off for its next
    ``replies`` position replies (a glitched or bit-flipped encoder)."""

    puck: int
    counts: int
    replies: int = 1
    expect: ClassVar[str] = ("a sample no joint could have reached is refused and never acted on (the tick is "
                             "skipped): the arm does not move; a persisting one trips the lost-positions fault and "
                             "the arm is idled")
    test: ClassVar[str] = "test_an_encoder_glitch_is_refused_and_the_arm_does_not_move"

    def __post_init__(self) -> None:
        _check_puck(self.puck)
        if self.replies < 1:
            raise ValueError(f"replies must be >= 1, got {self.replies!r}")


@dataclass(frozen=True)
class StuckBrake:
    """A puck's motor brake does not let go: while it lasts the motor is damped
    ``factor`` times its idle braking, powered or not (the joint, or the
    differential pair, barely turns: J1 at 25 N·m creeps 0.3 mrad/s)."""

    puck: int
    factor: float = 1000.0
    expect: ClassVar[str] = ("a planned move the joint cannot follow faults once the joint is tracking_tolerance "
                             "behind its reference, and the arm holds where it is: when the brake lets go, the joint "
                             "stays there instead of lunging at the reference it fell behind")
    test: ClassVar[str] = "test_a_stuck_brake_trips_the_tracking_fault_and_the_freed_joint_stays"

    def __post_init__(self) -> None:
        _check_puck(self.puck)
        if not self.factor >= 1.0:
            raise ValueError(f"factor must be >= 1 (times the idle braking), got {self.factor!r}")


@dataclass(frozen=True)
class HeartbeatLoss:
    """The safety module stops hearing the host's per-tick position requests
    (the pucks still answer them)."""

    expect: ClassVar[str] = ("the safety module faults on its heartbeat and E-stops the arm (every motor braked); "
                             "wamd sees E-STOP, stops its torque output and says so")
    test: ClassVar[str] = "test_a_lost_heartbeat_e_stops_the_arm"


Fault = Union[DropFrames, DelayFrames, CorruptFrames, StallPuck, ResetPuck, EncoderGlitch, StuckBrake, HeartbeatLoss]
FAULTS: tuple[type, ...] = (DropFrames, DelayFrames, CorruptFrames, StallPuck, ResetPuck, EncoderGlitch, StuckBrake,
                            HeartbeatLoss)


class FrameFaults:
    """The frame faults in force and their random draws: what the emulator
    asks per frame. Not thread-safe (the emulator's lock covers it)."""

    def __init__(self) -> None:
        self.active: dict[int, Fault] = {}
        self._rng: dict[int, np.random.Generator] = {}
        self._burst_left: dict[int, int] = {}
        self._glitch_left: dict[int, int] = {}
        self._next_id = 1
        self.counts = {"dropped": 0, "delayed": 0, "corrupted": 0, "stalled": 0, "glitched": 0}

    def add(self, fault: Fault) -> int:
        if not isinstance(fault, FAULTS):
            raise TypeError(f"not a fault: {fault!r}; one of {[f.__name__ for f in FAULTS]}")
        fid, self._next_id = self._next_id, self._next_id + 1
        self.active[fid] = fault
        self._rng[fid] = np.random.default_rng(getattr(fault, "seed", 0))
        self._burst_left[fid] = 0
        if isinstance(fault, EncoderGlitch):
            self._glitch_left[fid] = fault.replies
        return fid

    def remove(self, fid: int) -> Fault:
        try:
            fault = self.active.pop(fid)
        except KeyError:
            raise KeyError(f"no fault {fid} in force (in force: {sorted(self.active)})") from None
        for d in (self._rng, self._burst_left, self._glitch_left):
            d.pop(fid, None)
        return fault

    def of(self, kind: type) -> list[tuple[int, Fault]]:
        return [(fid, f) for fid, f in self.active.items() if isinstance(f, kind)]

    def drops(self, direction: str) -> bool:
        """Whether the next frame going ``direction`` is lost."""
        lost = False
        for fid, f in self.of(DropFrames):
            if f.direction not in (direction, "both"):
                continue
            if self._burst_left[fid] == 0 and self._rng[fid].random() < f.rate:
                self._burst_left[fid] = f.burst
            if self._burst_left[fid] > 0:
                self._burst_left[fid] -= 1
                lost = True
        self.counts["dropped"] += lost
        return lost

    def delay(self) -> float:
        """How long the next reply datagram is held back (0: not)."""
        d = max((f.delay_s for fid, f in self.of(DelayFrames) if self._rng[fid].random() < f.rate), default=0.0)
        self.counts["delayed"] += d > 0
        return d

    def corrupts(self) -> bool:
        bad = any(self._rng[fid].random() < f.rate for fid, f in self.of(CorruptFrames))
        self.counts["corrupted"] += bad
        return bad

    def stalled(self) -> set[int]:
        return {f.puck for _, f in self.of(StallPuck)}

    def stuck(self) -> dict[int, float]:
        """puck -> how many times its idle braking its stuck brake damps it."""
        out: dict[int, float] = {}
        for _, f in self.of(StuckBrake):
            out[f.puck] = max(out.get(f.puck, 1.0), f.factor)
        return out

    def glitch(self, counts: np.ndarray) -> np.ndarray:
        """``counts`` (per motor puck) as the glitched encoders read them; each
        call is one position reply."""
        out = counts
        for fid, f in self.of(EncoderGlitch):
            if self._glitch_left[fid] > 0 and f.puck <= len(counts):
                out = out.copy() if out is counts else out
                out[f.puck - 1] += f.counts
                self._glitch_left[fid] -= 1
                self.counts["glitched"] += 1
        return out

    @property
    def heartbeat_lost(self) -> bool:
        return bool(self.of(HeartbeatLoss))
