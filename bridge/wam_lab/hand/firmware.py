"""Emulated BH8-262 firmware: the supervisory command interpreter, its moves
(:mod:`.motion`'s, which the BH8-280's pucks run too) and the real-time LOOP,
over a :class:`HandModel`.

This is a byte-in / byte-out state machine with its own simulated clock and no
I/O: :class:`~wam_lab.hand.emulator.HandEmulator` puts it on a
pseudo-terminal and paces it at the baud rate. What it answers follows
barrett_protocol.md §11 (echo, ``\\n\\r``-separated lines, ``ERR <n>`` bitmask,
prompt ``\\n\\r=> ``, ``*`` in LOOP, the byte layouts of :class:`LoopLayout`).

Where the notes do not say (§14: no full property list with units), the
emulator makes a choice and says so here:

* property set, ranges and defaults: :data:`MOTOR_PROPERTIES` and
  :data:`GLOBAL_PROPERTIES`; velocities (MCV, MOV) are in the loop's velocity
  units (``units.rt_command_counts_per_s`` per unit); MT is 0..1023 of full
  motor torque; TSTOP is the stall time in ms; HSG stops a closing motor
  whose strain reaches it;
* FSET applies all its pairs or none; FGET of several properties answers one
  line per property, the values of each line in motor order;
* no prefix addresses the whole hand; ``G`` the fingers, ``S``/``4`` the spread;
* a moving command on a motor that has not had HI answers ERR 4; a hot hand
  (above ``over_temperature_c``) answers ERR 8192 to moving commands;
* Ctrl-C during a move stops it and answers ERR 16384; at the prompt it
  answers a fresh prompt; in LOOP (at a block boundary) it ends the loop;
* a move that stalls short of its target ends quietly (as C does on an
  object) unless ``err_on_unreachable``, then ERR 16;
* after PSET BAUD the hand switches at once and answers nothing until the
  host's next CR (at the new rate);
* the real-time header ``c`` and ``a`` are acknowledged with a lone ``*``;
  ``LFDPD`` is stored but changes nothing;
* RESET: a banner containing "BarrettHand Firmware", 9600 baud, properties
  from the emulated EEPROM, and every motor needs HI again.
"""

from __future__ import annotations

import collections
import math
import re
from dataclasses import dataclass, field
from typing import Callable

from wam_bridge.hand.protocol import (
    ALL_MOTORS, BANNER_TEXT, BAUD_RATES, DEFAULT_BAUD, FINGERS, GLOBAL_COMMANDS, LINE_SEPARATOR,
    LOOP_ACK, MOTOR_COMMANDS, PROMPT, SPREAD, HandErrorFlag, LoopFeedback, LoopHeader, LoopLayout,
    MotorControl, MotorFeedback, MotorLoopFlags, split_command,
)

from .model import HandModel, PlantState
from .motion import Seek, Trapezoid, outcome

E = HandErrorFlag
MT_FULL = 1023


@dataclass(frozen=True)
class PropertySpec:
    """One emulated property: range and default for fingers / spread."""

    name: str
    lo: int
    hi: int | None                 # None: the motor's position range
    finger: int
    spread: int
    writable: bool = True
    doc: str = ""
    allowed: tuple[int, ...] | None = None


def _p(name, lo, hi, finger, spread=None, writable=True, doc="", allowed=None):
    return PropertySpec(name, lo, hi, finger, finger if spread is None else spread, writable, doc, allowed)


