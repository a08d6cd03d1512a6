"""An emulator of the WAM's pucks and safety module on any python-can bus,
backed by the MuJoCo arm stepping in real time.

This docstring specifies two emulators: this Python one and its compiled
twin ``wamemu`` (``control/emulator/``, :mod:`wam_lab.compiled_emulator`),
which ``EmulatedWamd``, the emulated lab and the wamd tests run by default:
same behaviour, from the same configuration and property tables, without an
interpreter in the tick. This one stays for what the compiled one does not
do: any python-can bus (``wam emulate-pucks`` without ``--compiled``; one bus
shared with the CAN hand's emulator, as ``tests/hand/test_hand_can.py``
does), a ``record`` hook, a test's own clock (``clock=``), and the
emulated lab on ``compiled_pucks=False`` (its scene shared through
``physics=``, below).

It is the hardware's stand-in, not a mock of the host: it speaks the Barrett
puck protocol (``can_protocol``) over a real transport (the cannelloni UDP
tunnel here; SocketCAN or python-can's ``virtual`` bus work the same), so the
host code under test (``puck_host.PuckHost``, and later ``wamd``) is the code
that will drive the real arm. Its pucks run :mod:`wam_lab.puck_firmware`, as
the hand's CAN pucks do; this module is what they drive (the arm, the safety
module) and the I/O: the faults, the batched replies, the tick's fast path.

What it emulates
================
- **Nodes.** Motor pucks 1..DOF (4 for ``wam4``, 7 for ``wam7``) and the
  safety module, node 10 (thesis B.2.2). Each answers property GET/SET by
  the id table of its firmware (``property_table``; ``motor_vers`` and
  ``safety_vers`` are configurable so a test can present unexpected
  firmware, whose ids then differ as on real pucks).
- **Power-on and wake-up.** Motor pucks start in RESET (STAT 0, the monitor
  firmware, which knows only the common ids and LOCK/SAVE/LOAD); SET STAT=2
  (directly or to group 0) wakes one: it is silent for ``wake_time_s`` (its
  transceiver re-starts) and then answers as a motor puck with STAT 2 (LB
  Puck::wake). The safety module starts awake (the thesis sets its VL1/VL2
  before waking the motors).
- **Groups.** Awake motor pucks belong to GRPA/GRPB/GRPC = 0/1/4 (pucks 1-4)
  or 0/2/4 (5-7) (OWD); monitor-firmware pucks answer group 0 and their own
  id; the safety module answers only its own id (LB: group 0 is "every
  motor puck but not the safety puck").
- **Positions.** A GET P (to group 4 or to a puck) is answered on group 3
  with the packed 22-bit motor count: floor(j2pp · q + offset), where q is
  the simulated joint angle. Pucks count from 0 at power-on (incremental
  encoders); SET P redefines the count (LB definePosition), and
  ``zeroed=True`` starts as if that had been done (safety ZERO = 1).
  The tick's request (GET P to group 4) is answered FIRST and the physics
  stepped after: an encoder is sampled when asked, so q is the physics
  state moved on by its velocity to the request's kernel arrival time (the
  state trails it by less than a physics step, or by the request's wait in
  the socket), and the pucks' replies leave in one cannelloni datagram.
  Before, the physics was stepped to "now" first and each reply sent
  separately; under GIL contention that took several ms and wamd skipped
  the tick (``scripts/bench_puck_emulator.py``; ``reply_timing()`` has the
  per-request timings). For the same reason tests run the emulator in a
  process of its own (:mod:`wam_lab.process_proxy`).
- **Torques.** Packed torque frames to groups 1 and 2 (``TORQ | 0x80``, four
  14-bit slots) set each puck's command from its PIDX slot. A puck applies
  its command clamped to +-MT, and only while it is awake, in MODE 2
  (TORQUE) and the safety module is ACTIVE (motor power on). Joint torque =
  j2mp^T (puck torque / IPNM), applied to the MuJoCo arm (zero-order hold).
- **Idle braking.** A motor puck that is not powered (safety module not
  ACTIVE, puck asleep, or puck MODE IDLE) brakes its motor: "When MODE =
  MODE_IDLE, motors will ignore any torque commands sent and apply braking"
  (Barrett WAM User's Manual D1001 AH.00, §7.5). Modelled as shorted
  windings, a viscous motor torque -b·ω_motor (``EmulatorConfig.idle_brake``,
  the assumption and its figures are there), which through the transmission
  is the joint-side damping D = j2mp^T diag(b) j2mp: an idled arm settles
  into a slow fall instead of falling freely. D is stiff for the light
  joints at a 1-2 kHz step, so its diagonal is MuJoCo joint damping
  (``dof_damping``, integrated implicitly); its off-diagonal (the J2/J3 and
  J5/J6 differentials, non-zero only while one motor of a pair is braked and
  the other is not) is split so that the implicit part dominates (see
  ``_update_brakes``). The arm's base (friction) damping is restored when
  power comes on.
- **Safety module.** MODE 0 E-STOP / 1 IDLE / 2 ACTIVE. Software may lower
  the mode but not raise it (LB): the pendant buttons (``pendant_idle``,
  ``pendant_activate``, ``pendant_estop``) do that, and activation puts the
  awake motor pucks in MODE 2 (LB: "after Shift-activate they are in
  MODE=2"). While ACTIVE it supervises, and a fault sets MODE 0, cuts motor
  power (every puck MODE 0, torque 0) and latches the PEN field until
  Shift-idle:

  - velocity: the Cartesian speed of the elbow (J4 axis, 0.55 m from the
    shoulder) and of the 4-DOF endpoint (0.35 m beyond the elbow on wam4, the
    wrist centre on wam7; OWD) above VL2 (m/s x 4096) faults, above VL1
    warns; 0 disables. IFAULT = n ignores the next n velocity faults. The
    speed is the physics' (J(q) qdot), not differenced from position
    replies, so redefining P does not look like a velocity here (it does on
    the real module, which is why hosts send IFAULT first).
  - torque: a puck's applied torque above TL2 (puck units) faults, above TL1
    warns.
  - heartbeat: no position request for ``heartbeat_timeout_s`` (default
    0.1 s = 50 cycles at 500 Hz, OWD's give-up count) faults. The real
    module watches the position traffic rate (LB manual); there is no
    separate heartbeat message.

  Pulling the CAN cable between the PC and the arm (``unplug_bus`` /
  ``plug_bus``): the emulator receives nothing (arriving frames are dropped
  and counted) and sends nothing, while the safety module, inside the arm,
  goes on supervising: with no position requests it faults on heartbeat and
  idles the arm (which the brakes then hold to a slow fall). After plugging
  back in, the pendant's Shift+Idle then Shift+Activate bring it back.

  PEN (32-bit): bits 0-14 five one-hot 3-bit fields VELOCITY, TORQUE,
  VOLTAGE, HEARTBEAT, OTHER (bit0 SAFE, bit1 WARN, bit2 FAULT); bit 24 idle
  light, bit 25 activate light, bits 27:26 buttons = 11 (none pressed). The
  7-segment code (bits 16-23) is not emulated (0).

Shared physics
==============
By default the emulator owns a MuJoCo model of the arm alone and steps it on
its own thread. Given ``physics=`` (a :class:`SharedPhysics`, e.g. the
emulated lab's whole scene in :mod:`wam_lab`), it drives the first
``dof`` joints and actuators of that model instead: it steps it only through
the owner's ``step_to`` (real time, the owner's catch-up rule), takes the owner's lock for every
read and write, writes only the arm's actuators (the hand's stay the hand
emulator's), and asks the owner to hold the arm still until motor power first
comes on (``held_until_active``). Its own thread is still the one that
advances the scene (``physics.step_to(now)`` where it would have stepped its
own arm): the positions it answers are then always those of the physics up to
the moment of the request, as on the standalone emulator — a separate physics
thread, starved by the GIL, advanced in bursts that the controller's velocity
estimate saw as speed spikes.

Faults (``inject``; :mod:`wam_lab.faults`): frames dropped, delayed or cut
short, a stalled or reset puck, an encoder glitch, a stuck brake, a lost
heartbeat, each naming what the safety case expects of it and the test that
checks it.

Not emulated: bus voltage (always SAFE), joint encoders (3-byte replies
only), the hand and F/T pucks, EEPROM SAVE/LOAD persistence beyond the
session, pucks dropping off the bus after an E-stop (LB re-enumerates after
one; here the pucks keep answering with MODE 0).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import can
import mujoco
import numpy as np

from wam_bridge.can_protocol import (HOST, MAX_PUCK_TORQUE, SAFETY_MODULE, STATUS_READY, STATUS_RESET, Group,
                                     PuckMode, PuckTransmission, SafetyMode, encode_packed_position, position_mod22,
                                     reply_id, torque_group_slot)
from wam_bridge.property_table import ROLE_SAFETY, ROLE_TATER, PuckKind, table_for
from wam_description import load
from wam_description.mjcf import to_mjcf

from .faults import Fault, FrameFaults, HeartbeatLoss, ResetPuck, StuckBrake
from .puck_firmware import Puck, PuckFirmware, PuckPlant
from .service import BackgroundService

log = logging.getLogger(__name__)

# PEN fields (barrett_protocol.md §7)
PEN_FIELDS = ("VELOCITY", "TORQUE", "VOLTAGE", "HEARTBEAT", "OTHER")
SAFE, WARN, FAULT = 1, 2, 4
PEN_IDLE_LIGHT = 1 << 24
PEN_ACTIVE_LIGHT = 1 << 25
PEN_NO_BUTTON = 0b11 << 26
_POSITION_REQUEST_ID = 0x400 | (HOST << 5) | Group.WAM   # host -> group 4 (a GET there is the tick's request)


def pen_field(pen: int, name: str) -> int:
    """The 3-bit state (SAFE 1, WARN 2, FAULT 4) of one PEN field."""
    k = PEN_FIELDS.index(name)
    return (pen >> (3 * k)) & 0b111


class SharedPhysics(Protocol):
    """A MuJoCo scene someone else steps (see "Shared physics" above). The
    arm's joints j1..jN and torque motors m1..mN are its first joints and
    actuators."""

    model: "object"   # mujoco.MjModel
    data: "object"    # mujoco.MjData
    lock: "threading.RLock"
    arm_held: bool    # True: the owner keeps the arm's joints still while it steps
    lag_s: float      # simulated time lost to catch-up limits

    def step_to(self, now: float) -> int:
        """Advance the scene to wall-clock ``now`` (under its lock)."""


#: How many of the host's periods the physics runs past its last answered
#: request before it waits (``EmulatorConfig.host_paced_s`` = this / rate).
HOST_PACE_PERIODS = 1.5


@dataclass
class EmulatorConfig:
    """The emulated arm. Times are wall-clock seconds."""

    arm: str = "wam4"
    motor_vers: int = 162  # chosen: a current Puck 2 firmware (>= 61, MT = 43 as the thesis's arm)
    safety_vers: int = 162
    monitor_vers: int = 6  # VERS the bootloader reports while in RESET
    wake_time_s: float = 0.3  # silent after SET STAT=2; LB waits 1.0 s, OWD 1.2 s
    heartbeat_timeout_s: float = 0.1  # 50 cycles at 500 Hz (OWD)
    initial_q: Sequence[float] | None = None  # default: the description's home
    zeroed: bool = False  # start with ZERO = 1 and P = floor(j2pp q) (as if zeroed earlier)
    start_awake: bool = False  # motor pucks start READY instead of RESET
    auto_activate: bool = False  # press Shift+Activate at the first position request after wake-up
    # The arm is held still (as resting on its stops at home, or supported by
    # the operator) until motor power first comes on; False lets it fall.
    held_until_active: bool = False
    timestep: float = 0.0005  # physics step (2 kHz, the description's default)
    # The physics never runs more than this behind in one go (then slows and
    # counts the loss in lag_s). Short: while this process is stalled the
    # host gets no replies and resends stale torques, so catching up a long
    # stall would run the arm open loop for it and hand the host a jump its
    # velocity estimate reads as a speed spike (tens of ms at 0.4 rad/s read
    # as 4-10 rad/s) -- an event of the emulator, never of the real arm. One
    # 500 Hz tick: a reply is never staler than that (at 5 ms, up to 2.5 ticks,
    # the lab's arm overshot past its fault speed in loaded test runs, issue 15).
    max_catch_up_s: float = 0.002
    poll_s: float = 0.001  # receive timeout: physics advances at least this often
    # the compiled emulator only: wait for the next frame in 1 µs polls, not asleep. A real puck
    # answers at once; a thread asleep here woke up to ~1.6 ms late (measured; the VM's halt
    # polling made no difference), which wamd counts as a missed reply (README, issue 15).
    # Costs most of one processor.
    busy_poll: bool = False
    # The physics waits for its host: while the safety module is active it
    # runs at most this far (s) past the arrival of the last group position
    # request answered on time, so a host (or this process) that misses
    # ticks pauses the arm's world instead of leaving it under the stale
    # torques of the last tick. Not while a fault is injected or the bus is
    # unplugged (a broken link, not a slow host). wamd differences the first
    # sample after a wait over the wall time, in which the arm moved only
    # this far: it reads that tick's velocity low. A real arm does not wait:
    # the pucks hold the last torque, and a host that stalls ~10 ms at a time destabilises
    # Table B.3's gains (J4: kp 500, kd 2.5, oscillating to 3-7 rad/s on a
    # 2-core machine without real-time scheduling, issue 15). The emulated
    # lab sets HOST_PACE_PERIODS of wamd's period, so that its tests measure our software,
    # not the machine's scheduler; the waits are counted (host_pauses, their
    # time in lag_s). None: wall-clock physics, as the real arm.
    host_paced_s: float | None = None
    # EEPROM defaults (LB SafetyModule reloads VL/TL from EEPROM; OWD writes MT and TL):
    mt_default: int = 4860  # OWD MT for J1-J3
    vl1_mps: float = 1.8  # warning; LB default 0.9 x fault
    vl2_mps: float = 2.0  # fault; the description's controller.safety.vl2
    tl1: int = 3402  # OWD 0.7 x TL2
    tl2: int = 4860  # OWD TL2
    # Idle braking (module docstring): b per motor, motor side [N·m·s/rad], for
    # motors 1..DOF; 0 = no braking. Barrett publishes no braking figure (the
    # manual, D1001 §7.5, says only that an idle puck "applies braking"), so
    # this ASSUMES the puck shorts the windings, whose torque is then
    # Kt·Ke/R · ω_motor, with the motor constants of the UW Advanced Robotics
    # Lab's WAM spec table (github.com/UW-Advanced-Robotics-Lab/lab-wiki,
    # "Waterloo Steel: Spec Hardware"): M1-M4 Kt = Ke = 0.457 N·m/A, R = 3.473 Ω
    # -> 0.060; M5-M6 0.236, 6.213 Ω -> 0.0090; M7 0.067, 5.205 Ω -> 0.00086.
    # Joint side (j2mp of wam.toml, D = j2mp^T diag(b) j2mp, diagonal when the
    # two motors of a differential brake alike): J1 42²·b = 106, J2 2·28.25²·b
    # = 95.8, J3 2·16.8155²·b = 33.9, J4 18²·b = 19.4 N·m·s/rad. Terminal
    # speeds of the wam4 with the hand at the worst gravity torque of each
    # joint over its range (J2 24.9 N·m arm horizontal, J4 6.2 N·m), less
    # Coulomb friction (0.9 N·m), over braking plus viscous damping:
    # J2 (24.9 - 0.9) / (95.8 + 0.8) = 0.25 rad/s, J4 (6.2 - 0.9) / (19.4 +
    # 0.3) = 0.27 rad/s, J3 0.18 rad/s -- a slow settle, not the free fall of
    # 6 rad/s. (wam7 with the hand: J2 39.1 N·m -> 0.40 rad/s, J4 0.46 rad/s.)
    idle_brake: Sequence[float] = (0.060, 0.060, 0.060, 0.060, 0.0090, 0.0090, 0.00086)
    record: Callable[[str], None] | None = None  # optional event log hook
    # A group position request is answered before the physics is stepped, with
    # the encoders sampled at the request's arrival (the state extrapolated by
    # its velocity over the < 1 physics step it is behind), and all pucks'
    # replies leave in one datagram where the bus can (cannelloni). False: the
    # old order (step the physics to now, then answer each puck separately),
    # kept for the latency benchmark (scripts/bench_puck_emulator.py).
    reply_first: bool = True
    # For a host that asks once per tick (wamd): a group position request
    # whose reply would leave later than this after the request reached the
    # socket (this process was descheduled) is not answered. A real puck
    # answers in well under 0.1 ms. wamd waits 0.6 of a period for replies
    # and drops whatever is queued when the next tick starts; a reply later
    # than a period would be taken as the next tick's position -- one period
    # stale, then a jump the velocity estimate reads as a speed spike -- while
    # unanswered it is a missed tick, which wamd skips. EmulatedWamd and the
    # emulated lab set 0.8 of wamd's period. None: answer every request
    # (a host that waits for its replies).
    reply_deadline_s: float | None = None
    timing_samples: int = 20000  # per-request reply timings kept (reply_timing())
    torque_log_samples: int = 200_000   # per-puck torque frames kept (torque_frames(); 50 s of the wam4 at 1 kHz)


def check_config(cfg: EmulatorConfig, dof: int) -> None:
    """ValueError naming what of ``cfg`` an emulator of ``dof`` motor pucks cannot take
    (both emulators check with this)."""
    if cfg.host_paced_s is not None and not cfg.host_paced_s > 0:
        raise ValueError(f"host_paced_s must be positive (s) or None (the wall clock), got {cfg.host_paced_s!r}")
    idle_brake(cfg, dof)


def idle_brake(cfg: EmulatorConfig, dof: int) -> np.ndarray:
    """The motors' idle braking b (motor side, N·m·s/rad) of pucks 1..dof; ValueError if not that many
    finite non-negative figures."""
    brake = np.asarray(cfg.idle_brake, dtype=float)
    if brake.ndim != 1 or len(brake) < dof or not np.all(np.isfinite(brake[:dof])) or np.any(brake[:dof] < 0):
        raise ValueError(f"idle_brake must have {dof} non-negative entries, got {cfg.idle_brake!r}")
    return brake[:dof].copy()


def puck_properties(cfg: EmulatorConfig, tx: PuckTransmission) -> dict[int, dict[str, int]]:
    """Each node's properties at power-on (motor pucks 1..dof, the safety
    module 10): the firmware's identity, groups and slots (OWD), the
    transmission's CTS and IPNM, and the EEPROM defaults of ``cfg``. One
    source for both emulators (the compiled one is given these)."""
    out: dict[int, dict[str, int]] = {}
    for n in range(1, tx.dof + 1):
        group, pidx = torque_group_slot(n)
        out[n] = {
            "VERS": cfg.motor_vers, "ROLE": ROLE_TATER, "SN": 1000 + n, "ID": n, "ERROR": 0, "ADDR": 0,
            "VALUE": 0, "MODE": PuckMode.IDLE, "TEMP": 30, "PTEMP": 30, "VBUS": 48,
            "GRPA": Group.ALL_MOTORS, "GRPB": group, "GRPC": Group.WAM, "PIDX": pidx,
            "CTS": int(tx.cts[n - 1]), "IPNM": int(tx.ipnm[n - 1]),
            "MT": cfg.mt_default, "TORQ": 0, "POLES": 12 if n <= 4 else 6, "ZERO": 0,
        }
    out[SAFETY_MODULE] = {
        "VERS": cfg.safety_vers, "ROLE": ROLE_SAFETY, "SN": 2000, "ID": SAFETY_MODULE, "ERROR": 0,
        "ADDR": 0, "VALUE": 0, "MODE": SafetyMode.IDLE, "ZERO": 1 if cfg.zeroed else 0,
        "VL1": round(cfg.vl1_mps * 4096), "VL2": round(cfg.vl2_mps * 4096), "TL1": cfg.tl1, "TL2": cfg.tl2,
        "IFAULT": 0, "VBUS": 48, "TEMP": 30,
    }
    return out


@dataclass(frozen=True)
class EmulatorSnapshot:
    """A consistent copy of the emulated hardware's state."""

    sim_time: float
    q: np.ndarray
    qd: np.ndarray
    joint_torque: np.ndarray  # applied to the arm [N·m]
    puck_torque: np.ndarray  # applied, after the MT clamp and power [puck units]
    commanded_puck_torque: np.ndarray  # last packed-torque slots received
    safety_mode: SafetyMode
    pen: int
    puck_stat: dict[int, int]
    puck_mode: dict[int, int]
    elbow_speed: float
    endpoint_speed: float
    position_requests: int
    late_requests: int  # group position requests left unanswered past reply_deadline_s
    frames_rx: int
    frames_tx: int
    malformed: int
    lag_s: float  # physics time lost to catch-up limits (and to waiting for the host: host_paced_s)
    braked: tuple[bool, ...] = ()  # per motor puck: not powered, its motor braking (idle braking)
    brake_torque: np.ndarray | None = None  # joint-side braking torque now, -D·qdot [N·m]
    bus_connected: bool = True  # False while the CAN cable is pulled (unplug_bus)
    frames_dropped_unplugged: int = 0  # frames that arrived while unplugged (never handled)
    events: tuple[str, ...] = ()
    faults: tuple[str, ...] = ()  # the injected faults in force (inject), as 'id: fault'
    fault_counts: dict[str, int] | None = None  # frames dropped, delayed, corrupted, stalled; glitched replies
    host_pauses: int = 0  # times the physics waited for its host (EmulatorConfig.host_paced_s)

    def fault(self, name: str) -> bool:
        return bool(pen_field(self.pen, name) & FAULT)

    def warning(self, name: str) -> bool:
        return bool(pen_field(self.pen, name) & WARN)


