"""``wam`` subcommands of the real-robot bridge.

- ``wam udp-monitor``: receive the controller's feedback packets and print
  how many were captured (block-number gaps), as the client sees them.

Examples::

    wam udp-monitor --bind 127.0.0.1:20002 --controller 127.0.0.1:20001 --duration 30
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from tqdm import tqdm

from .client import ClientConfig, WamUdpClient, parse_address
from .errors import BridgeError
from .stop_signal import StopSignal


def add_commands(subparsers) -> None:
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


def _udp_monitor(args) -> int:
    try:
        cfg = ClientConfig(controller=parse_address(args.controller), bind=parse_address(args.bind))
        client = WamUdpClient(cfg)
    except BridgeError as e:
        print(f"wam udp-monitor: {e}", file=sys.stderr)
        return 2
    host, port = client.local_address
    print(f"listening on {host}:{port} for feedback from {cfg.controller[0]}", flush=True)
    t0 = time.monotonic()
    with StopSignal() as stop, client:
        with tqdm(total=round(args.duration, 1), unit="s", desc="udp-monitor", file=sys.stderr,
                  bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s {postfix}", disable=args.quiet) as bar:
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
