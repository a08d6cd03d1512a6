"""`wam`: the one command-line entry point. Each package adds its subcommands
through an ``add_commands(subparsers)`` function in its ``cli`` module.

Global options go before or after the subcommand, as git's: ``-q/--quiet``
and ``-v/--verbose`` on every command (``--db`` on every command that reads or
writes the grasp database). A command's results (tables, JSON lines, paths,
URLs to open) are printed; what it says about its progress goes to the logger
``"wam"`` (the program's voice, :data:`STATUS_LOGGER`), on stdout unless
``--quiet``, with progress bars, which ``--quiet`` turns off too. ``--verbose``
adds the debug log of the drivers, protocols and emulators on stderr
(``-vv``: with times)."""

from __future__ import annotations

import argparse
import copy
import importlib
import logging
import signal
import sys
import threading
from typing import Iterator


# Every module that contributes subcommands: the extra that installs what it needs, and the commands it
# adds (so that running one imports only its module; tests/architecture/test_cli_grammar.py checks the names).
COMMAND_MODULES = {
    "wam_env.commands": ("sim,db,viz", ("demo", "model", "objects", "tracking-demo")),
    "wam_env.identification.cli": ("sim", ("identify",)),
    "wam_env.studies.cli": ("sim,db", ("experiment",)),
    "wam_env.collect": ("sim,db", ("collect",)),
    "wam_gad.cli": ("db", ("db", "view")),
    "wam_bridge.cli": ("", ("udp-monitor",)),
    "wam_bridge.wamd": ("", ("wamd",)),
    "wam_bridge.hand.cli": ("", ("hand", "hand-can")),
    "wam_env.calibration.cli": ("", ("calibrate",)),
    "wam_bridge.tracking.cli": ("", ("natnet-listen",)),
    "wam_lab.cli": ("lab", ("emulate-pucks", "hand-can-emulator", "hand-emulator", "lab-emulate", "natnet-emulate")),
}
PROJECT = ("wam_", "wamctl")
# The packages whose loggers --verbose shows.
PROJECT_LOGGERS = ("wam_description", "wamctl", "wam_bridge", "wam_lab", "wam_env", "wam_gad")
STATUS_LOGGER = "wam"


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Descriptions as written, and every option's default in its help (unless
    the help already names it, or there is none to name), options without a
    help line included."""

    @staticmethod
    def _names_no_default(action: argparse.Action) -> bool:
        d = action.default
        return (d is None or d is argparse.SUPPRESS or isinstance(d, bool)
                or isinstance(d, (list, tuple, dict)) and not d)

    def _format_action(self, action: argparse.Action) -> str:
        if not action.help and action.option_strings and not self._names_no_default(action):
            action = copy.copy(action)
            action.help = "(default: %(default)s)"
        return super()._format_action(action)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or self._names_no_default(action):
            return text
        return (text.strip() + " (default: %(default)s)").strip()


class OneLineParser(argparse.ArgumentParser):
    """argparse whose mistakes are one line on stderr (no usage block), exit 2,
    and whose ``--help`` gives every option's default (:class:`HelpFormatter`).
    Subcommands' parsers are of the same class."""

    def __init__(self, *args, **kwargs):
        if kwargs.get("formatter_class") in (None, argparse.HelpFormatter, argparse.RawDescriptionHelpFormatter,
                                             argparse.ArgumentDefaultsHelpFormatter):
            kwargs["formatter_class"] = HelpFormatter
        super().__init__(*args, **kwargs)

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


def add_output_options(parser: argparse.ArgumentParser, *, top: bool) -> None:
    """``-q/--quiet`` and ``-v/--verbose``. Below the top, unset options leave
    the top's value (SUPPRESS), so either place works."""
    kw = {} if top else {"default": argparse.SUPPRESS}
    group = parser.add_argument_group("output (before or after the command)")
    group.add_argument("-q", "--quiet", action="store_true",
                       help="only results and errors: no status lines, no progress bars", **kw)
    group.add_argument("-v", "--verbose", action="count",
                       help="also the drivers', protocols' and emulators' debug log on stderr (-vv: with times)",
                       **({"default": 0} if top else kw))


