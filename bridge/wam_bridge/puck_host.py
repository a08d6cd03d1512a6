"""The host side of the puck protocol in Python: enumerate, wake,
initialise in the thesis's order, zero, read positions, send torques.

This is the reference the C++ ``wamd`` is checked against and the driver the
tests run against the puck emulator; it works on any python-can bus
(``socketcan`` on a lab machine). It runs a control loop in Python only for
tests and tools: the real-time loop belongs to ``wamd``.

Start-up, after LB's standard path (barrett_protocol.md §8) with the
thesis's CAN Setup (B.2.2) in the middle:

1. ``enumerate()``: GET STAT to nodes 1..31; read VERS and ROLE of each
   responder; require the safety module and pucks 1..DOF.
2. ``check_firmware()``: refuse unexpected VERS (FirmwareError naming both).
3. ``initialise()``: VL1, VL2 to the safety module, STAT = READY to all motors,
   wait, MT to all motors: the thesis's order; then read STAT back (2) and
   each puck's CTS and IPNM, and check that P and TORQ share ids (LB
   "incompatible firmware").
4. ``zero(home)`` if the safety module's ZERO is not 1: IFAULT, SET P =
   floor(j2pp · home) per puck, ZERO = 1 (LB definePosition).
5. The operator presses Shift+Activate; ``wait_for_safety_mode(ACTIVE)``.
6. Each cycle: ``read_positions()`` (GET P to group 4, DOF replies on group 3)
   then ``send_joint_torques(tau)`` (packed frames to groups 1 and 2).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Sequence

import numpy as np

from .can_protocol import (SAFETY_MODULE, STATUS_READY, Frame, Group, PropertySet, PuckTransmission,
                           SafetyMode, Step, decode_id, decode_packed_position, decode_property, encode_get,
                           encode_set, host_to_group, host_to_node, reply_id, thesis_initialisation,
                           velocity_to_property, wake_sequence)
from .errors import FirmwareError, ProtocolError, PuckError, PuckTimeoutError, SafetyFaultError
from .property_table import PropertyTable, PuckKind, kind_from_status, table_for
from wam_description import load
from wam_description.urdf import to_urdf

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PuckInfo:
    node: int
    stat: int
    role: int
    vers: int

    @property
    def kind(self) -> PuckKind:
        return kind_from_status(self.stat, self.role)


@dataclass
class HostConfig:
    """What the host expects of the arm and how it talks to it."""

    arm: str = "wam4"
    motor_vers: tuple[int, int] = (61, 10**6)  # accepted motor firmware VERS range (P = 48, TORQ = 42, MT = 43)
    safety_vers: tuple[int, int] = (61, 10**6)
    reply_timeout_s: float = 0.05  # LB waits 50 ms for a waking puck's STAT
    position_timeout_s: float = 0.05
    enumerate_timeout_s: float = 0.05  # how long to collect STAT replies from nodes 1..31 (LB: 1 ms per id)
    wake_time_s: float = 1.0  # LB Puck::wake
    wake_gap_s: float = 0.01
    vl1_mps: float = 1.5  # description controller.safety.vl1
    vl2_mps: float = 2.0  # description controller.safety.vl2
    max_torque: int = 4000  # MT, the thesis's value (B.2.2)
    compact_sets: bool = True  # the thesis's 4-byte SETs in the initialisation


class PuckHost:
    """Drives the pucks of one WAM over ``bus`` (any python-can bus)."""

    def __init__(self, bus, config: HostConfig | None = None):

        self.bus = bus
        self.config = config or HostConfig()
        self.robot = load(self.config.arm)
        self.dof = self.robot.dof
        self.nodes = list(range(1, self.dof + 1))
        self.common = table_for(PuckKind.UNKNOWN, 0)
        self.motor: PropertyTable | None = None
        self.safety: PropertyTable | None = None
        self.pucks: dict[int, PuckInfo] = {}
        self.transmission = PuckTransmission.from_description(self.robot.transmission)
        self.initialisation_frames: list[Frame] = []

    # ------------------------------------------------------------------
    # Low level

    def send(self, frame: Frame) -> Frame:
        self.bus.send(frame.to_message())
        return frame

    def _collect(self, want: Callable[[Frame], bool], count: int, timeout: float) -> list[Frame]:
        """Frames matching ``want`` until ``count`` arrived or ``timeout``."""
        out: list[Frame] = []
        deadline = time.monotonic() + timeout
        while len(out) < count:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            msg = self.bus.recv(timeout=left)
            if msg is None:
                break
            try:
                f = Frame.from_message(msg)
            except ProtocolError:
                continue
            if want(f):
                out.append(f)
        return out

    def _table(self, node: int) -> PropertyTable:
        if node == SAFETY_MODULE:
            return self.safety or self.common
        return self.motor or self.common

    def get(self, node: int, name: str, *, table: PropertyTable | None = None,
            timeout: float | None = None) -> int:
        """GET one property of one node (reply on group 6)."""
        t = table or self._table(node)
        pid = t.id(name)
        rid = reply_id(node, Group.PROPERTY_REPLY)

        def want(f: Frame) -> bool:
            if f.can_id != rid:
                return False
            try:
                op = decode_property(f.data)
            except ProtocolError:
                return False
            return isinstance(op, PropertySet) and op.prop == pid

        self.send(Frame(host_to_node(node), encode_get(pid)))
        got = self._collect(want, 1, self.config.reply_timeout_s if timeout is None else timeout)
        if not got:
            raise PuckTimeoutError(f"node {node}: no reply to GET {name} (id {pid})")
        return decode_property(got[0].data).value  # type: ignore[union-attr]

    def set(self, node: int, name: str, value: int, *, group: bool = False, table: PropertyTable | None = None,
            width: int = 32) -> Frame:
        t = table or (self.motor if group else self._table(node)) or self.common
        to = host_to_group(node) if group else host_to_node(node)
        return self.send(Frame(to, encode_set(t.id(name), value, width=width)))

    def run(self, steps: Iterable[Step]) -> None:
        for s in steps:
            log.debug("send %r (%s)", s.frame, s.why)
            self.send(s.frame)
            if s.wait_s:
                time.sleep(s.wait_s)

    # ------------------------------------------------------------------
    # Start-up

    def enumerate(self, nodes: Iterable[int] = range(1, 32), timeout: float | None = None) -> dict[int, PuckInfo]:
        """GET STAT to every node; then VERS and ROLE of each responder."""
        nodes = list(nodes)
        timeout = self.config.enumerate_timeout_s if timeout is None else timeout
        stat_id = self.common.id("STAT")
        for n in nodes:
            self.send(Frame(host_to_node(n), encode_get(stat_id)))
        replies = self._collect(lambda f: decode_id(f.can_id).is_group and decode_id(f.can_id).to == Group.PROPERTY_REPLY
                                and f.data[:1] == bytes([stat_id | 0x80]), len(nodes), timeout)
        found = {}
        for f in replies:
            node = decode_id(f.can_id).from_node
            stat = decode_property(f.data).value  # type: ignore[union-attr]
            found[node] = stat
        self.pucks = {}
        for node in sorted(found):
            vers = self.get(node, "VERS", table=self.common)
            role = self.get(node, "ROLE", table=self.common)
            self.pucks[node] = PuckInfo(node, found[node], role, vers)
        return dict(self.pucks)

    def require_arm(self) -> None:
        missing = [n for n in [*self.nodes, SAFETY_MODULE] if n not in self.pucks]
        if missing:
            raise PuckError(f"{self.config.arm}: nodes {missing} did not answer enumeration "
                            f"(found {sorted(self.pucks)})")
        extra = [n for n in range(self.dof + 1, 8) if n in self.pucks]
        if extra:
            raise PuckError(f"{self.config.arm}: pucks {extra} answered; this is not a {self.dof}-DOF arm")

    def check_firmware(self) -> None:
        """Refuse firmware outside the accepted ranges. Monitor-mode pucks
        (STAT 0) report the bootloader's VERS, so check again after waking."""
        for n, info in self.pucks.items():
            if info.stat != STATUS_READY:
                continue
            if n == SAFETY_MODULE:
                lo, hi = self.config.safety_vers
            elif n in self.nodes:
                lo, hi = self.config.motor_vers
            else:
                continue
            if not lo <= info.vers <= hi:
                raise FirmwareError(n, info.vers, f"{lo}..{hi}")
        s = self.pucks.get(SAFETY_MODULE)
        if s is not None and s.stat == STATUS_READY:
            self.safety = table_for(PuckKind.SAFETY, s.vers)

    def initialise(self) -> None:
        """The thesis's CAN Setup (B.2.2): VL1, VL2, STAT, MT, in that order,
        then LB's checks. Ends with every motor puck READY and the
        transmission built from the pucks' own CTS and IPNM."""
        self.require_arm()
        self.check_firmware()
        if self.safety is None:
            raise PuckError("safety module not READY; cannot set VL1/VL2")
        # The motor pucks run the monitor firmware until STAT wakes them, so
        # their VERS (and with it MT's id) is known only afterwards: send VL1,
        # VL2 and STAT, check the woken firmware, then send MT with the id of
        # that firmware. The order of the SETs is the thesis's.
        assumed = table_for(PuckKind.MOTOR, self.config.motor_vers[0])
        steps = thesis_initialisation(self.safety, assumed, vl1_mps=self.config.vl1_mps,
                                      vl2_mps=self.config.vl2_mps, max_torque=self.config.max_torque,
                                      wake_time_s=self.config.wake_time_s, compact=self.config.compact_sets)
        self.run(steps[:3])
        self._after_wake()
        steps = thesis_initialisation(self.safety, self.motor, vl1_mps=self.config.vl1_mps,
                                      vl2_mps=self.config.vl2_mps, max_torque=self.config.max_torque,
                                      wake_time_s=self.config.wake_time_s, compact=self.config.compact_sets)
        self.run(steps[3:])
        self.initialisation_frames = [s.frame for s in steps]

    def wake(self) -> None:
        """LB's wake-up (one puck at a time) instead of the thesis's broadcast."""
        asleep = [n for n in self.nodes if self.pucks.get(n) and self.pucks[n].stat != STATUS_READY]
        if asleep:
            self.run(wake_sequence(asleep, self.common, gap_s=self.config.wake_gap_s,
                                   wake_time_s=self.config.wake_time_s))
        self._after_wake()

    def _after_wake(self) -> None:
        for n in self.nodes:
            stat = self.get(n, "STAT", table=self.common, timeout=max(self.config.reply_timeout_s, 0.05))
            if stat != STATUS_READY:
                raise PuckError(f"puck {n}: STAT {stat} after wake-up, expected {STATUS_READY}")
            vers = self.get(n, "VERS", table=self.common)
            role = self.get(n, "ROLE", table=self.common)
            self.pucks[n] = PuckInfo(n, stat, role, vers)
        self.check_firmware()
        tables = {n: table_for(PuckKind.MOTOR, self.pucks[n].vers) for n in self.nodes}
        for prop in ("P", "TORQ"):
            ids = {t.id(prop) for t in tables.values()}
            if len(ids) != 1:
                raise FirmwareError(self.nodes[0], self.pucks[self.nodes[0]].vers,
                                    f"one {prop} id across the arm (incompatible firmware: ids {sorted(ids)})")
        self.motor = tables[self.nodes[0]]
        cts = [self.get(n, "CTS") for n in self.nodes]
        ipnm = [self.get(n, "IPNM") for n in self.nodes]
        self.transmission = PuckTransmission.from_description(self.robot.transmission, cts=cts, ipnm=ipnm)

    def zero(self, home: Sequence[float] | None = None, *, force: bool = False) -> bool:
        """Define the puck positions as ``home`` (default: the description's)
        unless the safety module says the arm is zeroed. Returns whether it
        zeroed."""
        if not force and self.get(SAFETY_MODULE, "ZERO") == 1:
            return False
        q = np.asarray(self.robot.home if home is None else home, dtype=float)
        self.set(SAFETY_MODULE, "IFAULT", 5)  # the position jump looks like a velocity (LB)
        counts = np.floor(self.transmission.joint_to_counts(q)).astype(int)
        for n, c in zip(self.nodes, counts):
            self.set(n, "P", int(c))
        self.set(SAFETY_MODULE, "ZERO", 1)
        return True

    def set_velocity_limits(self, vl1_mps: float, vl2_mps: float) -> None:
        self.set(SAFETY_MODULE, "VL1", velocity_to_property(vl1_mps))
        self.set(SAFETY_MODULE, "VL2", velocity_to_property(vl2_mps))

    def safety_mode(self) -> SafetyMode:
        return SafetyMode(self.get(SAFETY_MODULE, "MODE"))

    def wait_for_safety_mode(self, mode: SafetyMode, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while True:
            m = self.safety_mode()
            if m == mode:
                return
            if time.monotonic() > deadline:
                raise PuckTimeoutError(f"safety module MODE {m.name}, waited {timeout} s for {mode.name}")
            time.sleep(0.01)

    # ------------------------------------------------------------------
    # The loop

    def read_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """(puck counts, joint angles [rad]) from one GET P to group 4."""
        pid = (self.motor or table_for(PuckKind.MOTOR, self.config.motor_vers[0])).id("P")
        want_ids = {reply_id(n, Group.POSITION_REPLY): n for n in self.nodes}
        self.send(Frame(host_to_group(Group.WAM), encode_get(pid)))
        got = self._collect(lambda f: f.can_id in want_ids, self.dof, self.config.position_timeout_s)
        counts = np.full(self.dof, np.nan)
        for f in got:
            counts[want_ids[f.can_id] - 1] = decode_packed_position(f.data)[0]
        missing = [n for n in self.nodes if np.isnan(counts[n - 1])]
        if missing:
            raise PuckTimeoutError(f"pucks {missing}: no position reply within "
                                   f"{1e3 * self.config.position_timeout_s:.0f} ms")
        return counts, self.transmission.counts_to_joint(counts)

    def send_joint_torques(self, tau: Sequence[float]) -> np.ndarray:
        """Packed torque frames for joint torques ``tau`` [N·m]; returns the
        puck torques actually sent (after the +-8191 clamp)."""
        if self.motor is None:
            raise PuckError("send_joint_torques before initialise(): the TORQ id is not known")
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.dof,) or not np.all(np.isfinite(tau)):
            raise ValueError(f"joint torques must be {self.dof} finite numbers, got {tau}")
        frames, sent = self.transmission.torque_frames(self.motor.id("TORQ"), tau)
        for f in frames:
            self.send(f)
        return sent

    def check_safety(self) -> None:
        """Raise SafetyFaultError if the safety module is in E-STOP."""
        pen = self.get(SAFETY_MODULE, "PEN")
        mode = self.safety_mode()
        if mode == SafetyMode.ESTOP:
            raise SafetyFaultError(f"safety module in E-STOP (PEN 0x{pen:08x})")


