"""The fault campaign of issue 12 through wamd and the puck emulator: what a
refused, hostile or lost command does to the arm.

    .venv/bin/python scripts/bench_faults.py [--random-commands 60] [--fuzz-runs 1000000] [--seed 0]

Each scenario starts an emulated WAM (EmulatedWamd: wamd over cannelloni to
the MuJoCo-backed pucks and safety module, each in its own process):

- refusal after impedance: mode 2 about q + 0.5 rad on J1, then a refused
  move; the largest motion from where the arm was (the finding: 0.17-0.25 rad)
- random campaign: random accepted and refused commands (joint moves within
  and above the bounds, impedance, torque, gravity, hold, targets past the
  limits); the largest measured joint speed over its limit, every tick
- via path: 20 points of which the 16th is refused; ticks on which any of it ran
- killed torque client: a child process streams torques and is killed; J1's
  motion from the kill to rest (wamd's default 0.1 s watchdog)
- CAN loss: the cable pulled for 1 s; % of ticks with a status to the client,
  and whether Shift+Idle, Shift+Activate bring the arm back without a restart
- another sender's hold: % of the owner's feedback kept
- flood: % of the owner's 24 parameter queries answered under a flood
- obstacle, planned: a box declared on the path of a joint move; whether wamd
  refused it, and the arm's motion after
- obstacle, streamed: a J1 torque stream towards the same box; the smallest
  clearance of any link over the run (the margin is 0.02 m)
- authentication: forged, replayed and stale packets to a wamd with a shared
  key; how many it answered
- jerk of planned moves: random blended via-point paths and Cartesian moves in
  process (the controller wamd runs); the largest reference jerk over its bound
  (joint jerk_max, tool_jerk), beside the same paths as App. A.2's trapezoids
- injected faults (issue 15, wam_lab.faults) at a settled hold: frames dropped,
  delayed or cut short and encoder glitches (the arm's largest motion over 2 s
  and the ticks wamd skipped); a stalled or reset puck, a persisting encoder
  offset and a lost heartbeat (the time until every motor is unpowered and
  braking, and the peak speed after: the rig's CAN and heartbeat timeouts are
  0.5 s). Beside it, the ten glitched J1 replies to a wamd with neither the
  sample check nor the tracking tolerance (as before issue 15)
- stuck brake: J1's brake does not let go through a 0.8 rad move, then does;
  J1's motion after, with the description's tracking tolerance and without
  (--tracking-tolerance 0, as before)
- fuzzing: scripts/fuzz_wamd.py (libFuzzer, ASan+UBSan) at --fuzz-runs per target

Prints a table, then one JSON line with the figures the issue names.
"""

from __future__ import annotations

import argparse
import json
import secrets
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

import wamctl
from wam_bridge import auth
from wam_bridge import udp_protocol as up
from wam_bridge.client import ClientConfig, WamUdpClient
from wam_lab import faults as F
from wam_lab.emulated_wamd import EmulatedWamd, EmulatedWamdConfig
from wam_description import load
from wam_description.scene import BoxObstacle
from wam_env.sim import SimArm, SimConfig
from wam_env.cli import OneLineParser

ROBOT = load("wam4")
OUT = np.array([0.0, -0.9, 0.0, 2.2])
HOME = ROBOT.home


