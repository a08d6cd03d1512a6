"""BarrettHand BH8-262 driver, supervisory mode over serial (thesis §2.6, App. B.4.3).

In supervisory mode the hand runs its own trapezoidal position loops; the
host sends high-level ASCII commands and gets an answer once the motion has
ended (reached, or stalled on an obstacle). One exchange (barrett_protocol.md §11)::

    host → hand   <prefix><COMMAND> [args]\\r
    hand → host   the echo of every character (not of the CR)
                  [\\n\\r<data line> | \\n\\rERR <n>] ...
                  \\n\\r=>\\x20                      (the prompt)

The driver checks the echo, waits for the prompt with BHAPI's long timeouts
(15 s + 50 ms/byte for commands that move; HI longer), decodes ``ERR <n>`` into
exceptions, and after a garbled reply resynchronises (bare CR, then Ctrl-C,
each time waiting for a prompt and for the line to go quiet) before raising.
Unsafe input (a position outside the hand's range, a control character in a
command, a malformed B.4.3 packet) is refused before anything is written.

Example::

    with BarrettHand("/dev/ttyUSB0") as hand:
        hand.initialize()                 # HI
        hand.move_to([9000, 9000, 9000, 0])
        hand.torque_close("G", max_torque=600)
        print(hand.positions(), hand.strain())
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from .base import HandDriver
from .errors import (
    HandAbortedError, HandCommandError, HandCommandRefused, HandConnectionError, HandError,
    HandNotInitializedError, HandOverTemperatureError, HandPositionError, HandProtocolError,
    HandStateError, HandTimeoutError,
)
from .packet import decode_hand_command_packet
from .protocol import (
    ALL_MOTORS, BANNER_TEXT, BAUD_RATES, BLOCKING_COMMANDS, CR, CTRL_C, DEFAULT_BAUD, KNOWN_ERROR_BITS, LINE_SEPARATOR, PROMPT, HandErrorFlag, MotorSpec,
    describe_error, error_class, motor_prefix, parse_err_line, parse_motors, split_command,
)
from .realtime import RealtimeSession
from .transport import ByteTransport, SerialTransport
from .units import HandUnits

if TYPE_CHECKING:  # pragma: no cover
    from .realtime import RealtimeConfig

_PROPERTY_NAME = re.compile(r"[A-Z][A-Z0-9]{0,7}")
_QUERY_COMMANDS = frozenset({"FGET", "PGET"})   # safe to send again after a garbled reply


@dataclass(frozen=True)
class SerialHandConfig:
    """Link and timing settings. The timeouts are BHAPI's by default; tests use short ones."""

    baudrate: int = DEFAULT_BAUD          # the hand's rate after power-up (§11)
    move_timeout_s: float = 15.0          # BHAPI: commands that block until the motion ends
    init_timeout_s: float = 30.0          # HI moves every motor to its limits in turn
    per_byte_timeout_s: float = 0.05      # BHAPI: + 50 ms per byte of the command
    query_timeout_s: float = 2.0          # answers that need no motion (FGET, FSET, PGET, T, echo)
    resync_timeout_s: float = 1.0         # wait for a prompt after each resync attempt
    resync_attempts: int = 4              # CR, Ctrl-C, CR, Ctrl-C
    quiet_s: float = 0.05                 # the line must be silent this long after a resync
    baud_settle_s: float = 1.0            # BHAPI: wait 1 s after switching the rate
    reset_timeout_s: float = 15.0         # RESET: reboot and banner
    query_retries: int = 1                # FGET/PGET are sent again after a garbled reply
    sync_on_connect: bool = True          # Ctrl-C + prompt when the port is opened (as BHD)
    units: HandUnits = field(default_factory=HandUnits.from_description)  # ranges from the robot description

    def __post_init__(self) -> None:
        if self.baudrate not in BAUD_RATES:
            raise HandCommandRefused(f"baudrate {self.baudrate} is not one of {BAUD_RATES}")
        for name in ("move_timeout_s", "init_timeout_s", "query_timeout_s", "resync_timeout_s",
                     "reset_timeout_s"):
            if not getattr(self, name) > 0:
                raise HandCommandRefused(f"SerialHandConfig.{name} must be positive")
        if self.resync_attempts < 1:
            raise HandCommandRefused("SerialHandConfig.resync_attempts must be at least 1")


