""":class:`~.interface.ArmInterface` over the UDP protocol: the arm behind
``wamd`` — the real WAM, or the puck emulator
(:class:`wam_lab.emulated_wamd.EmulatedWamd`) — for the identification
procedures (§2.1.2, §2.1.3, §2.4, §3.2.4), the calibration's moves (§3.2.3)
and the real environment.

What goes over the wire (``wam_bridge.udp_protocol``):

- joint moves: mode 0 (one target) or mode-6 via points then mode 0;
  hold mode 4; gravity compensation mode 5; torque mode 3;
- gains: parameter requests (packet 5, kind 1 set / 2 query), answered by a
  reply (packet 6) that says whether they are in effect and from which tick;
  ``clear_faults`` is kind 4;
- feedback: the rich feedback (packet 4), asked for with kind 3 at connect.
  It carries faults, the tick count and the commands wamd accepted and
  refused, so every command here is confirmed: a call returns once a
  feedback packet shows wamd took it (the first tick under it), and raises
  :class:`~wam_bridge.errors.CommandRefusedError` if wamd refused it;
- the session (packet 5, kinds 6/7): the arm opens wamd's session at
  connect (``own``), so no other client drives the arm while it does.

Time is wamd's: :meth:`run` returns the next ``seconds`` of the arm's life
by wamd's clock, after the last tick already returned (or from the first
tick under the last command), one row per control tick (a tick wamd skipped
because the pucks' position replies were late has no row), timestamped by
wamd's clock at the tick.
The host does not advance anything; it waits for the ticks to happen.
:meth:`ticks` is the other way to read: every tick received since the last
read, for a caller that keeps its own wall-clock pace (the real environment).

``follow`` streams the reference as **joint-impedance packets (mode 2), one
per tick**, not as torques (mode 3). In mode 2 the PD acts inside wamd's
loop on the current tick's encoder reading; a torque stream's PD would act
on feedback a round trip old (one to two ticks at 500 Hz), which is why the
in-process torque-streaming follow must halve Table B.3's gains to stay
stable. The feed-forward (inverse dynamics of the reference less gravity,
plus Kd·q̇_ref) depends only on the reference, so latency does not matter
for it; it rides in the equilibrium: with K = Kp and D = Kd,

    G + K (q0 − q) − D q̇ = G + ff + Kp (q_ref − q) + Kd (q̇_ref − q̇)
    for q0 = q_ref + (ff + Kd q̇_ref) / Kp,

the PID law's tracking with its full gains and the inertial feed-forward.
(q0 is clipped to the joint limits; the offset is a few mrad at the speeds
the safety limits allow.) ``ArmLog.q_des`` of a follow is the reference row
each tick ran under.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

import wamctl
from wam_description import load
from wam_description.urdf import to_urdf

from ..client import ClientConfig, SessionError, WamUdpClient
from ..clock_map import ClockMap, ClockMapConfig
from ..errors import ArmFaultError, BridgeError, CommandRefusedError
from ..udp_protocol import (FAULT_WARNINGS, ArmCommand, ParamReply, ParamRequest, RichFeedback, RichFlags,
                            controller_faults)
from .log import ArmLog
from .motion import Arrival, move_to


def _where(address: tuple[str, int]) -> str:
    return f"{address[0]}:{address[1]}"


@dataclass
class WamdArmConfig:
    """How to reach wamd and what arm is behind it."""

    address: tuple[str, int]          # wamd's UDP command address
    arm: str = "wam4"                 # the robot description wamd was configured from
    bind: tuple[str, int] = ("127.0.0.1", 0)
    reply_timeout_s: float = 2.0      # a command or parameter request unanswered this long is an error
    tick_timeout_s: float = 2.0       # feedback silent this long (beyond the ticks asked for) is an error
    own: bool = True                  # open wamd's session: no other client drives the arm meanwhile
    session_timeout_s: float = 5.0    # waiting for a session another client holds


class WamdArm:
    """:class:`~.interface.ArmInterface` on wamd over UDP (see the module
    docstring). A context manager; :meth:`close` holds the arm (if it owns
    it), stops the rich feedback and gives the session up."""

    def __init__(self, config: WamdArmConfig):
        self.config = config
        self.robot = load(config.arm)
        self._model = wamctl.ArmModel.from_urdf_xml(to_urdf(self.robot))
        self._data = wamctl.ArmData(self._model)
        self.client = WamUdpClient(ClientConfig(controller=tuple(config.address), bind=config.bind)).start()
        self._rich: list[RichFeedback] = []   # received, not yet returned (block order)
        # wamd's CLOCK_MONOTONIC (its ticks' time_ns) on this host's; blocks of 0.1 s at 500 Hz
        self.clock = ClockMap(1e9, ClockMapConfig(block=50))
        self._latest: RichFeedback | None = None
        self._cursor: int | None = None       # wamd time (ns) from which the next run() returns
        self._commanded: int | None = None    # wamd time (ns) of the first tick under the last command
        self._torque: np.ndarray | None = None
        self._sent = 0                        # arm commands sent by this interface
        try:
            if config.own:
                try:
                    self.client.open_session(config.session_timeout_s)
                except SessionError as e:
                    if e.answered:
                        raise CommandRefusedError(f"wamd at {_where(config.address)}: {e}: another client drives the arm; "
                                                  "close it first") from None
                    raise BridgeError(f"no feedback from wamd at {_where(config.address)}: is it running (`wam wamd`, or "
                                      "`wam lab-emulate --wamd`) and this host one of its --peers?") from None
            rep = self._param(ParamRequest.rich_feedback(True, seq=self.client.next_seq()))
            if rep.dof != self.robot.dof:
                raise BridgeError(f"wamd runs a {rep.dof}-joint arm, the description {config.arm!r} has "
                                  f"{self.robot.dof}")
            self._gains = tuple(np.array(g) for g in rep.gains)
            self._wait_ticks(lambda: len(self._rich) >= 20)
            # the rate wamd runs at, from its own measured loop periods (not
            # configured twice), to the nearest 10 Hz (a period is measured
            # with the jitter of the tick); blocks count only the ticks that ran
            rate = 1e9 / float(np.median([p.period_ns for p in self._rich]))
            self._dt = 1.0 / (10 * round(rate / 10))
            self._tick_ns = int(round(self._dt * 1e9))
            self._t0_ns = self._rich[0].time_ns
        except BaseException:
            self.client.close()
            raise
        self._cursor = self._latest.time_ns + self._tick_ns // 2
        self._commanded = self._cursor
        # wamd counts every arm command it took or refused; ours are the
        # ones counted from here on
        self._count0 = self._latest.commands_accepted + self._latest.commands_rejected

    # ---- description
    @property
    def dof(self) -> int:
        return self.robot.dof

    @property
    def dt(self) -> float:
        return self._dt

    @property
    def lower(self) -> np.ndarray:
        return self.robot.lower

    @property
    def upper(self) -> np.ndarray:
        return self.robot.upper

    @property
    def velocity_limit(self) -> np.ndarray:
        return self.robot.velocity_limit

    @property
    def torque_limit(self) -> np.ndarray:
        return np.asarray(self._model.tau_max)

    @property
    def faults(self) -> int:
        self._pump()
        return controller_faults(int(self._latest.faults)) if self._latest else 0

    def host_time(self, t: float) -> float:
        """The log's time ``t`` (s, :class:`ArmLog`'s ``t``: wamd's clock from
        this interface's first tick) on this host's ``time.monotonic()``, so
        what this host stamps (a camera frame's exposure) meets the ticks."""
        return self.clock.to_host(self._t0_ns + int(round(t * 1e9)))

    def model_gravity(self, q) -> np.ndarray:
        return wamctl.gravity(self._model, self._data, q)

    # ---- feedback
    def _pump(self) -> None:
        for r in self.client.drain():
            p = r.packet
            if isinstance(p, RichFeedback):
                self._latest = p
                self.clock.add(p.time_ns, r.t_ns * 1e-9)
                # a stale packet is a status while position replies are
                # missing (its block repeats, its joint fields the last
                # measurement): not a tick of the log
                if not p.flags & RichFlags.STALE:
                    self._rich.append(p)
        # keep at most ~2 min unreturned (the client's ring holds 65 536)
        if len(self._rich) > 65536:
            del self._rich[:-65536]

    def _wait_ticks(self, done, extra: float = 0.0) -> None:
        deadline = time.monotonic() + self.config.tick_timeout_s + extra
        while True:
            self._pump()
            if done():
                return
            if time.monotonic() > deadline:
                raise BridgeError(f"wamd at {_where(self.config.address)}: no feedback for "
                                  f"{self.config.tick_timeout_s + extra:.1f} s")
            self.client.wait_for(self.client.received_count() + 1, 0.05)

    def measure(self) -> np.ndarray:
        self._pump()
        return np.array(self._latest.q)

    # ---- commands
    def _param(self, req: ParamRequest) -> ParamReply:
        self.client.send_param_request(req)
        rep = self.client.wait_param_reply(req.seq, self.config.reply_timeout_s)
        if rep is None:
            raise BridgeError(f"wamd at {_where(self.config.address)}: no reply to parameter request {req.kind.name}")
        return rep

    def _send(self, cmd: ArmCommand) -> None:
        self.client.send_arm_command(cmd)
        self._sent += 1

    def _counted(self, p: RichFeedback) -> int:
        return p.commands_accepted + p.commands_rejected - self._count0

    def _commands(self, cmds: list[ArmCommand]) -> None:
        """Send, then wait until the feedback shows wamd took (or refused)
        every one; the next run() starts at the first tick under the last."""
        self._pump()
        base = self._latest
        for c in cmds:
            self._send(c)
        want = self._sent
        self._wait_ticks(lambda: self._counted(self._latest) >= want)
        # the first packet counting them is the first tick under the commands
        first = next((p for p in self._rich if p.block > base.block and self._counted(p) >= want), self._latest)
        refused = first.commands_rejected - base.commands_rejected
        self._cursor = self._commanded = first.time_ns - self._tick_ns // 2
        if refused:
            raise CommandRefusedError(f"wamd refused the command ({cmds[-1].mode.name}); its log says why")

    def move_joints(self, targets, v_max, a_max, blend: bool = True) -> None:
        """A joint move through ``targets`` (mode-6 via points, then a mode-0
        final point). The wire has no blend flag: a move given while one runs
        continues it blended, whatever ``blend`` says (WIRE.md, mode 0)."""
        t = np.atleast_2d(np.asarray(targets, dtype=float))
        if t.ndim != 2 or t.shape[1] != self.dof:
            raise CommandRefusedError(f"targets must be rows of {self.dof} joint angles, got shape {t.shape}")
        if len(t) > 1 and not blend:
            raise CommandRefusedError("wamd blends through via points (mode 6): a path of several targets "
                                     "without blending is separate moves")
        v = np.broadcast_to(np.asarray(v_max, dtype=float), (self.dof,))
        a = np.broadcast_to(np.asarray(a_max, dtype=float), (self.dof,))
        try:
            cmds = [ArmCommand.via_point(q, v, a) for q in t[:-1]] + [ArmCommand.joint_move(t[-1], v, a)]
        except BridgeError as e:
            raise CommandRefusedError(f"joint move: {e}") from None
        self._torque = None
        self._commands(cmds)

    def hold(self) -> None:
        self._torque = None
        self._commands([ArmCommand.hold()])

    def gravity_mode(self) -> None:
        self._torque = None
        self._commands([ArmCommand.gravity_compensation()])

    def set_torque(self, tau) -> None:
        tau = np.asarray(tau, dtype=float)
        try:
            cmd = ArmCommand.torque(tau)
        except BridgeError as e:
            raise CommandRefusedError(f"torque command: {e}") from None
        self._commands([cmd])
        self._torque = tau

    def set_gains(self, kp, ki, kd) -> None:
        try:
            req = ParamRequest.set_gains(kp, ki, kd, seq=self.client.next_seq())
        except BridgeError as e:
            raise CommandRefusedError(f"gains: {e}") from None
        if req.dof != self.dof:
            raise CommandRefusedError(f"gains need {self.dof} entries per set, got {req.dof}")
        rep = self._param(req)
        self._gains = tuple(np.array(g) for g in rep.gains)
        if not rep.accepted:
            raise CommandRefusedError(f"wamd refused the gains: {rep.reason}")
        self._advance_to_block(rep.block)

    def gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rep = self._param(ParamRequest.query_gains(seq=self.client.next_seq()))
        self._gains = tuple(np.array(g) for g in rep.gains)
        return tuple(g.copy() for g in self._gains)

    def clear_faults(self) -> None:
        rep = self._param(ParamRequest.clear_faults(seq=self.client.next_seq()))
        if not rep.accepted:
            raise ArmFaultError(f"wamd cannot clear the faults: {rep.reason}", self.faults)
        self._advance_to_block(rep.block)

    def _advance_to_block(self, block: int) -> None:
        """The next run() starts no earlier than tick ``block``."""
        self._wait_ticks(lambda: self._latest.block >= block)
        first = next(p for p in self._rich + [self._latest] if p.block >= block)
        self._cursor = max(self._cursor, first.time_ns - self._tick_ns // 2)

    # ---- running
    def _log(self, pkts: list[RichFeedback], q_des: np.ndarray | None = None) -> ArmLog:
        n = self.dof
        if not pkts:
            return ArmLog.empty(n)
        col = lambda name: np.array([getattr(p, name) for p in pkts], dtype=float).reshape(-1, n)  # noqa: E731
        t = (np.array([p.time_ns for p in pkts], dtype=np.int64) - self._t0_ns) * 1e-9
        return ArmLog(t=t, q=col("q"), qd=col("qd"),
                      tau=col("tau"), q_des=col("qdes") if q_des is None else q_des, qd_des=col("qddes"),
                      faults=np.array([controller_faults(int(p.faults)) for p in pkts], dtype=np.uint32),
                      block=np.array([p.block for p in pkts], dtype=np.int64),
                      mode=np.array([int(wamctl.mode_of_wire(p.mode)) for p in pkts], dtype=np.int64))

    def _take(self, first: int, count: int) -> list[RichFeedback]:
        """The packets of blocks first .. first+count-1 (those that arrived)."""
        last = first + count - 1
        self._wait_ticks(lambda: self._latest.block >= last, extra=2 * count * self._dt)
        out = [p for p in self._rich if first <= p.block <= last]
        self._rich = [p for p in self._rich if p.block > last]
        return out

    def _take_time(self, start_ns: int, end_ns: int, earlier: bool = False) -> list[RichFeedback]:
        """The packets of the ticks in [start_ns, end_ns) of wamd's clock
        (``earlier``: and the unreturned ones before it)."""
        self._wait_ticks(lambda: self._latest.time_ns >= end_ns, extra=(end_ns - start_ns) * 1e-9)
        out = [p for p in self._rich if (earlier or start_ns <= p.time_ns) and p.time_ns < end_ns]
        self._rich = [p for p in self._rich if p.time_ns >= end_ns]
        return out

    def run(self, seconds: float) -> ArmLog:
        if not np.isfinite(seconds) or seconds < 0:
            raise CommandRefusedError(f"run: seconds must be finite and non-negative, got {seconds!r}")
        ticks = int(round(seconds / self._dt))
        if ticks == 0:
            return ArmLog.empty(self.dof)
        if self._torque is not None:
            # a torque is a stream (wamd's command timeout holds a stale
            # one): refresh it, so a long constant-torque run survives it
            self._send(ArmCommand.torque(self._torque))
        end = self._cursor + ticks * self._tick_ns
        pkts = self._take_time(self._cursor, end)
        self._cursor = end
        return self._log(pkts)

    def follow(self, q, qd, qdd) -> ArmLog:
        q, qd, qdd = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, qd, qdd))
        if not (q.shape == qd.shape == qdd.shape) or q.shape[1] != self.dof:
            raise CommandRefusedError(f"follow: q, qd, qdd must all be (ticks, {self.dof}), got "
                                     f"{q.shape}, {qd.shape}, {qdd.shape}")
        kp, _, kd = self._gains
        if np.any(kp <= 0):
            raise CommandRefusedError("follow: every kp must be > 0 (the feed-forward rides in the equilibrium)")
        m, d = self._model, self._data
        eps = 1e-6
        q0 = np.empty_like(q)
        for k in range(len(q)):
            ff = wamctl.inverse_dynamics(m, d, q[k], qd[k], qdd[k]) - wamctl.gravity(m, d, q[k])
            q0[k] = np.clip(q[k] + (ff + kd * qd[k]) / kp, self.lower + eps, self.upper - eps)
        self._torque = None
        # first row confirmed like any command; then one packet per tick,
        # paced by the feedback (each new tick: the row for the next one)
        self._commands([ArmCommand.impedance(q0[0], kp, kd)])
        start = next((p.block for p in self._rich if p.time_ns >= self._cursor), self._latest.block)
        sent_for = start
        faulted = False
        deadline = time.monotonic() + len(q) * self._dt + self.config.tick_timeout_s
        while sent_for < start + len(q) - 1:
            self._pump()
            if self._latest.faults & ~int(FAULT_WARNINGS):
                faulted = True
                break
            due = self._latest.block + 1 - start  # the row of the next tick
            if due > sent_for - start:
                row = min(due, len(q) - 1)
                self._send(ArmCommand.impedance(q0[row], kp, kd))
                sent_for = start + row
            elif time.monotonic() > deadline:
                raise BridgeError(f"wamd at {_where(self.config.address)}: feedback stopped during a streamed reference")
            else:
                self.client.wait_for(self.client.received_count() + 1, 0.01)
        if faulted:
            pkts = [p for p in self._rich if p.block >= start]
            self._rich = [p for p in self._rich if p.block > (pkts[-1].block if pkts else start)]
        else:
            pkts = self._take(start, len(q))
        if pkts:
            self._cursor = pkts[-1].time_ns + self._tick_ns // 2
        # the reference row each tick ran under: its equilibrium (qdes in the
        # feedback) is the row's q0 exactly, usually the row sent for it, an
        # earlier one when a packet came late
        rows = np.empty(len(pkts), dtype=int)
        for i, p in enumerate(pkts):
            k = int(np.clip(p.block - start, 0, len(q) - 1))
            qdes = np.array(p.qdes)
            r = next((j for j in range(k, max(k - 8, -1), -1) if np.array_equal(q0[j], qdes)), k)
            rows[i] = r
        log = self._log(pkts, q_des=q[rows] if len(pkts) else None)
        log.qd_des = qd[rows] if len(pkts) else log.qd_des
        return log

    def move_to(self, q, v_max, a_max, arrival: Arrival | None = None) -> ArmLog:
        """Joint move to ``q``, returning once the arm is there and still
        (:func:`~.motion.move_to`)."""
        return move_to(self, q, v_max, a_max, arrival)

    def ticks(self, after_command_s: float | None = None) -> ArmLog:
        """Every tick received since the last :meth:`ticks` or :meth:`run`
        (none skipped, none twice), waiting for one if none has come; the
        next :meth:`run` starts after them.

        With ``after_command_s``: those up to that much of wamd's time after
        the first tick under the last command, waiting for them (the later
        ones are the next read's). A step of the arm's own time, as a
        simulation's step is, however long the host took to send the command
        or to come back for its feedback. With no command since the last
        read, the window runs from where that read ended."""
        if after_command_s is None:
            self._wait_ticks(lambda: bool(self._rich))
            pkts, self._rich = self._rich, []
            self._cursor = max(self._cursor, pkts[-1].time_ns + self._tick_ns // 2)
            return self._log(pkts)
        if not np.isfinite(after_command_s) or after_command_s <= 0:
            raise CommandRefusedError(f"ticks: after_command_s must be finite and positive, got {after_command_s!r}")
        start = max(self._commanded, self._cursor)
        end = start + int(round(after_command_s / self._dt)) * self._tick_ns
        pkts = self._take_time(start, end, earlier=True)
        self._cursor = end
        return self._log(pkts)

    # ---- lifecycle
    def close(self) -> None:
        if self.client is None:
            return
        try:
            if self.config.own:
                self.client.send_arm_command(ArmCommand.hold())
            self.client.send_param_request(ParamRequest.rich_feedback(False, seq=self.client.next_seq()))
            if self.config.own:
                self.client.close_session()
        except BridgeError:
            pass
        self.client.close()
        self.client = None

    def __enter__(self) -> "WamdArm":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["WamdArm", "WamdArmConfig"]
