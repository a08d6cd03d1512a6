"""BarrettHand real-time mode: velocity commands with position and strain
feedback at the hand's rate (thesis §2.6 and §4.1, the part the thesis left
unfinished; barrett_protocol.md §11 "Real-time LOOP protocol").

Set-up: the loop flags are set with FSET (per motor) and PSET (global), then
``<m>LOOP`` is sent and the hand answers ``*``. Each cycle the host sends a
header and the control data, the hand answers ``*`` and the feedback
(:class:`~wam_bridge.hand.protocol.LoopLayout`). Ctrl-C in place of a header
ends the loop. Over serial at 9600 baud this runs at about 30–33 Hz (thesis
§2.6); at 38400 baud (``RealtimeConfig.baudrate``) faster.

The library owns the loop: a background thread runs the cycles back to back
(or at ``rate_hz``), takes the latest commanded velocities, and hands every
:class:`HandSample` to a callback and a queue, stamped with a clock the caller
may share with the arm's recorder so hand and arm records line up::

    with hand.realtime(RealtimeConfig(motors="G")) as rt:
        rt.set_velocity([3000, 3000, 3000])      # counts/s, closing
        for sample in rt.iter_samples(60):       # about 2 s at 9600 baud
            record(sample.as_record())
"""

from __future__ import annotations

import threading
import time
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Callable, Mapping, Sequence

import numpy as np

from .errors import (
    HandCommandRefused, HandConnectionError, HandError, HandProtocolError,
    HandStateError, HandTimeoutError,
)
from .protocol import (
    CR, CTRL_C, KNOWN_ERROR_BITS, LINE_SEPARATOR, LOOP_ACK, PROMPT, HandErrorFlag, LoopHeader,
    LoopLayout, MotorControl, MotorLoopFlags, MotorSpec, describe_error, error_class, motor_prefix,
    parse_err_line,
    parse_motors,
)
from .sample_stream import SampleStream
from .units import HandUnits

if TYPE_CHECKING:  # pragma: no cover
    from .supervisory import BarrettHand


