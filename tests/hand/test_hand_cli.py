"""``wam hand`` (wam_bridge.hand.cli) and ``wam hand-emulator`` (wam_lab.cli),
run against the emulator on a real pty; the standalone emulator as a
separate process."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys

import pytest

from hand_support import make_emulator
from wam_bridge.hand import BarrettHand
from wam_bridge.hand.cli import add_commands
from wam_env.cli import main
from wam_lab.cli import add_commands as add_lab_commands

from hand_support import FAST

ACTIONS = ["init", "open", "close", "torque-close", "torque-open", "move", "step-close", "step-open", "home",
           "stop", "get", "set", "pget", "pset", "positions", "raw", "reset", "stream"]


@pytest.fixture
def emulator():
    with make_emulator(time_scale=20.0) as emu:
        yield emu


def wam(*argv: str) -> int:
    return main(list(argv))


def test_commands_plug_into_a_parent_parser():
    parser = argparse.ArgumentParser(prog="wam")
    sub = parser.add_subparsers(dest="command")
    add_commands(sub)
    add_lab_commands(sub)
    args = parser.parse_args(["hand", "--port", "/dev/x", "move", "100", "--motors", "G", "--yes"])
    assert args.positions == [100.0] and args.motors == "G" and callable(args.func)
    args = parser.parse_args(["hand-emulator", "--obstacle", "2:45"])
    assert args.obstacle[0][0] == 2


@pytest.mark.parametrize("action", ACTIONS)
def test_every_action_has_help(action, capsys):
    with pytest.raises(SystemExit) as e:
        wam("hand", "--port", "/dev/x", action, "--help")
    assert e.value.code == 0
    assert "usage:" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [["hand", "--help"], ["hand-emulator", "--help"]])
def test_top_level_help(argv, capsys):
    with pytest.raises(SystemExit) as e:
        wam(*argv)
    assert e.value.code == 0 and "usage:" in capsys.readouterr().out


def test_init_move_close_get_against_the_emulator(emulator, capsys):
    port = ["hand", "--port", emulator.port, "--query-timeout", "0.5"]
    assert wam(*port, "init", "--yes") == 0
    assert wam(*port, "move", "9000", "--motors", "G", "--yes") == 0
    out = capsys.readouterr().out
    assert "1:9000 2:9000 3:9000" in out
    assert wam(*port, "set", "MT", "500", "--motors", "1") == 0
    assert wam(*port, "get", "MT") == 0
    assert capsys.readouterr().out.split() == ["500", "1023", "1023", "1023"]
    assert wam(*port, "move", "1.0", "--motors", "1", "--rad", "--yes") == 0
    assert "1:1.0000" in capsys.readouterr().out
    assert wam(*port, "raw", "GO", "--yes") == 0
    assert wam(*port, "positions") == 0
    assert capsys.readouterr().out.split()[:3] == ["1:0", "2:0", "3:0"]
    assert wam(*port, "pget", "TEMP") == 0
    assert capsys.readouterr().out.strip() == "300"


def test_errors_are_reported_with_a_nonzero_status(emulator, capsys):
    port = ["hand", "--port", emulator.port, "--query-timeout", "0.5"]
    assert wam(*port, "close", "--yes") == 2
    assert "ERR 4" in capsys.readouterr().err
    assert wam(*port, "get", "NOPE") == 2
    assert "unknown property" in capsys.readouterr().err
    assert wam(*port, "move", "99999", "--yes") == 2
    assert "outside 0..17500" in capsys.readouterr().err
    assert wam("hand", "--port", "/dev/nonexistent-bhand", "positions") == 2
    assert "cannot open" in capsys.readouterr().err


def test_motion_without_yes_is_refused_when_not_interactive(emulator, capsys, monkeypatch):
    monkeypatch.setattr(sys, "stdin", open(os.devnull))
    assert wam("hand", "--port", emulator.port, "init") == 1
    assert "without --yes" in capsys.readouterr().err
    assert emulator.bytes_in == 0                      # the port was not even opened


def test_stream_writes_samples_as_json_lines(emulator, tmp_path, capsys):
    port = ["hand", "--port", emulator.port, "--query-timeout", "0.5"]
    assert wam(*port, "init", "--yes") == 0
    out = tmp_path / "hand.jsonl"
    assert wam(*port, "stream", "--samples", "8", "--motors", "G", "--velocity", "1000", "--out", str(out),
               "--temperature", "--quiet", "--yes") == 0
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(records) == 8 and all(r["kind"] == "hand_sample" for r in records)
    assert records[-1]["motors"] == [1, 2, 3] and records[-1]["temperature_c"] == 30
    assert records[-1]["position"][0] > records[0]["position"][0]
    assert "cycles at" in capsys.readouterr().err


def test_hand_emulator_runs_standalone_and_prints_its_port():
    proc = subprocess.Popen([sys.executable, "-m", "wam_env.cli", "hand-emulator", "--time-scale", "20",
                             "--initialized", "--duration", "60"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = proc.stdout.readline().strip()
        assert port.startswith("/dev/pts/")
        with BarrettHand(port, FAST) as h:
            assert h.is_initialized()
            h.move_to(3000, "G")
            assert list(h.positions("G")) == pytest.approx([3000] * 3, abs=1)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
        assert "emulator on /dev/pts/" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
