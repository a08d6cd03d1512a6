"""Benchmark: BarrettHand real-time loop rate over the serial line (thesis §2.6:
"approximately 30-33 Hz" at the hand's serial link), against the emulator on a pty.

What is measured is the driver and the emulated line: bytes paced at the baud
rate (10 bits a byte) plus the emulator's per-block hand processing time
(EmulatorConfig.rt_cycle_overhead_s, a chosen 8 ms). The line-limited rate
(no processing time at all) is printed beside it. Supervisory round trips
(FGET P) are timed too.

Beside it, the BH8-280's feedback loop over CAN (barrett_protocol.md §10):
GET P to group 5 (four packed replies) and GET SG to group 5 (four replies)
each cycle, with velocity commands, against the emulated hand pucks over the
cannelloni UDP tunnel on loopback; both sides are Python, so this is the
host and emulator's rate, not the 1 Mbit/s bus's (10 frames a cycle, about 900 bits
with bit stuffing, so ~0.9 ms of bus time: ~1.1 kHz at most).

Run: .venv/bin/python scripts/bench_hand_rt.py
The last line is one JSON object.
"""

from __future__ import annotations

import json
import statistics
import time

from wam_bridge.hand import BarrettHand, RealtimeConfig, SerialHandConfig
from wam_lab.hand.emulator import EmulatorConfig, HandEmulator
from wam_lab.hand.firmware import FirmwareConfig
from wam_lab.hand.model import KinematicHandConfig
from wam_env.cli import OneLineParser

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


CAN_SAMPLES = 1000


def measure_can(strain_every: int) -> dict:
    from wam_bridge.cannelloni import open_pair
    from wam_bridge.hand.can_driver import CanBarrettHand, CanHandConfig
    from wam_lab.hand.can_emulator import CanHandEmulator, CanHandEmulatorConfig
    from wam_bridge.hand.can_realtime import CanRealtimeConfig

    host, dev = open_pair()
    emu = CanHandEmulator(dev, CanHandEmulatorConfig(wake_time_s=0.05, start_awake=True, initialized=True)).start()
    try:
        hand = CanBarrettHand(host, CanHandConfig(wake_time_s=0.1, reply_timeout_s=0.5, assume_initialized=True))
        with hand.realtime(CanRealtimeConfig(mode="velocity", strain_every=strain_every, cycle_timeout_s=0.2)) as rt:
            rt.set_velocity([20000.0, 20000.0, 20000.0, 5000.0])
            samples = list(rt.iter_samples(CAN_SAMPLES, timeout=2.0))
        periods = sorted(s.period_s for s in samples[1:])
        return {"rate_hz": (len(samples) - 1) / (samples[-1].t - samples[0].t),
                "period_ms_mean": 1e3 * statistics.mean(periods),
                "period_ms_p95": 1e3 * periods[int(0.95 * len(periods)) - 1],
                "frames_per_cycle": 1 + 4 + (1 + 4) / strain_every}
    finally:
        emu.stop()
        host.shutdown()
        dev.shutdown()


def main() -> None:
    OneLineParser(description=__doc__.split("\n\n")[0]).parse_args()     # --help; the benchmark has no options
    rows = [measure(b) for b in (9600, 38400)]
    can_rows = [measure_can(1), measure_can(10)]
    print("BarrettHand real-time loop over the emulated serial line (4 motors: velocity out; velocity, strain, position in)")
    print(f"{'baud':>6} {'rate Hz':>8} {'thesis Hz':>10} {'period ms':>10} {'p95 ms':>7} {'bytes/cycle':>12} "
          f"{'line-limit Hz':>14} {'FGET P rtt ms':>14}")
    for r in rows:
        thesis = "30-33" if r["baud"] == 9600 else "-"
        print(f"{r['baud']:>6} {r['rate_hz']:>8.1f} {thesis:>10} {r['period_ms_mean']:>10.1f} {r['period_ms_p95']:>7.1f} "
              f"{r['bytes_per_cycle']:>12} {r['line_limited_hz']:>14.1f} {r['fget_p_round_trip_ms']:>14.1f}")
    print("(rate includes the emulator's chosen 8 ms of hand processing per block; the line limit has none)")
    print()
    print("BH8-280 feedback loop over CAN (cannelloni on loopback, emulated pucks 11-14; velocity out via SET V)")
    print(f"{'SG every':>9} {'rate Hz':>8} {'period ms':>10} {'p95 ms':>7} {'frames/cycle':>13} {'x serial 9600':>14}")
    for n, r in zip((1, 10), can_rows):
        print(f"{n:>9} {r['rate_hz']:>8.0f} {r['period_ms_mean']:>10.2f} {r['period_ms_p95']:>7.2f} "
              f"{r['frames_per_cycle']:>13.1f} {r['rate_hz'] / rows[0]['rate_hz']:>14.1f}")
    r96, r384 = rows
    c1, c10 = can_rows
    print(json.dumps({
        "rt_rate_hz_9600": {"ours": round(r96["rate_hz"], 2), "thesis": [30.0, 33.0]},
        "rt_rate_hz_38400": round(r384["rate_hz"], 2),
        "rt_line_limited_hz_9600": round(r96["line_limited_hz"], 2),
        "fget_p_round_trip_ms_9600": round(r96["fget_p_round_trip_ms"], 2),
        "fget_p_round_trip_ms_38400": round(r384["fget_p_round_trip_ms"], 2),
        "can_rate_hz_p_and_sg": round(c1["rate_hz"], 1),
        "can_rate_hz_p_sg_every_10": round(c10["rate_hz"], 1),
        "can_period_ms_p95_p_and_sg": round(c1["period_ms_p95"], 3),
        "can_over_serial_9600": round(c1["rate_hz"] / r96["rate_hz"], 1),
    }))


if __name__ == "__main__":
    main()