MOTOR_PROPERTIES: dict[str, PropertySpec] = {s.name: s for s in (
    _p("P", -32768, 32767, 0, writable=False, doc="present position, counts"),
    _p("S", 0, 65535, 4, writable=False, doc="status: 0 = initialised (as BHD reads it), 4 = needs HI"),
    _p("SG", 0, 255, 0, writable=False, doc="strain gauge, raw"),
    _p("DP", 0, None, 8750, 1575, doc="default position for M, counts"),
    _p("DS", 1, None, 2500, 525, doc="default step for IC/IO, counts"),
    _p("OT", 0, None, 0, 0, doc="open target, counts"),
    _p("CT", 0, None, 17500, 3150, doc="close target, counts"),
    _p("MCV", 1, 255, 100, 50, doc="max close velocity, loop velocity units"),
    _p("MOV", 1, 255, 100, 50, doc="max open velocity, loop velocity units"),
    _p("MT", 0, MT_FULL, MT_FULL, doc="max torque, of 1023"),
    _p("TSTOP", 0, 65535, 100, doc="stall time before a move ends, ms"),
    _p("HOLD", 0, 1, 0, 1, doc="hold position after a move"),
    _p("HSG", 0, 255, 255, doc="strain that stops a closing motor"),
    _p("LCV", 0, 1, 0), _p("LCVC", 1, 255, 1), _p("LCPG", 0, 1, 0), _p("LCT", 0, 1, 0),
    _p("LFV", 0, 1, 0), _p("LFVC", 1, 255, 1), _p("LFS", 0, 1, 0), _p("LFAP", 0, 1, 0),
    _p("LFDP", 0, 1, 0), _p("LFDPC", 1, 255, 1), _p("LFBP", 0, 1, 0), _p("LFAIN", 0, 1, 0),
)}

