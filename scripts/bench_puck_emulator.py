"""Why wamd missed the puck emulator's position replies, and what each fix
does: per-request reply latency (kernel arrival of wamd's GET P to the last
reply sent) and wamd's CAN misses, for each emulator arrangement side by side.

    .venv/bin/python scripts/bench_puck_emulator.py [--seconds 10] [--rate 500] [--load busy]

Arrangements (each: wamd at --rate, the puck emulator on cannelloni, a UDP
client capturing feedback in this process, and the load):

- ``thread-old``: the emulator as a thread here, stepping the physics before
  answering and sending each puck's reply in its own datagram (the code
  before this benchmark);
- ``thread``: a thread here, answering first (encoders sampled at the
  request's arrival) with the four replies in one datagram;
- ``thread-switch``: the same with ``sys.setswitchinterval(0.0005)`` here;
- ``process``: the emulator in a child process (``wam_lab.process_proxy``);
- ``process-pinned``: the same, the child on one CPU and wamd on the other.

Loads: ``none``; ``client`` (only the feedback client's thread); ``busy``
(the client and a CPU-bound Python thread in this process, as an environment
computing its steps or the lab's servers: it holds the GIL until CPython's
switch interval takes it away).

Columns: wait = arrival -> read by the emulator's thread (thread wake-up and
GIL), reply = read -> last reply sent, step = physics after the reply,
latency = arrival -> last reply sent (what wamd waits for; its budget is
60 % of the period). Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import numpy as np

from wam_bridge import udp_protocol as up
from wam_bridge.can_transport import open_bus
from wam_bridge.client import ClientConfig, WamUdpClient
from wam_lab.emulated_wamd import puck_emulator_process
from wam_lab.process_proxy import ProcessOptions, free_cpus
from wam_lab.puck_emulator import EmulatorConfig, PuckEmulator
from wam_bridge.wamd import Wamd, WamdConfig, free_udp_port
from wam_env.cli import OneLineParser

ARRANGEMENTS = ("thread-old", "thread", "thread-switch", "process", "process-pinned")


def _busy(stop: threading.Event) -> None:
    """Pure-Python work that never blocks (holds the GIL for whole switch intervals)."""
    x = 0
    while not stop.is_set():
        for i in range(20000):
            x += i * i
    del x


def run(arrangement: str, rate: float, seconds: float, load: str) -> dict:
    p_emu, p_wamd = free_udp_port(), free_udp_port()
    spec = f"cannelloni:127.0.0.1:{p_emu}:127.0.0.1:{p_wamd}"
    ecfg = EmulatorConfig(auto_activate=True, held_until_active=True, heartbeat_timeout_s=0.5, timestep=0.001,
                          reply_first=arrangement != "thread-old")
    cpus = free_cpus()
    pinned = arrangement == "process-pinned" and len(cpus) >= 2
    bus = None
    old_switch = sys.getswitchinterval()
    if arrangement.startswith("process"):
        emu = puck_emulator_process(spec, ecfg, ProcessOptions(cpus=(cpus[0],) if pinned else None)).start()
    else:
        bus = open_bus(spec)
        emu = PuckEmulator(bus, ecfg).start()
        if arrangement == "thread-switch":
            sys.setswitchinterval(0.0005)
    d = Wamd(WamdConfig(can=f"cannelloni:127.0.0.1:{p_wamd}:127.0.0.1:{p_emu}", rate_hz=rate, wait_active_s=15,
                        can_timeout_ticks=int(0.5 * rate), cpus=(cpus[-1],) if pinned else None)).start()
    stop = threading.Event()
    loader = threading.Thread(target=_busy, args=(stop,), daemon=True) if load == "busy" else None
    try:
        d.wait_running(40)
        c = None
        if load != "none":
            c = WamUdpClient(ClientConfig(controller=d.config.listen_address)).start()
            c.send_arm_command(up.ArmCommand.hold())
            c.wait_for(10, 5.0)
        if loader:
            loader.start()
        before = len(emu.reply_timing())
        time.sleep(seconds)
        timing = emu.reply_timing()[before:]
        if c is not None:
            c.close()
    finally:
        stop.set()
        if loader:
            loader.join()
        sys.setswitchinterval(old_switch)
        d.stop()
        emu.stop()
        if bus is not None:
            bus.shutdown()
    s = d.final_stats or {}
    lat = 1e3 * (timing[:, 2] - timing[:, 0])
    wait = 1e3 * (timing[:, 1] - timing[:, 0])
    reply = 1e3 * (timing[:, 2] - timing[:, 1])
    step = 1e3 * (timing[:, 3] - timing[:, 2])
    late = lat > 0.6e3 / rate
    busy = timing[:, 4] > timing[:, 0]      # the emulator's thread was still working when the request came
    budget_ms = 0.6e3 / rate
    pct = lambda a, q: float(np.percentile(a, q)) if len(a) else float("nan")  # noqa: E731
    return {"arrangement": arrangement, "rate_hz": rate, "load": load, "requests": int(len(timing)),
            "ticks": s.get("ticks"), "can_misses": s.get("can_misses"),
            "can_miss_pct": 100.0 * s.get("can_misses", 0) / max(1, s.get("ticks", 1)),
            "over_budget_pct": 100.0 * float(np.mean(lat > budget_ms)) if len(lat) else float("nan"),
            "latency_ms": {"p50": pct(lat, 50), "p99": pct(lat, 99), "max": float(lat.max()) if len(lat) else None},
            "wait_ms_p99": pct(wait, 99), "reply_ms_p50": pct(reply, 50), "reply_ms_p99": pct(reply, 99),
            "step_ms_p50": pct(step, 50), "step_ms_p99": pct(step, 99), "realtime": s.get("realtime"),
            "late_busy_pct": 100.0 * float(np.mean(busy[late])) if late.any() else 0.0,
            "emulator_realtime": bool(getattr(emu, "realtime", False))}


def main() -> None:
    ap = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="run length per arrangement (default 10 s)")
    ap.add_argument("--rate", type=float, action="append", help="wamd rate(s) in Hz (default 500 and 1000)")
    ap.add_argument("--load", choices=("none", "client", "busy"), default="busy")
    ap.add_argument("--only", choices=ARRANGEMENTS, action="append", help="run only these arrangements")
    args = ap.parse_args()
    rates = args.rate or [500.0, 1000.0]
    res = [run(a, r, args.seconds, args.load) for r in rates for a in (args.only or ARRANGEMENTS)]
    print(f"load: {args.load}; {args.seconds:g} s each; wamd real-time: {res[0]['realtime']}")
    print(f"{'arrangement':16s} {'Hz':>6s} {'miss %':>8s} {'>budget %':>9s} {'lat p50':>8s} {'lat p99':>8s} "
          f"{'lat max':>8s} {'wait p99':>8s} {'reply p50':>9s} {'step p50':>8s} {'late&busy %':>11s} (ms)")
    for r in res:
        print(f"{r['arrangement']:16s} {r['rate_hz']:6.0f} {r['can_miss_pct']:8.3f} {r['over_budget_pct']:9.3f} "
              f"{r['latency_ms']['p50']:8.3f} {r['latency_ms']['p99']:8.3f} {r['latency_ms']['max'] or 0:8.3f} "
              f"{r['wait_ms_p99']:8.3f} {r['reply_ms_p50']:9.3f} {r['step_ms_p50']:8.3f} {r['late_busy_pct']:11.1f}")
    print(json.dumps({f"{r['arrangement']}_{int(r['rate_hz'])}hz": {
        "can_miss_pct": round(r["can_miss_pct"], 3), "latency_ms_p99": round(r["latency_ms"]["p99"], 3)}
        for r in res} | {"load": args.load, "seconds": args.seconds}))


if __name__ == "__main__":
    main()
