"""The tracking and calibration ``wam`` subcommands (``calibrate``:
:mod:`wam_env.calibration.cli`; ``natnet-emulate``: :mod:`wam_lab.cli`;
``natnet-listen``: :mod:`wam_bridge.tracking.cli`), run through ``wam``'s own
parser."""

from __future__ import annotations

import numpy as np
import pytest

from wam_env.calibration import Calibration
from wam_env.cli import main as run
from wam_lab.cli import _demo_scene
from wam_lab.natnet_emulator import EmulatorConfig, NatNetEmulator


@pytest.mark.parametrize("cmd", ["calibrate", "natnet-emulate", "natnet-listen"])
def test_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        run([cmd, "--help"])
    assert e.value.code == 0 and "usage: wam " + cmd in capsys.readouterr().out


def test_calibrate_sim_writes_a_loadable_calibration(tmp_path, capsys):
    out = tmp_path / "calib.json"
    assert run(["calibrate", "--sim", "--noise-mm", "0.5", "--seed", "3", "--out", str(out), "--dropout", "0.05"]) == 0
    text = capsys.readouterr().out
    assert "mean residual (mm)" in text and "1.3" in text and f"saved {out}" in text
    cal = Calibration.load(out)
    assert cal.design == "thesis" and cal.q.shape == (18, 4) and 0 < cal.errmean < 0.0013
    assert np.allclose(cal.Tcamwam[3], [0, 0, 0, 1])


def test_calibrate_without_sim_or_wamd_says_what_is_missing(tmp_path, capsys):
    assert run(["calibrate", "--out", str(tmp_path / "c.json")]) == 2
    err = capsys.readouterr().err
    assert "--sim" in err and "--wamd HOST:PORT" in err


def test_calibrate_degenerate_data_is_reported(tmp_path, capsys):
    # every marker dropped: nothing to calibrate from
    assert run(["calibrate", "--sim", "--dropout", "1.0", "--quiet", "--out", str(tmp_path / "c.json")]) == 1
    assert "CorrespondenceError" in capsys.readouterr().err and not (tmp_path / "c.json").exists()


def test_listen_prints_frames_from_the_emulator(capsys):
    cfg = EmulatorConfig(command_port=0, multicast=False, marker_noise_m=0.0002, seed=0)
    with NatNetEmulator(_demo_scene(), cfg) as emu:
        host, port = emu.command_address
        assert run(["natnet-listen", "--server", host, "--port", str(port), "--unicast", "--count", "3"]) == 0
    out = capsys.readouterr().out
    assert "NatNet 4.1" in out and "rigid body 1 'cup': 4 markers" in out and out.count("frame ") >= 3
    assert "0 malformed" in out


def test_emulate_runs_for_a_bounded_time(capsys):
    assert run(["natnet-emulate", "--unicast", "--port", "0", "--duration", "0.3"]) == 0
    assert "sent" in capsys.readouterr().out