def subparsers_of(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    """Every parser below ``parser``, depth first (argparse keeps them in its
    subparsers action, its one way to reach them)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):     # aliases share a parser
                yield child
                yield from subparsers_of(child)


class _ConsoleHandler(logging.Handler):
    """Status lines on the stdout of the moment (a test's capture included),
    warnings and the debug log on stderr; each line flushed, since other
    programs wait on them."""

    def __init__(self, level: int, timed: bool = False):
        super().__init__(level)
        self.timed = timed

    def emit(self, record: logging.LogRecord) -> None:
        try:
            status = record.name == STATUS_LOGGER and record.levelno == logging.INFO
            stream = sys.stdout if status else sys.stderr
            if status:
                text = record.getMessage()
            else:
                when = f"{logging.Formatter().formatTime(record, '%H:%M:%S')}.{int(record.msecs):03d} " \
                    if self.timed else ""
                text = f"{when}{record.name}: {record.levelname.lower()}: {record.getMessage()}"
            stream.write(text + "\n")
            stream.flush()
        except Exception:
            self.handleError(record)


_handlers: list[tuple[logging.Logger, logging.Handler]] = []


def configure_output(quiet: bool = False, verbose: int = 0) -> None:
    """The console for one run of ``wam`` (again for each run in one process)."""
    for logger, handler in _handlers:
        logger.removeHandler(handler)
    _handlers.clear()
    status = logging.getLogger(STATUS_LOGGER)
    status.setLevel(logging.WARNING if quiet else logging.INFO)
    _handlers.append((status, _ConsoleHandler(logging.DEBUG)))
    if verbose:
        for name in PROJECT_LOGGERS:
            logging.getLogger(name).setLevel(logging.DEBUG)
            _handlers.append((logging.getLogger(name), _ConsoleHandler(logging.DEBUG, timed=verbose > 1)))
    for logger, handler in _handlers:
        logger.addHandler(handler)


def _command_in(argv: list[str]) -> tuple[str | None, bool]:
    """The command ``argv`` runs (its first word that is not an option), and
    whether it needs the simulation side's part of ``wam db``: ``resim``, and
    ``export``'s camera images (both added by :mod:`wam_env.resim`)."""
    words = [a for a in argv if not a.startswith("-")]
    return (words[0] if words else None), bool({"resim", "export"} & set(words))


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The whole parser; given the ``argv`` to run, only what it needs (one
    command's module: `wam db serve` need not load the simulator to start)."""
    parser = OneLineParser(
        prog="wam", description="WAM grasping test bed: simulation, controller, bridge and grasp database.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    command, resim_wanted = _command_in(argv) if argv is not None else (None, True)
    modules = [name for name, (_, names) in COMMAND_MODULES.items() if command in names] or list(COMMAND_MODULES)
    added, missing = {}, {}
    for name in modules:
        extra = COMMAND_MODULES[name][0]
        mod = _import_commands(name)
        if isinstance(mod, str):
            missing[name] = (extra, mod)
        else:
            added[name] = mod.add_commands(sub)
    if "wam_gad.cli" in added and (resim_wanted or len(modules) > 1):
        # `wam db resim` re-simulates a recorded episode: the database's command, the simulation's work
        resim = _import_commands("wam_env.resim")
        if isinstance(resim, str):
            missing["wam_env.resim"] = ("sim", resim)
        else:
            resim.add_db_commands(added["wam_gad.cli"])
    add_output_options(parser, top=True)
    for child in subparsers_of(parser):
        add_output_options(child, top=False)
    if missing:
        parser.epilog = "not installed here (no " + ", ".join(sorted({m for _, m in missing.values()})) + "): " + \
            "; ".join(f"{n} (pip install 'wam-testbed[{x}]')" for n, (x, _) in missing.items())
    return parser


def main(argv: list[str] | None = None) -> int:
    if threading.current_thread() is threading.main_thread():
        # Ctrl-C stops every server we print "Ctrl-C to stop" for, even one started in a shell's
        # background, which inherits SIGINT ignored (Python then raises no KeyboardInterrupt)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    configure_output(args.quiet, args.verbose)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
