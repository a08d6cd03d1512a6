"""Nanoseconds per control tick, per control law and trajectory mode, for the
4-DOF and 7-DOF arms, in C++ (wamctl-bench) and through the Python binding.

    .venv/bin/python scripts/bench_controller.py [--ticks 20000]

A tick is everything the controller does per cycle: velocity estimation,
safety (elbow/tool speeds, limits, table plane), the trajectory sample (and
for Cartesian moves the Jacobian, damped least squares and CLIK), the model
feed-forward (gravity, inertia, friction) and the control law. Each figure is
the minimum over batches of 500 ticks: the machine is shared and other load
only adds time. Last line: one JSON object (goal: Cartesian tick < 5000 ns).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sysconfig
import tempfile
import time
from pathlib import Path

import numpy as np

import wamctl
from wam_description import load
from wam_description.urdf import to_urdf
from wam_env.sim import SimConfig, controller_config
from wam_env.cli import OneLineParser


def bench_exe() -> Path:
    for base in (Path(wamctl.__file__).parent, Path(sysconfig.get_paths()["purelib"]) / "wamctl"):
        if (base / "bin" / "wamctl-bench").exists():
            return base / "bin" / "wamctl-bench"
    raise FileNotFoundError("wamctl-bench is not installed (make install)")


def cxx(arm: str, ticks: int) -> dict[str, float]:
    with tempfile.NamedTemporaryFile("w", suffix=".urdf") as f:
        f.write(to_urdf(load(arm)))
        f.flush()
        out = subprocess.run([str(bench_exe()), f.name, str(ticks)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def python_cartesian(arm: str, ticks: int) -> float:
    """The same Cartesian tick, called from Python one tick at a time."""
    robot = load(arm)
    model = wamctl.ArmModel.from_urdf_xml(to_urdf(robot))
    cfg = controller_config(robot, SimConfig(arm=arm, inertia_ff=True, friction_comp=True))
    c = wamctl.Controller(model, cfg)
    q = np.zeros(robot.dof)
    q[1], q[3] = -0.9, 2.2
    c.tick(q)
    p, R, _ = wamctl.tool_kinematics(model, wamctl.ArmData(model), q)
    from scipy.spatial.transform import Rotation
    # 45 mm at 5 mm/s: about 9 s of Cartesian line (the controller checks a move of at most 10 s),
    # and every measured tick (at most 8 batches, 8 s) is inside it
    c.move_cartesian(p + [0.045, 0, 0], Rotation.from_matrix(R).as_rotvec(), 0 if robot.dof < 6 else -1,
                     0.005, 0.05, 0.05, 0.05)
    best = float("inf")
    tick = c.tick
    for _ in range(max(1, min(8, ticks // 500))):
        t0 = time.perf_counter_ns()
        for _ in range(500):
            tick(q)
        best = min(best, (time.perf_counter_ns() - t0) / 500)
    return best


def main() -> None:
    ap = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ticks", type=int, default=20000, help="ticks per case (default 20000)")
    args = ap.parse_args()
    results = {arm: cxx(arm, args.ticks) for arm in ("wam4", "wam7")}
    py = {arm: python_cartesian(arm, args.ticks // 4) for arm in ("wam4", "wam7")}
    cases = list(results["wam4"])
    print(f"{'law/mode':28s} {'wam4 C++ ns':>12s} {'wam7 C++ ns':>12s}")
    for k in cases:
        print(f"{k:28s} {results['wam4'][k]:12.0f} {results['wam7'][k]:12.0f}")
    print(f"{'pid_torque/cartesian (Python)':28s} {py['wam4']:12.0f} {py['wam7']:12.0f}")
    print(f"binding overhead: {py['wam4'] - results['wam4']['pid_torque/cartesian']:.0f} ns per call (wam4)")
    out = {"cartesian_tick_ns": results["wam4"]["pid_torque/cartesian"],
           "cartesian_tick_ns_python": py["wam4"],
           "cartesian_tick_ns_wam7": results["wam7"]["pid_torque/cartesian"],
           "cartesian_tick_ns_python_wam7": py["wam7"],
           "goal_ns": 5000,
           "cxx": results}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
