#!/usr/bin/env python
"""Command-to-torque latency at the wire (issue 15, item 3), at 500 Hz and 1 kHz.

A UDP client sends wamd a torque command (mode 3, B.4.1) that flips joint
1's torque; the latency is from the client's send (``time.monotonic`` just
before ``sendto``) to the kernel's arrival timestamp, in the puck
emulator's process, of the first packed torque frame that carries the new
value (``PuckEmulator.torque_frames``). Both are CLOCK_MONOTONIC on this
machine, so nothing is polled and no clock is mapped: it is what a
logic analyser on the CAN bus would see, on loopback's cannelloni.

Both emulators, side by side in one run (interleaved rate by rate): ours,
the compiled one (``wamemu``, issue 15 item 1), and the Python one it
replaces in wamd's rig (the peer).

The floor, beside it: the command waits for wamd's next tick (uniform over
a period: p50 half a period, p99 0.99 of one); on a real 1 Mbit/s bus the
tick's CAN traffic before the torque frame adds to it (the group position
request, the four pucks' replies, the first packed torque frame: six frames
of 0.06–0.13 ms, ISO 11898's 47 bits of frame, 8 per data byte, worst-case
stuffing), which loopback's cannelloni does not take. The goal (the issue):
p99 within one period + 0.5 ms.

Run: .venv/bin/python scripts/bench_latency.py [--samples 200]   (last line: one JSON object)
"""

from __future__ import annotations

import json
import time

import numpy as np

from wam_bridge import udp_protocol as up
from wam_bridge.client import ClientConfig, WamUdpClient
from wam_bridge.wamd import WamdConfig
from wam_env.cli import OneLineParser
from wam_lab.emulated_wamd import EmulatedWamd, EmulatedWamdConfig
from wam_lab.puck_emulator import EmulatorConfig, torque_latencies

BITRATE = 1e6                                   #: the WAM's CAN bus, bit/s


def frame_bits(data_bytes: int) -> float:
    """Bits of a standard CAN data frame on the wire, with worst-case stuffing."""
    unstuffed = 47 + 8 * data_bytes
    return unstuffed + (34 + 8 * data_bytes - 1) // 4      # stuff bits: one per four of the stuffed fields


def can_time_before_torque(pucks: int = 4) -> float:
    """s on a 1 Mbit/s bus: the position request (1 byte), the replies (6 bytes each), one torque frame (8)."""
    return (frame_bits(1) + pucks * frame_bits(6) + frame_bits(8)) / BITRATE


def run(rate: float, samples: int, rng: np.random.Generator, emulator: str = "compiled") -> dict:
    rig = EmulatedWamd(EmulatedWamdConfig(
        emulator=EmulatorConfig(auto_activate=True, held_until_active=True, heartbeat_timeout_s=0.5, timestep=0.001),
        wamd=WamdConfig(rate_hz=rate, wait_active_s=15, can_timeout_ticks=int(0.5 * rate)),
        emulator_kind=emulator)).start()
    sent = []
    try:
        c = WamUdpClient(ClientConfig(controller=rig.address)).start()
        c.send_arm_command(up.ArmCommand.hold())
        c.wait_for(10, 5.0)
        for k in range(samples):
            time.sleep(rng.uniform(0.02, 0.05))     # a random phase against wamd's ticks (within its 0.1 s watchdog)
            tau = np.zeros(4)
            tau[0] = 0.5 if k % 2 == 0 else -0.5    # on top of gravity: the arm rocks, J1's torque flips sign
            t0 = time.monotonic()
            c.send_arm_command(up.ArmCommand.torque(tau))
            sent.append(t0)
        time.sleep(0.1)
        c.send_arm_command(up.ArmCommand.hold())
        time.sleep(0.1)
        frames = rig.emulator.torque_frames()
        c.close()
    finally:
        rig.stop()
    # J1's only torque changes are these flips (its axis is vertical: no gravity torque)
    lat = torque_latencies(frames, sent, node=1)
    period, can = 1.0 / rate, can_time_before_torque()
    return {"rate_hz": rate, "samples": len(sent), "measured": len(lat),
            "p50_ms": 1e3 * float(np.percentile(lat, 50)), "p99_ms": 1e3 * float(np.percentile(lat, 99)),
            "max_ms": 1e3 * float(lat.max()), "tick_p50_ms": 1e3 * 0.5 * period, "tick_p99_ms": 1e3 * 0.99 * period,
            "bus_p99_ms": 1e3 * (0.99 * period + can), "goal_p99_ms": 1e3 * (period + 0.0005), "can_ms": 1e3 * can}


def main() -> None:
    ap = OneLineParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=200, help="torque commands per rate")
    ap.add_argument("--seed", type=int, default=0, help="of the send phases")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    rates, kinds = (500.0, 1000.0), ("compiled", "python")
    res = {(r, k): run(r, args.samples, rng, k) for r in rates for k in kinds}   # interleaved
    rows = (("measured", "commands measured", "d"), ("p50_ms", "latency p50 (ms)", ".3f"),
            ("tick_p50_ms", "  tick wait p50 (ms)", ".3f"), ("p99_ms", "latency p99 (ms)", ".3f"),
            ("tick_p99_ms", "  tick wait p99 (ms)", ".3f"), ("bus_p99_ms", "  + a 1 Mbit/s bus (ms)", ".3f"),
            ("goal_p99_ms", "  goal p99 (ms)", ".3f"), ("max_ms", "latency max (ms)", ".3f"))
    print(f"{'':24s}" + "".join(f"{f'{r:.0f} Hz {k}':>18s}" for r in rates for k in kinds))
    for key, label, fmt in rows:
        print(f"{label:24s}" + "".join(f"{res[r, k][key]:>18{fmt}}" for r in rates for k in kinds))
    print(f"(CAN before the torque frame on a 1 Mbit/s bus: {res[500.0, 'compiled']['can_ms']:.3f} ms)")
    fig = lambda key, r: {"ours": round(res[r, "compiled"][key], 3), "peer": round(res[r, "python"][key], 3)}  # noqa: E731
    print(json.dumps({
        "latency_ms_p50_500hz": fig("p50_ms", 500.0), "latency_ms_p99_500hz": fig("p99_ms", 500.0),
        "latency_ms_max_500hz": fig("max_ms", 500.0),
        "latency_ms_p50_1khz": fig("p50_ms", 1000.0), "latency_ms_p99_1khz": fig("p99_ms", 1000.0),
        "latency_ms_max_1khz": fig("max_ms", 1000.0),
        "goal_ms_p99_500hz": round(res[500.0, "compiled"]["goal_p99_ms"], 3),
        "goal_ms_p99_1khz": round(res[1000.0, "compiled"]["goal_p99_ms"], 3),
        "tick_wait_ms_p99_500hz": round(res[500.0, "compiled"]["tick_p99_ms"], 3),
        "tick_wait_ms_p99_1khz": round(res[1000.0, "compiled"]["tick_p99_ms"], 3),
        "ours": "compiled emulator (wamemu)", "peer": "Python emulator",
        "measured": {f"{r:.0f}hz_{k}": res[r, k]["measured"] for r in rates for k in kinds}}))


if __name__ == "__main__":
    main()
