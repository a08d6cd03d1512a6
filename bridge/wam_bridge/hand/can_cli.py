"""``wam hand-can ...``: the BH8-280 over CAN from the command line (added to ``wam`` by :func:`wam_bridge.hand.cli.add_commands`).

Examples::

    wam hand-can-emulator --bus cannelloni:127.0.0.1:20001 --obstacle 2:45   # wam_lab
    wam hand-can --bus cannelloni:127.0.0.1:0:127.0.0.1:20001 init --yes
    wam hand-can --bus socketcan:can0 close --yes
    wam hand-can --bus socketcan:can0 move 100000 100000 100000 17920 --yes
    wam hand-can --bus socketcan:can0 stream --samples 1000 --velocity 20000 --out hand.jsonl --yes

The bus spec is ``INTERFACE:CHANNEL`` (:func:`wam_bridge.can_transport.open_bus`).
Every motion asks for confirmation unless ``--yes``. A run after another
trusts the earlier HI if every puck was already awake (pucks found in RESET
need ``init``).
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from typing import Callable

from ..errors import BridgeError
from .cli_args import add_action, positive_int
from .errors import HandError


def _confirm(args: argparse.Namespace, what: str) -> bool:
    if getattr(args, "yes", False):
        return True
    if not sys.stdin.isatty():
        print(f"refusing to {what} without --yes (stdin is not a terminal)", file=sys.stderr)
        return False
    return input(f"{what} on {args.bus}? [y/N] ").strip().lower() in ("y", "yes")


def _run(action: Callable[[argparse.Namespace, object], int], what: str | None = None):
    def func(args: argparse.Namespace) -> int:
        from ..can_transport import open_bus
        from .can_driver import CanBarrettHand, CanHandConfig

        if what is not None and not _confirm(args, what):
            return 1
        try:
            bus = open_bus(args.bus)
        except BridgeError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        try:
            cfg = CanHandConfig(wake_time_s=args.wake_time, reply_timeout_s=args.reply_timeout,
                                move_timeout_s=args.timeout, init_timeout_s=max(args.timeout, 20.0),
                                assume_initialized=True)
            hand = CanBarrettHand(bus, cfg)
            try:
                return action(args, hand)
            finally:
                hand.disconnect()
        except (HandError, BridgeError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        finally:
            bus.shutdown()
    return func


def _print(d: dict) -> None:
    print(" ".join(str(d[m]) for m in sorted(d)))


def _info(args, hand) -> int:
    for p in hand.pucks.values():
        print(f"puck {p.puck}: STAT {p.stat} VERS {p.vers} ROLE 0x{p.role:04x} CTS {p.cts}")
    return 0


def _init(args, hand) -> int:
    _print(hand.initialize())
    return 0


def _simple(method: str):
    def action(args, hand) -> int:
        kw = {}
        if getattr(args, "max_torque", None) is not None:
            kw["max_torque"] = args.max_torque
        if getattr(args, "strain_limit", None) is not None:
            kw["strain_limit"] = args.strain_limit
        _print(getattr(hand, method)(args.motors, **kw))
        return 0
    return action


def _move(args, hand) -> int:
    from .protocol import parse_motors
    ms = parse_motors(args.motors)
    vals = args.positions
    if len(vals) not in (1, len(ms)):
        print(f"error: give one position or one per motor {ms}", file=sys.stderr)
        return 2
    vals = vals * len(ms) if len(vals) == 1 else vals
    if args.rad:
        _print(hand.move_to_rad(dict(zip(ms, vals))))
    else:
        if any(v != int(v) for v in vals):
            print("error: positions in counts must be integers (or give --rad)", file=sys.stderr)
            return 2
        _print(hand.move_to({m: int(v) for m, v in zip(ms, vals)}))
    return 0


def _velocity(args, hand) -> int:
    _print(hand.velocity_move(args.counts_per_ms, args.motors, duration_s=args.duration))
    return 0


def _positions(args, hand) -> int:
    if args.rad:
        angles = hand.joint_angles(args.motors)
        print(" ".join(f"{angles[m][0]:.5f}" for m in sorted(angles)))
    else:
        print(" ".join(str(int(v)) for v in hand.positions(args.motors)))
    return 0


def _strain(args, hand) -> int:
    print(" ".join(str(int(v)) for v in hand.strain(args.motors)))
    return 0


def _get(args, hand) -> int:
    _print(hand.get_property(args.property, args.motors))
    return 0


def _set(args, hand) -> int:
    hand.set_property(args.property, args.value, args.motors)
    return 0


def _stop(args, hand) -> int:
    hand.stop(args.motors)
    return 0


def _stream(args, hand) -> int:
    from tqdm import tqdm

    from .can_realtime import CanRealtimeConfig
    mode = "velocity" if args.velocity else "none"
    cfg = CanRealtimeConfig(motors=args.motors, mode=mode, rate_hz=args.rate, strain_every=args.strain_every)
    out = open(args.out, "w") if args.out else None
    try:
        with hand.realtime(cfg) as rt:
            if args.velocity:
                v = args.velocity
                if len(v) not in (1, len(cfg.loop_motors)):
                    print(f"error: give one velocity or one per loop motor {cfg.loop_motors}", file=sys.stderr)
                    return 2
                rt.set_velocity(v[0] if len(v) == 1 else v)
            for s in tqdm(rt.iter_samples(args.samples), total=args.samples, unit="sample",
                          desc="hand over CAN", disable=args.quiet):
                if out is not None:
                    out.write(json.dumps(s.as_record()) + "\n")
        print(f"{rt.cycles} cycles at {rt.rate_hz:.0f} Hz; last position {s.position}", file=sys.stderr)
    finally:
        if out is not None:
            out.close()
    return 0


def add_can_commands(subparsers) -> None:
    """Add ``hand-can``."""
    p = subparsers.add_parser(
        "hand-can", help="drive a BarrettHand BH8-280 over CAN (pucks 11-14)",
        description="Commands to a BarrettHand BH8-280 on the puck CAN bus (barrett_protocol.md §10). "
                    "Positions are motor counts (199111 = fingers closed, 35840 = spread at 180°) unless --rad.")
    p.add_argument("--bus", required=True, help="INTERFACE:CHANNEL, e.g. socketcan:can0 or "
                                                "cannelloni:127.0.0.1:0:127.0.0.1:20001")
    p.add_argument("--timeout", type=float, default=15.0, help="seconds to wait for a move to end")
    p.add_argument("--reply-timeout", type=float, default=0.1, help="seconds to wait for a puck's reply")
    p.add_argument("--wake-time", type=float, default=1.0, help="seconds after waking the pucks (LB: 1)")
    sub = p.add_subparsers(dest="hand_can_command", metavar="ACTION")
    sub.required = True

    action = functools.partial(add_action, sub, _run, motors_help="1, 2, 3, 4/S (spread), G (fingers), or "
                               "combinations", all_motors="all four")

    action("info", _info, "find and wake the pucks; print STAT, VERS, ROLE, CTS", motors=None)
    action("init", _init, "HI (CMD 13): fingers, then the spread", motion=True)
    action("open", _simple("open_hand"), "OPEN (CMD 20): to OT", motors="G", motion=True)
    action("close", _simple("close_hand"), "CLOSE (CMD 18): to CT, stopping on objects", motors="G", motion=True)
    a = action("torque-close", _simple("torque_close"), "TC (CMD 16): close until stalled, torque limited by MT",
               motors="G", motion=True)
    a.add_argument("--max-torque", type=int, default=None, help="set MT first (puck units, 0..8191)")
    a.add_argument("--strain-limit", type=int, default=None, help="set HSG first: stop at this strain (0..4095)")
    a = action("torque-open", _simple("torque_open"), "TO (CMD 17): open until the stops", motors="G", motion=True)
    a.add_argument("--max-torque", type=int, default=None, help="set MT first (puck units, 0..8191)")
    a = action("move", _move, "trapezoidal move: SET E, then MODE 5", motion=True)
    a.add_argument("positions", type=float, nargs="+", help="one position for all motors, or one per motor")
    a.add_argument("--rad", action="store_true", help="inner-link / spread angles in radians")
    a = action("velocity", _velocity, "velocity move: SET V (counts/ms), MODE 4, until stopped or --duration",
               motion=True)
    a.add_argument("counts_per_ms", type=int, help="V, counts/ms (positive closes)")
    a.add_argument("--duration", type=float, default=None, help="seconds (default: until every motor stalls)")
    action("stop", _stop, "MODE IDLE: motors off")
    a = action("positions", _positions, "GET P to group 5: motor positions")
    a.add_argument("--rad", action="store_true", help="inner link (breakaway encoder) and spread angles")
    action("strain", _strain, "GET SG to group 5: strain gauges (12-bit)", motors="G")
    a = action("get", _get, "GET a puck property (one value per motor)")
    a.add_argument("property", help="e.g. MT, HOLD, TSTOP, MV, P, SG")
    a = action("set", _set, "SET a puck property on the motors")
    a.add_argument("property")
    a.add_argument("value", type=int)
    a = action("stream", _stream, "the CAN feedback loop: samples as JSON lines (velocity commands if given)",
               motion=True)
    a.add_argument("--samples", type=positive_int, default=500, help="number of cycles to record")
    a.add_argument("--velocity", type=float, nargs="*", help="counts/s, one or one per loop motor; "
                                                             "default: feedback only")
    a.add_argument("--rate", type=float, default=None, help="cycle rate, Hz (default: as fast as the bus)")
    a.add_argument("--strain-every", type=positive_int, default=1, help="read SG every n-th cycle")
    a.add_argument("--out", help="write samples as JSON lines to this file")
