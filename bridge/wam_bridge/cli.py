"""``wam`` subcommands of the real-robot bridge.

- ``wam emulate-pucks``: the WAM's pucks and safety module on a CAN bus,
  backed by the MuJoCo arm (``puck_emulator``), for ``wamd`` or any host.
- ``wam udp-monitor``: receive the controller's feedback packets and print
  how many were captured (block-number gaps), as the client sees them.

Examples::

    wam emulate-pucks --can cannelloni:127.0.0.1:20000:127.0.0.1:20001 --auto-activate
    wam udp-monitor --bind 127.0.0.1:20002 --controller 127.0.0.1:20001 --duration 30
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time


def add_commands(subparsers) -> None:
    p = subparsers.add_parser(
        "emulate-pucks", help="emulate the WAM's CAN pucks and safety module (MuJoCo arm)",
        description="Answer as the WAM's motor pucks (1-4 or 1-7) and safety module (node 10) on a CAN bus, "
                    "with the arm simulated in MuJoCo in real time. Prints the bus address, then a status "
                    "line every --status seconds. Ctrl-C or SIGTERM stops it.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--can", default="cannelloni:127.0.0.1:20000",
                   help="bus: cannelloni:BIND_HOST:BIND_PORT[:PEER_HOST:PEER_PORT] (port 0 = ephemeral; no peer = "
                        "answer whoever talks first), or INTERFACE:CHANNEL for any python-can interface, "
                        "e.g. socketcan:can0 or virtual:wam")
    p.add_argument("--arm", choices=("wam4", "wam7"), default="wam4", help="arm configuration")
    p.add_argument("--motor-firmware", type=int, default=162, metavar="VERS",
                   help="VERS the motor pucks report (and whose property ids they use)")
    p.add_argument("--safety-firmware", type=int, default=162, metavar="VERS", help="VERS of the safety module")
    p.add_argument("--heartbeat-ms", type=float, default=100.0,
                   help="safety heartbeat: fault after this long without a position request while active")
    p.add_argument("--wake-ms", type=float, default=300.0, help="a puck is silent this long after SET STAT=2")
    p.add_argument("--auto-activate", action="store_true",
                   help="press Shift+Activate at the first position request after the pucks are awake")
    p.add_argument("--zeroed", action="store_true", help="start with the arm zeroed (safety ZERO = 1)")
    p.add_argument("--held", action="store_true", help="hold the arm still until motor power first comes on")
    p.add_argument("--initial-q", type=float, nargs="+", metavar="RAD", help="start pose (default: home)")
    p.add_argument("--duration", type=float, default=0.0, help="seconds to run; 0 = until stopped")
    p.add_argument("--status", type=float, default=5.0, help="seconds between status lines; 0 = none")
    p.set_defaults(func=_emulate_pucks)

    m = subparsers.add_parser(
        "udp-monitor", help="capture the controller's UDP feedback and print capture statistics",
        description="Receive every arm feedback packet (thesis Table B.5, 228 bytes, or the rich v1 packet) on a "
                    "dedicated thread and report captured % from gaps in the block number. Only packets from "
                    "--controller's host are accepted.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    m.add_argument("--bind", default="127.0.0.1:20002", help="local HOST:PORT feedback arrives on (port 0 = ephemeral)")
    m.add_argument("--controller", default="127.0.0.1:20001", help="controller HOST:PORT (feedback source host)")
    m.add_argument("--duration", type=float, default=10.0, help="seconds to listen")
    m.add_argument("--json", action="store_true", help="end with one JSON line of the statistics")
    m.set_defaults(func=_udp_monitor)


class _Stop:
    """SIGTERM and SIGINT set a flag the foreground loop polls."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self._old = {}

    def __enter__(self) -> threading.Event:
        for sig in (signal.SIGTERM, signal.SIGINT):
            self._old[sig] = signal.signal(sig, lambda *_: self.event.set())
        return self.event

    def __exit__(self, *exc) -> None:
        for sig, h in self._old.items():
            signal.signal(sig, h)


def _emulate_pucks(args) -> int:
    from .can_transport import open_bus
    from .errors import BridgeError
    from .puck_emulator import EmulatorConfig, PuckEmulator

    try:
        bus = open_bus(args.can)
    except BridgeError as e:
        print(f"wam emulate-pucks: {e}", file=sys.stderr)
        return 2
    cfg = EmulatorConfig(arm=args.arm, motor_vers=args.motor_firmware, safety_vers=args.safety_firmware,
                         heartbeat_timeout_s=args.heartbeat_ms / 1e3, wake_time_s=args.wake_ms / 1e3,
                         auto_activate=args.auto_activate, zeroed=args.zeroed, held_until_active=args.held,
                         initial_q=args.initial_q, record=lambda text: print(f"event: {text}", flush=True))
    try:
        emu = PuckEmulator(bus, cfg)
    except (ValueError, BridgeError) as e:
        bus.shutdown()
        print(f"wam emulate-pucks: {e}", file=sys.stderr)
        return 2
    where = getattr(bus, "channel_info", args.can)
    print(f"emulating {args.arm} pucks 1-{emu.dof} and safety module 10 on {where}", flush=True)
    t0 = time.monotonic()
    next_status = t0 + args.status if args.status > 0 else float("inf")
    try:
        with _Stop() as stop, emu:
            while not stop.wait(0.05):
                now = time.monotonic()
                if args.duration > 0 and now - t0 >= args.duration:
                    break
                if now >= next_status:
                    s = emu.snapshot()
                    print(f"status: t={s.sim_time:.1f}s safety={s.safety_mode.name} q={s.q.round(3).tolist()} "
                          f"position requests={s.position_requests} frames rx/tx={s.frames_rx}/{s.frames_tx}",
                          flush=True)
                    next_status = now + args.status
    finally:
        bus.shutdown()
    return 0


def _udp_monitor(args) -> int:
    from tqdm import tqdm

    from .client import ClientConfig, WamUdpClient, parse_address
    from .errors import BridgeError

    try:
        cfg = ClientConfig(controller=parse_address(args.controller), bind=parse_address(args.bind))
        client = WamUdpClient(cfg)
    except BridgeError as e:
        print(f"wam udp-monitor: {e}", file=sys.stderr)
        return 2
    host, port = client.local_address
    print(f"listening on {host}:{port} for feedback from {cfg.controller[0]}", flush=True)
    t0 = time.monotonic()
    with _Stop() as stop, client:
        with tqdm(total=round(args.duration, 1), unit="s", desc="udp-monitor", file=sys.stderr,
                  bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s {postfix}") as bar:
            while not stop.wait(0.1):
                elapsed = time.monotonic() - t0
                s = client.stats()
                bar.n = min(round(elapsed, 1), bar.total)
                bar.set_postfix_str(f"{s.thesis.unique + s.rich.unique} packets, "
                                    f"{s.thesis.captured_pct:.2f} % captured")
                if elapsed >= args.duration:
                    break
        s = client.stats()
    print(s.summary(), flush=True)
    if args.json:
        print(json.dumps({"datagrams": s.datagrams, "received": s.thesis.unique, "expected": s.thesis.expected,
                          "missing": s.thesis.missing, "gaps": s.thesis.gaps,
                          "capture_pct": round(s.thesis.captured_pct, 3), "rich_received": s.rich.unique,
                          "rich_capture_pct": round(s.rich.captured_pct, 3), "rejected": s.rejected,
                          "foreign": s.foreign}), flush=True)
    return 0