def _wait(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


class Session:
    """An emulated WAM and its owner's client (rich feedback on, every tick kept)."""

    def __init__(self, command_timeout_s: float = 0.5, **wamd):
        cfg = EmulatedWamdConfig()
        cfg.wamd.command_timeout_s = command_timeout_s
        for k, v in wamd.items():
            setattr(cfg.wamd, k, v)
        self.rig = EmulatedWamd(cfg).start()
        self.c = WamUdpClient(ClientConfig(controller=self.rig.address)).start()
        self.c.send_arm_command(up.ArmCommand.hold())
        seq = self.c.next_seq()
        self.c.send_param_request(up.ParamRequest.rich_feedback(True, seq=seq))
        if self.c.wait_param_reply(seq, 5.0) is None:
            raise RuntimeError("wamd did not answer the rich-feedback request")
        self.ticks: list[up.RichFeedback] = []

    def rich(self) -> list[up.RichFeedback]:
        new = [r.packet for r in self.c.drain() if isinstance(r.packet, up.RichFeedback)]
        self.ticks += new
        return new

    def q(self) -> np.ndarray:
        _wait(lambda: bool(self.rich()) or bool(self.ticks), 2.0)
        return np.array(self.ticks[-1].q[:4])

    def move(self, target, v=0.8, a=2.0, timeout=20.0) -> None:
        self.c.send_arm_command(up.ArmCommand.joint_move(target, [v] * 4, [a] * 4))
        if not _wait(lambda: np.abs(self.q() - target).max() < 0.01, timeout):
            raise RuntimeError(f"the arm did not reach {target}")

    def run(self, seconds: float) -> list[up.RichFeedback]:
        start = len(self.ticks)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.rich()
            time.sleep(0.01)
        self.rich()
        return self.ticks[start:]

    def close(self) -> dict | None:
        self.c.close()
        return self.rig.stop()


def refusal_after_impedance() -> float:
    s = Session()
    try:
        s.move(OUT)
        q = s.q()
        s.c.send_arm_command(up.ArmCommand.impedance(q + [0.5, 0, 0, 0], (1.0,) * 4, (0.5,) * 4))
        s.run(0.5)
        q_ref = s.q()
        s.c.send_arm_command(up.ArmCommand.joint_move(q + [3.0, 0, 0, 0], [0.5] * 4, [1.0] * 4))
        after = s.run(1.5)
        return float(max(np.abs(np.array(p.q[:4]) - q_ref).max() for p in after))
    finally:
        s.close()


def random_campaign(n: int, seed: int) -> tuple[float, int, int]:
    """(peak measured speed / v_max over every tick, commands accepted, refused)."""
    rng = np.random.default_rng(seed)
    s = Session()
    v_max, a_max, lo, hi = ROBOT.velocity_limit, ROBOT.limits.acceleration, ROBOT.lower, ROBOT.upper
    kinds = ("joint", "joint_over", "impedance", "torque", "gravity", "hold", "limits")
    try:
        s.move(OUT)
        start = len(s.ticks)
        for _ in range(n):
            q = s.q()
            x = rng.uniform(-1, 1, 8)
            kind = kinds[rng.integers(len(kinds))]
            if kind == "joint":
                cmd = up.ArmCommand.joint_move(np.clip(q + 0.6 * x[:4], lo + 0.1, hi - 0.1),
                                               v_max * (0.05 + 0.6 * abs(x[4])), a_max * (0.05 + 0.6 * abs(x[5])))
            elif kind == "joint_over":
                cmd = up.ArmCommand.joint_move(np.clip(q + 0.4 * x[:4], lo + 0.1, hi - 0.1),
                                               v_max * 0.5, a_max * (1.01 + 10 * abs(x[5])))
            elif kind == "impedance":
                cmd = up.ArmCommand.impedance(np.clip(q + 0.4 * x[:4], lo + 0.1, hi - 0.1),
                                              ROBOT.gains.kp * abs(x[4]), ROBOT.gains.kd * (0.2 + abs(x[5])))
            elif kind == "torque":
                cmd = up.ArmCommand.torque(ROBOT.effort_limit * 0.3 * x[:4])
            elif kind == "gravity":
                cmd = up.ArmCommand.gravity_compensation()
            elif kind == "hold":
                cmd = up.ArmCommand.hold()
            else:
                cmd = up.ArmCommand.joint_move(np.r_[hi[0] + 0.5, q[1:]], [0.5] * 4, [1.0] * 4)
            s.c.send_arm_command(cmd)
            s.run(float(rng.uniform(0.05, 0.4)))
            if s.ticks and int(s.ticks[-1].faults) & ~int(up.FAULT_WARNINGS):
                seq = s.c.next_seq()
                s.c.send_param_request(up.ParamRequest.clear_faults(seq=seq))
                s.c.wait_param_reply(seq, 2.0)
        s.c.send_arm_command(up.ArmCommand.hold())
        s.run(1.0)
        qd = np.array([p.qd[:4] for p in s.ticks[start:]])
        last = s.ticks[-1]
        return float(np.max(np.abs(qd) / v_max)), int(last.commands_accepted), int(last.commands_rejected)
    finally:
        s.close()


def via_path() -> int:
    """Ticks on which any part of a path with a refused point ran (the reference moved)."""
    s = Session()
    try:
        s.move(OUT)
        q = s.q()
        s.run(0.3)
        before = len(s.ticks)
        pts = [q + [0, 0, 0, -0.01 * k] for k in range(1, 21)]
        for p in pts[:-1]:
            s.c.send_arm_command(up.ArmCommand.via_point(p, [0.5] * 4, [1.0] * 4))
        s.c.send_arm_command(up.ArmCommand.joint_move(pts[-1], [0.5] * 4, [1.0] * 4))
        after = s.run(2.0)
        ref = np.array(s.ticks[before - 1].qdes[:4])
        return int(sum(np.abs(np.array(p.qdes[:4]) - ref).max() > 1e-6 for p in after))
    finally:
        s.close()


_TORQUE_CLIENT = """
import sys, time
from wam_bridge import udp_protocol as up
from wam_bridge.client import ClientConfig, WamUdpClient
c = WamUdpClient(ClientConfig(controller=(sys.argv[1], int(sys.argv[2])))).start()
print("streaming", flush=True)
while True:
    c.send_arm_command(up.ArmCommand.torque((1.6, 0.0, 0.0, 0.0)))
    time.sleep(0.01)
"""


def killed_torque_client() -> float:
    s = Session(command_timeout_s=0.1)   # wamd's default watchdog
    try:
        s.c.close_session()
        host, port = s.rig.address
        child = subprocess.Popen([sys.executable, "-c", _TORQUE_CLIENT, host, str(port)], stdout=subprocess.PIPE,
                                 text=True)
        try:
            child.stdout.readline()
            _wait(lambda: abs(s.rig.emulator.snapshot().qd[0]) > 0.05, 10.0)
            child.kill()
            q_kill = s.rig.emulator.snapshot().q[0]
        finally:
            child.kill()
            child.wait()
        _wait(lambda: abs(s.rig.emulator.snapshot().qd[0]) < 0.005, 5.0)
        time.sleep(0.5)
        return float(abs(s.rig.emulator.snapshot().q[0] - q_kill))
    finally:
        s.close()


def can_loss(outage_s: float = 1.0) -> tuple[float, bool]:
    s = Session()
    try:
        s.run(0.3)
        s.rig.emulator.unplug_bus()
        during = s.run(outage_s)
        stale = [p for p in during if p.flags & up.RichFlags.STALE]
        # wamd stamps every tick: statuses received / ticks wamd ran over the stale span
        period_ns = 1e9 / s.rig.config.wamd.rate_hz
        span = (stale[-1].time_ns - stale[0].time_ns) / period_ns + 1 if stale else 1
        pct = 100.0 * len(stale) / span
        s.rig.emulator.plug_bus()
        s.rig.emulator.pendant_idle()
        ok = _wait(lambda: any("pucks re-initialised" in l for l in s.rig.wamd.stderr_lines), 10.0)
        s.rig.emulator.pendant_activate()
        ok = ok and _wait(lambda: any("arm active again" in l for l in s.rig.wamd.stderr_lines), 10.0)
        if ok:
            target = HOME + np.array([0.3, 0.3, 0.0, -0.3])
            try:
                s.move(target, v=0.5, a=1.0)
            except RuntimeError:
                ok = False
        return min(pct, 100.0) if stale else 0.0, ok
    finally:
        s.close()


def other_sender_hold() -> float:
    s = Session()
    try:
        s.run(0.3)
        first = s.c.stats().rich.newest
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as o:
            o.sendto(up.encode_arm_command(up.ArmCommand.hold()), s.rig.address)
        s.run(2.0)
        st = s.c.stats().rich
        return 100.0 * (st.newest - first - st.missing) / max(st.newest - first, 1)
    finally:
        s.close()


def flood(queries: int = 24) -> tuple[float, int]:
    s = Session()
    stop = threading.Event()
    sent = [0]

    def run() -> None:
        pkt = up.encode_arm_command(up.ArmCommand.hold())
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as o:
            end = time.monotonic() + 30.0
            while not stop.is_set() and time.monotonic() < end:
                for _ in range(200):
                    o.sendto(pkt, s.rig.address)
                sent[0] += 200

    t = threading.Thread(target=run, daemon=True)
    try:
        t.start()
        answered = 0
        for _ in range(queries):
            time.sleep(0.2)                                # spread over ~5 s of flood
            seq = s.c.next_seq()
            s.c.send_param_request(up.ParamRequest.query_gains(seq=seq))
            answered += s.c.wait_param_reply(seq, 2.0) is not None
        return 100.0 * answered / queries, sent[0]
    finally:
        stop.set()
        t.join()
        s.close()


Q_A = np.array([0.0, 0.6, 0.0, 1.2])     # reaching forward
Q_B = np.array([1.0, 0.6, 0.0, 1.2])     # turned 1 rad about J1


def _crate():
    """A 10 cm box where the tool is halfway from Q_A to Q_B, and a controller measuring clearances to it."""
    arm = SimArm(SimConfig())
    p, _ = arm.tool_pose((Q_A + Q_B) / 2)
    box = BoxObstacle("crate", tuple(p), (0.05, 0.05, 0.05))
    arm.controller.set_obstacles([wamctl.Obstacle(box.name, p, box.half)])
    return box, arm.controller


def obstacle_planned() -> tuple[bool, float]:
    box, _ = _crate()
    s = Session(obstacles=(box,))
    try:
        s.move(Q_A)
        s.run(1.0)                                        # settled where the move ended
        q = s.q()
        s.c.send_arm_command(up.ArmCommand.joint_move(Q_B, [0.8] * 4, [2.0] * 4))
        after = s.run(1.5)
        refused = any("from crate" in line for line in s.rig.wamd.stderr_lines)
        return refused, float(max(np.abs(np.array(p.q[:4]) - q).max() for p in after))
    finally:
        s.close()


def obstacle_stream() -> tuple[float, int]:
    box, checker = _crate()
    s = Session(obstacles=(box,))
    try:
        s.move(Q_A)
        end = time.monotonic() + 2.0
        while time.monotonic() < end:                     # a live client streaming J1 towards the crate
            s.c.send_arm_command(up.ArmCommand.torque((6.0, 0.0, 0.0, 0.0)))
            s.rich()
            time.sleep(0.01)
        after = s.run(0.5)
        clear = min(checker.clearance(np.array(p.q[:4])) for p in s.ticks[-len(after) - 200:])
    finally:
        stats = s.close()
    return float(clear), int((stats or {}).get("obstacle_stops", -1))


def forged_packets(n: int = 60) -> int:
    """Forged (wrong key), replayed and stale packets to a keyed wamd: how many it answered."""
    key = secrets.token_bytes(32)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "wamd.key"
        path.write_text(key.hex())
        cfg = EmulatedWamdConfig()
        cfg.wamd.auth_key_file, cfg.wamd.auth_loopback = str(path), True
        rig = EmulatedWamd(cfg).start()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.05)
        try:
            good = auth.sign(up.encode_param_request(up.ParamRequest.query_gains(seq=1)), key, time.time_ns())
            sock.sendto(good, rig.address)
            sock.settimeout(5.0)
            sock.recv(4096)                               # the genuine one is answered
            sock.settimeout(0.05)
            answered = 0
            for k in range(n):
                body = up.encode_param_request(up.ParamRequest.query_gains(seq=2 + k))
                bad = [auth.sign(body, secrets.token_bytes(32), time.time_ns()), good,
                       auth.sign(body, key, time.time_ns() - 10**10), body][k % 4]
                sock.sendto(bad, rig.address)
                try:
                    sock.recv(4096)
                    answered += 1
                except socket.timeout:
                    pass
            return answered
        finally:
            sock.close()
            rig.stop()


