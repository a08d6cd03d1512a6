"""scripts/train.py --ray-tune (issue 17, item 2): a Ray Tune sweep of SB3
trainings on a local two-CPU Ray instance the script starts and stops; each
trial's curve and best model kept in its own directory, the best trial named."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.processes
TRAIN = Path(__file__).resolve().parents[2] / "scripts" / "train.py"


def test_a_two_trial_sweep_keeps_each_trial_s_curve_and_best_model(tmp_path):
    env = {**os.environ, "WAM_QUICK": "1"}               # 400 steps per trial, evaluations every 200
    out = subprocess.run([sys.executable, str(TRAIN), "--env", "WAMReach-v0", "--ray-tune", "2", "--out",
                          str(tmp_path)], capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary == json.loads((tmp_path / "sweep.json").read_text())
    trials = summary["trials"]
    assert len(trials) == 2 and all(t["error"] is None for t in trials)
    configs = [t["config"] for t in trials]
    assert all(1e-4 <= c["learning_rate"] <= 3e-3 and c["gamma"] in (0.95, 0.98) for c in configs)
    for t in trials:
        d = Path(t["out"])
        curve = [json.loads(line) for line in (d / "evaluations.jsonl").read_text().splitlines()]
        assert [c["timesteps"] for c in curve] == [200, 400] and t["evaluations"] == 2
        assert (d / "best_model.zip").exists() and json.loads((d / "result.json").read_text())["timesteps"] >= 400
        recorded = json.loads((d / "config.json").read_text())
        assert recorded["env_kwargs"] == {} and recorded["env_config"]["control_hz"] == 500.0     # the defaults too
    assert summary["best"]["best_success_rate"] == max(t["best_success_rate"] for t in trials)
    assert Path(summary["best_model"]).exists()
