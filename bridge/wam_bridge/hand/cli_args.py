"""Argument types and the action-subcommand builder shared by the BarrettHand
command lines (``wam hand``, serial; ``wam hand-can``, CAN)."""

from __future__ import annotations

import argparse
import math


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} must be at least 1")
    return v


def parse_obstacle(text: str) -> tuple[int, float]:
    try:
        finger, deg = text.split(":")
        f = int(finger)
        if f not in (1, 2, 3):
            raise ValueError
        return f, math.radians(float(deg))
    except ValueError:
        raise argparse.ArgumentTypeError(f"obstacle {text!r}: expected FINGER:DEGREES, finger 1..3") from None


def add_action(sub, run, name: str, func, help: str, *, motors: str | None = "", motion: bool = False,
               motors_help: str, all_motors: str):
    """One ``wam hand ACTION`` (or ``wam hand-can ACTION``) subcommand:
    ``--motors`` unless ``motors`` is None (its default ``motors``, else
    ``all_motors``), ``--yes`` for a motion, and ``run(func, what)`` as its
    function (``what``: the motion to confirm)."""
    a = sub.add_parser(name, help=help, description=help)
    if motors is not None:
        a.add_argument("--motors", default=motors or None, help=f"{motors_help}; default {motors or all_motors}")
    if motion:
        a.add_argument("--yes", "-y", action="store_true", help="move without asking")
    a.set_defaults(func=run(func, f"move the hand ({name})" if motion else None))
    return a
