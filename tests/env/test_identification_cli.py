"""`wam identify gravity|friction|dynamics|gains`, run through ``wam`` itself:
help texts, a short real run that writes a
result the controller can load, clear refusals, and the partial data written
when a procedure is stopped."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wam_env.identification import gravity as gv
from wam_env.cli import build_parser, main


def _run(argv) -> int:
    return main(list(argv))


def test_every_procedure_has_help(capsys):
    for argv in (["identify", "--help"], *(["identify", c, "--help"] for c in ("gravity", "friction", "dynamics",
                                                                                 "gains"))):
        with pytest.raises(SystemExit) as e:
            build_parser().parse_args(argv)
        assert e.value.code == 0
    out = capsys.readouterr().out
    for word in ("gravity", "friction", "dynamics", "gains", "--speed-limit", "--configs", "--kp1"):
        assert word in out


def test_identify_gravity_writes_coefficients_and_the_adjusted_urdf(tmp_path, capsys):
    assert _run(["identify", "gravity", "--configs", "4", "--settle", "0.8", "--window", "0.4",
                 "--payload", "0.2", "--out", str(tmp_path)]) == 0
    est = gv.GravityEstimate.load(tmp_path / "gravity.json")
    assert est.configurations.shape == (4, 4)
    import wamctl
    model = wamctl.ArmModel.from_urdf_xml((tmp_path / "gravity_adjusted.urdf").read_text())
    q = np.array([0.0, 0.5, 0.2, 1.5])
    assert np.allclose(wamctl.gravity(model, wamctl.ArmData(model), q), est.gravity(q), atol=1e-9)
    out = capsys.readouterr().out
    assert "C5" in out and "cond(A)" in out


def test_bad_arguments_are_refused(capsys):
    assert _run(["identify", "gravity", "--configs", "2"]) == 1
    assert _run(["identify", "friction", "--joints", "5"]) == 1
    assert _run(["identify", "friction", "--speeds", "0.5,1.5"]) == 1
    assert "--configs" in capsys.readouterr().err


def test_a_stopped_procedure_writes_what_it_measured(tmp_path, capsys):
    # 3 kg in the simulated hand: the controller's PID (saturating at Table
    # B.3's limits) cannot hold the arm everywhere, it sags away from its hold
    # and the controller's tracking fault stops the procedure before the arm
    # gathers speed (without it, 6 kg fell until the monitor's speed trip);
    # the holds already measured are kept
    code = _run(["identify", "gravity", "--configs", "3", "--payload", "3", "--settle", "0.5", "--window", "0.3",
                 "--out", str(tmp_path)])
    assert code == 2
    d = json.loads((tmp_path / "partial_gravity.json").read_text())
    assert d["type"] == "ControllerFaultError" and "tracking" in d["error"], d
    tau = np.array(d["partial"]["tau"], dtype=float)
    assert tau.shape == (3, 2, 4)
    assert np.all(np.isfinite(tau[0])) and np.all(np.isnan(tau[-1]))
    assert "stopped" in capsys.readouterr().err
    assert not (tmp_path / "gravity.json").exists()
