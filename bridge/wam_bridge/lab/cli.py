"""``wam lab-emulate``: run the emulated lab (and optionally wamd on it) in
the foreground and print what a client needs to connect."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time


def _run(args: argparse.Namespace) -> int:
    from .errors import LabError
    from .lab import EmulatedLab, LabConfig

    cfg = LabConfig(objects=tuple(args.objects), natnet_port=args.natnet_port, natnet_multicast=args.multicast,
                    marker_noise_m=args.noise_mm * 1e-3, arm_markers=not args.no_arm_markers,
                    hand_link=args.hand_link, with_wamd=args.wamd,
                    wamd_listen=args.wamd_listen, seed=args.seed)
    from ..process_proxy import ProcessOptions, freeze_after_start, schedule_as_emulator
    # as the tests' lab process: the emulated hardware answers on time under load
    realtime = schedule_as_emulator(ProcessOptions())
    try:
        with EmulatedLab(cfg) as lab:
            freeze_after_start()
            if args.place:
                lab.operator(args.place, lab._rng)
            a = lab.addresses()
            if args.json:
                print(json.dumps(a), flush=True)
            else:
                print(f"emulated lab running (Ctrl-C stops; {'SCHED_FIFO' if realtime else 'normal scheduling'})")
                print(f"  CAN for wamd    : --can {a['wamd_can']}")
                if "wamd" in a:
                    print(f"  wamd commands   : {a['wamd']}  (UDP, thesis B.4 packets)")
                print(f"  BarrettHand     : {a['hand_port']}  (serial, 9600 baud)")
                print(f"  NatNet server   : {a['natnet']}  ({a['natnet_mode']}, {a['natnet_convention']})")
                print(f"  objects         : {', '.join(a['objects'])}", flush=True)
            t_end = time.monotonic() + args.duration if args.duration > 0 else math.inf
            try:
                while time.monotonic() < t_end:
                    lab.check()
                    time.sleep(min(0.2, max(0.0, t_end - time.monotonic())))
            except KeyboardInterrupt:
                pass
    except LabError as e:
        print(f"wam lab-emulate: {e}", file=sys.stderr)
        return 1
    return 0


def add_commands(subparsers) -> None:
    """Register ``lab-emulate``."""
    p = subparsers.add_parser(
        "lab-emulate", help="run the emulated test bed (pucks on CAN, hand on a pty, NatNet) on one MuJoCo scene",
        description="One MuJoCo scene (arm, hand, table, objects) stepping in real time behind the real "
                    "protocols: the puck emulator on a cannelloni CAN tunnel for wamd, the BarrettHand "
                    "emulator on a pseudo-terminal, the NatNet emulator streaming the object and the "
                    "calibration markers. Prints the addresses, ports and pty path a client needs.")
    p.add_argument("--objects", nargs="+", default=["box"], help="objects in the scene (box, cylinder, sphere)")
    p.add_argument("--place", default=None, help="put this object on the table at start")
    p.add_argument("--wamd", action="store_true", help="also start wamd on the lab's CAN bus")
    p.add_argument("--wamd-listen", default="127.0.0.1:0", help="wamd's UDP command address (port 0: a free one)")
    p.add_argument("--natnet-port", type=int, default=0, help="NatNet command port (0: a free one; Motive 1510)")
    p.add_argument("--multicast", action="store_true", help="stream NatNet by multicast (default unicast)")
    p.add_argument("--noise-mm", type=float, default=0.3, help="marker noise σ per axis (mm)")
    p.add_argument("--no-arm-markers", action="store_true", help="no calibration markers on links 1 and 3")
    p.add_argument("--hand-link", default=None, help="also make this symlink to the hand's pty")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--duration", type=float, default=0.0, help="seconds to run (0: until Ctrl-C)")
    p.add_argument("--json", action="store_true", help="print the addresses as one JSON line")
    p.set_defaults(func=_run)
