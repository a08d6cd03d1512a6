"""One CLI grammar (issue 19, item 4): every `wam` command takes the global
options -q/--quiet and -v/--verbose before or after its name, as git's; a
command's results are printed, its status lines go through the "wam" logger
(hidden by --quiet), and --verbose shows the drivers' debug log on stderr."""

from __future__ import annotations

import argparse
import logging
import os
import re
import runpy
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from wam_env.cli import HelpFormatter, build_parser, configure_output, main as wam, subparsers_of

WAM = [sys.executable, "-m", "wam_env.cli"]


def leaf_parsers():
    """Every command a user can run: the parsers that have no subcommands."""
    return [p for p in subparsers_of(build_parser()) if not any(p2 for p2 in subparsers_of(p))]


@pytest.fixture(autouse=True)
def _restore_console():
    yield
    configure_output()


def test_every_command_takes_quiet_and_verbose_after_its_name():
    leaves = leaf_parsers()
    assert len(leaves) > 30            # the whole CLI, not one corner of it
    for p in leaves:
        options = {s for a in p._actions for s in a.option_strings}
        assert {"-q", "--quiet", "-v", "--verbose"} <= options, p.prog


def test_every_command_that_opens_the_database_takes_db_after_its_name():
    for p in subparsers_of(build_parser()):
        if p.prog.startswith("wam db ") and not any(subparsers_of(p)):
            assert "--db" in {s for a in p._actions for s in a.option_strings}, p.prog


@pytest.mark.parametrize("argv", [["-q", "db", "init", "{path}"], ["db", "-q", "init", "{path}"],
                                  ["db", "init", "{path}", "--quiet"]])
def test_quiet_in_any_place_hides_status_lines_and_keeps_the_work(argv, tmp_path, capsys):
    path = tmp_path / "gad.sqlite"
    assert wam([a.format(path=path) for a in argv]) == 0
    out = capsys.readouterr()
    assert out.out == "" and out.err == "" and path.is_file()


def test_without_quiet_a_command_says_what_it_did_and_results_stay_with_quiet(tmp_path, capsys):
    path = tmp_path / "gad.sqlite"
    assert wam(["db", "init", str(path)]) == 0
    assert capsys.readouterr().out.startswith("created an empty grasp database at sqlite:///")
    assert wam(["db", "list", "--db", str(path), "--quiet"]) == 0        # a result: printed even when quiet
    assert capsys.readouterr().out == "no matching experiments\n"
    assert wam(["db", "info", "-q", "--db", str(path)]) == 0
    assert "schema version" in capsys.readouterr().out


def test_verbose_shows_the_project_loggers_debug_lines_with_their_names(tmp_path, capsys):
    assert wam(["db", "init", str(tmp_path / "gad.sqlite"), "-v"]) == 0
    logging.getLogger("wam_bridge.cannelloni").debug("a frame")
    logging.getLogger("urllib3").debug("not ours")                       # other libraries stay as they were
    err = capsys.readouterr().err
    assert "wam_bridge.cannelloni: debug: a frame" in err and "not ours" not in err
    configure_output()                                                   # the next run, not verbose
    logging.getLogger("wam_bridge.cannelloni").debug("hidden")
    assert "hidden" not in capsys.readouterr().err


@pytest.mark.processes
def test_verbose_shows_a_driver_dropping_a_malformed_datagram():
    """A real process: `wam udp-monitor -v` logs why it dropped a datagram
    (wam_bridge.client, at debug), which it otherwise does silently."""
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.bind(("127.0.0.1", 0))
    proc = subprocess.Popen([*WAM, "udp-monitor", "-v", "--bind", "127.0.0.1:0", "--controller",
                             f"127.0.0.1:{sender.getsockname()[1]}", "--duration", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        port = int(re.search(r"listening on 127\.0\.0\.1:(\d+)", proc.stdout.readline()).group(1))
        sender.sendto(b"not a packet", ("127.0.0.1", port))
        out, err = proc.communicate(timeout=30)
    finally:
        sender.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert re.search(r"wam_bridge\.client: debug: dropped feedback datagram from .*127\.0\.0\.1", err), err


def test_every_default_appears_in_the_help():
    """Defaults appear in every --help (issue 19, item 6): each option that has
    a default to name shows it, written into its help or added by
    wam_env.cli.HelpFormatter."""
    missing = []
    for p in [build_parser(), *subparsers_of(build_parser())]:
        formatter = p._get_formatter()
        for a in p._actions:
            if a.option_strings and a.help is not argparse.SUPPRESS and not HelpFormatter._names_no_default(a):
                if "default" not in formatter._format_action(a):
                    missing.append(f"{p.prog} {a.option_strings[-1]}")
    assert not missing


def test_help_shows_an_options_default_once():
    help_text = " ".join(next(p for p in subparsers_of(build_parser()) if p.prog == "wam lab-emulate").format_help()
                         .split())
    assert "seconds to run (0: until Ctrl-C) (default: 0.0)" in help_text
    assert help_text.count("(default: 0.0)") == 1


class _Parsed(Exception):
    def __init__(self, parser):
        self.parser = parser


SCRIPTS = sorted(p for p in (Path(__file__).resolve().parents[2] / "scripts").glob("*.py")
                 if not p.name.startswith("_"))       # _workers run in other venvs, for a script of ours


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_every_script_gives_its_defaults_in_its_help(script, monkeypatch):
    """The scripts' --help too: each builds its parser in main() and is stopped
    where it would parse, before any work."""
    def stop(self, *a, **kw):
        raise _Parsed(self)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", stop)
    module = runpy.run_path(str(script), run_name="readme_help_check")
    with pytest.raises(_Parsed) as caught:
        module["main"]()
    parser = caught.value.parser
    formatter = parser._get_formatter()
    missing = [a.option_strings[-1] for a in parser._actions
               if a.option_strings and not HelpFormatter._names_no_default(a)
               and "default" not in formatter._format_action(a)]
    assert not missing


def test_each_command_module_adds_the_commands_its_table_names():
    """`wam X` imports only X's module, found by the table in wam_env.cli."""
    import importlib

    from wam_env.cli import COMMAND_MODULES

    for name, (_, commands) in COMMAND_MODULES.items():
        sub = argparse.ArgumentParser().add_subparsers()
        importlib.import_module(name).add_commands(sub)
        assert tuple(sorted(sub.choices)) == tuple(sorted(commands)), name


@pytest.mark.processes
def test_running_one_command_loads_only_its_module():
    code = ("import sys; from wam_env.cli import build_parser; p = build_parser(['-q', 'db', 'serve', '--help']); "
            "print(sorted(m for m in ('wam_env.sim', 'wam_lab.cli', 'wam_env.commands', 'wam_gad.cli') "
            "if m in sys.modules)); p.parse_args(['db', 'list'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['wam_gad.cli']"
    resim = subprocess.run([*WAM, "db", "resim", "--help"], capture_output=True, text=True)
    assert resim.returncode == 0 and resim.stdout.startswith("usage: wam db resim")
    # the simulation side also gives `wam db export` its camera images
    code = ("from wam_env.cli import build_parser; a = build_parser(['db', 'export', '--all', '--out', 'x']).parse_args("
            "['db', 'export', '--all', '--out', 'x', '--level', 'policy']); print(a.image_source is not None)")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() \
        == "True"
