"""Feedback capture of the Python UDP client at 500 Hz and 1 kHz.

A stand-in controller (a Python thread on a real loopback UDP socket)
sends thesis feedback packets (Table B.5) on absolute deadlines for
``--seconds`` at each rate while an experiment-like consumer drains the ring
every 10 ms (the thesis's MATLAB loop took ~10 ms per cycle and kept about
20 % of the packets, §3.1.2). Captured % comes from the block numbers.

This measures the client alone; ``scripts/bench_bridge.py`` (with ``wamd``
and the puck emulator) measures the whole path.

    .venv/bin/python scripts/bench_udp_client.py --seconds 10
"""

from __future__ import annotations

import argparse
import json
import socket
import threading
import time

from wam_bridge.client import ClientConfig, WamUdpClient
from wam_bridge.udp_protocol import ArmFeedback, encode_arm_feedback
from wam_env.cli import OneLineParser

THESIS_CAPTURE_PCT = 20.0  # §3.1.2: "an average of about twenty percent of the robot data"


def run(rate_hz: float, seconds: float) -> dict:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    n = int(rate_hz * seconds)
    packets = [encode_arm_feedback(ArmFeedback(block=b, qdes=(0,) * 4, qddes=(0,) * 4, q=(0, -2, 0, 3.13),
                                               qd=(0,) * 4, tau=(0,) * 4)) for b in range(1, n + 1)]
    late = []
    with WamUdpClient(ClientConfig(controller=sock.getsockname())) as client:
        dest = client.local_address

        def send():
            period = 1.0 / rate_hz
            t0 = time.perf_counter()
            for k, p in enumerate(packets):
                delay = t0 + k * period - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                else:
                    late.append(-delay)
                sock.sendto(p, dest)

        sender = threading.Thread(target=send)
        sender.start()
        drained = 0
        cycles = 0
        while sender.is_alive():
            time.sleep(0.010)  # the experiment's own work per cycle
            drained += len(client.drain())
            cycles += 1
        client.wait_for(n, timeout=2.0)
        drained += len(client.drain())
        s = client.stats()
    sock.close()
    return {"rate_hz": rate_hz, "sent": n, "received": s.thesis.unique, "drained": drained,
            "capture_pct": s.thesis.captured_pct, "gaps": s.thesis.gaps, "overwritten": s.overwritten,
            "sender_late_max_ms": 1e3 * max(late, default=0.0), "consumer_cycles": cycles}


def main() -> None:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=10.0, help="seconds per rate")
    args = p.parse_args()
    rows = [run(500.0, args.seconds), run(1000.0, args.seconds)]
    print(f"{'rate':>7} {'sent':>7} {'received':>9} {'drained':>8} {'captured %':>11} {'gaps':>5} "
          f"{'overwritten':>11} {'sender late max':>16}")
    for r in rows:
        print(f"{r['rate_hz']:>5.0f}Hz {r['sent']:>7} {r['received']:>9} {r['drained']:>8} {r['capture_pct']:>11.2f} "
              f"{r['gaps']:>5} {r['overwritten']:>11} {r['sender_late_max_ms']:>13.2f} ms")
    print(f"thesis (MATLAB, single-threaded, 500 Hz): about {THESIS_CAPTURE_PCT:.0f} % captured")
    print(json.dumps({"capture_pct_500hz": {"ours": round(rows[0]["capture_pct"], 3), "thesis": THESIS_CAPTURE_PCT},
                      "capture_pct_1khz": round(rows[1]["capture_pct"], 3),
                      "packets_500hz": rows[0]["sent"], "packets_1khz": rows[1]["sent"]}))


if __name__ == "__main__":
    main()