@dataclass(frozen=True)
class RealtimeConfig:
    """Which data the loop carries (the FSET/PSET loop flags) and how it runs."""

    motors: MotorSpec = None                  # loop motors (the LOOP prefix); None = all four
    control_velocity: bool = True             # LCV: send a velocity each cycle
    velocity_coefficient: int = 1             # LCVC: hand velocity = byte × LCVC
    control_gain: bool = False                # LCPG: send a proportional gain each cycle
    gain: int = 32                            # the gain sent when LCPG is on (0..255)
    control_torque: bool = False              # LCT: send a torque each cycle
    feedback_velocity: bool = True            # LFV
    feedback_velocity_coefficient: int = 1    # LFVC: velocity = byte × LFVC
    feedback_strain: bool = True              # LFS
    feedback_position: bool = True            # LFAP
    feedback_delta_position: bool = False     # LFDP
    delta_position_coefficient: int = 1       # LFDPC
    feedback_breakaway: bool = False          # LFBP
    feedback_analog: bool = False             # LFAIN
    feedback_temperature: bool = False        # LFT (global, PSET)
    baudrate: int | None = None               # switch the link first (e.g. 38400); None = keep
    rate_hz: float | None = None              # None: cycles back to back, as fast as the link allows
    cycle_timeout_s: float = 0.5              # a feedback block must arrive within this
    max_velocity_counts_per_s: float | None = None  # safety: refuse faster commands (None = the byte range)
    queue_size: int = 0                       # samples kept for get(); 0 = unbounded (nothing is dropped)
    history: int = 256                        # last samples kept for fault reports
    clock: Callable[[], float] = field(default=time.monotonic, compare=False)

    def __post_init__(self) -> None:
        for name in ("velocity_coefficient", "feedback_velocity_coefficient", "delta_position_coefficient"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 255:
                raise HandCommandRefused(f"RealtimeConfig.{name} must be an integer 1..255, got {v!r}")
        if not 0 <= self.gain <= 255:
            raise HandCommandRefused(f"RealtimeConfig.gain must be 0..255, got {self.gain}")
        if self.rate_hz is not None and not self.rate_hz > 0:
            raise HandCommandRefused(f"RealtimeConfig.rate_hz must be positive, got {self.rate_hz}")
        if not self.cycle_timeout_s > 0:
            raise HandCommandRefused("RealtimeConfig.cycle_timeout_s must be positive")
        parse_motors(self.motors)

    @property
    def loop_motors(self) -> tuple[int, ...]:
        return parse_motors(self.motors)

    def motor_flags(self) -> MotorLoopFlags:
        return MotorLoopFlags(
            lcv=self.control_velocity, lcpg=self.control_gain, lct=self.control_torque,
            lfv=self.feedback_velocity, lfs=self.feedback_strain, lfap=self.feedback_position,
            lfdp=self.feedback_delta_position, lfbp=self.feedback_breakaway, lfain=self.feedback_analog)

    def layout(self) -> LoopLayout:
        flags = self.motor_flags()
        ms = self.loop_motors
        return LoopLayout(ms, {m: flags for m in ms}, lft=self.feedback_temperature)

    def fset_properties(self) -> dict[str, int]:
        """The per-motor FSET that shapes this loop (every flag, so none is left from before)."""
        return {
            "LCV": int(self.control_velocity), "LCVC": self.velocity_coefficient,
            "LCPG": int(self.control_gain), "LCT": int(self.control_torque),
            "LFV": int(self.feedback_velocity), "LFVC": self.feedback_velocity_coefficient,
            "LFS": int(self.feedback_strain), "LFAP": int(self.feedback_position),
            "LFDP": int(self.feedback_delta_position), "LFDPC": self.delta_position_coefficient,
            "LFBP": int(self.feedback_breakaway), "LFAIN": int(self.feedback_analog),
        }


@dataclass(frozen=True)
class HandSample:
    """One real-time cycle: what was commanded and what the hand reported.

    Values are in motor order of ``motors``; a field whose feedback flag is off
    is None. Positions in counts, velocities in counts/s, strain raw 0..255."""

    t: float                                   # clock() when the feedback block arrived
    cycle: int                                 # 0, 1, 2, ... within the session
    motors: tuple[int, ...]
    position: tuple[int, ...] | None
    velocity: tuple[float, ...] | None
    strain: tuple[int, ...] | None
    delta_position: tuple[int, ...] | None
    breakaway: tuple[int, ...] | None
    analog: tuple[int, ...] | None
    temperature_c: int | None
    command_velocity: tuple[float, ...] | None   # counts/s as sent (after quantisation to bytes)
    command_bytes: tuple[int, ...] | None        # the velocity bytes sent this cycle
    period_s: float                              # since the previous sample (0 for the first)

    def position_rad(self, units: HandUnits) -> tuple[float, ...] | None:
        if self.position is None:
            return None
        return tuple(units.to_rad(m, p) for m, p in zip(self.motors, self.position))

    def as_record(self) -> dict:
        """A flat, JSON-friendly dict for the episode recorder ("hand sample")."""
        d = asdict(self)
        d["kind"] = "hand_sample"
        return d


class RealtimeSession(SampleStream):
    """A running LOOP on a :class:`~wam_bridge.hand.supervisory.BarrettHand`.

    Thread-safe setters (:meth:`set_velocity`) may be called from any thread;
    samples arrive through ``on_sample`` (called in the loop thread; keep it
    short) and through :meth:`get` / :meth:`iter_samples`. A fault (timeout,
    unplug, garbage, ``ERR``) ends the loop; it is kept in :attr:`error`,
    given to ``on_error`` and raised by the next :meth:`get` or :meth:`stop`.
    """

    def __init__(self, hand: "BarrettHand", config: RealtimeConfig | None = None, *,
                 on_sample: Callable[[HandSample], None] | None = None,
                 on_error: Callable[[BaseException], None] | None = None) -> None:
        self.hand = hand
        self.config = config or RealtimeConfig()
        self.layout = self.config.layout()
        self.motors = self.layout.motors
        self.on_sample = on_sample
        self.on_error = on_error
        self._init_stream(self.config.queue_size, self.config.history)
        self._lock = threading.Lock()
        self._controls = {m: MotorControl(0, self.config.gain, 0) for m in self.motors}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ----------------------------------------------------------- lifecycle
    def start(self) -> "RealtimeSession":
        """Set the loop flags, send LOOP, wait for ``*`` and start the thread."""
        cfg, hand = self.config, self.hand
        if self._thread is not None:
            raise HandStateError("this real-time session was already started")
        with hand._lock:
            if hand._realtime is not None and hand._realtime.running:
                raise HandStateError("another real-time session is running on this hand")
            if cfg.baudrate is not None and cfg.baudrate != hand.baudrate:
                hand.set_baudrate(cfg.baudrate)
            hand.fset(self.motors, cfg.fset_properties())
            hand.pset("LFT", int(cfg.feedback_temperature))
            hand._check_idle()
            if hand._needs_resync:
                hand.resync()
            text = f"{motor_prefix(self.motors)}LOOP"
            t = hand.transport
            t.reset_input()
            t.write(text.encode("ascii") + CR)
            timeout = hand.config.query_timeout_s
            echo = t.read_exact(len(text), timeout)
            if len(echo) < len(text):
                hand._timed_out(text, timeout, echo, what="echo")
            if echo != text.encode("ascii"):
                hand._garbled(text, echo, f"echo {echo!r} differs from the command")
            ack = t.read_exact(1, timeout)
            if ack != LOOP_ACK:
                if not ack:
                    hand._timed_out(text, timeout, echo, what="'*' acknowledgement")
                self._raise_loop_reply(text, ack, timeout)
            hand._realtime = self
            self._running = True
            self._thread = threading.Thread(target=self._run, name=f"bhand-rt-{hand.port}", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """End the loop: a last zero-velocity cycle, then Ctrl-C back to the
        prompt. Raises the loop's error, if it ended on one."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise HandStateError(f"real-time thread did not stop within {timeout} s")
        if self.error is not None:
            raise self.error

    @property
    def finishing(self) -> bool:
        """Stopping or failed, with the thread still leaving the loop."""
        return self._running and (self.error is not None or self._stop.is_set())

    def join(self, timeout: float | None = None) -> None:
        """Wait for the loop thread to end (after :meth:`stop` or a fault)."""
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def __enter__(self) -> "RealtimeSession":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self.stop()
        except HandError:
            if exc_type is None:
                raise

    # ------------------------------------------------------------ commands
    def set_velocity(self, velocity: float | Sequence[float] | Mapping[int, float]) -> tuple[int, ...]:
        """Command velocities in counts/s (positive closes), for all loop motors
        (a number or one per motor) or some (a mapping). Returns the bytes that
        will be sent. Refused if faster than ``max_velocity_counts_per_s``."""
        if not self.config.control_velocity:
            raise HandStateError("this loop has no velocity control (RealtimeConfig.control_velocity=False)")
        targets = self._per_motor(velocity, "velocity")
        cap = self.config.max_velocity_counts_per_s
        units = self.hand.units
        out = {}
        for m, v in targets.items():
            if not np.isfinite(v):
                raise HandCommandRefused(f"velocity of motor {m} is {v!r}")
            if cap is not None and abs(v) > cap:
                raise HandCommandRefused(f"velocity {v:g} counts/s of motor {m} exceeds the limit {cap:g}")
            b, saturated = units.velocity_to_byte(v, self.config.velocity_coefficient)
            if saturated:
                raise HandCommandRefused(
                    f"velocity {v:g} counts/s of motor {m} does not fit a velocity byte at LCVC "
                    f"{self.config.velocity_coefficient} (max {units.byte_to_velocity(127, self.config.velocity_coefficient):.0f})")
            out[m] = b
        self._raise_if_failed()
        with self._lock:
            for m, b in out.items():
                c = self._controls[m]
                self._controls[m] = MotorControl(b, c.gain, c.torque)
            return tuple(self._controls[m].velocity for m in self.motors)

    def set_velocity_rad(self, velocity: float | Sequence[float] | Mapping[int, float]) -> tuple[int, ...]:
        """:meth:`set_velocity` in rad/s of the inner links / spread."""
        targets = self._per_motor(velocity, "velocity")
        return self.set_velocity({m: v * self.hand.units.counts_per_rad(m) for m, v in targets.items()})

    def set_gain(self, gain: int | Sequence[int] | Mapping[int, int]) -> None:
        """Proportional gains (LCPG), 0..255."""
        if not self.config.control_gain:
            raise HandStateError("this loop has no gain control (RealtimeConfig.control_gain=False)")
        targets = self._per_motor(gain, "gain")
        for m, g in targets.items():
            if not (isinstance(g, (int, np.integer)) and 0 <= g <= 255):
                raise HandCommandRefused(f"gain of motor {m} must be an integer 0..255, got {g!r}")
        with self._lock:
            for m, g in targets.items():
                c = self._controls[m]
                self._controls[m] = MotorControl(c.velocity, int(g), c.torque)

    def set_torque(self, torque: int | Sequence[int] | Mapping[int, int]) -> None:
        """Torques (LCT), int16."""
        if not self.config.control_torque:
            raise HandStateError("this loop has no torque control (RealtimeConfig.control_torque=False)")
        targets = self._per_motor(torque, "torque")
        for m, t in targets.items():
            if not (isinstance(t, (int, np.integer)) and -32768 <= t <= 32767):
                raise HandCommandRefused(f"torque of motor {m} must be an int16, got {t!r}")
        with self._lock:
            for m, t in targets.items():
                c = self._controls[m]
                self._controls[m] = MotorControl(c.velocity, c.gain, int(t))

    # ---------------------------------------------------------------- loop
    def _raise_loop_reply(self, text: str, first: bytes, timeout: float) -> None:
        """The hand answered without ``*``: read to the prompt and raise the ERR."""
        hand = self.hand
        rest = hand.transport.read_until(PROMPT, timeout)
        raw = first + rest
        code = 0
        for line in raw.split(LINE_SEPARATOR):
            c = parse_err_line(line.replace(PROMPT.strip(), b""))
            if c is not None:
                code |= c
        if code:
            raise error_class(code)(f"BarrettHand answered ERR {code} to {text!r}: {describe_error(code)}",
                                     command=text, code=code, flags=HandErrorFlag(code & KNOWN_ERROR_BITS))
        hand._needs_resync = True
        raise HandProtocolError(f"{text!r}: expected {LOOP_ACK!r}, got {raw[-64:]!r}", command=text, received=raw)

    def _cycle(self, header: LoopHeader, controls: Mapping[int, MotorControl]) -> HandSample:
        t = self.hand.transport
        cfg = self.config
        frame = self.layout.encode_control(header, controls)
        t.write(frame)
        size = self.layout.feedback_size if header.has_feedback else 1
        block = t.read_exact(size, cfg.cycle_timeout_s)
        now = cfg.clock()
        if not block:
            raise HandTimeoutError(
                f"no real-time feedback from the BarrettHand on {self.hand.port} within {cfg.cycle_timeout_s} s "
                f"(cycle {self.cycles})", command="LOOP", timeout=cfg.cycle_timeout_s)
        if block[:1] != LOOP_ACK:
            # An ERR ends the loop at once; anything else is garbage on the line.
            self._raise_loop_reply(f"real-time block {frame!r}", block, cfg.cycle_timeout_s)
        if len(block) < size:
            raise HandProtocolError(
                f"short real-time block: {len(block)} of {size} bytes in {cfg.cycle_timeout_s} s "
                f"(cycle {self.cycles}): {block!r}", command="LOOP", received=block)
        fb = self.layout.decode_feedback(block) if header.has_feedback else None
        units = self.hand.units
        ms = self.motors

        def col(attr: str):
            if fb is None:
                return None
            vals = [getattr(fb.motors[m], attr) for m in ms]
            return None if any(v is None for v in vals) else tuple(vals)

        vel = col("velocity")
        delta = col("delta_position")
        cmd_bytes = tuple(controls[m].velocity for m in ms) if cfg.control_velocity and header.has_control else None
        sample = HandSample(
            t=now, cycle=self.cycles, motors=ms, position=col("position"),
            velocity=None if vel is None else tuple(units.feedback_velocity(v, cfg.feedback_velocity_coefficient) for v in vel),
            strain=col("strain"),
            delta_position=None if delta is None else tuple(d * cfg.delta_position_coefficient for d in delta),
            breakaway=col("breakaway"), analog=col("analog"),
            temperature_c=None if fb is None else fb.temperature,
            command_velocity=None if cmd_bytes is None else tuple(
                units.byte_to_velocity(b, cfg.velocity_coefficient) for b in cmd_bytes),
            command_bytes=cmd_bytes,
            period_s=0.0 if self._last_t is None else now - self._last_t,
        )
        return sample

    def _run(self) -> None:
        cfg = self.config
        header = LoopHeader.CONTROL_FEEDBACK if self.layout.has_control else LoopHeader.FEEDBACK_ONLY
        period = None if cfg.rate_hz is None else 1.0 / cfg.rate_hz
        next_t = time.monotonic()
        hand = self.hand
        try:
            while not self._stop.is_set():
                with self._lock:
                    controls = dict(self._controls)
                self._deliver(self._cycle(header, controls), self.on_sample)
                if period is not None:
                    next_t += period
                    delay = next_t - time.monotonic()
                    if delay > 0:
                        self._stop.wait(delay)
                    else:
                        next_t = time.monotonic()   # overrun: do not try to catch up
            # Leave the motors still before leaving the loop.
            if self.layout.has_control:
                zero = {m: MotorControl(0, c.gain, 0) for m, c in controls.items()}
                self._deliver(self._cycle(header, zero), self.on_sample)
            self._leave_loop()
        except BaseException as e:  # the loop thread must record every fault
            self.error = e
            if not isinstance(e, HandConnectionError):
                try:
                    self._leave_loop()
                except HandError:
                    hand._needs_resync = True
            if self.on_error is not None:
                try:
                    self.on_error(e)
                except Exception:
                    pass
        finally:
            self._running = False
            if hand._realtime is self:
                hand._realtime = None

    def _leave_loop(self) -> None:
        """Ctrl-C at a block boundary, then the prompt."""
        t = self.hand.transport
        t.write(CTRL_C)
        got = t.read_until(PROMPT, self.hand.config.query_timeout_s)
        if not got.endswith(PROMPT):
            self.hand._needs_resync = True
            raise HandTimeoutError(f"no prompt after leaving the real-time loop (got {got[-32:]!r})",
                                   command="Ctrl-C", timeout=self.hand.config.query_timeout_s, received=got)