class PuckEmulator(BackgroundService):
    """The WAM's pucks and safety module on ``bus`` (see module docstring).

    Run it in a thread with ``start()``/``stop()`` (or as a context manager),
    or in the foreground with ``run()``. The pendant is the ``pendant_*``
    methods; ``snapshot()`` reads the hardware state for tests.
    """

    _thread_name = "puck-emulator"

    def __init__(self, bus, config: EmulatorConfig | None = None, *, clock: Callable[[], float] = time.monotonic,
                 physics: SharedPhysics | None = None):
        self.bus = bus
        self.config = cfg = config or EmulatorConfig()
        self.robot = load(cfg.arm)
        self.dof = self.robot.dof
        check_config(cfg, self.dof)
        if cfg.busy_poll:
            raise ValueError("busy_poll is the compiled emulator's (wamemu); the Python one waits in bus.recv")
        self.tx = PuckTransmission.from_description(self.robot.transmission)
        self._physics = physics
        if physics is None:
            self.model = mujoco.MjModel.from_xml_string(to_mjcf(self.robot, timestep=cfg.timestep))
            # The emulated arm is alone, so contacts can only be self-contacts,
            # and the description's collision envelopes overlap at home (link3 in
            # link1 by 3 cm, the hand on link2) where the real arm rests on its
            # rubber stops. Contacts off; joint limits stay on.
            self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
            self.data = mujoco.MjData(self.model)
        else:
            self.model, self.data = physics.model, physics.data
            names = [self.model.actuator(a).name for a in range(self.dof)]
            if names != [f"m{i}" for i in range(1, self.dof + 1)]:
                raise ValueError(f"shared physics: the arm's motors m1..m{self.dof} must be the first actuators, "
                                 f"got {names}")
        self._mj = mujoco
        self._qadr = np.array([self.model.joint(f"j{i}").qposadr[0] for i in range(1, self.dof + 1)])
        self._vadr = np.array([self.model.joint(f"j{i}").dofadr[0] for i in range(1, self.dof + 1)])
        if physics is None or cfg.initial_q is not None:
            q0 = np.asarray(cfg.initial_q if cfg.initial_q is not None else self.robot.home, dtype=float)
        else:
            q0 = self.data.qpos[self._qadr].copy()   # the scene's owner placed the arm
        if q0.shape != (self.dof,):
            raise ValueError(f"initial_q must have {self.dof} entries, got {q0.shape}")
        if physics is None:
            self.data.qpos[self._qadr] = q0
            mujoco.mj_forward(self.model, self.data)
        else:
            with physics.lock:
                self.data.qpos[self._qadr] = q0
                mujoco.mj_forward(self.model, self.data)
        self._elbow_body = self.model.body("link3").id  # the J4 axis point is fixed on link 3
        self._elbow_point_body = self.model.body("link4").id  # whose origin is that point
        self._end_body = self.model.body("link4").id
        self._frame4 = self.model.site("frame4").id
        # 4-DOF endpoint beyond frame 4 along its z: hand base 0.35 m (wam4, OWD), wrist centre d5 (wam7)
        self._end_offset = 0.35 if self.dof == 4 else self.robot.links[4].d
        self._jacp = np.zeros((3, self.model.nv))

        self._clock = clock
        self._lock = threading.RLock() if physics is None else physics.lock
        self._init_service()
        self._t0: float | None = None
        self._steps = 0
        self._lag_steps = 0
        self._joint_torque = np.zeros(self.dof)
        self._applied_units = np.zeros(self.dof)
        self._events: list[str] = []
        self._late_requests = 0
        self._last_position_request: float | None = None
        self._answered_at: float | None = None   # arrival of the last position request answered on time
        self._host_pauses = 0                    # times the physics waited for its host (host_paced_s)
        self._pausing = False
        self._frames_tx = 0
        self._sample: np.ndarray | None = None   # the encoders, sampled once per request
        self._j2pp = self.tx.j2pp
        self._reply_ids = [reply_id(n, Group.POSITION_REPLY) for n in range(1, self.dof + 1)]
        self._send_batch = getattr(bus, "send_batch", None) if cfg.reply_first else None
        # (arrival, read, replied, stepped, idle since) wall-clock seconds per group position request
        self._timing: deque[tuple[float, float, float, float, float]] = deque(maxlen=max(1, cfg.timing_samples))
        # every packed torque frame's slot for a puck: (wire arrival on this clock, node, value)
        self._torque_frames: deque[tuple[float, int, int]] = deque(maxlen=max(1, cfg.torque_log_samples))
        self._rx_wire = 0.0
        self._t_state: float | None = None   # wall-clock instant the arm's physics state stands for
        self._elbow_speed = self._end_speed = 0.0
        self._speeds_known = False
        self._pen_state = {name: SAFE for name in PEN_FIELDS}
        self._latched = {name: False for name in PEN_FIELDS}
        self._bus_connected = True
        self._frames_dropped_unplugged = 0
        self._faults = FrameFaults()
        self._delayed: deque[tuple[float, list]] = deque()   # (due, reply datagram) held back by DelayFrames
        self._heartbeat_heard: float | None = None   # the last request the safety module heard before HeartbeatLoss
        self._brake_b = idle_brake(cfg, self.dof)
        self._base_damping = self.model.dof_damping[self._vadr].copy()   # the arm's own (friction) damping
        self._braked: tuple[bool, ...] | None = None   # per motor, as last applied
        self._stuck: dict[int, float] = {}                # StuckBrake faults, as last applied
        self._brake_D = np.zeros((self.dof, self.dof))        # joint-side braking damping, j2mp^T diag(b) j2mp
        self._brake_explicit = np.zeros((self.dof, self.dof))  # its part applied as a torque (see _update_brakes)

        motor = table_for(PuckKind.MOTOR, cfg.motor_vers)
        safety = table_for(PuckKind.SAFETY, cfg.safety_vers)
        monitor = table_for(PuckKind.MONITOR, cfg.monitor_vers)
        counts0 = self.tx.joint_to_counts(q0)
        self._offset = np.zeros(self.dof) if cfg.zeroed else -counts0  # P = counts + offset
        props = puck_properties(cfg, self.tx)
        self.pucks: dict[int, Puck] = {
            n: Puck(n, motor, monitor, props[n], STATUS_READY if cfg.start_awake else STATUS_RESET)
            for n in range(1, self.dof + 1)}
        self.pucks[SAFETY_MODULE] = Puck(SAFETY_MODULE, safety, monitor, props[SAFETY_MODULE], STATUS_READY,
                                         is_safety=True)
        plant = PuckPlant(position=self._position, live_value=self._live_value, set_property=self._set_property,
                          position_requested=self._position_requested, torques_commanded=self._torques_commanded,
                          puck_reset=self._puck_reset, event=self._event)
        self.firmware = PuckFirmware(self.pucks, plant, monitor_vers=cfg.monitor_vers, wake_time_s=cfg.wake_time_s,
                                     position_group=Group.WAM,
                                     torque_groups=(Group.TORQUE_LOWER, Group.TORQUE_UPPER),
                                     read_only=("VERS", "ROLE", "SN", "PEN"), max_torque=MAX_PUCK_TORQUE)
        self._armed_auto_activate = cfg.auto_activate
        self._held = cfg.held_until_active
        if physics is not None:
            physics.arm_held = self._held
        with self._lock:
            self._update_brakes()   # every puck starts unpowered: braked

    # ------------------------------------------------------------------
    # Running


    def _serve(self) -> None:
        self.run()

    def run(self, duration_s: float | None = None) -> None:
        """Serve the bus until ``stop()`` (or for ``duration_s``)."""
        end = None if duration_s is None else self._clock() + duration_s
        with self._lock:
            if self._t0 is None:
                self._t0 = self._clock()
        reply_first = self.config.reply_first
        idle_since = time.time()   # when this thread last went back to waiting on the bus
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=self.config.poll_s)
            now = self._clock()
            read = time.time()
            # the bus's time: when this frame reached the socket (its kernel timestamp), on this clock;
            # with nothing to read, now. The heartbeat is judged on it: frames that waited while this
            # process had no processor did come on time, and a stalled emulator is not a silent host
            bus_now = now if msg is None else now - max(read - float(msg.timestamp or read), 0.0)
            self._rx_wire = bus_now
            with self._lock:
                if msg is not None and not self._bus_connected:
                    self._frames_dropped_unplugged += 1   # the cable is pulled: it never reached the arm
                    msg = None                            # (and _on_message, _flush_delayed send nothing)
                if self._faults.active or self._delayed:
                    if msg is not None and self._faults.drops("commands"):
                        msg = None
                    self._flush_delayed(time.monotonic())
                if msg is not None and reply_first and self._is_position_request(msg):
                    # an encoder is sampled when asked: answer from the state
                    # as it is, then let the physics catch up
                    arrival = self._arrival(msg, now, read)
                    if self._too_late(msg):
                        self._late_requests += 1          # of no use any more: a missed tick
                        self._last_position_request = arrival
                    elif not self._answer_position_request(msg, arrival):
                        self._on_message(msg, arrival)
                    replied = time.time()
                    stepped = self._advance(now)
                    self._timing.append((msg.timestamp, read, replied, time.time(), idle_since))
                else:
                    stepped = self._advance(now)
                    if msg is not None:
                        self._on_message(msg, now)
                        if self._is_position_request(msg):
                            t = time.time()
                            self._timing.append((msg.timestamp, read, t, t, idle_since))
                if msg is not None and self._is_position_request(msg):
                    self._last_position_request = bus_now
                self._supervise(now, moved=stepped, bus_now=bus_now)
            idle_since = time.time()
            if end is not None and now >= end:
                break

    def _answer_position_request(self, msg, now: float) -> bool:
        """The tick's group position request, answered without the general
        dispatch (a quarter of its Python time: one encoder sample, one
        datagram). Only in the common case — every motor puck awake, in group
        4, on firmware whose P is this id; False leaves anything else to
        :meth:`_on_message`, which answers and counts exactly the same way
        (a stalled puck hears nothing: counted in ``fault_counts``, not in
        ``position_requests``)."""
        prop = msg.data[0]
        pucks = self._motor_pucks()
        for p in pucks:
            if (p.stat != STATUS_READY or p.wake_at is not None or p.awake_table.names.get(prop) != "P"
                    or Group.WAM not in (p.props.get("GRPA"), p.props.get("GRPB"), p.props.get("GRPC"))):
                return False
        stalled = self._faults.stalled() if self._faults.active else ()
        heard = sum(p.node not in stalled for p in pucks)
        self.firmware.frames_rx += 1
        self.firmware.position_requests += heard
        if stalled:
            self.firmware.unheard += len(pucks) - heard
            self._faults.counts["stalled"] += len(pucks) - heard
        if not heard:
            return True
        self._last_position_request = now
        if self._armed_auto_activate:
            self._armed_auto_activate = False
            self.pendant_activate()
        counts = self._counts(now)
        if self._too_late(msg):   # checked again: this thread may lose the processor in between
            self._late_requests += 1
            return True
        counts = self._read_out(counts)   # only a reply that goes out carries a glitch
        out = [can.Message(arbitration_id=self._reply_ids[i], is_extended_id=False, check=False,
                           data=encode_packed_position(position_mod22(int(counts[i]))))
               for i in range(len(pucks)) if i + 1 not in stalled]
        self._transmit(out)
        self._answered_at = now
        return True

    def _transmit(self, out: list) -> None:
        """Put frames on the bus, one datagram where the bus batches (as the
        pucks' answers to one request), through the injected faults."""
        if self._faults.active:
            out = [m for m in out if not self._faults.drops("replies")]
            out = [self._cut_short(m) if self._faults.corrupts() else m for m in out]
            delay = self._faults.delay() if out else 0.0
            if delay > 0:
                self._delayed.append((time.monotonic() + delay, out))
                return
        self._put(out)

    def _put(self, out: list) -> None:
        if not out:
            return
        if self._send_batch is not None:
            self._send_batch(out)
        else:
            for m in out:
                self.bus.send(m)
        self._frames_tx += len(out)

    @staticmethod
    def _cut_short(m):
        return can.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id, check=False,
                           data=bytes(m.data[:-1]))

    def _flush_delayed(self, now: float) -> None:
        while self._delayed and self._delayed[0][0] <= now:
            out = self._delayed.popleft()[1]
            if self._bus_connected:
                self._put(out)

    # ------------------------------------------------------------------
    # Faults

    def inject(self, fault: Fault) -> int:
        """Start ``fault`` (:mod:`wam_lab.faults`); its id for
        :meth:`clear_fault` (0 for a :class:`ResetPuck`: it happens once)."""
        if getattr(fault, "puck", 1) > self.dof:
            raise ValueError(f"puck {fault.puck}: this arm has motor pucks 1..{self.dof}")
        with self._lock:
            if isinstance(fault, ResetPuck):
                self.firmware.reset(self.pucks[fault.puck], f"fault: puck {fault.puck} reset (brown-out)")
                return 0
            fid = self._faults.add(fault)
            if isinstance(fault, StuckBrake):
                self._update_brakes()
            if isinstance(fault, HeartbeatLoss) and len(self._faults.of(HeartbeatLoss)) == 1:
                # the safety module heard its last request now: its timeout runs from here
                last = self._last_position_request
                self._heartbeat_heard = last if last is not None else self._clock()
            self._event(f"fault {fid} injected: {fault}")
            return fid

    def clear_fault(self, fid: int) -> None:
        """End the injected fault ``fid`` (a latched safety fault stays, as on the arm)."""
        with self._lock:
            fault = self._faults.remove(fid)
            if isinstance(fault, StuckBrake):
                self._update_brakes()
            self._event(f"fault {fid} cleared: {fault}")

    def clear_faults(self) -> None:
        """End every injected fault."""
        with self._lock:
            for fid in list(self._faults.active):
                self.clear_fault(fid)

    def _too_late(self, msg) -> bool:
        """Whether a reply to ``msg`` sent now would come later than
        ``reply_deadline_s`` after it reached the socket."""
        deadline = self.config.reply_deadline_s
        return deadline is not None and bool(msg.timestamp) and time.time() - msg.timestamp > deadline

    @staticmethod
    def _is_position_request(msg) -> bool:
        """A GET to the position group (4) from the host: the per-tick request."""
        aid = msg.arbitration_id
        return (aid == _POSITION_REQUEST_ID and not msg.is_extended_id and len(msg.data) == 1
                and not msg.data[0] & 0x80)

    def _arrival(self, msg, now: float, read: float) -> float:
        """The request's arrival on this emulator's clock: ``now`` less the
        time it waited in the socket (the frame's kernel timestamp), so the
        encoders are sampled at the instant wamd asked, not when this thread
        got the interpreter back."""
        waited = read - float(msg.timestamp or read)
        return now - min(max(waited, 0.0), self.config.max_catch_up_s)

    def torque_frames(self) -> np.ndarray:
        """(N, 3) the torque each packed torque frame gave each puck, the
        latest ``torque_log_samples``: when the frame reached this emulator's
        socket (the kernel's timestamp, on this emulator's clock:
        ``time.monotonic`` by default, CLOCK_MONOTONIC, which a client on this
        machine shares), the puck's node, the value (puck units). A client's
        send time against the first frame carrying its new torque is the
        command-to-torque latency at the wire (``scripts/bench_latency.py``)."""
        with self._lock:            # a copy under the lock (milliseconds); the array outside it
            rows = list(self._torque_frames)
        return np.array(rows, dtype=float).reshape(-1, 3)

    def reply_timing(self) -> np.ndarray:
        """(N, 5) per group position request, wall-clock seconds: arrival at
        the socket (kernel timestamp), read by this thread, last reply sent,
        physics stepped, and when this thread had last gone back to waiting
        on the bus (after arrival: it was busy with earlier work when the
        request came). Latency = replied - arrival."""
        with self._lock:
            return np.array(self._timing, dtype=float).reshape(-1, 5)

    # ------------------------------------------------------------------
    # Pendant

    def pendant_idle(self) -> None:
        """Shift+Idle: E-STOP -> IDLE, clears latched faults."""
        with self._lock:
            s = self.pucks[SAFETY_MODULE]
            if s.props["MODE"] == SafetyMode.ESTOP:
                self._latched = {name: False for name in PEN_FIELDS}
                self._pen_state = {name: SAFE for name in PEN_FIELDS}
            self._set_safety_mode(SafetyMode.IDLE, "pendant Shift+Idle")

    def pendant_activate(self) -> None:
        """Shift+Activate: IDLE -> ACTIVE, motor power on, awake pucks MODE 2."""
        with self._lock:
            if self.pucks[SAFETY_MODULE].props["MODE"] != SafetyMode.IDLE:
                self._event("pendant Shift+Activate ignored: safety module not IDLE")
                return
            self._set_safety_mode(SafetyMode.ACTIVE, "pendant Shift+Activate")
            self._held = False
            if self._physics is not None:
                self._physics.arm_held = False
            for p in self._motor_pucks():
                if p.stat == STATUS_READY:
                    p.props["MODE"] = PuckMode.TORQUE
            self._apply_torques()   # powered: the brakes come off
            self._last_position_request = self._clock()  # the heartbeat watch starts now

    def pendant_estop(self) -> None:
        with self._lock:
            self._fault("OTHER", "pendant E-stop")

    # ------------------------------------------------------------------
    # The CAN cable

    def unplug_bus(self) -> None:
        """Pull the CAN cable between the PC and the arm: from now on no frame
        is received (those that arrive are dropped and counted,
        ``frames_dropped_unplugged``) and none is sent. The safety module is
        in the arm and keeps supervising: with no position requests it faults
        on heartbeat (if ACTIVE) and the idled motors brake."""
        with self._lock:
            if self._bus_connected:
                self._bus_connected = False
                self._event("CAN bus unplugged")

    def plug_bus(self) -> None:
        """Plug the CAN cable back in: frames are received and sent again. A
        fault latched meanwhile stays until the pendant's Shift+Idle (then
        Shift+Activate), as on the real arm."""
        with self._lock:
            if not self._bus_connected:
                self._bus_connected = True
                self._event("CAN bus plugged in")

    @property
    def bus_connected(self) -> bool:
        return self._bus_connected

    # ------------------------------------------------------------------
    # State

    def snapshot(self) -> EmulatorSnapshot:
        with self._lock:
            s = self.pucks[SAFETY_MODULE]
            return EmulatorSnapshot(
                sim_time=float(self.data.time), q=self.data.qpos[self._qadr].copy(),
                qd=self.data.qvel[self._vadr].copy(), joint_torque=self._joint_torque.copy(),
                puck_torque=self._applied_units.copy(),
                commanded_puck_torque=np.array([p.torque_cmd for p in self._motor_pucks()], dtype=float),
                safety_mode=SafetyMode(s.props["MODE"]), pen=self._pen(),
                puck_stat={n: p.stat for n, p in self.pucks.items()},
                puck_mode={n: p.props.get("MODE", 0) for n, p in self.pucks.items()},
                elbow_speed=self._elbow_speed, endpoint_speed=self._end_speed,
                position_requests=self.firmware.position_requests, late_requests=self._late_requests,
                frames_rx=self.firmware.frames_rx, frames_tx=self._frames_tx, malformed=self.firmware.malformed,
                lag_s=self._lag_steps * self.config.timestep if self._physics is None else self._physics.lag_s,
                braked=self._braked,
                brake_torque=-self._brake_D @ self.data.qvel[self._vadr],
                bus_connected=self._bus_connected, frames_dropped_unplugged=self._frames_dropped_unplugged,
                events=tuple(self._events), faults=tuple(f"{k}: {f}" for k, f in self._faults.active.items()),
                fault_counts=dict(self._faults.counts), host_pauses=self._host_pauses)

    def _motor_pucks(self) -> list[Puck]:
        return [self.pucks[n] for n in range(1, self.dof + 1)]

    def _event(self, text: str) -> None:
        self._events.append(f"{self.data.time:9.4f} {text}")
        log.info("puck emulator: %s", text)
        if self.config.record is not None:
            self.config.record(text)

    # ------------------------------------------------------------------
    # Physics

    def _advance(self, now: float) -> bool:
        """Step the arm to wall-clock ``now`` under the present torques
        (shared physics: through its owner, which holds the arm if asked).
        True if the physics moved on."""
        now = self._paced(now)
        if self._physics is not None:
            if self._brake_explicit.any():
                self._apply_torques()   # the explicit part of the braking, from the present speeds
            n = self._physics.step_to(now)
            self._t_state = self._physics.state_wall_time()
            self.firmware.wake(now)
            return n > 0
        dt = self.config.timestep
        target = int((now - self._t0) / dt) - self._lag_steps
        n = target - self._steps
        limit = max(1, int(self.config.max_catch_up_s / dt))
        if n > limit:  # we fell behind (a stalled host process): slow down rather than jump
            self._lag_steps += n - limit
            n = limit
        if n <= 0:
            return False
        self._apply_torques()
        if self._held:
            self.data.time += n * dt  # supported: the clock runs, the arm does not move
        else:
            self._mj.mj_step(self.model, self.data, nstep=n)
        self._steps += n
        self._t_state = self._t0 + (self._steps + self._lag_steps) * dt
        self.firmware.wake(now)
        return True

    def _paced(self, now: float) -> float:
        """``now``, or the time the physics may run to while it waits for
        its host (``EmulatorConfig.host_paced_s``)."""
        lead = self.config.host_paced_s
        # a broken link is not a slow host: unplugged, or with a fault injected, the arm
        # lives on the wall clock under its last torques (what the fault tests promise about)
        if (lead is None or self._answered_at is None or not self._bus_connected or self._faults.active
                or self.pucks[SAFETY_MODULE].props["MODE"] != SafetyMode.ACTIVE):
            return now
        until = self._answered_at + lead
        if now <= until:
            self._pausing = False
            return now
        if not self._pausing:
            self._pausing = True
            self._host_pauses += 1
        return until

    def _powered(self, p: Puck) -> bool:
        return (self.pucks[SAFETY_MODULE].props["MODE"] == SafetyMode.ACTIVE and p.stat == STATUS_READY
                and p.props.get("MODE") == PuckMode.TORQUE)

    def _apply_torques(self) -> None:
        units = np.zeros(self.dof)
        for i, p in enumerate(self._motor_pucks()):
            if self._powered(p):
                mt = max(0, p.props.get("MT", 0))
                units[i] = max(-mt, min(mt, p.torque_cmd))  # the puck clamps its command to MT
        self._applied_units = units
        self._joint_torque = self.tx.puck_to_joint_torque(units)
        self._update_brakes()
        if self._physics is None:
            self.data.ctrl[:] = 0.0
        ctrl = self._joint_torque
        if self._brake_explicit.any():
            ctrl = ctrl + self._brake_explicit @ self.data.qvel[self._vadr]
        self.data.ctrl[: self.dof] = ctrl   # shared scene: the hand's actuators are not ours

    def _update_brakes(self) -> None:
        """Idle braking (module docstring): each unpowered puck's motor damps
        its speed with b (``EmulatorConfig.idle_brake``), the joint-side
        damping D = j2mp^T diag(b_braked) j2mp.

        Light joints (J3, J4, the wrist) with D's tens of N·m·s/rad are stiff
        at a 1-2 kHz step (h·D/M > 2 for an explicit step), so D goes into
        MuJoCo's joint damping, which its Euler and implicit integrators
        integrate implicitly (the description's is implicitfast). That is
        diagonal: D's off-diagonal O (a differential pair with one motor
        braked and the other not) is split as implicit diag(D) + R and
        explicit torque (R - O)·qdot, R = diag(sum_j |O_ij|). R - O is
        positive semi-definite (diagonally dominant) and the implicit part
        exceeds it by D itself, so one step's velocity map (M/h + diag(D) +
        R)^-1 (M/h + R - O) has its eigenvalues in [0, 1]: it damps, never
        amplifies nor flips sign. The explicit torque is refreshed at each
        physics advance and held over its few steps, as the pucks' torques are
        (tests/lab/test_bridge_puck_emulator.py checks that fall against a finer
        step). With both motors of each pair braked alike (the safety module
        idles all pucks at once) O = 0: all of it is implicit joint damping."""
        stuck = self._faults.stuck() if self._faults.active else {}
        braked = tuple(not self._powered(p) or p.node in stuck for p in self._motor_pucks())
        if braked == self._braked and stuck == self._stuck:
            return
        self._stuck = stuck
        j2mp = self.tx.j2mp
        b = np.where(braked, self._brake_b, 0.0) * np.array([stuck.get(n, 1.0) for n in range(1, self.dof + 1)])
        D = j2mp.T @ np.diag(b) @ j2mp
        off = D - np.diag(np.diag(D))
        off[np.abs(off) < 1e-12 * max(1.0, float(np.abs(D).max()))] = 0.0   # terms that cancel (a pair alike)
        R = np.abs(off).sum(axis=1)
        self.model.dof_damping[self._vadr] = self._base_damping + np.diag(D) + R
        self._brake_D = D
        self._brake_explicit = np.diag(R) - off if off.any() else np.zeros_like(D)
        if self._braked is not None:
            on = [i + 1 for i in range(self.dof) if braked[i] and not self._braked[i]]
            off_ = [i + 1 for i in range(self.dof) if self._braked[i] and not braked[i]]
            if on:
                self._event(f"motor brakes on: pucks {on}")
            if off_:
                self._event(f"motor brakes off: pucks {off_}")
        self._braked = braked

    def _counts(self, now: float | None = None) -> np.ndarray:
        """The motor encoders at wall-clock ``now``: the physics state moved on
        by its velocity over the time since the instant it stands for (less
        than a physics step, or a request's wait in the socket), so samples are
        taken when asked rather than on the physics' step grid."""
        q = self.data.qpos[self._qadr]
        if now is not None and self._t_state is not None and not self._held:
            ahead = min(max(now - self._t_state, 0.0), self.config.max_catch_up_s)
            q = q + self.data.qvel[self._vadr] * ahead
        return np.floor(self._j2pp @ q + self._offset)

    def _read_out(self, counts: np.ndarray) -> np.ndarray:
        """``counts`` as one position reply reads them out: through an injected
        :class:`EncoderGlitch`, which each call spends one reply of."""
        return self._faults.glitch(counts) if self._faults.active else counts

    # ------------------------------------------------------------------
    # CAN

    def _on_message(self, msg, now: float) -> None:
        """One frame through the pucks' firmware; their replies to one group
        request leave together (one datagram where the bus batches)."""
        stalled = self._faults.stalled() if self._faults.active else ()
        unheard = self.firmware.unheard
        try:   # every puck answering this request reads the same instant (_position's sample)
            replies = self.firmware.receive(msg, now, deaf=stalled)
        finally:
            self._sample = None
        self._faults.counts["stalled"] += self.firmware.unheard - unheard
        if not replies or not self._bus_connected:
            return
        out = [f.to_message() for f in replies]
        if self._send_batch is not None:
            self._transmit(out)
        else:
            for m in out:
                self._transmit([m])

    # ------------------------------------------------------------------
    # The pucks' plant (wam_lab.puck_firmware.PuckPlant)

    def _position(self, p: Puck, now: float) -> tuple[int, None]:
        if self._sample is None:
            self._sample = self._read_out(self._counts(now))
        return int(self._sample[p.node - 1]), None

    def _live_value(self, p: Puck, name: str, now: float) -> int | None:
        if p.is_safety and name == "PEN":
            return self._pen()
        return None

    def _position_requested(self, now: float) -> None:
        self._last_position_request = now
        self._answered_at = now
        if self._armed_auto_activate and all(q.ready for q in self._motor_pucks()):
            self._armed_auto_activate = False
            self.pendant_activate()

    def _torques_commanded(self, pucks: list[Puck]) -> None:
        for p in pucks:
            self._torque_frames.append((self._rx_wire, p.node, p.torque_cmd))
        self._apply_torques()

    def _puck_reset(self, p: Puck) -> None:
        self._apply_torques()

    def _set_property(self, p: Puck, name: str, value: int, now: float) -> bool:
        if p.is_safety:
            if name == "MODE":
                self._software_safety_mode(value)
                return True
            return False
        if name == "P":
            i = p.node - 1
            self._offset[i] = value - self.tx.joint_to_counts(self.data.qpos[self._qadr])[i]
            return True
        if name in ("MODE", "MT", "TORQ"):
            p.props[name] = value
            self._apply_torques()
            return True
        return False

    # ------------------------------------------------------------------
    # Safety module

    def _software_safety_mode(self, value: int) -> None:
        cur = self.pucks[SAFETY_MODULE].props["MODE"]
        try:
            mode = SafetyMode(value)
        except ValueError:
            return
        if mode >= cur:
            self._event(f"software request safety MODE {mode.name} ignored (pendant only)")
            return
        if mode == SafetyMode.ESTOP:
            self._fault("OTHER", "software E-stop")
        else:
            self._set_safety_mode(mode, "software request")

    def _set_safety_mode(self, mode: SafetyMode, why: str) -> None:
        s = self.pucks[SAFETY_MODULE]
        if s.props["MODE"] != mode:
            self._event(f"safety MODE {SafetyMode(s.props['MODE']).name} -> {mode.name} ({why})")
        s.props["MODE"] = int(mode)
        if mode != SafetyMode.ACTIVE:
            for p in self._motor_pucks():
                p.props["MODE"] = PuckMode.IDLE
                p.torque_cmd = 0
        self._apply_torques()

    def _fault(self, name: str, why: str) -> None:
        self._latched[name] = True
        self._pen_state[name] = FAULT
        self._set_safety_mode(SafetyMode.ESTOP, f"{name} fault: {why}")

    def _pen(self) -> int:
        pen = 0
        for k, name in enumerate(PEN_FIELDS):
            pen |= self._pen_state[name] << (3 * k)
        mode = self.pucks[SAFETY_MODULE].props["MODE"]
        if mode == SafetyMode.IDLE:
            pen |= PEN_IDLE_LIGHT
        if mode == SafetyMode.ACTIVE:
            pen |= PEN_ACTIVE_LIGHT
        return pen | PEN_NO_BUTTON

    def _point_speed(self, body: int, point: np.ndarray) -> float:
        self._mj.mj_jac(self.model, self.data, self._jacp, None, point, body)
        return float(np.linalg.norm(self._jacp @ self.data.qvel))

    def _supervise(self, now: float, moved: bool = True, bus_now: float | None = None) -> None:
        """The safety module's checks. ``moved`` False: the physics has not
        stepped since the last call, so the speeds are those computed then.
        ``bus_now``: the arrival of the frame just read (default ``now``), for
        the heartbeat."""
        s = self.pucks[SAFETY_MODULE].props
        if moved or not self._speeds_known:
            # speeds (kinematics are current after mj_step's forward pass)
            elbow = self.data.xpos[self._elbow_point_body].copy()
            end = (self.data.site_xpos[self._frame4]
                   + self.data.site_xmat[self._frame4].reshape(3, 3)[:, 2] * self._end_offset)
            self._elbow_speed = self._point_speed(self._elbow_body, elbow)
            self._end_speed = self._point_speed(self._end_body, end)
            self._speeds_known = True
        if s["MODE"] != SafetyMode.ACTIVE:
            return
        speed = max(self._elbow_speed, self._end_speed)
        vl1, vl2 = s.get("VL1", 0) / 4096, s.get("VL2", 0) / 4096
        if vl2 > 0 and speed > vl2:
            if s.get("IFAULT", 0) > 0:
                s["IFAULT"] -= 1
            else:
                self._fault("VELOCITY", f"{speed:.3f} m/s above VL2 {vl2:.3f} m/s")
                return
        if not self._latched["VELOCITY"]:
            self._pen_state["VELOCITY"] = WARN if vl1 > 0 and speed > vl1 else SAFE
        tl1, tl2 = s.get("TL1", 0), s.get("TL2", 0)
        peak = float(np.max(np.abs(self._applied_units))) if self.dof else 0.0
        if tl2 > 0 and peak > tl2:
            self._fault("TORQUE", f"puck torque {peak:.0f} above TL2 {tl2}")
            return
        if not self._latched["TORQUE"]:
            self._pen_state["TORQUE"] = WARN if tl1 > 0 and peak > tl1 else SAFE
        last = self._heartbeat_heard if self._faults.heartbeat_lost else self._last_position_request
        at = now if bus_now is None else bus_now
        if last is not None and at - last > self.config.heartbeat_timeout_s:
            self._fault("HEARTBEAT", f"no position request for {1e3 * (at - last):.0f} ms "
                                     f"(timeout {1e3 * self.config.heartbeat_timeout_s:.0f} ms)")


def torque_latencies(frames: np.ndarray, sends, node: int = 1) -> np.ndarray:
    """s from each send time (``time.monotonic``) to the first of ``frames``
    (:meth:`PuckEmulator.torque_frames`) that gives puck ``node`` a torque
    other than the one it had before the send: a command's latency at the
    wire when each send changes that puck's torque. Sends without such a
    frame are left out."""
    mine = frames[frames[:, 1] == node]
    out = []
    for t0 in sends:
        before, after = mine[mine[:, 0] < t0], mine[mine[:, 0] >= t0]
        if len(before) and len(after):
            changed = np.flatnonzero(after[:, 2] != before[-1, 2])
            if len(changed):
                out.append(after[changed[0], 0] - t0)
    return np.array(out)