def planned_jerk(n: int, seed: int) -> tuple[float, float, float]:
    """(largest joint reference jerk / jerk_max over random blended paths, the same paths as
    trapezoids (j = inf) sampled at the control rate, largest tool reference jerk / tool_jerk)."""
    rng = np.random.default_rng(seed)
    arm = SimArm(SimConfig(inertia_ff=True))
    dt, lim = 1.0 / arm.config.control_hz, ROBOT.limits
    v_max, lo, hi = ROBOT.velocity_limit, ROBOT.lower + 0.3, ROBOT.upper - 0.3
    ours = trap = tool = 0.0
    for _ in range(n):
        arm.reset(OUT)
        arm.run(0.05)
        q = arm.run(0.01)["q_des"][-1]
        pts = np.clip(q + rng.uniform(-0.5, 0.5, (int(rng.integers(1, 6)), 4)), lo, hi)
        v, a = v_max * rng.uniform(0.2, 0.9, 4), lim.acceleration * rng.uniform(0.2, 1.0, 4)
        try:
            arm.controller.move_joints(pts, v, a)
        except wamctl.CommandRefused:
            continue                                   # (a path through the table or VL2)
        log = arm.run(wamctl.JointTrajectory(q, pts, v, a, lim.jerk).duration + 0.05)
        ours = max(ours, float(np.max(np.abs(np.diff(log["qdd_des"], axis=0)) / dt / lim.jerk)))
        tr = wamctl.JointTrajectory(q, pts, v, a)      # App. A.2's trapezoids, blended as before
        acc = np.array([tr.sample(k * dt)[2] for k in range(int(tr.duration / dt) + 2)])
        trap = max(trap, float(np.max(np.abs(np.diff(acc, axis=0)) / dt / lim.jerk)))
        pose = arm.run(0.01)["tool"][-1]                # position, axis-angle: keep the orientation
        try:
            arm.controller.move_cartesian(pose[:3] + rng.uniform(-0.1, 0.1, 3), pose[3:], int(rng.integers(3)),
                                          lim.tool_speed * rng.uniform(0.1, 0.5), lim.tool_acceleration *
                                          rng.uniform(0.2, 1.0), 1.0, 1.0)
        except wamctl.CommandRefused:
            continue
        wd = arm.run(1.5)["wd_des"][:, :3]
        wd = wd[np.isfinite(wd).all(1)]
        tool = max(tool, float(np.max(np.abs(np.diff(wd, n=2, axis=0))) / dt ** 2 / lim.tool_jerk))
    return ours, trap, tool