@dataclass(frozen=True)
class Reply:
    """One supervisory exchange: what was sent and the hand's data lines."""

    command: str
    lines: tuple[str, ...]
    elapsed_s: float
    raw: bytes = b""

    def integers(self) -> tuple[int, ...]:
        """The data lines read as space-separated integers (FGET, PGET)."""
        out: list[int] = []
        for line in self.lines:
            for tok in line.split():
                out.append(int(tok))
        return tuple(out)


def _check_text(text: str) -> str:
    if not isinstance(text, str):
        raise HandCommandRefused(f"hand command must be a str, got {type(text).__name__}")
    for i, ch in enumerate(text):
        if not (" " <= ch <= "~"):
            raise HandCommandRefused(
                f"hand command {text!r}: character {i} ({ch!r}) is not printable ASCII; "
                "a CR, LF or Ctrl-C inside a command would split or abort it")
    return text


class BarrettHand(HandDriver):
    """A BH8-262 on a serial port (or any :class:`ByteTransport`). Thread-safe:
    one exchange at a time. Supervisory commands are refused while a real-time
    session runs (the line then carries binary blocks)."""

    def __init__(self, port: str | ByteTransport, config: SerialHandConfig | None = None) -> None:
        self.config = config or SerialHandConfig()
        self.units = self.config.units
        self._transport = port if isinstance(port, ByteTransport) else SerialTransport(port, self.config.baudrate)
        self._lock = threading.RLock()
        self._realtime: "RealtimeSession | None" = None
        self._needs_resync = False
        self.last_reply: Reply | None = None
        if self.config.sync_on_connect:
            try:
                self.resync(first=CTRL_C)
            except BaseException:
                self._transport.close()
                raise

    # ------------------------------------------------------------------ link
    @property
    def port(self) -> str:
        return self._transport.name

    @property
    def transport(self) -> ByteTransport:
        return self._transport

    @property
    def baudrate(self) -> int:
        return self._transport.baudrate

    def disconnect(self) -> None:
        """Stop a real-time session, if any, and close the port."""
        session = self._realtime
        if session is not None:
            try:
                session.stop()
            except HandError:
                pass  # closing anyway; the session keeps its error
        with self._lock:
            self._transport.close()

    def _check_idle(self) -> None:
        if not self._transport.is_open:
            raise HandStateError(f"the hand's port {self.port} is closed")
        rt = self._realtime
        if rt is not None and rt.finishing:
            # A stopped or failed loop is still leaving LOOP (Ctrl-C, prompt): let it finish.
            rt.join(self.config.query_timeout_s + rt.config.cycle_timeout_s + 1.0)
        if rt is not None and rt.running:
            raise HandStateError("a real-time session is running; stop it before supervisory commands")

    # -------------------------------------------------------- resynchronise
    def resync(self, *, first: bytes = CR) -> None:
        """Bring the hand back to its prompt and the line to silence.

        Sends a bare CR (clears errors) or Ctrl-C (aborts a command or the
        real-time loop), alternating, until a prompt arrives and the line stays
        quiet for ``quiet_s``. Raises :class:`HandTimeoutError` if no attempt
        brings a prompt (the hand is off, at another baud rate, or muted)."""
        cfg = self.config
        keys = (first, CTRL_C if first == CR else CR)
        with self._lock:
            received = bytearray()
            for attempt in range(cfg.resync_attempts):
                self._transport.reset_input()
                self._transport.write(keys[attempt % 2])
                got = self._transport.read_until(PROMPT, cfg.resync_timeout_s)
                received += got
                if got.endswith(PROMPT):
                    tail = self._transport.drain(cfg.quiet_s, cfg.resync_timeout_s)
                    received += tail
                    # Anything after the prompt must itself end with one (the
                    # answer to an earlier key); else the hand is still talking.
                    if not tail or tail.endswith(PROMPT):
                        self._needs_resync = False
                        return
            self._needs_resync = True
            raise HandTimeoutError(
                f"BarrettHand on {self.port} did not return to its prompt after {cfg.resync_attempts} "
                f"attempts (CR / Ctrl-C, {cfg.resync_timeout_s:g} s each); is it powered, at "
                f"{self.baudrate} baud, and connected? received {bytes(received[-64:])!r}",
                timeout=cfg.resync_timeout_s, received=bytes(received))

    # ------------------------------------------------------------- commands
    def _timeout_for(self, name: str, text: str) -> float:
        cfg = self.config
        base = cfg.init_timeout_s if name == "HI" else cfg.move_timeout_s if name in BLOCKING_COMMANDS \
            else cfg.query_timeout_s
        return base + cfg.per_byte_timeout_s * (len(text) + 1)

    def command(self, text: str, *, timeout: float | None = None) -> Reply:
        """Send one supervisory command and return the hand's answer.

        ``LOOP`` is refused (use :meth:`realtime`); ``RESET`` and ``PSET BAUD``
        are routed to :meth:`reset` and :meth:`set_baudrate`, which also switch
        the host's rate. Raises :class:`HandCommandError` (or a subclass) on
        ``ERR <n>``, :class:`HandTimeoutError`, :class:`HandProtocolError`
        (after resynchronising) and :class:`HandConnectionError`."""
        text = _check_text(text).strip()
        parsed = split_command(text)
        if parsed is not None:
            if parsed.name == "LOOP":
                raise HandCommandRefused("LOOP switches the line to binary blocks; use BarrettHand.realtime()")
            if parsed.name == "RESET" and not parsed.prefix and not parsed.args:
                return self.reset()
            if parsed.name == "PSET" and not parsed.prefix and parsed.args[:1] == ("BAUD",):
                if len(parsed.args) != 2 or not parsed.args[1].isdigit():
                    raise HandCommandRefused(f"{text!r}: PSET BAUD takes one value, the baud rate / 100")
                self.set_baudrate(int(parsed.args[1]) * 100)
                return Reply(text, (), 0.0)
        name = parsed.name if parsed is not None else ""
        with self._lock:
            self._check_idle()
            if self._needs_resync:
                self.resync()
            if timeout is None:
                timeout = self._timeout_for(name, text)
            retries = self.config.query_retries if name in _QUERY_COMMANDS else 0
            while True:
                try:
                    reply = self._exchange(text, timeout)
                    break
                except HandProtocolError as e:
                    if retries <= 0 or not e.resynchronized:
                        raise
                    retries -= 1
            self.last_reply = reply
            return reply

    def send_raw_command(self, packet: bytes) -> Reply:
        """Forward a thesis B.4.3 hand command UDP packet (31 ASCII bytes + CR).

        Raises :class:`HandPacketError` for a malformed packet (wrong length,
        no final CR, non-ASCII or control bytes); nothing is sent then."""
        return self.command(decode_hand_command_packet(packet))

    def _exchange(self, text: str, timeout: float) -> Reply:
        """Write ``text`` + CR, check the echo, read to the prompt, decode."""
        t = self._transport
        sent = text.encode("ascii")
        t.reset_input()     # stale bytes would be taken for the echo
        t0 = time.monotonic()
        t.write(sent + CR)
        echo_timeout = self.config.query_timeout_s + self.config.per_byte_timeout_s * len(sent)
        echo = t.read_exact(len(sent), echo_timeout)
        if len(echo) < len(sent):
            self._timed_out(text, echo_timeout, echo, what="echo")
        if echo != sent:
            self._garbled(text, echo, f"echo {echo!r} differs from the command")
        remaining = max(0.0, timeout - (time.monotonic() - t0))
        body = t.read_until(PROMPT, remaining)
        if not body.endswith(PROMPT):
            self._timed_out(text, timeout, echo + body, what="prompt")
        elapsed = time.monotonic() - t0
        raw = echo + body
        lines: list[str] = []
        err = 0
        for chunk in body[: -len(PROMPT)].split(LINE_SEPARATOR):
            line = chunk.strip(b" \r\n")
            if not line:
                continue
            if any(b < 0x20 or b > 0x7E for b in line):
                self._garbled(text, raw, f"reply line {line!r} is not printable ASCII")
            code = parse_err_line(line)
            if code is not None:
                err |= code
            elif line.startswith(b"ERR"):
                self._garbled(text, raw, f"malformed error line {line!r}")
            else:
                lines.append(line.decode("ascii"))
        if err:
            cls = error_class(err)
            raise cls(f"BarrettHand answered ERR {err} to {text!r}: {describe_error(err)}",
                      command=text, code=err, flags=HandErrorFlag(err & KNOWN_ERROR_BITS))
        return Reply(text, tuple(lines), elapsed, raw)

    def _timed_out(self, text: str, timeout: float, received: bytes, *, what: str) -> None:
        # Abort whatever the hand may still be doing (a move past our
        # deadline must not go on unattended) and resync before the next command.
        self._needs_resync = True
        try:
            self._transport.write(CTRL_C)
        except HandConnectionError:
            pass
        raise HandTimeoutError(
            f"BarrettHand on {self.port} gave no {what} for {text!r} within {timeout:.3g} s "
            f"(received {received[-64:]!r}); sent Ctrl-C to abort it",
            command=text, timeout=timeout, received=received)

    def _garbled(self, text: str, received: bytes, why: str) -> None:
        received += self._transport.drain(self.config.quiet_s, self.config.resync_timeout_s)
        try:
            self.resync()
            ok = True
        except HandTimeoutError:
            ok = False
        raise HandProtocolError(
            f"garbled reply from the BarrettHand to {text!r}: {why}; "
            + ("resynchronised with the prompt" if ok else "could not resynchronise"),
            command=text, received=received, resynchronized=ok)

    # ---------------------------------------------------------- properties
    @staticmethod
    def _check_property(name: str) -> str:
        up = str(name).upper()
        if not _PROPERTY_NAME.fullmatch(up):
            raise HandCommandRefused(f"bad property name {name!r}: letters and digits, starting with a letter")
        return up

    @staticmethod
    def _check_value(name: str, value: Any) -> int:
        if isinstance(value, bool):
            return int(value)
        if isinstance(value, (int, np.integer)):
            return int(value)
        raise HandCommandRefused(f"property {name} takes an integer value, got {value!r}")

    def fset(self, motors: MotorSpec, values: Mapping[str, int] | None = None, **kw: int) -> Reply:
        """Set motor properties: ``hand.fset("G", MT=600, TSTOP=100)``
        sends ``GFSET MT 600 TSTOP 100``."""
        ms = parse_motors(motors)
        items = {**(values or {}), **kw}
        if not items:
            raise HandCommandRefused("fset needs at least one property")
        parts = [f"{self._check_property(k)} {self._check_value(k, v)}" for k, v in items.items()]
        return self.command(f"{motor_prefix(ms)}FSET " + " ".join(parts))

    def fget(self, motors: MotorSpec, name: str) -> tuple[int, ...]:
        """One motor property, one value per motor in motor order."""
        ms = parse_motors(motors)
        prop = self._check_property(name)
        text = f"{motor_prefix(ms)}FGET {prop}"
        return self._integers(text, len(ms))

    def pset(self, name: str, value: int) -> Reply:
        """Set a global property (``PSET LFT 1``). BAUD goes through :meth:`set_baudrate`."""
        prop = self._check_property(name)
        if prop == "BAUD":
            self.set_baudrate(self._check_value(prop, value) * 100)
            return Reply(f"PSET BAUD {value}", (), 0.0)
        return self.command(f"PSET {prop} {self._check_value(prop, value)}")

    def pget(self, name: str) -> int:
        (value,) = self._integers(f"PGET {self._check_property(name)}", 1)
        return value

    def _integers(self, text: str, count: int) -> tuple[int, ...]:
        for attempt in range(self.config.query_retries + 1):
            reply = self.command(text)
            try:
                values = reply.integers()
            except ValueError:
                values = ()
            if len(values) == count:
                return values
            with self._lock:  # a reply that parsed but is not numbers: garbage on the line
                try:
                    self.resync()
                    ok = True
                except HandTimeoutError:
                    ok = False
            if attempt == self.config.query_retries or not ok:
                raise HandProtocolError(
                    f"{text!r}: expected {count} integer(s), got lines {reply.lines!r}",
                    command=text, received=reply.raw, resynchronized=ok)
        raise AssertionError("unreachable")

    # --------------------------------------------------------------- motion
    def initialize(self, motors: MotorSpec = None) -> Reply:
        """HI: initialise and find the limits (needed after every firmware load, thesis B.5.3)."""
        ms = parse_motors(motors)
        return self.command("HI" if ms == ALL_MOTORS else f"{motor_prefix(ms)}HI")

    def open_hand(self, motors: MotorSpec = "G") -> Reply:
        """O: open to the open target OT (trapezoidal, MOV)."""
        return self.command(f"{motor_prefix(parse_motors(motors))}O")

    def close_hand(self, motors: MotorSpec = "G") -> Reply:
        """C: close to the close target CT, stopping on an obstacle (MCV)."""
        return self.command(f"{motor_prefix(parse_motors(motors))}C")

    def torque_close(self, motors: MotorSpec = "G", max_torque: int | None = None) -> Reply:
        """TC: close at MCV until the fingers stall, with the motor torque
        limited by MT (set first when ``max_torque`` is given)."""
        ms = parse_motors(motors)
        if max_torque is not None:
            self.fset(ms, MT=max_torque)
        return self.command(f"{motor_prefix(ms)}TC")

    def torque_open(self, motors: MotorSpec = "G", max_torque: int | None = None) -> Reply:
        """TO: open at MOV until the motors stall at the open stops."""
        ms = parse_motors(motors)
        if max_torque is not None:
            self.fset(ms, MT=max_torque)
        return self.command(f"{motor_prefix(ms)}TO")

    def move_to(self, positions: int | Sequence[int] | Mapping[int, int], motors: MotorSpec = None) -> Reply:
        """M: trapezoidal moves to positions in counts, all motors together.

        One value moves every motor there (``GM 9000``); different values are
        set as each motor's default position DP first, then one ``M`` moves
        them at once. Positions outside the hand's range are refused."""
        targets = self._targets(positions, motors)
        values = set(targets.values())
        prefix = motor_prefix(tuple(targets))
        if len(values) == 1:
            return self.command(f"{prefix}M {values.pop()}")
        for m, p in targets.items():
            self.fset((m,), DP=p)
        return self.command(f"{prefix}M")

    def move_to_rad(self, angles: float | Sequence[float] | Mapping[int, float], motors: MotorSpec = None) -> Reply:
        """:meth:`move_to` with inner-link / spread angles in radians."""
        if isinstance(angles, Mapping):
            counts = {m: self.units.to_counts(m, a) for m, a in angles.items()}
        else:
            ms = parse_motors(motors)
            seq = [angles] * len(ms) if np.isscalar(angles) else list(angles)
            if len(seq) != len(ms):
                raise HandCommandRefused(f"{len(seq)} angles for motors {ms}")
            counts = {m: self.units.to_counts(m, a) for m, a in zip(ms, seq)}
        return self.move_to(counts)

    def _targets(self, positions, motors) -> dict[int, int]:
        if isinstance(positions, Mapping):
            if motors is not None:
                raise HandCommandRefused("give motors either as the mapping's keys or as 'motors', not both")
            ms = parse_motors(list(positions))
            targets = {m: positions[m] for m in ms}
        else:
            ms = parse_motors(motors)
            if isinstance(positions, (int, np.integer)) and not isinstance(positions, bool):
                targets = {m: int(positions) for m in ms}
            else:
                seq = list(positions)
                if len(seq) != len(ms):
                    raise HandCommandRefused(f"{len(seq)} positions for motors {ms}")
                targets = dict(zip(ms, seq))
        return {m: self.units.check_counts(m, p) for m, p in targets.items()}

    def step_close(self, motors: MotorSpec = "G", counts: int | None = None) -> Reply:
        """IC: close by ``counts`` (default: the motor's step DS)."""
        return self._step("IC", motors, counts)

    def step_open(self, motors: MotorSpec = "G", counts: int | None = None) -> Reply:
        """IO: open by ``counts`` (default: the motor's step DS)."""
        return self._step("IO", motors, counts)

    def _step(self, name: str, motors: MotorSpec, counts: int | None) -> Reply:
        ms = parse_motors(motors)
        if counts is None:
            return self.command(f"{motor_prefix(ms)}{name}")
        if isinstance(counts, bool) or not isinstance(counts, (int, np.integer)):
            raise HandCommandRefused(f"step must be integer counts, got {counts!r}")
        limit = min(self.units.max_counts(m) for m in ms)
        if not 0 < counts <= limit:
            raise HandCommandRefused(f"step {counts} outside 1..{limit} counts for motors {ms}")
        return self.command(f"{motor_prefix(ms)}{name} {int(counts)}")

    def velocity_close(self, motors: MotorSpec, counts_per_s: float, max_torque: int | None = None) -> Reply:
        """Close at a set velocity until the motors stall: MCV, then TC.

        (Supervisory mode has no open-ended velocity command; for streamed
        velocities use :meth:`realtime`.) MCV is in the loop's velocity units
        (``units.rt_command_counts_per_s`` per unit)."""
        return self._velocity_move("MCV", "TC", motors, counts_per_s, max_torque)

    def velocity_open(self, motors: MotorSpec, counts_per_s: float, max_torque: int | None = None) -> Reply:
        """Open at a set velocity until the open stops: MOV, then TO."""
        return self._velocity_move("MOV", "TO", motors, counts_per_s, max_torque)

    def _velocity_move(self, prop: str, cmd: str, motors: MotorSpec, counts_per_s: float,
                       max_torque: int | None) -> Reply:
        ms = parse_motors(motors)
        if not np.isfinite(counts_per_s) or counts_per_s <= 0:
            raise HandCommandRefused(f"velocity must be a positive number of counts/s, got {counts_per_s!r}")
        unit = int(round(counts_per_s / self.units.rt_command_counts_per_s))
        if not 1 <= unit <= 255:
            raise HandCommandRefused(
                f"velocity {counts_per_s:g} counts/s is {unit} {prop} units; the hand takes 1..255 "
                f"({self.units.rt_command_counts_per_s:.4g} counts/s each)")
        props: dict[str, int] = {prop: unit}
        if max_torque is not None:
            props["MT"] = max_torque
        self.fset(ms, props)
        return self.command(f"{motor_prefix(ms)}{cmd}")

    def stop(self, motors: MotorSpec = None) -> Reply:
        """T: motors off (idle). The fingers are not back-drivable, so they stay put."""
        return self.command(f"{motor_prefix(parse_motors(motors))}T")

    def home(self, motors: MotorSpec = None) -> Reply:
        """HOME: move to the home (open) position; ``GHOME`` / ``SHOME``."""
        return self.command(f"{motor_prefix(parse_motors(motors))}HOME")

    # ------------------------------------------------------------- queries
    def positions(self, motors: MotorSpec = None) -> np.ndarray:
        """Motor positions in counts (FGET P)."""
        return np.array(self.fget(motors, "P"), dtype=int)

    def strain(self, motors: MotorSpec = "G") -> np.ndarray:
        """Raw strain-gauge values of the fingers (FGET SG)."""
        return np.array(self.fget(motors, "SG"), dtype=int)

    def temperature(self) -> float:
        """Hand temperature in °C (PGET TEMP, tenths of a degree as BHAPI reads it)."""
        return self.pget("TEMP") / 10.0

    def is_initialized(self, motors: MotorSpec = None) -> bool:
        """Status S is 0 on every motor once HI has run (as BHD checks it)."""
        return all(s == 0 for s in self.fget(motors, "S"))

    # ----------------------------------------------------------- link state
    def set_baudrate(self, baud: int) -> None:
        """Switch hand and host to ``baud`` (§11: PSET BAUD <baud/100>, switch
        the host, wait ``baud_settle_s``, then a bare CR must bring the prompt)."""
        if baud not in BAUD_RATES:
            raise HandCommandRefused(f"baud rate {baud} is not one the hand accepts {BAUD_RATES}")
        text = f"PSET BAUD {baud // 100}"
        with self._lock:
            self._check_idle()
            if self._needs_resync:
                self.resync()
            old = self._transport.baudrate
            t = self._transport
            t.reset_input()
            t.write(text.encode("ascii") + CR)
            timeout = self.config.query_timeout_s + self.config.per_byte_timeout_s * len(text)
            echo = t.read_exact(len(text), timeout)
            if echo != text.encode("ascii"):
                if len(echo) < len(text):
                    self._timed_out(text, timeout, echo, what="echo")
                self._garbled(text, echo, f"echo {echo!r} differs from the command")
            t.set_baudrate(baud)
            time.sleep(self.config.baud_settle_s)
            try:
                self.resync(first=CR)
            except HandTimeoutError as e:
                # The hand did not follow: go back to the old rate so the link is usable.
                t.set_baudrate(old)
                try:
                    self.resync(first=CR)
                    where = f"the hand still answers at {old} baud"
                except HandTimeoutError:
                    where = "the hand answers at neither rate"
                raise HandTimeoutError(f"no prompt at {baud} baud after {text!r}; {where}",
                                       command=text, timeout=e.timeout, received=e.received) from e

    def reset(self) -> Reply:
        """RESET: reboot the hand. It comes back at 9600 baud with a banner
        containing "BarrettHand Firmware", and needs HI again."""
        text = "RESET"
        with self._lock:
            self._check_idle()
            t = self._transport
            t.reset_input()
            t0 = time.monotonic()
            t.write(text.encode("ascii") + CR)
            echo = t.read_exact(len(text), self.config.query_timeout_s)
            if echo != text.encode("ascii"):
                if len(echo) < len(text):
                    self._timed_out(text, self.config.query_timeout_s, echo, what="echo")
                self._garbled(text, echo, f"echo {echo!r} differs from the command")
            if t.baudrate != DEFAULT_BAUD:
                t.set_baudrate(DEFAULT_BAUD)
            body = t.read_until(PROMPT, self.config.reset_timeout_s)
            if not body.endswith(PROMPT):
                self._timed_out(text, self.config.reset_timeout_s, body, what="banner and prompt")
            if BANNER_TEXT not in body:
                self._garbled(text, body, f"no {BANNER_TEXT.decode()!r} banner after RESET")
            lines = tuple(l.strip().decode("ascii", "replace") for l in body[: -len(PROMPT)].split(LINE_SEPARATOR)
                          if l.strip())
            self._needs_resync = False
            return Reply(text, lines, time.monotonic() - t0, echo + body)

    # ----------------------------------------------------------- real time
    def realtime(self, config: "RealtimeConfig | None" = None, **kwargs: Any) -> "RealtimeSession":
        """Enter real-time mode and start the loop thread (see :mod:`.realtime`)."""
        session = RealtimeSession(self, config, **kwargs)
        session.start()
        return session
