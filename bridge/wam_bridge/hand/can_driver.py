"""The BarrettHand BH8-280 over CAN: a :class:`~wam_bridge.hand.base.HandDriver`
on the arm's puck protocol (barrett_protocol.md §10; thesis §2.6, App. B.2.2).

Works on any python-can bus (``socketcan:can0`` beside the arm, the cannelloni
tunnel in the tests); frames come from :mod:`wam_bridge.can_protocol`, ids from
:mod:`wam_bridge.property_table`. Start-up (:meth:`CanBarrettHand.connect`):

1. GET STAT to pucks 11-14 (each must answer: a silent puck is a
   :class:`HandPuckTimeoutError` naming it, with the usual causes);
2. wake the pucks in RESET one at a time (SET STAT=2, 10 ms apart, then
   ``wake_time_s``; LB Puck::wake), read STAT back (still 0 is a
   :class:`HandPuckResetError`);
3. read VERS and ROLE: ROLE's low bits must be BHAND (5)
   (:class:`HandPuckRoleError`), VERS in ``accepted_vers`` and P / T with one id
   on all four (:class:`HandFirmwareError`); read CTS;
4. check GRPA/GRPB/GRPC and rewrite them to 0/5/5 if needed (OWD).

Then ``initialize()`` sends HI (CMD 13) to F1-F3, waits until they are done,
then to the spread (LB Hand::initialize). Moves block until the done test
holds (MODE IDLE, or PID with HOLD ≠ 0). :meth:`realtime` runs the feedback
loop: GET P to group 5 (packed replies on group 3, with the breakaway encoder
on the fingers), GET SG to group 5 (one reply per puck), and a velocity,
position or torque command each cycle — hundreds of cycles a second, where
the serial hand's LOOP gives about 30.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from ..can_protocol import (STATUS_READY, STATUS_RESET, Frame, Group, PropertySet, PuckMode, decode_id,
                            decode_packed_position, decode_property, encode_get, encode_packed_torques,
                            encode_set, host_to_group, host_to_node, reply_id, wake_sequence)
from ..errors import ProtocolError, UnsupportedPropertyError
from ..property_table import ROLE_BHAND, ROLE_MASK, PropertyTable, PuckKind, table_for
from .base import HandDriver
from .bh280 import (CMD_CLOSE, CMD_HI, CMD_OPEN, CMD_TC, CMD_TO, HAND_GROUP, HAND_GROUPS, HAND_PUCK_IDS, STRAIN_MAX,
                    BH280Transmission, motor_of, puck_of)
from .can_errors import HandFirmwareError, HandPuckResetError, HandPuckRoleError, HandPuckTimeoutError
from .can_realtime import CanRealtimeConfig, CanRealtimeSession
from .errors import HandCommandRefused, HandStateError
from .protocol import FINGERS, SPREAD, MotorSpec, parse_motors


log = logging.getLogger(__name__)

_ROLE_NAMES = {0: "TATER (arm motor)", 1: "GIMBALS", 2: "SAFETY", 3: "WRAPTOR", 4: "TRIGGER", 5: "BHAND", 6: "FORCE"}
_SILENT_HINT = ("is the hand powered, its CAN cable in and the termination switch right? "
                "(a too-high MT can also brown out the 48 V supply and reset the pucks; barrett_protocol.md §10)")


@dataclass(frozen=True)
class CanHandConfig:
    """How the driver talks to the hand. Times in seconds."""

    accepted_vers: tuple[int, int] = (132, 10**6)   # HOLD is 77 from VERS 132 (property table)
    reply_timeout_s: float = 0.05        # one GET (LB waits 50 ms for a waking puck's STAT)
    wake_time_s: float = 1.0             # after SET STAT=2 (LB Puck::wake; OWD 1.2 s)
    wake_gap_s: float = 0.01             # between pucks (LB)
    init_timeout_s: float = 20.0         # HI of the fingers, then of the spread
    move_timeout_s: float = 15.0
    done_poll_s: float = 0.005           # how often MODE is read while waiting for done
    stall_window_s: float = 0.1          # a velocity move has ended when no motor moved for this long
    stall_counts: int = 50               # ... by more than this many counts
    blocking_sets: bool = True           # each SET followed by GET STAT to the same puck (LB)
    # Trust that HI ran since power-up when every puck was already awake at
    # connect (a tool run after another); pucks found in RESET always need HI.
    assume_initialized: bool = False
    transmission: BH280Transmission = BH280Transmission()


@dataclass(frozen=True)
class PuckReport:
    """What a hand puck said about itself at start-up."""

    puck: int
    stat: int
    vers: int
    role: int
    cts: int


class CanBarrettHand(HandDriver):
    """A BH8-280 on ``bus`` (see the module docstring). Motor order 1, 2, 3
    (fingers F1-F3), 4 (spread); positions in motor counts, radians through
    :attr:`units` (125:1 fingers, 17.5:1 spread)."""

    strain_max = STRAIN_MAX   # 12-bit SG

    def __init__(self, bus, config: CanHandConfig | None = None, *, connect: bool = True) -> None:
        self.bus = bus
        self.config = config or CanHandConfig()
        self.transmission = self.config.transmission
        self.units = self.transmission.units()
        self.common = table_for(PuckKind.UNKNOWN, 0)
        self.table: PropertyTable | None = None
        self.pucks: dict[int, PuckReport] = {}
        self.initialized = False
        self._lock = threading.RLock()
        self._session: "CanRealtimeSession | None" = None
        self._closed = False
        if connect:
            self.connect()

    # ================================================================ low level
    def _send(self, frame: Frame) -> None:
        self.bus.send(frame.to_message())

    def _drain(self) -> None:
        """Drop frames already waiting (late replies to an earlier request)."""
        for _ in range(1000):
            if self.bus.recv(timeout=0.0) is None:
                return

    def _collect(self, want: Callable[[Frame], Any], keys: Iterable[int], timeout: float) -> dict[int, Any]:
        """Until every key in ``keys`` has a value or ``timeout``: ``want(frame)``
        returns ``(key, value)`` for a frame it takes, else None. Malformed
        frames and other nodes' traffic are skipped (never an error here)."""
        keys = set(keys)
        out: dict[int, Any] = {}
        deadline = time.monotonic() + timeout
        while keys - out.keys():
            left = deadline - time.monotonic()
            if left <= 0:
                break
            msg = self.bus.recv(timeout=left)
            if msg is None:
                break
            try:
                f = Frame.from_message(msg)
                got = want(f)
            except ProtocolError:
                continue
            if got is not None and got[0] in keys:
                out[got[0]] = got[1]
        return out

    def _table_for(self, puck: int) -> PropertyTable:
        return self.table if self.table is not None and self.pucks.get(puck, None) and \
            self.pucks[puck].stat == STATUS_READY else self.common

    def _property_replies(self, pucks: Sequence[int], name: str, table: PropertyTable, *, group: bool,
                          timeout: float | None = None) -> dict[int, int]:
        pid = table.id(name)

        def want(f: Frame):
            a = decode_id(f.can_id)
            if not (a.is_group and a.to == Group.PROPERTY_REPLY):
                return None
            op = decode_property(f.data)
            if isinstance(op, PropertySet) and op.prop == pid:
                return a.from_node, op.value
            return None

        self._drain()
        if group:
            self._send(Frame(host_to_group(HAND_GROUP), encode_get(pid)))
        else:
            for p in pucks:
                self._send(Frame(host_to_node(p), encode_get(pid)))
        t = self.config.reply_timeout_s if timeout is None else timeout
        got = self._collect(want, pucks, t)
        missing = tuple(p for p in pucks if p not in got)
        if missing:
            names = ", ".join(f"{p} ({_puck_name(p)})" for p in missing)
            raise HandPuckTimeoutError(f"hand puck{'s' if len(missing) > 1 else ''} {names}: no reply to "
                                       f"GET {name} (id {pid}) within {1e3 * t:.0f} ms; {_SILENT_HINT}",
                                       pucks=missing, command=f"GET {name}", timeout=t)
        return got

    # ================================================================ properties
    def get_property(self, name: str, motors: MotorSpec = None) -> dict[int, int]:
        """GET ``name`` from each motor's puck: ``{motor: value}``. All four
        motors go as one GET to group 5 (one reply each); fewer, one per puck."""
        self._check_idle()
        ms = parse_motors(motors)
        pucks = [puck_of(m) for m in ms]
        table = self._require_table()
        got = self._property_replies(pucks, name, table, group=len(pucks) == 4)
        return {motor_of(p): got[p] for p in pucks}

    def get(self, motor: int, name: str) -> int:
        return self.get_property(name, (motor,))[motor]

    def set_property(self, name: str, value: int | Sequence[int] | Mapping[int, int], motors: MotorSpec = None) -> None:
        """SET ``name`` on each motor's puck (one value for all, or one per
        motor). With ``blocking_sets`` each SET is followed by a GET STAT to the
        same puck (LB's blocking set), which also proves the puck got it."""
        self._check_idle()
        self._set(self._per_motor(value, motors, name), name)

    def set(self, motor: int, name: str, value: int) -> None:
        self.set_property(name, {motor: value})

    def _per_motor(self, value, motors: MotorSpec, what: str) -> dict[int, int]:
        if isinstance(value, Mapping):
            if motors is not None:
                raise HandCommandRefused("give motors either as the mapping's keys or as 'motors', not both")
            ms = parse_motors(list(value))
            vals = {m: value[m] for m in ms}
        else:
            ms = parse_motors(motors)
            if np.isscalar(value):
                vals = {m: value for m in ms}
            else:
                seq = list(value)
                if len(seq) != len(ms):
                    raise HandCommandRefused(f"{what}: {len(seq)} values for motors {ms}")
                vals = dict(zip(ms, seq))
        for m, v in vals.items():
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise HandCommandRefused(f"{what} of motor {m} must be an integer, got {v!r}")
        return {m: int(v) for m, v in vals.items()}

    def _set(self, values: Mapping[int, int], name: str) -> None:
        table = self._require_table()
        pid = table.id(name)
        width = 32 if table.wide(name) else 16
        for m, v in values.items():
            if width == 16 and not -(1 << 15) <= v < (1 << 16):
                width = 32
            self._send(Frame(host_to_node(puck_of(m)), encode_set(pid, v, width=width)))
        if self.config.blocking_sets:
            self._property_replies([puck_of(m) for m in values], "STAT", table, group=False)

    def _require_table(self) -> PropertyTable:
        if self.table is None:
            raise HandStateError("the hand is not connected: call connect() first")
        return self.table

    def _check_idle(self) -> None:
        if self._closed:
            raise HandStateError("the hand driver is disconnected")
        if self._session is not None and self._session.running:
            raise HandStateError("a real-time session is running on this hand; stop it first")

    # ================================================================ start-up
    def connect(self) -> dict[int, PuckReport]:
        """Find, wake and check the four hand pucks (module docstring, steps 1-4)."""
        with self._lock:
            cfg = self.config
            stat = self._property_replies(HAND_PUCK_IDS, "STAT", self.common, group=False)
            asleep = [p for p in HAND_PUCK_IDS if stat[p] != STATUS_READY]
            if asleep:
                for step in wake_sequence(asleep, self.common, gap_s=cfg.wake_gap_s, wake_time_s=cfg.wake_time_s):
                    self._send(step.frame)
                    time.sleep(step.wait_s)
                stat.update(self._property_replies(asleep, "STAT", self.common, group=False,
                                                   timeout=max(cfg.reply_timeout_s, 0.05)))
            for p in HAND_PUCK_IDS:
                if stat[p] == STATUS_RESET:
                    raise HandPuckResetError(
                        f"hand puck {p} ({_puck_name(p)}) is still in RESET (STAT 0, the monitor firmware) "
                        f"{cfg.wake_time_s:g} s after SET STAT=2; power-cycle the hand", puck=p, stat=0)
                if stat[p] != STATUS_READY:
                    raise HandPuckResetError(f"hand puck {p} ({_puck_name(p)}): STAT {stat[p]} after wake-up, "
                                             f"expected {STATUS_READY} (READY)", puck=p, stat=stat[p])
            vers = self._property_replies(HAND_PUCK_IDS, "VERS", self.common, group=False)
            role = self._property_replies(HAND_PUCK_IDS, "ROLE", self.common, group=False)
            for p in HAND_PUCK_IDS:
                r = role[p] & ROLE_MASK
                if r != ROLE_BHAND:
                    raise HandPuckRoleError(
                        f"puck {p} has ROLE {role[p]} ({_ROLE_NAMES.get(r, 'unknown')}), expected BHAND "
                        f"({ROLE_BHAND}): this is not a BH8-280 hand puck", puck=p, role=role[p])
                lo, hi = cfg.accepted_vers
                if not lo <= vers[p] <= hi:
                    raise HandFirmwareError(p, vers[p], f"{lo}..{hi} (hand puck {_puck_name(p)})")
            tables = {}
            for p in HAND_PUCK_IDS:
                try:
                    tables[p] = table_for(PuckKind.MOTOR, vers[p])
                except UnsupportedPropertyError:
                    raise HandFirmwareError(p, vers[p], "a motor firmware with a property table") from None
            for prop in ("P", "TORQ"):
                ids = {t.id(prop) for t in tables.values()}
                if len(ids) != 1:
                    raise HandFirmwareError(HAND_PUCK_IDS[0], vers[HAND_PUCK_IDS[0]],
                                            f"one {prop} id across the hand (incompatible firmware: ids {sorted(ids)})")
            self.table = tables[HAND_PUCK_IDS[0]]
            for p in HAND_PUCK_IDS:
                self.pucks[p] = PuckReport(p, stat[p], vers[p], role[p], 0)
            cts = self._property_replies(HAND_PUCK_IDS, "CTS", self.table, group=False)
            for p in HAND_PUCK_IDS:
                self.pucks[p] = PuckReport(p, stat[p], vers[p], role[p], cts[p])
            if len(set(cts.values())) == 1 and cts[11] > 0 and cts[11] != self.transmission.cts:
                from dataclasses import replace
                self.transmission = replace(self.transmission, cts=cts[11])
                self.units = self.transmission.units()
            self._check_groups()
            self.initialized = cfg.assume_initialized and not asleep
            if cfg.assume_initialized and asleep:
                log.warning("hand pucks %s were in RESET: the hand needs HI (initialize()) before moving", asleep)
            return dict(self.pucks)

    def _check_groups(self) -> None:
        for k, name in enumerate(("GRPA", "GRPB", "GRPC")):
            got = self._property_replies(HAND_PUCK_IDS, name, self.table, group=False)
            wrong = [p for p in HAND_PUCK_IDS if got[p] != HAND_GROUPS[k]]
            if wrong:
                log.warning("hand pucks %s: %s not %d; rewriting (OWD)", wrong, name, HAND_GROUPS[k])
                self._set({motor_of(p): HAND_GROUPS[k] for p in wrong}, name)

    # ================================================================ motion
    def initialize(self, motors: MotorSpec = None) -> dict[int, int]:
        """HI (CMD 13): to the fingers first, wait until done, then the spread
        (LB Hand::initialize; thesis B.5.3: needed after every power-up).
        Returns the positions afterwards."""
        self._check_idle()
        ms = parse_motors(motors)
        with self._lock:
            for group in ([m for m in ms if m in FINGERS], [m for m in ms if m == SPREAD]):
                if group:
                    self._set({m: CMD_HI for m in group}, "CMD")
                    self._wait_done(group, self.config.init_timeout_s, "HI")
            if set(ms) == {1, 2, 3, 4}:
                self.initialized = True
            return self._positions_dict(ms)

    def is_initialized(self) -> bool:
        """HI ran through this driver (or was assumed at connect: ``assume_initialized``)."""
        return self.initialized

    def _require_initialized(self) -> None:
        if not self.initialized:
            raise HandStateError("the hand has not been initialised: call initialize() (HI) first; "
                                 "before HI the encoder counts are not referenced to the open stop")

    def open_hand(self, motors: MotorSpec = "G") -> dict[int, int]:
        """OPEN (CMD 20): trapezoidal move to OT at MOV."""
        return self._cmd(motors, CMD_OPEN, "OPEN")

    def close_hand(self, motors: MotorSpec = "G") -> dict[int, int]:
        """CLOSE (CMD 18): trapezoidal move to CT at MCV; stops on an object
        (stalled for TSTOP ms) with the torque limited by MT."""
        return self._cmd(motors, CMD_CLOSE, "CLOSE")

    def torque_close(self, motors: MotorSpec = "G", max_torque: int | None = None,
                     strain_limit: int | None = None) -> dict[int, int]:
        """TC (CMD 16): close at MCV until the fingers stall, the torque limited
        by MT (set first when ``max_torque`` is given, puck units); with
        ``strain_limit`` the pucks also stop when SG reaches it (HSG)."""
        ms = parse_motors(motors)
        if max_torque is not None:
            self._check_torque(max_torque)
            self.set_property("MT", max_torque, ms)
        if strain_limit is not None:
            if not 0 <= int(strain_limit) <= 4095:
                raise HandCommandRefused(f"strain limit {strain_limit} outside 0..4095 (SG is 12-bit)")
            self.set_property("HSG", int(strain_limit), ms)
        return self._cmd(ms, CMD_TC, "TC")

    def torque_open(self, motors: MotorSpec = "G", max_torque: int | None = None) -> dict[int, int]:
        """TO (CMD 17): open at MOV until the motors stall at the open stops."""
        ms = parse_motors(motors)
        if max_torque is not None:
            self._check_torque(max_torque)
            self.set_property("MT", max_torque, ms)
        return self._cmd(ms, CMD_TO, "TO")

    @staticmethod
    def _check_torque(t: int) -> None:
        if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or not 0 <= t <= 8191:
            raise HandCommandRefused(f"max torque {t!r} must be integer puck units 0..8191")

    def _cmd(self, motors: MotorSpec, cmd: int, what: str) -> dict[int, int]:
        self._check_idle()
        self._require_initialized()
        ms = parse_motors(motors)
        with self._lock:
            self._set({m: cmd for m in ms}, "CMD")
            self._wait_done(ms, self.config.move_timeout_s, what)
            return self._positions_dict(ms)

    def move_to(self, positions: int | Sequence[int] | Mapping[int, int], motors: MotorSpec = None) -> dict[int, int]:
        """Trapezoidal moves (SET E, then MODE = 5) of every named motor at
        once; blocks until done. Targets outside the hand's range are refused."""
        self._check_idle()
        self._require_initialized()
        targets = self._per_motor(positions, motors, "position")
        targets = {m: self.units.check_counts(m, p) for m, p in targets.items()}
        with self._lock:
            self._set(targets, "E")
            self._set({m: int(PuckMode.TRAPEZOIDAL) for m in targets}, "MODE")
            self._wait_done(list(targets), self.config.move_timeout_s, "move")
            return self._positions_dict(list(targets))

    def move_to_rad(self, angles: float | Sequence[float] | Mapping[int, float], motors: MotorSpec = None) -> dict[int, int]:
        """:meth:`move_to` with inner-link / spread angles (rad): counts = rad ·
        CTS · ratio / 2π (125 fingers, 17.5 spread)."""
        if isinstance(angles, Mapping):
            counts = {m: self.units.to_counts(m, a) for m, a in angles.items()}
            return self.move_to(counts)
        ms = parse_motors(motors)
        seq = [angles] * len(ms) if np.isscalar(angles) else list(angles)
        if len(seq) != len(ms):
            raise HandCommandRefused(f"{len(seq)} angles for motors {ms}")
        return self.move_to({m: self.units.to_counts(m, float(a)) for m, a in zip(ms, seq)})

    def velocity_move(self, counts_per_ms: int | Sequence[int] | Mapping[int, int], motors: MotorSpec = None, *,
                      duration_s: float | None = None, timeout: float | None = None) -> dict[int, int]:
        """Velocity mode (SET V in counts/ms, then MODE = 4) until ``duration_s``
        has passed, or, without it, until no motor has moved ``stall_counts``
        in ``stall_window_s`` (all stopped on a stop or an object); then V = 0
        and MODE IDLE (PID for motors with HOLD ≠ 0). Returns the positions."""
        self._check_idle()
        self._require_initialized()
        v = self._per_motor(counts_per_ms, motors, "velocity")
        ms = list(v)
        if duration_s is not None and not 0 < duration_s:
            raise HandCommandRefused(f"duration {duration_s!r} s must be positive")
        timeout = self.config.move_timeout_s if timeout is None else timeout
        with self._lock:
            self._set(v, "V")
            self._set({m: int(PuckMode.VELOCITY) for m in ms}, "MODE")
            t0 = time.monotonic()
            last, last_t = self._positions_dict(ms), t0
            try:
                while True:
                    time.sleep(self.config.done_poll_s)
                    now = time.monotonic()
                    if duration_s is not None:
                        if now - t0 >= duration_s:
                            break
                    else:
                        pos = self._positions_dict(ms)
                        if any(abs(pos[m] - last[m]) > self.config.stall_counts for m in ms):
                            last, last_t = pos, now
                        elif now - last_t >= self.config.stall_window_s:
                            break
                    if now - t0 > timeout:
                        raise HandPuckTimeoutError(f"velocity move of motors {ms}: still moving after {timeout:g} s",
                                                   pucks=tuple(puck_of(m) for m in ms), command="V", timeout=timeout)
            finally:
                self._stop_motors(ms)
            return self._positions_dict(ms)

    def _stop_motors(self, ms: Sequence[int]) -> None:
        self._set({m: 0 for m in ms}, "V")
        hold = self._property_replies([puck_of(m) for m in ms], "HOLD", self.table, group=False)
        self._set({m: int(PuckMode.PID if hold[puck_of(m)] else PuckMode.IDLE) for m in ms}, "MODE")

    def stop(self, motors: MotorSpec = None) -> None:
        """MODE IDLE: motors off (the fingers are not back-drivable and stay)."""
        self._check_idle()
        ms = parse_motors(motors)
        self._set({m: int(PuckMode.IDLE) for m in ms}, "MODE")

    def _wait_done(self, ms: Sequence[int], timeout: float, what: str) -> None:
        """Poll MODE until every motor is done: MODE IDLE, or PID with HOLD ≠ 0 (LB)."""
        pucks = [puck_of(m) for m in ms]
        hold = self._property_replies(pucks, "HOLD", self.table, group=False)
        deadline = time.monotonic() + timeout
        while True:
            mode = self._property_replies(pucks, "MODE", self.table, group=len(pucks) == 4)
            busy = [p for p in pucks if not (mode[p] == PuckMode.IDLE or (mode[p] == PuckMode.PID and hold[p]))]
            if not busy:
                return
            if time.monotonic() > deadline:
                desc = ", ".join(f"{p} ({_puck_name(p)}) MODE {mode[p]}" for p in busy)
                raise HandPuckTimeoutError(f"{what}: not done after {timeout:g} s: {desc}", pucks=tuple(busy),
                                           command=what, timeout=timeout)
            time.sleep(self.config.done_poll_s)

    # ================================================================ feedback
    def read_positions(self, motors: MotorSpec = None) -> tuple[dict[int, int], dict[int, int | None]]:
        """One GET P (to group 5 for the whole hand): ``({motor: counts},
        {motor: breakaway-encoder counts or None})`` from the packed replies."""
        ms = parse_motors(motors)
        pucks = [puck_of(m) for m in ms]
        table = self._require_table()
        pid = table.id("P")
        want_ids = {reply_id(p, Group.POSITION_REPLY): p for p in pucks}

        def want(f: Frame):
            p = want_ids.get(f.can_id)
            return None if p is None else (p, decode_packed_position(f.data))

        self._drain()
        if len(pucks) == 4:
            self._send(Frame(host_to_group(HAND_GROUP), encode_get(pid)))
        else:
            for p in pucks:
                self._send(Frame(host_to_node(p), encode_get(pid)))
        t = self.config.reply_timeout_s
        got = self._collect(want, pucks, t)
        missing = tuple(p for p in pucks if p not in got)
        if missing:
            raise HandPuckTimeoutError(f"hand pucks {list(missing)}: no position reply within {1e3 * t:.0f} ms",
                                       pucks=missing, command="GET P", timeout=t)
        return ({motor_of(p): got[p][0] for p in pucks}, {motor_of(p): got[p][1] for p in pucks})

    def _positions_dict(self, ms: Sequence[int]) -> dict[int, int]:
        return self.read_positions(ms)[0]

    def positions(self, motors: MotorSpec = None) -> np.ndarray:
        self._check_idle()
        ms = parse_motors(motors)
        p = self._positions_dict(ms)
        return np.array([p[m] for m in ms], dtype=int)

    def joint_angles(self, motors: MotorSpec = None) -> dict[int, tuple[float, float | None]]:
        """{motor: (inner link or spread rad, outer link rad relative to the
        inner, or None for the spread)} from one position read: the inner link
        from the breakaway encoder where present (§10)."""
        self._check_idle()
        ms = parse_motors(motors)
        prim, sec = self.read_positions(ms)
        tx = self.transmission
        out: dict[int, tuple[float, float | None]] = {}
        for m in ms:
            if m == SPREAD:
                out[m] = (prim[m] / tx.motor_counts_per_rad(SPREAD), None)
            else:
                out[m] = (tx.inner_rad(prim[m], sec[m]), tx.outer_rad(prim[m], sec[m]))
        return out

    def strain(self, motors: MotorSpec = "G") -> np.ndarray:
        """SG (12-bit) of the fingers: GET SG to group 5, one reply per puck."""
        self._check_idle()
        ms = parse_motors(motors)
        got = self._property_replies(list(HAND_PUCK_IDS), "SG", self._require_table(), group=True)
        return np.array([got[puck_of(m)] for m in ms], dtype=int)

    def set_torques(self, torques: Sequence[int]) -> None:
        """Torque mode: MODE = 2 on every puck, then one packed T frame to
        group 5 (four 14-bit slots by PIDX, clamped to ±8191 by the encoder)."""
        self._check_idle()
        self._require_initialized()
        t = list(torques)
        if len(t) != 4:
            raise HandCommandRefused(f"packed hand torques take 4 values (F1, F2, F3, spread), got {len(t)}")
        self._set({m: int(PuckMode.TORQUE) for m in (1, 2, 3, 4)}, "MODE")
        self._send(Frame(host_to_group(HAND_GROUP), encode_packed_torques(self.table.id("TORQ"), t)))

    def realtime(self, config: "CanRealtimeConfig | None" = None, **kwargs: Any) -> "CanRealtimeSession":
        """Start the CAN feedback loop (see :class:`CanRealtimeSession`)."""
        self._check_idle()
        self._require_table()
        if config is None:
            config = CanRealtimeConfig(**kwargs)
        elif kwargs:
            raise HandCommandRefused("give either a CanRealtimeConfig or keyword arguments, not both")
        if config.mode != "none":
            self._require_initialized()
        self._session = CanRealtimeSession(self, config)
        return self._session.start()

    def disconnect(self) -> None:
        """Stop any real-time session; the bus stays open (it is the caller's,
        and may be shared with the arm)."""
        if self._session is not None:
            self._session.stop()
            self._session = None
        self._closed = True


def _puck_name(p: int) -> str:
    return {11: "F1", 12: "F2", 13: "F3", 14: "spread"}.get(p, "?")


__all__ = ["CanBarrettHand", "CanHandConfig", "PuckReport"]