HOLD_FAULTS = [
    ("2 % of replies dropped, bursts of 3", F.DropFrames(rate=0.02, burst=3, seed=1)),
    ("20 % of replies 1.5 periods late", F.DelayFrames(delay_s=0.003, rate=0.2, seed=2)),
    ("2 % of replies cut short", F.CorruptFrames(rate=0.02, seed=3)),
    ("one encoder reply 30000 counts off (J2/J3)", F.EncoderGlitch(puck=2, counts=30000, replies=1)),
    ("ten encoder replies 20000 counts off (J1, 0.73 rad)", F.EncoderGlitch(puck=1, counts=20000, replies=10)),
]
IDLE_FAULTS = [
    ("a stalled puck", F.StallPuck(puck=2)),
    ("a reset puck", F.ResetPuck(puck=3)),
    ("a persisting encoder offset", F.EncoderGlitch(puck=1, counts=20000, replies=10**9)),
    ("a lost heartbeat", F.HeartbeatLoss()),
]


def injected_fault(fault, hold: bool, **wamd) -> tuple[float, float]:
    """A fault at a settled hold at OUT (``wamd``: its options). ``hold``: (the
    arm's largest motion over 2 s [rad], ticks wamd skipped); else (ms until
    every motor is unpowered and braking, peak joint speed over the second
    after [rad/s])."""
    s = Session(**wamd)
    try:
        emu = s.rig.emulator
        s.move(OUT)
        _wait(lambda: np.abs(emu.snapshot().qd).max() < 1e-3, 10.0)
        q0, misses0 = emu.snapshot().q, s.rig.wamd.stats[-1]["can_misses"]
        t0 = time.monotonic()
        fid = emu.inject(fault)
        if hold:
            moved, end = 0.0, t0 + 2.0
            while time.monotonic() < end:
                moved = max(moved, float(np.abs(emu.snapshot().q - q0).max()))
                time.sleep(0.01)
            emu.clear_fault(fid)
            n = len(s.rig.wamd.stats)
            _wait(lambda: len(s.rig.wamd.stats) > n, 3.0)
            return moved, float(s.rig.wamd.stats[-1]["can_misses"] - misses0)
        idle = lambda: all(emu.snapshot().braked) and not np.any(emu.snapshot().puck_torque)  # noqa: E731
        if not _wait(idle, 10.0):
            raise RuntimeError(f"{fault}: the arm was never idled")
        ms = 1e3 * (time.monotonic() - t0)
        speed, end = 0.0, time.monotonic() + 1.0
        while time.monotonic() < end:
            speed = max(speed, float(np.abs(emu.snapshot().qd).max()))
            time.sleep(0.01)
        return ms, speed
    finally:
        s.close()


