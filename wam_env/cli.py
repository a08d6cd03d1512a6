"""`wam`: the one command-line entry point. Each package adds its subcommands
through an ``add_commands(subparsers)`` function in its ``cli`` module."""

from __future__ import annotations

import argparse
import importlib
import sys

# (module, description) of every package that contributes subcommands.
COMMAND_MODULES = [
    "wam_env.commands",
    "wam_env.identification.cli",
    "wam_gad.cli",
    "wam_bridge.cli",
    "wam_bridge.wamd",
    "wam_bridge.hand.cli",
    "wam_env.calibration.cli",
    "wam_bridge.tracking.cli",
    "wam_lab.cli",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wam", description="WAM grasping test bed: simulation, controller, bridge and grasp database.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    added = {}
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue  # that package has no commands yet
            raise
        added[name] = mod.add_commands(sub)
    # `wam db resim` re-simulates a recorded episode: the database's command, the simulation's work
    importlib.import_module("wam_env.resim").add_db_commands(added["wam_gad.cli"])
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
