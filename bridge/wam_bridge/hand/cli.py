"""``wam hand ...``: the BarrettHand BH8-262 from the command line (and, from
:mod:`.can_cli`, ``wam hand-can ...`` for the BH8-280 over CAN). The emulators
(``wam hand-emulator``, ``wam hand-can-emulator``) are :mod:`wam_lab.cli`'s.

Examples::

    wam hand-emulator --time-scale 1 --obstacle 1:60        # wam_lab: prints the pty path
    wam hand --port /dev/pts/3 init --yes                   # HI
    wam hand --port /dev/pts/3 move 9000 9000 9000 1575 --yes
    wam hand --port /dev/pts/3 close --motors G --yes
    wam hand --port /dev/pts/3 get P
    wam hand --port /dev/pts/3 stream --samples 100 --velocity 2000 --out hand.jsonl --yes

Every motion asks for confirmation unless ``--yes`` is given (and refuses
without it when stdin is not a terminal). The port is always closed on exit.
Also runnable without the ``wam`` entry point: ``python -m wam_bridge.hand.cli``.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from typing import Callable, Sequence

from .can_cli import add_can_commands
from .cli_args import add_action, positive_int
from .errors import HandError
from .protocol import parse_motors

def _confirm(args: argparse.Namespace, what: str) -> bool:
    if getattr(args, "yes", False):
        return True
    if not sys.stdin.isatty():
        print(f"refusing to {what} without --yes (stdin is not a terminal)", file=sys.stderr)
        return False
    answer = input(f"{what} on {args.port}? [y/N] ").strip().lower()
    return answer in ("y", "yes")


def _open_hand(args: argparse.Namespace):
    from .supervisory import BarrettHand, SerialHandConfig
    cfg = SerialHandConfig(baudrate=args.baud, move_timeout_s=args.timeout, init_timeout_s=max(args.timeout, 30.0),
                           query_timeout_s=args.query_timeout)
    return BarrettHand(args.port, cfg)


def _run(action: Callable[[argparse.Namespace, object], int], what: str | None = None):
    def func(args: argparse.Namespace) -> int:
        if what is not None and not _confirm(args, what):
            return 1
        try:
            hand = _open_hand(args)
        except HandError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        try:
            return action(args, hand)
        except HandError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        finally:
            hand.disconnect()
    return func


def _print_positions(hand, motors=None, rad: bool = False) -> None:
    ms = parse_motors(motors)
    counts = hand.positions(ms)
    if rad:
        vals = hand.units.positions_to_rad(counts, ms)
        print(" ".join(f"{m}:{v:.4f}" for m, v in zip(ms, vals)))
    else:
        print(" ".join(f"{m}:{int(v)}" for m, v in zip(ms, counts)))


# ----------------------------------------------------------------- actions

def _init(args, hand) -> int:
    hand.initialize(args.motors)
    _print_positions(hand)
    return 0


def _simple(method: str):
    def action(args, hand) -> int:
        kwargs = {}
        if getattr(args, "max_torque", None) is not None:
            kwargs["max_torque"] = args.max_torque
        getattr(hand, method)(args.motors, **kwargs)
        _print_positions(hand)
        return 0
    return action


def _move(args, hand) -> int:
    ms = parse_motors(args.motors)
    vals = args.positions
    if len(vals) not in (1, len(ms)):
        print(f"error: give one position or one per motor {ms}", file=sys.stderr)
        return 2
    if args.rad:
        angles = vals if len(vals) > 1 else vals * len(ms)
        hand.move_to_rad(dict(zip(ms, angles)))
    else:
        ints = [int(round(v)) for v in vals]
        hand.move_to(ints[0] if len(ints) == 1 else ints, ms)
    _print_positions(hand, rad=args.rad)
    return 0


def _step(method: str):
    def action(args, hand) -> int:
        getattr(hand, method)(args.motors, args.counts)
        _print_positions(hand)
        return 0
    return action


def _home(args, hand) -> int:
    hand.home(args.motors)
    _print_positions(hand)
    return 0


def _stop(args, hand) -> int:
    hand.stop(args.motors)
    return 0


def _get(args, hand) -> int:
    ms = parse_motors(args.motors)
    values = hand.fget(ms, args.property)
    print(" ".join(str(v) for v in values))
    return 0


def _set(args, hand) -> int:
    pairs = args.pairs
    if len(pairs) % 2:
        print("error: give PROPERTY VALUE pairs", file=sys.stderr)
        return 2
    try:
        values = {k: int(v) for k, v in zip(pairs[0::2], pairs[1::2])}
    except ValueError:
        print(f"error: values must be integers: {pairs}", file=sys.stderr)
        return 2
    hand.fset(args.motors, values)
    return 0


def _pget(args, hand) -> int:
    print(hand.pget(args.property))
    return 0


def _pset(args, hand) -> int:
    hand.pset(args.property, args.value)
    return 0


def _positions(args, hand) -> int:
    _print_positions(hand, args.motors, rad=args.rad)
    return 0


def _raw(args, hand) -> int:
    reply = hand.command(" ".join(args.text))
    for line in reply.lines:
        print(line)
    return 0


def _reset(args, hand) -> int:
    reply = hand.reset()
    for line in reply.lines:
        print(line)
    return 0


def _stream(args, hand) -> int:
    from tqdm import tqdm

    from .realtime import RealtimeConfig
    cfg = RealtimeConfig(motors=args.motors, baudrate=args.rt_baud, feedback_temperature=args.temperature,
                         rate_hz=args.rate)
    ms = cfg.loop_motors
    vel = args.velocity or [0.0]
    if len(vel) not in (1, len(ms)):
        print(f"error: give one velocity or one per loop motor {ms}", file=sys.stderr)
        return 2
    out = open(args.out, "w") if args.out else None
    try:
        with hand.realtime(cfg) as rt:
            rt.set_velocity(vel[0] if len(vel) == 1 else vel)
            for sample in tqdm(rt.iter_samples(args.samples), total=args.samples, unit="sample",
                               desc="hand real-time", disable=args.quiet):
                if out is not None:
                    out.write(json.dumps(sample.as_record()) + "\n")
        print(f"{rt.cycles} cycles at {rt.rate_hz:.1f} Hz; last position {sample.position}", file=sys.stderr)
    finally:
        if out is not None:
            out.close()
    return 0


# ----------------------------------------------------------------- parser

def add_commands(subparsers) -> None:
    """Add ``hand`` and ``hand-can`` to the ``wam`` command line."""
    p = subparsers.add_parser(
        "hand", help="drive a BarrettHand BH8-262 over serial",
        description="Supervisory and real-time commands to a BarrettHand BH8-262 on a serial port "
                    "(thesis §2.6, App. B.4.3). Positions are encoder counts unless --rad.")
    p.add_argument("--port", required=True, help="serial device (e.g. /dev/ttyUSB0, the emulator's pty) "
                                                 "or a pyserial URL (socket://host:port)")
    p.add_argument("--baud", type=int, default=9600, help="the hand's current baud rate (default 9600)")
    p.add_argument("--timeout", type=float, default=15.0, help="seconds to wait for a move to end (BHAPI: 15)")
    p.add_argument("--query-timeout", type=float, default=2.0, help="seconds to wait for a non-moving answer")
    sub = p.add_subparsers(dest="hand_command", metavar="ACTION")
    sub.required = True

    action = functools.partial(add_action, sub, _run, motors_help="motor prefix: 1, 2, 3, 4/S (spread), G "
                               "(fingers), combinations like 123S", all_motors="the whole hand")

    action("init", _init, "HI: initialise the hand (needed after every firmware load, thesis B.5.3)", motion=True)
    action("open", _simple("open_hand"), "O: open to the open target", motors="G", motion=True)
    action("close", _simple("close_hand"), "C: close to the close target, stopping on objects", motors="G",
           motion=True)
    for name, method, what in (("torque-close", "torque_close", "TC: close until the fingers stall"),
                               ("torque-open", "torque_open", "TO: open until the stops")):
        a = action(name, _simple(method), what + ", torque limited by MT", motors="G", motion=True)
        a.add_argument("--max-torque", type=int, default=None, help="set MT (0..1023 on the emulator) first")
    a = action("move", _move, "M: trapezoidal move to positions", motion=True)
    a.add_argument("positions", type=float, nargs="+", help="one position for all motors, or one per motor")
    a.add_argument("--rad", action="store_true", help="positions are inner-link / spread angles in radians")
    for name, method, what in (("step-close", "step_close", "IC: close by a step"),
                               ("step-open", "step_open", "IO: open by a step")):
        a = action(name, _step(method), what, motors="G", motion=True)
        a.add_argument("--counts", type=int, default=None, help="step size (default: the motor's DS)")
    action("home", _home, "HOME: move to the home position", motion=True)
    action("stop", _stop, "T: motors off")
    a = action("get", _get, "FGET: read a motor property (one value per motor)")
    a.add_argument("property", help="property name, e.g. P (position), SG (strain), DP, MT")
    a = action("set", _set, "FSET: set motor properties")
    a.add_argument("pairs", nargs="+", metavar="PROPERTY VALUE", help="e.g. MT 600 TSTOP 100")
    a = action("pget", _pget, "PGET: read a global property (BAUD, TEMP, LFT)", motors=None)
    a.add_argument("property")
    a = action("pset", _pset, "PSET: set a global property (BAUD switches the host too)", motors=None)
    a.add_argument("property")
    a.add_argument("value", type=int)
    a = action("positions", _positions, "FGET P: motor positions")
    a.add_argument("--rad", action="store_true", help="in radians")
    a = action("raw", _raw, "send one supervisory command line as typed (as the thesis's B.4.3 packets)",
               motors=None, motion=True)
    a.add_argument("text", nargs="+", help="e.g. GM 9000")
    action("reset", _reset, "RESET: reboot the hand (back to 9600 baud; needs init again)", motors=None)
    a = action("stream", _stream, "real-time LOOP: velocity commands, feedback samples as JSON lines",
               motion=True)
    a.add_argument("--samples", type=positive_int, default=100, help="number of cycles to record")
    a.add_argument("--velocity", type=float, nargs="*", help="counts/s, one value or one per loop motor "
                                                             "(positive closes); default 0")
    a.add_argument("--out", help="write samples as JSON lines to this file")
    a.add_argument("--rt-baud", type=int, default=None, help="switch the link to this rate first (e.g. 38400)")
    a.add_argument("--rate", type=float, default=None, help="cycle rate in Hz (default: as fast as the link)")
    a.add_argument("--temperature", action="store_true", help="include the temperature byte (LFT)")

    add_can_commands(subparsers)   # the BH8-280 over CAN