def stuck_brake(**wamd) -> tuple[float, float]:
    """J1's brake stuck through a 0.8 rad move, let go 2.5 s after it was
    asked (its reference has ended): J1's motion over the 1.5 s after [rad],
    and its peak speed [rad/s]. ``wamd``: its options."""
    s = Session(**wamd)
    try:
        emu = s.rig.emulator
        s.move(OUT)
        _wait(lambda: np.abs(emu.snapshot().qd).max() < 1e-3, 10.0)
        fid = emu.inject(F.StuckBrake(puck=1))
        s.c.send_arm_command(up.ArmCommand.joint_move(OUT + [0.8, 0, 0, 0], [0.5] * 4, [1.0] * 4))
        time.sleep(2.5)
        j1 = emu.snapshot().q[0]
        emu.clear_fault(fid)
        moved, speed, end = 0.0, 0.0, time.monotonic() + 1.5
        while time.monotonic() < end:
            snap = emu.snapshot()
            moved, speed = max(moved, abs(snap.q[0] - j1)), max(speed, abs(snap.qd[0]))
            time.sleep(0.01)
        return float(moved), float(speed)
    finally:
        s.close()


def fuzz(runs: int) -> dict:
    out = subprocess.run([sys.executable, str(Path(__file__).with_name("fuzz_wamd.py")), "--runs", str(runs)],
                         capture_output=True, text=True)
    lines = [l for l in out.stdout.splitlines() if l.startswith("{")]
    if out.returncode != 0 or not lines:
        raise RuntimeError(f"fuzz_wamd.py failed ({out.returncode}): {out.stderr.strip()[-300:]}")
    return json.loads(lines[-1])


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--random-commands", type=int, default=60, help="commands in the random campaign")
    p.add_argument("--jerk-paths", type=int, default=40, help="random paths of the jerk scenario")
    p.add_argument("--fuzz-runs", type=int, default=1_000_000, help="libFuzzer inputs per parser")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    rows = []
    t = time.monotonic()
    refused = refusal_after_impedance()
    rows.append(("refusal after impedance: motion", f"{refused:.5f} rad", "<= 0.002"))
    peak, acc, rej = random_campaign(args.random_commands, args.seed)
    rows.append((f"random campaign ({acc} accepted, {rej} refused/dropped): peak speed", f"{peak:.3f} x v_max",
                 "<= 1.05"))
    via = via_path()
    rows.append(("20-point path, 16th refused: ticks it ran", str(via), "0"))
    lost = killed_torque_client()
    rows.append(("killed torque client: J1 motion after the kill", f"{lost:.4f} rad", "<= 0.05"))
    pct, recovered = can_loss(1.0)
    rows.append(("CAN lost 1 s: ticks with a status", f"{pct:.1f} %", "100"))
    rows.append(("CAN lost 1 s: recovered without a restart", str(recovered), "True"))
    kept = other_sender_hold()
    rows.append(("another sender's hold: owner's feedback kept", f"{kept:.1f} %", "100"))
    replies, flood_sent = flood()
    rows.append((f"flood ({flood_sent} packets): owner's parameter replies", f"{replies:.1f} %", "100"))
    obs_refused, obs_motion = obstacle_planned()
    rows.append(("obstacle on a joint move's path: refused", str(obs_refused), "True"))
    rows.append(("obstacle on a joint move's path: motion after", f"{obs_motion:.5f} rad", "<= 0.002"))
    obs_clear, obs_stops = obstacle_stream()
    rows.append((f"torque stream towards it ({obs_stops} stops): least clearance", f"{obs_clear:.4f} m",
                 f">= 0.75 x {ROBOT.safety['obstacle_margin']}"))
    forged = forged_packets()
    rows.append(("keyed wamd: forged/replayed/stale/plain packets answered", f"{forged} of 60", "0"))
    jerk, jerk_trap, jerk_tool = planned_jerk(args.jerk_paths, args.seed)
    rows.append((f"{args.jerk_paths} blended paths: joint reference jerk", f"{jerk:.3f} x jerk_max", "<= 1"))
    rows.append(("  the same paths as App. A.2 trapezoids", f"{jerk_trap:.1f} x jerk_max", "(unbounded)"))
    rows.append(("Cartesian moves: tool reference jerk", f"{jerk_tool:.3f} x tool_jerk", "<= 1"))
    inj_hold, inj_idle = {}, {}
    for name, fault in HOLD_FAULTS:
        inj_hold[name] = moved, skipped = injected_fault(fault, hold=True)
        rows.append((f"injected: {name}: motion ({skipped:.0f} ticks skipped)", f"{moved:.5f} rad", "<= 0.002"))
    for name, fault in IDLE_FAULTS:
        inj_idle[name] = ms, speed = injected_fault(fault, hold=False)
        rows.append((f"injected: {name}: unpowered and braking after", f"{ms:.0f} ms", "timeout 500 + idle"))
        rows.append((f"injected: {name}: peak speed after", f"{speed:.3f} rad/s", "< 0.5 (braked)"))
    glitch = inj_hold[HOLD_FAULTS[-1][0]][0]
    unchecked, _ = injected_fault(HOLD_FAULTS[-1][1], hold=True,
                                  extra={"encoder-jump-factor": "1e6", "tracking-tolerance": "0"})
    rows.append(("  the same to a wamd with neither check (before)", f"{unchecked:.5f} rad", "(the finding)"))
    stuck, stuck_v = stuck_brake()
    stuck_off, stuck_off_v = stuck_brake(extra={"tracking-tolerance": "0"})
    rows.append(("J1's brake stuck through a move, then let go: J1 motion", f"{stuck:.5f} rad", "<= 0.002"))
    rows.append((f"  with no tracking tolerance (before): at up to {stuck_off_v:.2f} rad/s", f"{stuck_off:.3f} rad",
                 "(the finding)"))
    fz = fuzz(args.fuzz_runs)
    rows.append(("fuzzing: inputs per parser (min)", f"{fz['fuzz_inputs_min']:,}", ">= 1e6"))
    rows.append(("fuzzing: crashes + sanitizer reports", str(fz["fuzz_crashes"] + fz["sanitizer_reports"]), "0"))
    w = max(len(r[0]) for r in rows)
    print(f"{'scenario':<{w}}  {'measured':>16}  goal")
    for name, val, goal in rows:
        print(f"{name:<{w}}  {val:>16}  {goal}")
    print(f"({time.monotonic() - t:.0f} s)")
    print(json.dumps({
        "refused_max_motion_rad": round(refused, 6), "peak_speed_ratio": round(peak, 4),
        "via_partial_runs": via, "torque_client_lost_motion_rad": round(lost, 5),
        "can_loss_status_pct": round(pct, 2), "can_loss_recovered": recovered,
        "feedback_kept_pct_other_sender": round(kept, 2), "param_replies_pct_under_flood": round(replies, 2),
        "obstacle_move_refused": obs_refused, "obstacle_move_motion_rad": round(obs_motion, 6),
        "obstacle_stream_min_clearance_m": round(obs_clear, 5), "forged_packets_answered": forged,
        "planned_jerk_ratio": round(jerk, 4), "trapezoid_jerk_ratio": round(jerk_trap, 2),
        "tool_jerk_ratio": round(jerk_tool, 4),
        "injected_hold_max_motion_rad": round(max(m for m, _ in inj_hold.values()), 6),
        "injected_idle_max_ms": round(max(ms for ms, _ in inj_idle.values()), 1),
        "injected_idle_peak_speed_rad_s": round(max(v for _, v in inj_idle.values()), 4),
        "glitch_motion_rad": {"ours": round(glitch, 6), "unchecked": round(unchecked, 5)},
        "stuck_brake_release_motion_rad": {"ours": round(stuck, 6), "no_tolerance": round(stuck_off, 4)},
        "fuzz_inputs": fz["fuzz_inputs"], "fuzz_crashes": fz["fuzz_crashes"] + fz["sanitizer_reports"],
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
