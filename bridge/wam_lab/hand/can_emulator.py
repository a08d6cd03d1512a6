"""An emulator of the BH8-280's four hand pucks (11-14) on any python-can bus,
backed by a :class:`~wam_lab.hand.model.HandModel` (barrett_protocol.md §10).

It is the hand's stand-in, not a mock of the host: its pucks run the firmware
the arm's do (:mod:`wam_lab.puck_firmware`: addressing, wake-up, properties,
packing), with the hand's motors as their plant, over a real transport (the cannelloni UDP tunnel in the tests), so the
driver under test (:class:`~wam_bridge.hand.can_driver.CanBarrettHand`) is the
code that drives a real hand. It can share a bus with the arm's
:class:`~wam_lab.puck_emulator.PuckEmulator` (on python-can's ``virtual``
bus, or two SocketCAN sockets): it answers only nodes 11-14 and groups 0 and
5, and the arm's pucks ignore those.

What it emulates
================
- **Power-on and wake-up** (§3): the pucks start in RESET (STAT 0, the
  monitor firmware's ids); SET STAT=2 wakes one: silent for ``wake_time_s``,
  then READY with the motor firmware ``vers`` and ROLE BHAND (5).
- **Groups**: GRPA/GRPB/GRPC = 0/5/5 (OWD); SET GRPx moves a puck.
- **Properties**: GET answered on group 6 (4 or 6 bytes by width), SET stored;
  P, SG, JP, MODE, STAT are live. GET P (to a puck or to group 5) is answered
  on group 3 with packed 22-bit counts, 6 bytes on fingers with a breakaway
  encoder (``joint_encoders``): motor, then inner-link encoder.
- **Modes**: 0 IDLE (motor off: the fingers are not back-drivable, they stay),
  2 TORQUE (drive toward the sign of T with |T| as the torque limit), 3 PID
  (hold or follow SET P), 4 VELOCITY (V counts/ms, ramped at ACCEL),
  5 TRAPEZOIDAL (to E at MV, ACCEL). Every motion is torque-limited by MT.
- **CMD** 13 HI (open to the stop at IVEL, then that is 0 counts), 14/15
  IC/IO (by DS), 16/17 TC/TO (at MCV / MOV until stalled), 18 CLOSE (to CT at
  MCV), 19 M (to DP at MV), 20 OPEN (to OT at MOV). SET M moves to M.
- **Done test** (§10): while a trapezoidal move or a CMD runs MODE reads 5;
  when it ends (reached: its trapezoid over, within ``position_tolerance_counts``
  and slower than 1000 counts/s; stalled for TSTOP ms on an object or a stop;
  or strain ≥ HSG when HSG ≠ 0 while closing: a CLOSE, an IC, or a move to a
  larger count) the puck goes to PID holding the position if HOLD ≠ 0, else
  IDLE. The moves are :mod:`wam_lab.hand.motion`'s, which the BH8-262 runs too.
- **Blocked fingers**: the model winds the drive up against an obstacle; at
  its breakaway torque the TorqueSwitch slips, the inner link (and its
  encoder, JP) stops and the outer link closes on; the strain gauge rises with
  the load torque.

Choices where the notes are silent (said here, not in the notes): MT is in
puck units of ``full_torque_units`` (8191, the packed-torque slot's range) of
full motor torque; SG is the model's 8-bit gauge × 16 (the BH8-280's 12-bit
range); MODE 4 does not end on a stall (a velocity loop keeps pushing at MT;
the host ends it); before HI the counts carry a power-on offset
(``power_on_offset``), which HI removes. Not emulated: tactile pads (ROLE
0x1000, TACT), the F/T sensor, temperature rise, brown-out, EEPROM.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping

from wam_bridge.can_protocol import STATUS_READY, STATUS_RESET, PuckMode
from wam_bridge.property_table import ROLE_BHAND, PropertyTable, PuckKind, table_for
from wam_bridge.hand.bh280 import (ACCEL_ONE, CMD_CLOSE, CMD_HI, CMD_IC, CMD_IO, CMD_MOVE, CMD_NAMES, CMD_OPEN, CMD_TC, CMD_TO,
                                   HAND_GROUPS, HAND_PUCK_IDS, STRAIN_MAX, BH280Transmission)
from wam_bridge.hand.protocol import SPREAD

from ..errors import EmulatorError
from ..puck_firmware import Puck, PuckFirmware, PuckPlant
from ..service import BackgroundService
from .model import HandModel, KinematicHandConfig, KinematicHandModel
from .motion import Seek, Trapezoid, outcome

log = logging.getLogger(__name__)


def bh280_model_config(transmission: BH280Transmission | None = None, **overrides) -> KinematicHandConfig:
    """A :class:`KinematicHandConfig` at the BH8-280's resolution: its units,
    and the contact compliance of the serial hand's model scaled by the ratio
    of the finger ranges (199111 / 17500), so touching winds up the same angle."""
    tx = transmission or BH280Transmission()
    units = tx.units()
    kw = dict(units=units, contact_compliance_counts=200.0 * units.finger_counts / 17500.0)
    kw.update(overrides)
    return KinematicHandConfig(**kw)


@dataclass
class CanHandEmulatorConfig:
    """The emulated hand. Times are simulated seconds (wall × ``time_scale``)."""

    vers: int = 162                  # motor puck firmware (Puck 2, >= 132: HOLD = 77)
    monitor_vers: int = 6            # VERS the bootloader reports in RESET
    wake_time_s: float = 0.3         # silent after SET STAT=2 (LB waits 1 s; wall seconds)
    start_awake: bool = False
    initialized: bool = False        # start as if HI had run
    joint_encoders: bool = True      # fingers answer GET P with 6 bytes (motor + breakaway encoder)
    time_scale: float = 1.0          # simulated seconds per wall second (tests run moves faster)
    poll_s: float = 0.001            # receive timeout: the physics advances at least this often (wall)
    max_step_s: float = 0.02         # simulated time advanced in one go at most (then the hand slows)
    transmission: BH280Transmission = field(default_factory=BH280Transmission)
    model: HandModel | None = None   # default: KinematicHandModel(bh280_model_config())
    full_torque_units: int = 8191    # puck torque units at the model's full torque (chosen)
    power_on_offset: tuple[int, int, int, int] = (-1234, 2345, -3456, 789)  # counts before HI (chosen)
    position_tolerance_counts: float = 20.0   # a move has arrived within this (0.014° of inner link)
    position_time_constant_s: float = 0.01    # proportional tail of a move, and PID hold
    torque_mode_counts_per_s: float = 200000.0  # drive speed in MODE 2 (chosen: 1 s for a full close)
    # Per-motor (F1, F2, F3, spread) EEPROM defaults; velocities counts/ms, ACCEL Q8.8 counts/ms².
    mv: tuple[int, int, int, int] = (200, 200, 200, 60)
    ivel: tuple[int, int, int, int] = (100, 100, 100, 40)
    accel: int = 2 * ACCEL_ONE
    mt: tuple[int, int, int, int] = (6000, 6000, 6000, 6000)
    tstop_ms: int = 50
    hold: tuple[int, int, int, int] = (0, 0, 0, 1)   # BHAPI: "generally set to 1 only for the spread"
    # Faults: nodes that never answer, nodes that never leave RESET, ROLE / VERS overrides.
    silent: frozenset[int] = frozenset()
    stuck_in_reset: frozenset[int] = frozenset()
    roles: Mapping[int, int] = field(default_factory=dict)
    versions: Mapping[int, int] = field(default_factory=dict)
    record: Callable[[str], None] | None = None

    def __post_init__(self) -> None:
        if not self.time_scale > 0:
            raise EmulatorError("CanHandEmulatorConfig.time_scale must be positive")
        for name in ("silent", "stuck_in_reset"):
            bad = set(getattr(self, name)) - set(HAND_PUCK_IDS)
            if bad:
                raise EmulatorError(f"CanHandEmulatorConfig.{name}: {sorted(bad)} are not hand pucks 11-14")


class _Motion:
    """A running motion of one digit: what the firmware's motor loop does."""

    kind = "idle"
    closing = False