GLOBAL_PROPERTIES: dict[str, PropertySpec] = {s.name: s for s in (
    _p("BAUD", 6, 384, 96, doc="baud rate / 100", allowed=tuple(b // 100 for b in BAUD_RATES)),
    _p("LFT", 0, 1, 0, doc="loop feedback carries the temperature"),
    _p("LFDPD", 0, 1, 0, doc="stored only"),
    _p("TEMP", -1000, 2000, 300, writable=False, doc="temperature, tenths of °C"),
)}

_INT = re.compile(r"[-+]?\d{1,6}")


@dataclass(frozen=True)
class FirmwareConfig:
    """Behaviour of the emulated firmware (simulated seconds)."""

    version: str = "4.4.3"
    reset_duration_s: float = 0.5             # RESET reboot time before the banner
    accel_counts_per_s2: float = 200000.0     # trapezoid acceleration (chosen)
    position_gain_per_s: float = 30.0         # tracking gain of the trapezoid follower (chosen)
    position_tolerance_counts: float = 0.5    # a move has arrived within this (so P reads the target)
    settle_timeout_s: float = 1.0             # after the profile, give up waiting for the tolerance
    err_on_unreachable: bool = False          # a stalled position move answers ERR 16
    over_temperature_c: float = 65.0          # moving commands answer ERR 8192 above this
    temperature_c: float = 30.0
    rt_nominal_gain: int = 32                 # LCPG value at which the velocity lag is the model's own
    analog_input: int = 0                     # LFAIN reading
    init_close_counts: int = 2000             # HI: close this far after finding the open stop, then reopen
    initialized: bool = False                 # start as if HI had run (tests)
    max_line: int = 255                       # longer lines answer ERR 1024


@dataclass(frozen=True)
class OutputChunk:
    """Bytes for the host, the hand's baud rate they go out at, and what they are
    ("echo", "reply", "rt", "banner") so the line layer can pace or corrupt them."""

    data: bytes
    baud: int
    kind: str


# ---------------------------------------------------------------- controllers

class _Controller:
    done = True
    outcome = "idle"
    closing = False

    def velocity(self, dt: float, p: float, stalled: bool, strain: int) -> float:
        return 0.0


class _Hold(_Controller):
    """Motor idle: the fingers are not back-drivable, so position stays."""


class _Move(_Controller):
    """A position move (:class:`~.motion.Trapezoid`) or a move until stalled
    (:class:`~.motion.Seek`) of motor ``m`` (0-based), ended by the motor's
    HSG and TSTOP (:func:`~.motion.outcome`)."""

    def __init__(self, move: Trapezoid | Seek, fw: "HandFirmware", m: int) -> None:
        self.move, self.fw, self.m = move, fw, m
        self.closing = move.closing
        self.done = False
        self.outcome = "moving"

    def velocity(self, dt: float, p: float, stalled: bool, strain: int) -> float:
        if self.done:
            return 0.0
        mv, fw = self.move, self.fw
        v = mv.velocity(dt, p)
        props = fw.motor_props[self.m]
        end = outcome(mv, dt=dt, p=p, stalled=stalled, strain=strain, strain_limit=props["HSG"],
                      tstop_s=props["TSTOP"] / 1000.0, tolerance=fw.config.position_tolerance_counts,
                      spread=self.m == SPREAD - 1, settle_timeout_s=fw.config.settle_timeout_s)
        if end is not None:
            self.done, self.outcome = True, end
            return 0.0
        return v


class _Realtime(_Controller):
    """Velocity (and gain, torque) streamed by the LOOP."""

    def __init__(self) -> None:
        self.v = 0.0
        self.gain: int | None = None
        self.torque: int | None = None


@dataclass
class _Pending:
    """A blocking command: phases of per-motor controllers, then the prompt."""

    text: str
    phases: list[dict[int, Callable[[], _Controller]]]
    position_move: bool
    on_done: Callable[[], None] | None = None
    current: dict[int, _Controller] = field(default_factory=dict)


class _CommandError(Exception):
    def __init__(self, code: int) -> None:
        self.code = int(code)


# ------------------------------------------------------------------ firmware

class HandFirmware:
    """The emulated hand firmware (see the module docstring). Not thread-safe:
    the emulator calls it from one thread, under its lock."""

    def __init__(self, model: HandModel, config: FirmwareConfig | None = None) -> None:
        self.model = model
        self.config = config or FirmwareConfig()
        self.units = model.units
        self.baud = DEFAULT_BAUD
        self.motor_props = [self._defaults(m) for m in range(4)]
        self.global_props = {k: s.finger for k, s in GLOBAL_PROPERTIES.items()}
        self.eeprom_motor = [dict(p) for p in self.motor_props]
        self.eeprom_global = dict(self.global_props)
        self.initialized = [self.config.initialized] * 4
        self.temperature_c = self.config.temperature_c
        self._ctrl: list[_Controller] = [_Hold() for _ in range(4)]
        self.mode = "idle"          # idle | busy | loop | reset
        self._line = bytearray()
        self._overflow = False
        self._pending: _Pending | None = None
        self._loop: LoopLayout | None = None
        self._loop_buf = bytearray()
        self._loop_header: LoopHeader | None = None
        self._last_fb_counts = [0.0] * 4
        self._out: list[OutputChunk] = []
        self.time = 0.0
        self._reset_at = 0.0
        self._injected_error: int | None = None
        self.history: collections.deque[str] = collections.deque(maxlen=200)   # executed command lines
        self.loop_cycles = 0
        # (simulated time, cycle, motor counts) of every feedback block sent: the
        # hand's own record, which tests compare with what the driver decoded.
        self.loop_log: collections.deque[tuple[float, int, tuple[float, ...]]] = collections.deque(maxlen=10000)

    def _defaults(self, m: int) -> dict[str, int]:
        return {k: (s.spread if m == SPREAD - 1 else s.finger) for k, s in MOTOR_PROPERTIES.items()}

    # ------------------------------------------------------------ interface
    @property
    def busy(self) -> bool:
        """True while the clock matters: a move, the loop, a reboot, or motion."""
        return self.mode != "idle" or not self.model.at_rest() or any(not c.done for c in self._ctrl)

    def take_output(self) -> list[OutputChunk]:
        out, self._out = self._out, []
        return out

    def inject_error(self, code: int) -> None:
        """The next command line answers ERR ``code`` and does nothing."""
        self._injected_error = int(code)

    def receive(self, data: bytes) -> None:
        """Bytes from the host, in order."""
        for b in data:
            if self.mode == "reset":
                continue
            if self.mode == "loop":
                self._loop_byte(b)
            elif self.mode == "busy":
                if b == 0x03:
                    self._abort()
                # Anything else typed during a move is dropped (no type-ahead).
            else:
                self._idle_byte(b)

    def advance(self, dt: float) -> None:
        """Run the controllers and the model for ``dt`` simulated seconds."""
        if dt <= 0:
            return
        self.time += dt
        if self.mode == "reset" and self.time >= self._reset_at:
            self._reboot()
        if not self.busy:
            return
        if all(isinstance(c, (_Hold, _Realtime)) for c in self._ctrl):
            # Setpoints are constant over dt (idle, or the loop between blocks):
            # one call, and the model sub-steps on its own.
            st = self.model.state()
            self.model.step(dt, [self._velocity_setpoint(m, c, dt, st) for m, c in enumerate(self._ctrl)],
                            [self._torque_limit(m, c) for m, c in enumerate(self._ctrl)],
                            [self._time_constant(c) for c in self._ctrl])
            return
        step = 0.002
        n = max(1, int(math.ceil(dt / step)))
        h = dt / n
        for _ in range(n):
            st = self.model.state()
            vel = []
            tau = []
            limits = []
            for m in range(4):
                c = self._ctrl[m]
                vel.append(self._velocity_setpoint(m, c, h, st))
                limits.append(self._torque_limit(m, c))
                tau.append(self._time_constant(c))
            self.model.step(h, vel, limits, tau)
            if self._pending is not None:
                self._check_pending()

    # --------------------------------------------------------------- output
    def _emit(self, data: bytes, kind: str) -> None:
        if self._out and self._out[-1].kind == kind and self._out[-1].baud == self.baud and kind == "echo":
            self._out[-1] = OutputChunk(self._out[-1].data + data, self.baud, kind)
        else:
            self._out.append(OutputChunk(bytes(data), self.baud, kind))

    def _ok(self, lines: tuple[bytes, ...] = ()) -> None:
        self._emit(b"".join(LINE_SEPARATOR + l for l in lines) + PROMPT, "reply")

    def _err(self, code: int) -> None:
        self._emit(LINE_SEPARATOR + b"ERR %d" % code + PROMPT, "reply")

    # ----------------------------------------------------------- line input
    def _idle_byte(self, b: int) -> None:
        if b == 0x03:                       # Ctrl-C at the prompt: drop the line, fresh prompt
            self._line.clear()
            self._overflow = False
            self._ok()
        elif b == 0x0D:
            line = bytes(self._line)
            self._line.clear()
            overflow, self._overflow = self._overflow, False
            self._execute(line, overflow)
        elif b == 0x0A:
            pass                            # hosts that send CR LF: the LF is ignored
        elif b in (0x08, 0x7F):
            if self._line:
                self._line.pop()
                self._emit(b"\b \b", "echo")
        else:
            if len(self._line) < self.config.max_line:
                self._line.append(b)
            else:
                self._overflow = True
            self._emit(bytes([b]), "echo")

    def _execute(self, line: bytes, overflow: bool) -> None:
        text = line.decode("latin-1")
        if not text.strip():
            self._ok()                      # a bare CR clears errors: a fresh prompt
            return
        self.history.append(text)
        try:
            if overflow:
                raise _CommandError(E.TOO_MANY_ARGUMENTS)
            if self._injected_error is not None:
                code, self._injected_error = self._injected_error, None
                raise _CommandError(code)
            if any(b < 0x20 or b > 0x7E for b in line):
                raise _CommandError(E.UNKNOWN_COMMAND)
            parsed = split_command(text)
            if parsed is None or parsed.name not in (MOTOR_COMMANDS | GLOBAL_COMMANDS | {"HOME"}):
                raise _CommandError(E.UNKNOWN_COMMAND)
            prefix, name, args = parsed.prefix, parsed.name, parsed.args
            if any(ch not in "1234SG" for ch in prefix) or (prefix and name in GLOBAL_COMMANDS):
                raise _CommandError(E.BAD_MOTOR_PREFIX)
            motors = self._motors(prefix)
            getattr(self, f"_cmd_{name}")(text, motors, args)
        except _CommandError as e:
            self._err(e.code)

    @staticmethod
    def _motors(prefix: str) -> tuple[int, ...]:
        if not prefix:
            return ALL_MOTORS
        out: set[int] = set()
        for ch in prefix:
            out.update(FINGERS if ch == "G" else (SPREAD,) if ch == "S" else (int(ch),))
        return tuple(sorted(out))

    # --------------------------------------------------------------- checks
    @staticmethod
    def _no_args(args) -> None:
        if args:
            raise _CommandError(E.TOO_MANY_ARGUMENTS)

    @staticmethod
    def _int(tok: str) -> int:
        if not _INT.fullmatch(tok):
            raise _CommandError(E.INVALID_VALUE)
        return int(tok)

    def _can_move(self, motors, *, need_init: bool = True) -> None:
        if self.temperature_c > self.config.over_temperature_c:
            raise _CommandError(E.OVER_TEMPERATURE)
        if need_init and not all(self.initialized[m - 1] for m in motors):
            raise _CommandError(E.MOTOR_NOT_INITIALIZED)

    def _max(self, m: int) -> int:
        return self.units.max_counts(m)

    def _counts(self, m: int) -> float:
        return self.model.state().counts[m - 1]

    def _speed(self, m: int, prop: str) -> float:
        return self.motor_props[m - 1][prop] * self.units.rt_command_counts_per_s

    # ---------------------------------------------------------- motion cmds
    def _start(self, text: str, phases, *, position_move: bool, on_done=None) -> None:
        self._pending = _Pending(text, phases, position_move, on_done)
        self.mode = "busy"
        self._next_phase()

    def _next_phase(self) -> None:
        p = self._pending
        assert p is not None
        phase = p.phases.pop(0)
        p.current = {}
        for m, make in phase.items():
            c = make()
            self._ctrl[m - 1] = c
            p.current[m] = c

    def _check_pending(self) -> None:
        p = self._pending
        if p is None or not all(c.done for c in p.current.values()):
            return
        short = [m for m, c in p.current.items() if c.outcome in ("stalled", "timeout", "strain")]
        if p.phases:
            self._next_phase()
            return
        self._pending = None
        self.mode = "idle"
        for m in p.current:
            self._ctrl[m - 1] = _Hold()
        if p.on_done is not None:
            p.on_done()
        if p.position_move and short and self.config.err_on_unreachable:
            self._err(E.POSITION_NOT_REACHED)
        else:
            self._ok()

    def _trap(self, m: int, target: float, prop: str | None = None) -> Callable[[], _Controller]:
        def make() -> _Controller:
            p0 = self._counts(m)
            speed_prop = prop or ("MCV" if target >= p0 else "MOV")
            move = Trapezoid(p0, target, self._speed(m, speed_prop), self.config.accel_counts_per_s2,
                             gain=self.config.position_gain_per_s)
            return _Move(move, self, m - 1)
        return make

    def _vel(self, m: int, direction: float) -> Callable[[], _Controller]:
        prop = "MCV" if direction > 0 else "MOV"
        return lambda: _Move(Seek(direction, self._speed(m, prop), self.config.accel_counts_per_s2), self, m - 1)

    def _cmd_HI(self, text, motors, args) -> None:
        self._no_args(args)
        self._can_move(motors, need_init=False)
        fingers = [m for m in motors if m in FINGERS]
        phases = [{m: self._vel(m, -1.0) for m in motors}]          # find the open stops
        if fingers:
            close = min(self.config.init_close_counts, self.units.finger_counts)
            phases.append({m: self._trap(m, close) for m in fingers})   # the "pre-configured movements"
            phases.append({m: self._trap(m, 0) for m in fingers})

        def done() -> None:
            for m in motors:
                self.initialized[m - 1] = True
        self._start(text, phases, position_move=False, on_done=done)

    def _cmd_C(self, text, motors, args) -> None:
        self._no_args(args)
        self._can_move(motors)
        self._start(text, [{m: self._trap(m, self.motor_props[m - 1]["CT"], "MCV") for m in motors}],
                    position_move=False)

    def _cmd_O(self, text, motors, args) -> None:
        self._no_args(args)
        self._can_move(motors)
        self._start(text, [{m: self._trap(m, self.motor_props[m - 1]["OT"], "MOV") for m in motors}],
                    position_move=False)

    def _cmd_TC(self, text, motors, args) -> None:
        self._no_args(args)
        self._can_move(motors)
        self._start(text, [{m: self._vel(m, 1.0) for m in motors}], position_move=False)

    def _cmd_TO(self, text, motors, args) -> None:
        self._no_args(args)
        self._can_move(motors)
        self._start(text, [{m: self._vel(m, -1.0) for m in motors}], position_move=False)

    def _cmd_M(self, text, motors, args) -> None:
        if len(args) > 1:
            raise _CommandError(E.TOO_MANY_ARGUMENTS)
        targets = {}
        for m in motors:
            t = self._int(args[0]) if args else self.motor_props[m - 1]["DP"]
            if not 0 <= t <= self._max(m):
                raise _CommandError(E.INVALID_VALUE)
            targets[m] = t
        self._can_move(motors)
        self._start(text, [{m: self._trap(m, t) for m, t in targets.items()}], position_move=True)

    def _step(self, text, motors, args, sign: int) -> None:
        if len(args) > 1:
            raise _CommandError(E.TOO_MANY_ARGUMENTS)
        steps = {}
        for m in motors:
            n = self._int(args[0]) if args else self.motor_props[m - 1]["DS"]
            if not 1 <= n <= self._max(m):
                raise _CommandError(E.INVALID_VALUE)
            steps[m] = n
        self._can_move(motors)
        targets = {m: min(self._max(m), max(0, round(self._counts(m)) + sign * n)) for m, n in steps.items()}
        self._start(text, [{m: self._trap(m, t) for m, t in targets.items()}], position_move=True)

    def _cmd_IC(self, text, motors, args) -> None:
        self._step(text, motors, args, +1)

    def _cmd_IO(self, text, motors, args) -> None:
        self._step(text, motors, args, -1)

    def _cmd_HOME(self, text, motors, args) -> None:
        self._no_args(args)
        self._can_move(motors)
        self._start(text, [{m: self._trap(m, 0) for m in motors}], position_move=True)

    def _cmd_T(self, text, motors, args) -> None:
        self._no_args(args)
        for m in motors:
            self._ctrl[m - 1] = _Hold()
        self._ok()

    def _abort(self) -> None:
        """Ctrl-C during a blocking command."""
        p = self._pending
        self._pending = None
        self.mode = "idle"
        for m in (p.current if p else ALL_MOTORS):
            self._ctrl[m - 1] = _Hold()
        self._err(E.CTRL_C_ABORT)

    # ------------------------------------------------------------ properties
    def _motor_value(self, m: int, name: str) -> int:
        st = self.model.state()
        if name == "P":
            return int(round(st.counts[m - 1]))
        if name == "S":
            return 0 if self.initialized[m - 1] else int(E.MOTOR_NOT_INITIALIZED)
        if name == "SG":
            return int(st.strain[m - 1])
        return self.motor_props[m - 1][name]

    def _check_set(self, spec: PropertySpec, m: int | None, tok: str) -> int:
        if not spec.writable:
            raise _CommandError(E.WRITE_READ_ONLY)
        v = self._int(tok)
        hi = spec.hi if spec.hi is not None else (self._max(m) if m is not None else spec.lo)
        if spec.allowed is not None and v not in spec.allowed:
            raise _CommandError(E.INVALID_VALUE)
        if not spec.lo <= v <= hi:
            raise _CommandError(E.INVALID_VALUE)
        return v

    def _cmd_FSET(self, text, motors, args) -> None:
        if not args:
            raise _CommandError(E.INVALID_VALUE)
        if len(args) % 2:
            raise _CommandError(E.INVALID_VALUE)
        updates: list[tuple[int, str, int]] = []
        for name, tok in zip(args[0::2], args[1::2]):
            spec = MOTOR_PROPERTIES.get(name)
            if spec is None:
                raise _CommandError(E.UNKNOWN_PROPERTY)
            for m in motors:
                updates.append((m, name, self._check_set(spec, m, tok)))
        for m, name, v in updates:             # all pairs valid: apply them together
            self.motor_props[m - 1][name] = v
        self._ok()

    def _cmd_FGET(self, text, motors, args) -> None:
        if not args:
            raise _CommandError(E.INVALID_VALUE)
        lines = []
        for name in args:
            if name not in MOTOR_PROPERTIES:
                raise _CommandError(E.UNKNOWN_PROPERTY)
            lines.append(" ".join(str(self._motor_value(m, name)) for m in motors).encode("ascii"))
        self._ok(tuple(lines))

    def _cmd_FDEF(self, text, motors, args) -> None:
        self._no_args(args)
        for m in motors:
            self.motor_props[m - 1] = self._defaults(m - 1)
        self._ok()

    def _cmd_FLOAD(self, text, motors, args) -> None:
        self._no_args(args)
        for m in motors:
            self.motor_props[m - 1] = dict(self.eeprom_motor[m - 1])
        self._ok()

    def _cmd_FSAVE(self, text, motors, args) -> None:
        self._no_args(args)
        for m in motors:
            self.eeprom_motor[m - 1] = dict(self.motor_props[m - 1])
        self._ok()

    def _cmd_PSET(self, text, motors, args) -> None:
        if len(args) < 2:
            raise _CommandError(E.INVALID_VALUE)
        if len(args) > 2:
            raise _CommandError(E.TOO_MANY_ARGUMENTS)
        name, tok = args
        spec = GLOBAL_PROPERTIES.get(name)
        if spec is None:
            raise _CommandError(E.UNKNOWN_PROPERTY)
        v = self._check_set(spec, None, tok)
        self.global_props[name] = v
        if name == "BAUD":
            # Switch at once; the host switches too and sends a bare CR (§11).
            self.baud = v * 100
            return
        self._ok()

    def _cmd_PGET(self, text, motors, args) -> None:
        if not args:
            raise _CommandError(E.INVALID_VALUE)
        if len(args) > 1:
            raise _CommandError(E.TOO_MANY_ARGUMENTS)
        name = args[0]
        if name not in GLOBAL_PROPERTIES:
            raise _CommandError(E.UNKNOWN_PROPERTY)
        v = int(round(self.temperature_c * 10)) if name == "TEMP" else self.global_props[name]
        self._ok((str(v).encode("ascii"),))

    def _cmd_RESET(self, text, motors, args) -> None:
        self._no_args(args)
        self.mode = "reset"
        self._reset_at = self.time + self.config.reset_duration_s
        for m in range(4):
            self._ctrl[m] = _Hold()

    def _reboot(self) -> None:
        self.mode = "idle"
        self.baud = DEFAULT_BAUD
        self.motor_props = [dict(p) for p in self.eeprom_motor]
        self.global_props = dict(self.eeprom_global)
        self.global_props["BAUD"] = DEFAULT_BAUD // 100
        self.initialized = [False] * 4
        self._line.clear()
        banner = BANNER_TEXT + b" Version " + self.config.version.encode("ascii") + b" (wam_bridge emulator)"
        self._emit(LINE_SEPARATOR + LINE_SEPARATOR + banner + PROMPT, "banner")

    # ---------------------------------------------------------------- LOOP
    def _cmd_LOOP(self, text, motors, args) -> None:
        self._no_args(args)
        self._can_move(motors)
        flags = {m: MotorLoopFlags.from_properties(self.motor_props[m - 1]) for m in motors}
        self._loop = LoopLayout(motors, flags, lft=bool(self.global_props["LFT"]))
        self._loop_buf.clear()
        self._loop_header = None
        st = self.model.state()
        self._last_fb_counts = list(st.counts)
        for m in motors:
            self._ctrl[m - 1] = _Realtime()
        self.mode = "loop"
        self.loop_cycles = 0
        self.loop_log.clear()
        self._emit(LOOP_ACK, "rt")

    def _leave_loop(self) -> None:
        for m in range(4):
            if isinstance(self._ctrl[m], _Realtime):
                self._ctrl[m] = _Hold()
        self._loop = None
        self.mode = "idle"

    def _loop_byte(self, b: int) -> None:
        layout = self._loop
        assert layout is not None
        if self._loop_header is None:
            if b == 0x03:
                self._leave_loop()
                self._ok()
                return
            try:
                header = LoopHeader(bytes([b]))
            except ValueError:
                self._leave_loop()
                self._err(E.BAD_REALTIME_HEADER)
                return
            self._loop_header = header
            self._loop_buf.clear()
        else:
            self._loop_buf.append(b)
        header = self._loop_header
        need = layout.control_size if header.has_control else 0
        if len(self._loop_buf) < need:
            return
        self._loop_header = None
        if header.has_control:
            self._apply_controls(layout.decode_control(bytes(self._loop_buf)))
        self.loop_cycles += 1
        if header.has_feedback:
            self._emit(layout.encode_feedback(self._feedback(layout)), "rt")
        else:
            self._emit(LOOP_ACK, "rt")

    def _apply_controls(self, controls: dict[int, MotorControl]) -> None:
        assert self._loop is not None
        for m, c in controls.items():
            f = self._loop.flags[m]
            ctrl = self._ctrl[m - 1]
            assert isinstance(ctrl, _Realtime)
            props = self.motor_props[m - 1]
            if f.lcv:
                ctrl.v = self.units.byte_to_velocity(c.velocity, props["LCVC"])
            if f.lcpg:
                ctrl.gain = c.gain
            if f.lct:
                ctrl.torque = c.torque
                if not f.lcv:
                    # Torque without velocity: drive at MCV/MOV towards the torque's sign,
                    # limited to the torque (an approximation of the 262's torque mode).
                    ctrl.v = math.copysign(self._speed(m, "MCV" if c.torque >= 0 else "MOV"), c.torque) \
                        if c.torque else 0.0

    def _feedback(self, layout: LoopLayout) -> LoopFeedback:
        st = self.model.state()
        fbs = {}
        for m in layout.motors:
            i = m - 1
            props = self.motor_props[i]
            delta = (st.counts[i] - self._last_fb_counts[i]) / props["LFDPC"]
            brk = st.breakaway_counts[i] if i < 3 else None
            fbs[m] = MotorFeedback(
                velocity=self.units.feedback_velocity_byte(st.velocity[i], props["LFVC"]),
                strain=st.strain[i], position=int(round(st.counts[i])),
                delta_position=int(round(delta)), breakaway=int(round(brk)) if brk is not None else 0,
                analog=self.config.analog_input)
        self._last_fb_counts = list(st.counts)
        self.loop_log.append((self.time, self.loop_cycles - 1, tuple(st.counts)))
        return LoopFeedback(fbs, temperature=int(round(self.temperature_c)))

    # ------------------------------------------------------- control outputs
    def _velocity_setpoint(self, m: int, c: _Controller, h: float, st: PlantState) -> float:
        if isinstance(c, _Realtime):
            if c.gain is not None and c.gain == 0:
                return 0.0
            return c.v
        return c.velocity(h, st.counts[m], st.stalled[m], st.strain[m])

    def _torque_limit(self, m: int, c: _Controller) -> float:
        limit = self.motor_props[m]["MT"] / MT_FULL
        if isinstance(c, _Realtime) and c.torque is not None:
            limit = min(limit, abs(c.torque) / 32767.0)
        return limit

    def _time_constant(self, c: _Controller) -> float:
        base = getattr(self.model, "config", None)
        tau = getattr(base, "velocity_time_constant_s", 0.003)
        if isinstance(c, _Realtime) and c.gain:
            return tau * self.config.rt_nominal_gain / c.gain
        return tau
