"""wamd with the puck emulator: loop jitter, overruns, feedback capture and
command-to-torque latency at the wire, at 500 Hz and at 1 kHz.

    .venv/bin/python scripts/bench_bridge.py [--seconds 30]

Each rate runs wamd (real-time scheduling where permitted) against the puck
emulator (MuJoCo arm, Python, in a process of its own) over cannelloni on loopback, with a UDP client
capturing every feedback packet. The thesis's MATLAB client kept about 20 %
of the feedback (§3.1.2). Command-to-torque latency: time from sending a
torque command (mode 3) to the kernel's arrival timestamp of the first
packed torque frame carrying it at the emulator (both CLOCK_MONOTONIC;
scripts/bench_latency.py measures it alone, with its floor). CAN misses: ticks without every puck's position reply in wamd's
window (wamd skips them); "too late": requests the emulator left unanswered
because its process was descheduled past 0.8 of a period (as in the tests,
EmulatedWamd). Irregular ticks: a quarter period off the grid, on which wamd
rebases its velocity estimate. Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from wam_bridge import udp_protocol as up
from wam_lab.emulated_wamd import puck_emulator_process
from wam_bridge.client import ClientConfig, WamUdpClient
from wam_lab.puck_emulator import EmulatorConfig, torque_latencies
from wam_bridge.wamd import Wamd, WamdConfig, free_udp_port
from wam_env.cli import OneLineParser


def run(rate: float, seconds: float) -> dict:
    p_emu, p_wamd = free_udp_port(), free_udp_port()
    # the emulator in its own process, as the tests run it (wam_lab.process_proxy)
    emu = puck_emulator_process(f"cannelloni:127.0.0.1:{p_emu}:127.0.0.1:{p_wamd}",
                                EmulatorConfig(auto_activate=True, held_until_active=True, heartbeat_timeout_s=0.5,
                                               timestep=0.001, reply_deadline_s=0.8 / rate)).start()
    cfg = WamdConfig(can=f"cannelloni:127.0.0.1:{p_wamd}:127.0.0.1:{p_emu}", rate_hz=rate, wait_active_s=15,
                     can_timeout_ticks=int(0.5 * rate))
    d = Wamd(cfg).start()
    try:
        d.wait_running(40)
        c = WamUdpClient(ClientConfig(controller=d.config.listen_address)).start()
        c.send_arm_command(up.ArmCommand.hold())
        c.wait_for(10, 5.0)
        c.drain()
        t_end = time.monotonic() + seconds
        k = 0
        sent = []
        while time.monotonic() < t_end:
            time.sleep(0.5)
            # a small torque step on joint 1 (on top of gravity); its latency is read
            # at the wire afterwards (the emulator's torque frames, on the same clock)
            tau = np.zeros(4)
            tau[0] = 0.5 if k % 2 == 0 else -0.5
            k += 1
            sent.append(time.monotonic())
            c.send_arm_command(up.ArmCommand.torque(tau))
        c.send_arm_command(up.ArmCommand.hold())
        time.sleep(0.2)
        latencies = torque_latencies(emu.torque_frames(), sent, node=1)
        stats = c.stats().thesis
        c.close()
        late = emu.snapshot().late_requests
    finally:
        d.stop()
        emu.stop()
    s = d.final_stats or {}
    return {"rate_hz": rate, "capture_pct": stats.captured_pct, "missing": stats.missing,
            "jitter_us": s.get("jitter_us"), "compute_us": s.get("compute_us"), "overruns": s.get("overruns"),
            "ticks": s.get("ticks"), "overrun_pct": 100.0 * s.get("overruns", 0) / max(1, s.get("ticks", 1)),
            "can_misses": s.get("can_misses"), "realtime": s.get("realtime"),
            "can_miss_pct": 100.0 * s.get("can_misses", 0) / max(1, s.get("ticks", 1)),
            "late_pct": 100.0 * late / max(1, s.get("ticks", 1)),
            "irregular_pct": 100.0 * s.get("irregular_ticks", 0) / max(1, s.get("ticks", 1)),
            "latency_ms_median": 1e3 * float(np.median(latencies)) if len(latencies) else None,
            "latency_ms_max": 1e3 * float(np.max(latencies)) if len(latencies) else None}


def main() -> None:
    ap = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0, help="run length per rate (default 30 s)")
    args = ap.parse_args()
    res = {r: run(r, args.seconds) for r in (500.0, 1000.0)}
    print(f"{'':28s} {'500 Hz':>12s} {'1 kHz':>12s}")
    for key, label in (("capture_pct", "feedback captured (%)"), ("missing", "feedback missing"),
                       ("overruns", "overruns"), ("overrun_pct", "overruns (%)"), ("can_misses", "CAN misses"), ("can_miss_pct", "CAN misses (%)"),
                       ("late_pct", "  of which too late (%)"), ("irregular_pct", "irregular ticks (%)"),
                       ("latency_ms_median", "cmd->torque median (ms)"), ("latency_ms_max", "cmd->torque max (ms)")):
        a, b = res[500.0][key], res[1000.0][key]
        fmt = lambda v: "n/a" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)  # noqa: E731
        print(f"{label:28s} {fmt(a):>12s} {fmt(b):>12s}")
    for key in ("p50", "p99", "max"):
        print(f"{'jitter ' + key + ' (us)':28s} {res[500.0]['jitter_us'][key]:12d} {res[1000.0]['jitter_us'][key]:12d}")
    print(f"real-time scheduling: {res[500.0]['realtime']}; thesis MATLAB capture: about 20 % (§3.1.2)")
    out = {"capture_pct_500hz": {"ours": res[500.0]["capture_pct"], "thesis": 20.0},
           "capture_pct_1khz": res[1000.0]["capture_pct"],
           "jitter_p99_us_500hz": res[500.0]["jitter_us"]["p99"], "jitter_p99_us_1khz": res[1000.0]["jitter_us"]["p99"],
           "overrun_pct_1khz": res[1000.0]["overrun_pct"],
           "latency_ms_median_500hz": res[500.0]["latency_ms_median"],
           "latency_ms_median_1khz": res[1000.0]["latency_ms_median"],
           "can_miss_pct_500hz": res[500.0]["can_miss_pct"], "can_miss_pct_1khz": res[1000.0]["can_miss_pct"],
           "seconds": args.seconds}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