class _Idle(_Motion):
    pass


@dataclass
class _Hold(_Motion):
    target: float
    kind: str = "pid"


@dataclass
class _Velocity(_Motion):
    kind: str = "velocity"
    v: float = 0.0


@dataclass
class _Torque(_Motion):
    kind: str = "torque"


@dataclass
class _Digit:
    """A hand puck: its firmware state, and the motor it drives."""

    puck: Puck
    motor: int                  # 1..4
    offset: float               # reported P = model counts + offset
    joint_offset: float
    motion: _Motion | Trapezoid | Seek = field(default_factory=_Idle)
    last_end: str = ""

    @property
    def node(self) -> int:
        return self.puck.node

    @property
    def props(self) -> dict[str, int]:
        return self.puck.props

    @property
    def m(self) -> int:
        return self.motor - 1


@dataclass(frozen=True)
class CanHandSnapshot:
    """A consistent copy of the emulated hand for tests."""

    sim_time: float
    counts: tuple[float, ...]            # model motor counts (0 = open stop)
    reported: tuple[int, ...]            # what GET P answers
    joint_counts: tuple[int, ...]        # breakaway encoders (fingers)
    strain: tuple[int, ...]              # SG, 12-bit
    mode: dict[int, int]
    stat: dict[int, int]
    motion: dict[int, str]
    last_end: dict[int, str]             # how the last motion ended: reached, stalled, strain
    inner_rad: tuple[float, ...]
    outer_rad: tuple[float, ...]
    breakaway_counts: tuple[float | None, ...]
    position_requests: int
    frames_rx: int
    frames_tx: int
    malformed: int
    events: tuple[str, ...]