class GravityModel:
    """Joint gravity torques g(q) of the arm with the hand lumped, from
    Pinocchio's computeGeneralizedGravity on the description's URDF (the
    controller's model; thesis §2.1.1)."""

    def __init__(self, arm: str = "wam4"):
        import pinocchio as pin


        self._pin = pin
        self.model = pin.buildModelFromXML(to_urdf(load(arm)))
        self.data = self.model.createData()

    def torque(self, q: Sequence[float]) -> np.ndarray:
        return np.array(self._pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q, dtype=float)))


@dataclass
class HoldLog:
    q: list[np.ndarray] = field(default_factory=list)
    tau: list[np.ndarray] = field(default_factory=list)
    sent: list[np.ndarray] = field(default_factory=list)
    timeouts: int = 0


def gravity_hold(host: PuckHost, gravity: GravityModel, *, cycles: int, rate_hz: float = 500.0,
                 wall_limit_s: float = 10.0, extra_torque: Callable[[np.ndarray], np.ndarray] | None = None
                 ) -> HoldLog:
    """Run ``cycles`` control cycles at ``rate_hz`` (absolute deadlines):
    read positions, send g(q) (+ ``extra_torque(q)``). Bounded by
    ``wall_limit_s``. Stops early and re-raises on a position timeout."""
    out = HoldLog()
    period = 1.0 / rate_hz
    t0 = time.monotonic()
    for k in range(cycles):
        deadline = t0 + k * period
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if time.monotonic() - t0 > wall_limit_s:
            break
        _, q = host.read_positions()
        tau = gravity.torque(q)
        if extra_torque is not None:
            tau = tau + extra_torque(q)
        out.sent.append(host.send_joint_torques(tau))
        out.q.append(q)
        out.tau.append(tau)
    return out
