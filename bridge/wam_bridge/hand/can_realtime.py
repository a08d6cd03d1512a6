"""The BH8-280's real-time loop over CAN (thesis §2.6, §4.1; barrett_protocol.md
§4, §10): what the serial hand's LOOP does at about 30 Hz, at the bus's rate.

Each cycle, in a background thread:

1. the command, by ``mode``: ``"velocity"`` SET V (counts/ms) to each loop
   motor whose velocity changed (the pucks are in MODE 4); ``"position"`` SET P
   to each (MODE 3, PID); ``"torque"`` one packed T frame to group 5 (MODE 2);
   ``"none"`` nothing (feedback only, the hand under supervisory control);
2. GET P to group 5; four packed replies on group 3 (6 bytes on the fingers:
   motor counts and the breakaway encoder);
3. every ``strain_every`` cycles, GET SG to group 5; one reply per puck.

Samples are :class:`CanHandSample` (a :class:`~wam_bridge.hand.realtime.HandSample`
with the breakaway encoder and link angles added), stamped with ``clock`` so
they line up with the arm's records, handed to ``on_sample`` and a queue::

    with hand.realtime(CanRealtimeConfig(mode="velocity")) as rt:
        rt.set_velocity([20000, 20000, 20000, 0])      # counts/s, closing
        for s in rt.iter_samples(500):
            record(s.as_record())

On stop the pucks get V = 0 and MODE IDLE (PID where HOLD ≠ 0). A cycle
whose replies do not all arrive within ``cycle_timeout_s`` is missed (no
sample; counted in ``missed``, as wamd counts its CAN misses); after
``max_missed_cycles`` missed in a row the session ends with a
:class:`~wam_bridge.hand.can_errors.HandPuckTimeoutError`, re-raised by
:meth:`CanRealtimeSession.get` and :meth:`CanRealtimeSession.stop`.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Mapping, Sequence

import numpy as np

from ..can_protocol import (Frame, PuckMode, encode_packed_torques, encode_set,
                            host_to_group, host_to_node)
from .bh280 import HAND_GROUP, HAND_PUCK_IDS, puck_of
from .can_errors import HandPuckTimeoutError
from .errors import HandCommandRefused, HandError, HandStateError
from .protocol import SPREAD, MotorSpec, parse_motors
from .realtime import HandSample
from .sample_stream import SampleStream

if TYPE_CHECKING:  # pragma: no cover
    from .can_driver import CanBarrettHand

MODES = ("velocity", "position", "torque", "none")


@dataclass(frozen=True)
class CanRealtimeConfig:
    """What the CAN loop commands and reads, and how fast."""

    motors: MotorSpec = None                 # loop motors (commands and samples); None = all four
    mode: str = "velocity"                   # velocity | position | torque | none
    strain: bool = True                      # GET SG to group 5
    strain_every: int = 1                    # ... every n-th cycle
    rate_hz: float | None = None             # None: back to back, as fast as the bus answers
    cycle_timeout_s: float = 0.05            # all replies of a cycle within this
    max_missed_cycles: int = 5               # consecutive late cycles that end the session (a hand gone)
    max_velocity_counts_per_s: float = 400000.0   # refuse faster commands (2 s for a full finger close at half)
    queue_size: int = 0                      # samples kept for get(); 0 = unbounded
    history: int = 256
    on_sample: Callable[[HandSample], None] | None = field(default=None, compare=False)
    clock: Callable[[], float] = field(default=time.monotonic, compare=False)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise HandCommandRefused(f"CanRealtimeConfig.mode {self.mode!r}: one of {', '.join(MODES)}")
        if isinstance(self.strain_every, bool) or not isinstance(self.strain_every, int) or self.strain_every < 1:
            raise HandCommandRefused("CanRealtimeConfig.strain_every must be an integer >= 1")
        if self.rate_hz is not None and not self.rate_hz > 0:
            raise HandCommandRefused(f"CanRealtimeConfig.rate_hz must be positive, got {self.rate_hz}")
        if not self.cycle_timeout_s > 0:
            raise HandCommandRefused("CanRealtimeConfig.cycle_timeout_s must be positive")
        if isinstance(self.max_missed_cycles, bool) or not isinstance(self.max_missed_cycles, int) \
                or self.max_missed_cycles < 1:
            raise HandCommandRefused("CanRealtimeConfig.max_missed_cycles must be an integer >= 1")
        parse_motors(self.motors)

    @property
    def loop_motors(self) -> tuple[int, ...]:
        return parse_motors(self.motors)


@dataclass(frozen=True)
class CanHandSample(HandSample):
    """A :class:`HandSample` from the CAN loop; ``velocity`` is differenced
    from successive positions (counts/s), ``strain`` 12-bit (None on cycles
    without SG). Added: the breakaway (inner-link) encoder counts of the
    fingers (None for the spread or without the encoder) and the link angles
    they give (§10: inner = secondary / 50, outer = motor·(1/125 + 1/375) − inner)."""

    joint_position: tuple[int | None, ...] | None = None
    inner_rad: tuple[float, ...] | None = None
    outer_rad: tuple[float | None, ...] | None = None


class CanRealtimeSession(SampleStream):
    """A running CAN feedback loop on a :class:`CanBarrettHand`."""

    def __init__(self, hand: "CanBarrettHand", config: CanRealtimeConfig) -> None:
        self.hand = hand
        self.config = config
        self.motors = config.loop_motors
        self._pucks = [puck_of(m) for m in self.motors]
        self._cmd_lock = threading.Lock()
        self._command: dict[int, int] = {}     # per motor: V counts/ms, P counts, or T units
        self._sent: dict[int, int] = {}
        self._init_stream(config.queue_size, config.history)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.missed = 0          # cycles whose replies came too late (no sample)

    # ------------------------------------------------------------------ control
    def start(self) -> "CanRealtimeSession":
        if self._thread is not None:
            raise HandStateError("the real-time session is already started")
        h = self.hand
        mode = self.config.mode
        if mode == "velocity":
            h._set({m: 0 for m in self.motors}, "V")
            h._set({m: int(PuckMode.VELOCITY) for m in self.motors}, "MODE")
            self._command = {m: 0 for m in self.motors}
        elif mode == "position":
            now = h._positions_dict(self.motors)
            h._set({m: int(PuckMode.PID) for m in self.motors}, "MODE")
            self._command = dict(now)
        elif mode == "torque":
            h._set({m: int(PuckMode.TORQUE) for m in (1, 2, 3, 4)}, "MODE")
            self._command = {m: 0 for m in (1, 2, 3, 4)}
        self._sent = {}
        self._running = True
        self._thread = threading.Thread(target=self._run, name="can-hand-realtime", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """End the loop, stop the commanded motors, re-raise a loop failure."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        if self._running:
            self._running = False
            if self.config.mode in ("velocity", "torque", "position"):
                try:
                    ms = self.motors if self.config.mode != "torque" else (1, 2, 3, 4)
                    if self.config.mode == "velocity":
                        self.hand._set({m: 0 for m in ms}, "V")
                    if self.config.mode == "torque":
                        self._send_torques({m: 0 for m in ms})
                    hold = self.hand._property_replies([puck_of(m) for m in ms], "HOLD", self.hand.table, group=False)
                    self.hand._set({m: int(PuckMode.PID if hold[puck_of(m)] else PuckMode.IDLE) for m in ms}, "MODE")
                except HandError:
                    if self.error is None:
                        raise
        self._raise_if_failed()

    def __enter__(self) -> "CanRealtimeSession":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.stop()
        else:
            try:
                self.stop()
            except HandError:
                pass  # the exception already propagating says more

    def set_velocity(self, velocity: float | Sequence[float] | Mapping[int, float]) -> dict[int, int]:
        """Velocities in counts/s; sent as V counts/ms (rounded). Returns the V sent."""
        self._require("velocity")
        vals = self._per_motor(velocity, "velocity")
        out = {}
        for m, v in vals.items():
            if not np.isfinite(v) or abs(v) > self.config.max_velocity_counts_per_s:
                raise HandCommandRefused(f"velocity {v!r} counts/s of motor {m} outside "
                                         f"±{self.config.max_velocity_counts_per_s:g}")
            out[m] = int(round(v / 1000.0))
        with self._cmd_lock:
            self._command.update(out)
        return out

    def set_velocity_rad(self, velocity: float | Sequence[float] | Mapping[int, float]) -> dict[int, int]:
        vals = self._per_motor(velocity, "velocity")
        return self.set_velocity({m: v * self.hand.units.counts_per_rad(m) for m, v in vals.items()})

    def set_position(self, position: int | Sequence[int] | Mapping[int, int]) -> None:
        """Position commands in counts (MODE 3 streaming), inside the hand's range."""
        self._require("position")
        vals = self._per_motor(position, "position")
        checked = {m: self.hand.units.check_counts(m, int(v) if float(v).is_integer() else v) for m, v in vals.items()}
        with self._cmd_lock:
            self._command.update(checked)

    def set_torque(self, torque: int | Sequence[int] | Mapping[int, int]) -> None:
        """Puck torques (MODE 2), packed four to a frame; ±8191."""
        self._require("torque")
        vals = self._per_motor(torque, "torque")
        for m, t in vals.items():
            if not float(t).is_integer() or not -8191 <= t <= 8191:
                raise HandCommandRefused(f"torque {t!r} of motor {m} must be integer puck units within ±8191")
        with self._cmd_lock:
            self._command.update({m: int(t) for m, t in vals.items()})

    def _require(self, mode: str) -> None:
        if self.config.mode != mode:
            raise HandStateError(f"this session streams {self.config.mode!r} commands, not {mode!r}")
        self._raise_if_failed()
        if not self._running:
            raise HandStateError("the real-time session has stopped")

    # ------------------------------------------------------------------ the loop
    def _send_torques(self, cmd: Mapping[int, int]) -> None:
        slots = [cmd.get(m, 0) for m in (1, 2, 3, 4)]
        self.hand._send(Frame(host_to_group(HAND_GROUP), encode_packed_torques(self.hand.table.id("TORQ"), slots)))

    def _send_command(self) -> None:
        mode = self.config.mode
        with self._cmd_lock:
            cmd = dict(self._command)
        table = self.hand.table
        if mode == "velocity":
            pid = table.id("V")
            for m, v in cmd.items():
                if self._sent.get(m) != v:
                    self.hand._send(Frame(host_to_node(puck_of(m)), encode_set(pid, v, width=16)))
            self._sent = cmd
        elif mode == "position":
            pid = table.id("P")
            for m, p in cmd.items():
                self.hand._send(Frame(host_to_node(puck_of(m)), encode_set(pid, p, width=32)))
        elif mode == "torque":
            self._send_torques(cmd)

    def _cycle(self, k: int, prev: HandSample | None) -> HandSample:
        h = self.hand
        self._send_command()
        prim, sec = h.read_positions(self.motors if len(self.motors) < 4 else None)
        strain = None
        if self.config.strain and k % self.config.strain_every == 0:
            got = h._property_replies(list(HAND_PUCK_IDS), "SG", h.table, group=True,
                                      timeout=self.config.cycle_timeout_s)
            strain = tuple(got[puck_of(m)] for m in self.motors)
        t = self.config.clock()
        pos = tuple(prim[m] for m in self.motors)
        joint = tuple(sec.get(m) for m in self.motors)
        tx = h.transmission
        inner = tuple(tx.inner_rad(prim[m], sec.get(m)) if m != SPREAD else prim[m] / tx.motor_counts_per_rad(SPREAD)
                      for m in self.motors)
        outer = tuple(tx.outer_rad(prim[m], sec.get(m)) if m != SPREAD else None for m in self.motors)
        period = 0.0 if prev is None else t - prev.t
        if prev is not None and period > 0:
            vel = tuple((p - q) / period for p, q in zip(pos, prev.position))
        else:
            vel = tuple(0.0 for _ in pos)
        with self._cmd_lock:
            cmd = dict(self._command)
        cmd_v = tuple(1000.0 * cmd.get(m, 0) for m in self.motors) if self.config.mode == "velocity" else None
        return CanHandSample(
            t=t, cycle=k, motors=self.motors, position=pos, velocity=vel, strain=strain, delta_position=None,
            breakaway=None, analog=None, temperature_c=None, command_velocity=cmd_v, command_bytes=None,
            period_s=period, joint_position=joint, inner_rad=inner, outer_rad=outer)

    def _run(self) -> None:
        period = None if self.config.rate_hz is None else 1.0 / self.config.rate_hz
        t0 = time.monotonic()
        prev: HandSample | None = None
        saved = self.hand.config
        try:
            # The loop's own, shorter reply timeout for every GET it sends.
            from dataclasses import replace
            self.hand.config = replace(saved, reply_timeout_s=self.config.cycle_timeout_s)
            k = 0
            missed_in_row = 0
            while not self._stop.is_set():
                if period is not None:
                    delay = t0 + k * period - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                try:
                    s = self._cycle(k, prev)
                except HandPuckTimeoutError:
                    self.missed += 1
                    missed_in_row += 1
                    if missed_in_row >= self.config.max_missed_cycles:
                        raise
                    continue
                missed_in_row = 0
                prev = s
                k += 1
                self._deliver(s, self.config.on_sample)
        except HandError as e:
            self.error = e
        except Exception as e:  # a bus failure: keep it for the caller
            self.error = HandStateError(f"real-time loop failed: {type(e).__name__}: {e}")
        finally:
            self.hand.config = saved