class CanHandEmulator(BackgroundService):
    """The BH8-280's pucks on ``bus`` (see the module docstring). ``start()`` /
    ``stop()`` run it in a thread (or use it as a context manager)."""

    _thread_name = "can-hand-emulator"

    def __init__(self, bus, config: CanHandEmulatorConfig | None = None, *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.bus = bus
        self.config = cfg = config or CanHandEmulatorConfig()
        self.tx = cfg.transmission
        self.model: HandModel = cfg.model or KinematicHandModel(bh280_model_config(self.tx))
        self.units = self.model.units
        self._clock = clock
        self._lock = threading.RLock()
        self._init_service()
        self._last_wall: float | None = None
        self.sim_time = 0.0
        self._events: list[str] = []
        self._frames_tx = 0
        self.motor_table: PropertyTable = table_for(PuckKind.MOTOR, cfg.vers)
        self.monitor_table: PropertyTable = table_for(PuckKind.MONITOR, cfg.monitor_vers)
        self.digits: dict[int, _Digit] = {}
        for k, node in enumerate(HAND_PUCK_IDS):
            motor = k + 1
            spread = motor == SPREAD
            hi = self.units.max_counts(motor)
            props = {
                "VERS": cfg.versions.get(node, cfg.vers), "ROLE": cfg.roles.get(node, ROLE_BHAND | 0x800),
                "SN": 3000 + node, "ID": node, "ERROR": 0, "ADDR": 0, "VALUE": 0, "MODE": PuckMode.IDLE,
                "TEMP": 30, "OTEMP": 65, "GRPA": HAND_GROUPS[0], "GRPB": HAND_GROUPS[1], "GRPC": HAND_GROUPS[2],
                "PIDX": motor, "CTS": self.tx.cts, "IPNM": 2700, "MT": cfg.mt[k], "TORQ": 0, "V": 0,
                "MV": cfg.mv[k], "MCV": cfg.mv[k], "MOV": cfg.mv[k], "IVEL": cfg.ivel[k], "ACCEL": cfg.accel,
                "TSTOP": cfg.tstop_ms, "HOLD": cfg.hold[k], "HSG": 0, "LSG": 0, "CMD": 0,
                "E": 0, "M": 0, "DP": hi // 2, "DS": hi // 10, "OT": 0, "CT": hi, "IOFF": 0,
                "KP": 0, "KI": 0, "KD": 0,
            }
            if spread:
                props["ROLE"] = cfg.roles.get(node, ROLE_BHAND)   # the spread has no strain gauge
            offset = 0.0 if cfg.initialized else float(cfg.power_on_offset[k])
            puck = Puck(node, self.motor_table, self.monitor_table, props,
                        STATUS_READY if cfg.start_awake else STATUS_RESET)
            self.digits[node] = _Digit(puck, motor, offset, offset / 3.0)
        plant = PuckPlant(position=self._position, live_value=self._live_value, set_property=self._set_property,
                          position_requested=lambda now: None, torques_commanded=lambda pucks: None,
                          puck_reset=self._puck_reset, event=self._event)
        self.firmware = PuckFirmware({n: d.puck for n, d in self.digits.items()}, plant,
                                     monitor_vers=cfg.monitor_vers, wake_time_s=cfg.wake_time_s,
                                     position_group=HAND_GROUPS[1], torque_groups=None,
                                     read_only=("VERS", "ROLE", "SN", "SG", "JP", "ID"),
                                     max_torque=cfg.full_torque_units, stuck_in_reset=cfg.stuck_in_reset)

    # ------------------------------------------------------------------ running

    def _serve(self) -> None:
        self.run()

    def run(self) -> None:
        """Serve the bus until :meth:`stop`."""
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=self.config.poll_s)
            except Exception as e:  # the bus was shut down under us: end quietly
                if self._stop.is_set():
                    return
                log.warning("can hand emulator: receive failed: %s", e)
                return
            with self._lock:
                self._advance(self._clock())
                if msg is not None:
                    self.on_message(msg)

    # ------------------------------------------------------------------ state
    def set_obstacle(self, finger: int, inner_rad: float | None, outer_rad: float | None = None) -> None:
        """Put an object in finger ``finger``'s way (KinematicHandModel only)."""
        set_obstacle = getattr(self.model, "set_obstacle", None)
        if set_obstacle is None:
            raise EmulatorError(f"{type(self.model).__name__} has no set_obstacle")
        with self._lock:
            set_obstacle(finger, inner_rad, outer_rad)

    def snapshot(self) -> CanHandSnapshot:
        with self._lock:
            st = self.model.state()
            return CanHandSnapshot(
                sim_time=self.sim_time, counts=tuple(st.counts),
                reported=tuple(self._reported(d) for d in self.digits.values()),
                joint_counts=tuple(self._joint(d) for d in self.digits.values() if d.motor != SPREAD),
                strain=tuple(self._strain(d) for d in self.digits.values()),
                mode={n: d.props["MODE"] for n, d in self.digits.items()},
                stat={n: d.puck.stat for n, d in self.digits.items()},
                motion={n: d.motion.kind for n, d in self.digits.items()},
                last_end={n: d.last_end for n, d in self.digits.items()},
                inner_rad=tuple(st.inner_rad), outer_rad=tuple(st.outer_rad),
                breakaway_counts=tuple(st.breakaway_counts), position_requests=self.firmware.position_requests,
                frames_rx=self.firmware.frames_rx, frames_tx=self._frames_tx, malformed=self.firmware.malformed,
                events=tuple(self._events))

    def _event(self, text: str) -> None:
        self._events.append(f"{self.sim_time:9.4f} {text}")
        log.info("can hand emulator: %s", text)
        if self.config.record is not None:
            self.config.record(text)

    def _reported(self, d: _Digit) -> int:
        return int(math.floor(self.model.state().counts[d.m] + d.offset))

    def _joint(self, d: _Digit) -> int:
        """The breakaway encoder: the inner link's angle (it stops when the clutch slips)."""
        inner = self.model.state().inner_rad[d.m]
        return int(math.floor(inner * self.tx.joint_counts_per_rad() + d.joint_offset))

    def _strain(self, d: _Digit) -> int:
        if d.motor == SPREAD:
            return 0
        return min(STRAIN_MAX, 16 * int(self.model.state().strain[d.m]))

    # ------------------------------------------------------------------ physics
    def _advance(self, wall: float) -> None:
        if self._last_wall is None:
            self._last_wall = wall
            return
        dt = (wall - self._last_wall) * self.config.time_scale
        self._last_wall = wall
        self.firmware.wake(wall)
        if dt <= 0:
            return
        dt = min(dt, self.config.max_step_s)
        self.sim_time += dt
        if all(isinstance(d.motion, _Idle) for d in self.digits.values()) and self.model.at_rest():
            return
        st = self.model.state()
        vel, lim = [], []
        for d in self.digits.values():
            v, tl = self._setpoint(d, dt, st)
            vel.append(v)
            lim.append(tl)
        self.model.step(dt, vel, lim)
        st = self.model.state()
        for d in self.digits.values():
            self._check_end(d, dt, st)

    def _mt(self, d: _Digit) -> float:
        return max(0.0, min(1.0, d.props["MT"] / self.config.full_torque_units))

    def _setpoint(self, d: _Digit, dt: float, st) -> tuple[float, float]:
        """(velocity counts/s, torque limit 0..1) of digit ``d`` for the next ``dt``."""
        mo, p, cfg = d.motion, st.counts[d.m], self.config
        if isinstance(mo, _Idle):
            return 0.0, self._mt(d)
        if isinstance(mo, _Hold):
            return (mo.target - p) / cfg.position_time_constant_s, self._mt(d)
        if isinstance(mo, _Velocity):
            target = d.props["V"] * 1000.0
            a = max(1.0, d.props["ACCEL"]) / ACCEL_ONE * 1e6
            mo.v += max(-a * dt, min(a * dt, target - mo.v))
            return mo.v, self._mt(d)
        if isinstance(mo, _Torque):
            t = d.puck.torque_cmd
            if t == 0:
                return 0.0, self._mt(d)
            limit = min(abs(t) / cfg.full_torque_units, self._mt(d))
            return math.copysign(cfg.torque_mode_counts_per_s, t), limit
        if isinstance(mo, (Trapezoid, Seek)):
            return mo.velocity(dt, p), self._mt(d)
        raise AssertionError(mo)

    def _check_end(self, d: _Digit, dt: float, st) -> None:
        mo = d.motion
        if not isinstance(mo, (Trapezoid, Seek)):
            return
        hsg = d.props["HSG"]
        end = outcome(mo, dt=dt, p=st.counts[d.m], stalled=st.stalled[d.m], strain=self._strain(d),
                      strain_limit=hsg if hsg > 0 else None, tstop_s=max(1, d.props["TSTOP"]) / 1000.0,
                      tolerance=self.config.position_tolerance_counts, spread=d.motor == SPREAD,
                      speed=st.velocity[d.m], still_speed=1000.0)
        if end is not None:
            self._end(d, end)

    def _end(self, d: _Digit, how: str) -> None:
        mo = d.motion
        if isinstance(mo, Seek) and mo.why == "HI":
            # HI: the open stop is the origin of both encoders.
            st = self.model.state()
            d.offset = -st.counts[d.m]
            d.joint_offset = -st.inner_rad[d.m] * self.tx.joint_counts_per_rad() if d.motor != SPREAD else 0.0
            how = "initialized"
        d.last_end = how
        self._event(f"puck {d.node} {mo.why} ended: {how}")
        self._rest(d, mo.target if how == "reached" else None)

    def _rest(self, d: _Digit, target: float | None = None) -> None:
        """End of a motion: hold the target (or where it stopped) in PID if
        HOLD, else motor off."""
        if d.props["HOLD"]:
            d.motion = _Hold(self.model.state().counts[d.m] if target is None else target)
            d.props["MODE"] = PuckMode.PID
        else:
            d.motion = _Idle()
            d.props["MODE"] = PuckMode.IDLE

    # ------------------------------------------------------------------ CAN
    def on_message(self, msg) -> None:
        """Handle one frame from the bus (public so another emulator's loop may feed it)."""
        for frame in self.firmware.receive(msg, self._clock(), deaf=self.config.silent):
            self.bus.send(frame.to_message())
            self._frames_tx += 1

    # ------------------------------------------------------------------ the pucks' plant (PuckPlant)
    def _position(self, p: Puck, now: float) -> tuple[int, int | None]:
        d = self.digits[p.node]
        joint = self._joint(d) if self.config.joint_encoders and d.motor != SPREAD else None
        return self._reported(d), joint

    def _live_value(self, p: Puck, name: str, now: float) -> int | None:
        d = self.digits[p.node]
        if name == "SG":
            return self._strain(d)
        if name == "JP":
            return self._joint(d) if d.motor != SPREAD and self.config.joint_encoders else 0
        return None

    def _puck_reset(self, p: Puck) -> None:
        d = self.digits[p.node]
        d.motion = _Idle()
        d.props["MODE"] = PuckMode.IDLE

    def _set_property(self, p: Puck, name: str, value: int, now: float) -> bool:
        d = self.digits[p.node]
        if name == "MODE":
            self._set_mode(d, value)
            return True
        if name == "CMD":
            self._command(d, value)
            return True
        if name == "P":
            if isinstance(d.motion, _Hold):
                d.motion.target = value - d.offset            # PID: the streamed position command
            else:
                d.offset = value - self.model.state().counts[d.m]   # otherwise: define the position
            return True
        if name == "M":
            d.props["M"] = value
            self._trap(d, value, d.props["MV"], "M")
            return True
        if name in ("MCV", "MOV"):
            d.props["MV"] = value     # BHAPI: writes of MCV or MOV also write MV
        return False

    def _set_mode(self, d: _Digit, value: int) -> None:
        p = self.model.state().counts[d.m]
        if value == PuckMode.IDLE:
            d.motion = _Idle()
        elif value == PuckMode.TORQUE:
            d.motion = _Torque()
        elif value == PuckMode.PID:
            d.motion = _Hold(p)
        elif value == PuckMode.VELOCITY:
            d.motion = _Velocity(v=self.model.state().velocity[d.m])
        elif value == PuckMode.TRAPEZOIDAL:
            self._trap(d, d.props["E"], d.props["MV"], "E")
            return
        else:
            return  # DUTY and unknown modes are not emulated: ignored
        d.props["MODE"] = int(value)

    def _accel(self, d: _Digit) -> float:
        return max(1, d.props["ACCEL"]) / ACCEL_ONE * 1e6   # Q8.8 counts/ms² -> counts/s²

    def _trap(self, d: _Digit, target_reported: float, mv: int, why: str) -> None:
        st = self.model.state()
        d.motion = Trapezoid(st.counts[d.m], target_reported - d.offset, max(1, mv) * 1000.0, self._accel(d),
                             gain=1.0 / self.config.position_time_constant_s, v0=st.velocity[d.m], why=why,
                             closing=None if why not in ("CLOSE", "IC") else True)
        d.props["MODE"] = PuckMode.TRAPEZOIDAL

    def _seek(self, d: _Digit, direction: float, v: int, why: str) -> None:
        d.motion = Seek(direction, max(1, v) * 1000.0, self._accel(d), why=why)
        d.props["MODE"] = PuckMode.TRAPEZOIDAL

    def _command(self, d: _Digit, cmd: int) -> None:
        pr = d.props
        now = self._reported(d)
        self._event(f"puck {d.node} CMD {CMD_NAMES.get(cmd, cmd)}")
        if cmd == CMD_HI:
            self._seek(d, -1.0, pr["IVEL"], "HI")
        elif cmd == CMD_CLOSE:
            self._trap(d, pr["CT"], pr["MCV"], "CLOSE")
        elif cmd == CMD_OPEN:
            self._trap(d, pr["OT"], pr["MOV"], "OPEN")
        elif cmd == CMD_MOVE:
            self._trap(d, pr["DP"], pr["MV"], "M")
        elif cmd == CMD_IC:
            self._trap(d, now + pr["DS"], pr["MCV"], "IC")
        elif cmd == CMD_IO:
            self._trap(d, now - pr["DS"], pr["MOV"], "IO")
        elif cmd == CMD_TC:
            self._seek(d, 1.0, pr["MCV"], "TC")
        elif cmd == CMD_TO:
            self._seek(d, -1.0, pr["MOV"], "TO")
        else:
            self._event(f"puck {d.node}: CMD {cmd} not emulated, ignored")


__all__ = ["CanHandEmulator", "CanHandEmulatorConfig", "CanHandSnapshot", "bh280_model_config"]
