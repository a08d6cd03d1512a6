"""`wam`: the one command-line entry point. Each package adds its subcommands
through an ``add_commands(subparsers)`` function in its ``cli`` module."""

from __future__ import annotations

import argparse
import importlib
import sys


# Every module that contributes subcommands, and the extra that installs what it needs.
COMMAND_MODULES = {
    "wam_env.commands": "sim,db,viz",
    "wam_env.identification.cli": "sim",
    "wam_gad.cli": "db",
    "wam_bridge.cli": "",
    "wam_bridge.wamd": "",
    "wam_bridge.hand.cli": "",
    "wam_env.calibration.cli": "",
    "wam_bridge.tracking.cli": "",
    "wam_lab.cli": "lab",
}
PROJECT = ("wam_", "wamctl")


class OneLineParser(argparse.ArgumentParser):
    """argparse whose mistakes are one line on stderr (no usage block), exit 2;
    ``--help`` is unchanged. Subcommands' parsers are of the same class."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _import_commands(name: str):
    """The module ``name``, or the name of the third-party package it lacks
    (an extra not installed); a missing project module is a broken install
    and raises."""
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as e:
        if not e.name or e.name.startswith(PROJECT):
            raise
        return e.name


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="wam", description="WAM grasping test bed: simulation, controller, bridge and grasp database.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    added, missing = {}, {}
    for name, extra in COMMAND_MODULES.items():
        mod = _import_commands(name)
        if isinstance(mod, str):
            missing[name] = (extra, mod)
        else:
            added[name] = mod.add_commands(sub)
    if "wam_gad.cli" in added:
        # `wam db resim` re-simulates a recorded episode: the database's command, the simulation's work
        resim = _import_commands("wam_env.resim")
        if isinstance(resim, str):
            missing["wam_env.resim"] = ("sim", resim)
        else:
            resim.add_db_commands(added["wam_gad.cli"])
    if missing:
        parser.epilog = "not installed here (no " + ", ".join(sorted({m for _, m in missing.values()})) + "): " + \
            "; ".join(f"{n} (pip install 'wam-testbed[{x}]')" for n, (x, _) in missing.items())
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
