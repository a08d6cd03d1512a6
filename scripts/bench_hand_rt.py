"""Benchmark: BarrettHand real-time loop rate over the serial line (thesis §2.6:
"approximately 30-33 Hz" at the hand's serial link), against the emulator on a pty.

What is measured is the driver and the emulated line: bytes paced at the baud
rate (10 bits a byte) plus the emulator's per-block hand processing time
(EmulatorConfig.rt_cycle_overhead_s, a chosen 8 ms). The line-limited rate
(no processing time at all) is printed beside it. Supervisory round trips
(FGET P) are timed too.

Run: .venv/bin/python scripts/bench_hand_rt.py
The last line is one JSON object.
"""

from __future__ import annotations

import json
import statistics
import time

from wam_bridge.hand import (
    BarrettHand, EmulatorConfig, FirmwareConfig, HandEmulator, KinematicHandConfig, RealtimeConfig,
    SerialHandConfig,
)

SAMPLES = 60
ROUND_TRIPS = 20


def measure(baud: int) -> dict:
    model = KinematicHandConfig.from_description(initial_counts=(5000.0, 5000.0, 5000.0, 1000.0))
    emu = HandEmulator(EmulatorConfig(firmware=FirmwareConfig(initialized=True), model=model)).start()
    try:
        hand = BarrettHand(emu.port, SerialHandConfig(baud_settle_s=0.1))
        try:
            if baud != 9600:
                hand.set_baudrate(baud)
            t0 = time.perf_counter()
            for _ in range(ROUND_TRIPS):
                hand.positions()
            rtt = (time.perf_counter() - t0) / ROUND_TRIPS
            cfg = RealtimeConfig()              # all four motors: LCV; LFV, LFS, LFAP
            layout = cfg.layout()
            with hand.realtime(cfg) as rt:
                rt.set_velocity([1000.0, 1000.0, 1000.0, 200.0])
                samples = list(rt.iter_samples(SAMPLES))
            periods = [s.period_s for s in samples[1:]]
            rate = (len(samples) - 1) / (samples[-1].t - samples[0].t)
            bytes_per_cycle = 1 + layout.control_size + layout.feedback_size
            return {
                "baud": baud, "rate_hz": rate,
                "period_ms_mean": 1e3 * statistics.mean(periods),
                "period_ms_p95": 1e3 * sorted(periods)[int(0.95 * len(periods)) - 1],
                "bytes_per_cycle": bytes_per_cycle,
                "line_limited_hz": baud / 10 / bytes_per_cycle,
                "fget_p_round_trip_ms": 1e3 * rtt,
            }
        finally:
            hand.disconnect()
    finally:
        emu.stop()


def main() -> None:
    rows = [measure(b) for b in (9600, 38400)]
    print("BarrettHand real-time loop over the emulated serial line (4 motors: velocity out; velocity, strain, position in)")
    print(f"{'baud':>6} {'rate Hz':>8} {'thesis Hz':>10} {'period ms':>10} {'p95 ms':>7} {'bytes/cycle':>12} "
          f"{'line-limit Hz':>14} {'FGET P rtt ms':>14}")
    for r in rows:
        thesis = "30-33" if r["baud"] == 9600 else "-"
        print(f"{r['baud']:>6} {r['rate_hz']:>8.1f} {thesis:>10} {r['period_ms_mean']:>10.1f} {r['period_ms_p95']:>7.1f} "
              f"{r['bytes_per_cycle']:>12} {r['line_limited_hz']:>14.1f} {r['fget_p_round_trip_ms']:>14.1f}")
    print("(rate includes the emulator's chosen 8 ms of hand processing per block; the line limit has none)")
    r96, r384 = rows
    print(json.dumps({
        "rt_rate_hz_9600": {"ours": round(r96["rate_hz"], 2), "thesis": [30.0, 33.0]},
        "rt_rate_hz_38400": round(r384["rate_hz"], 2),
        "rt_line_limited_hz_9600": round(r96["line_limited_hz"], 2),
        "fget_p_round_trip_ms_9600": round(r96["fget_p_round_trip_ms"], 2),
        "fget_p_round_trip_ms_38400": round(r384["fget_p_round_trip_ms"], 2),
    }))


if __name__ == "__main__":
    main()
