"""Re-run the thesis's Section 2.5 experiments on the simulated arm.

500 Hz control, 2 kHz physics, all disturbances on (joint friction of the
size of B.5.2, encoder and torque quantisation through the transmission, one
tick of latency). Prints each thesis figure beside ours, then one JSON line
mapping each figure to {"ours": x, "thesis": y}.

    .venv/bin/python scripts/bench_tracking.py [--controller full|thesis]

`thesis` is the thesis's final controller (PID torque + gravity, backward
Euler); `full` (default) adds our inertial feed-forward, friction
compensation on the desired velocity and the Kalman velocity estimator.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from wam_env.sim import SimArm, SimConfig
from wam_env.cli import OneLineParser

THESIS = {
    "joint_trapezoid_pos_err_mean_rad": 0.0011, "joint_trapezoid_pos_err_max_rad": 0.0053,
    "joint_trapezoid_vel_err_mean_rad_s": 0.0203, "joint_trapezoid_vel_err_max_rad_s": 0.1027,
    "joint_triangle_pos_err_mean_rad": 0.0012, "joint_triangle_pos_err_max_rad": 0.0054,
    "joint_triangle_vel_err_mean_rad_s": 0.0218, "joint_triangle_vel_err_max_rad_s": 0.1683,
    "cartesian_overshoot_mm": 0.3, "cartesian_settle_0p2mm_s": 1.51, "cartesian_orientation_err_rad": 1e-3,
}
Q_START = np.array([0.0, 0.4, 0.0, 1.6])  # a bent, non-singular pose (the thesis does not give its start)


def make_arm(kind: str, estimator: str | None = None) -> SimArm:
    if kind == "thesis":
        cfg = SimConfig(estimator=estimator or "backward_euler")
    else:
        cfg = SimConfig(estimator=estimator or "moving_average", inertia_ff=True, friction_comp=True, coriolis_comp=True)
    return SimArm(cfg)


def joint_move(kind: str, v: float, estimator: str | None = None) -> dict[str, float]:
    """Joint 1 from 0 to 1 rad (relative), a = 1 rad/s², v as given (Figs. 2.10, 2.11)."""
    arm = make_arm(kind, estimator)
    arm.reset(Q_START)
    arm.run(0.5)
    target = Q_START.copy()
    target[0] += 1.0
    vmax = np.full(arm.dof, 1.0); vmax[0] = v
    arm.controller.move_joints(target[None], vmax, np.ones(arm.dof))
    T = arm.controller.output["t"]
    log = arm.run(4.0)
    e = np.abs(log["q"][:, 0] - log["q_des"][:, 0])
    ev = np.abs(log["qd"][:, 0] - log["qd_des"][:, 0])
    est = np.abs(log["qd_est"][:, 0] - log["qd"][:, 0])
    del T
    return {"pos_mean": e.mean(), "pos_max": e.max(), "vel_mean": ev.mean(), "vel_max": ev.max(),
            "est_mean": est.mean(), "est_max": est.max(), "faults": int(log["faults"].max())}


def cartesian_move(kind: str) -> dict[str, float]:
    """Straight line of 0.6 m along x at 0.2 m/s², 0.2 m/s, constant orientation (Fig. 2.12)."""
    arm = make_arm(kind)
    q0 = np.array([0.0, -0.9, 0.0, 2.2])
    arm.reset(q0)
    arm.run(0.5)
    p0, R0 = arm.tool_pose(arm.plant.measure())
    from scipy.spatial.transform import Rotation
    w0 = Rotation.from_matrix(R0).as_rotvec()
    target = p0 + np.array([0.6, 0.0, 0.0])
    arm.controller.move_cartesian(target, w0, 0, 0.2, 0.2, 0.5, 0.5)
    log = arm.run(6.0)
    x = log["tool"][:, 0]
    xf = target[0]
    overshoot = max(0.0, (x - xf).max()) * 1e3
    outside = np.nonzero(np.abs(x - xf) > 2e-4)[0]
    # settling is counted from the end of the commanded profile (its duration
    # L/v + v/a = 4 s for this move): the thesis's 1.51 s cannot include the move
    t_end = log["t"][0] + 0.6 / 0.2 + 0.2 / 0.2
    settle = max(0.0, log["t"][outside[-1]] - t_end) if len(outside) else 0.0
    R_end = Rotation.from_rotvec(log["tool"][-1, 3:]).as_matrix()
    orient = Rotation.from_matrix(R_end @ R0.T).magnitude()
    return {"overshoot_mm": overshoot, "settle_s": settle, "orient_rad": orient,
            "final_err_mm": abs(x[-1] - xf) * 1e3, "faults": int(log["faults"].max())}


def main() -> None:
    ap = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--controller", choices=["full", "thesis"], default="full")
    args = ap.parse_args()
    trap = joint_move(args.controller, 0.5)
    tri = joint_move(args.controller, 1.0)
    cart = cartesian_move(args.controller)
    ours = {
        "joint_trapezoid_pos_err_mean_rad": trap["pos_mean"], "joint_trapezoid_pos_err_max_rad": trap["pos_max"],
        "joint_trapezoid_vel_err_mean_rad_s": trap["vel_mean"], "joint_trapezoid_vel_err_max_rad_s": trap["vel_max"],
        "joint_triangle_pos_err_mean_rad": tri["pos_mean"], "joint_triangle_pos_err_max_rad": tri["pos_max"],
        "joint_triangle_vel_err_mean_rad_s": tri["vel_mean"], "joint_triangle_vel_err_max_rad_s": tri["vel_max"],
        "cartesian_overshoot_mm": cart["overshoot_mm"], "cartesian_settle_0p2mm_s": cart["settle_s"],
        "cartesian_orientation_err_rad": cart["orient_rad"],
    }
    print(f"Section 2.5 on the simulated WAM, controller={args.controller}, all disturbances on")
    print(f"{'figure':42s} {'ours':>10s} {'thesis':>10s} {'ratio':>7s}")
    for k, v in ours.items():
        print(f"{k:42s} {v:10.5f} {THESIS[k]:10.5f} {v / THESIS[k]:7.2f}")
    print("\nvelocity estimators, trapezoid move: |q̇_est - q̇_true| mean / max (rad/s)")
    est = {}
    for name in ("backward_euler", "moving_average", "exponential", "kalman"):
        r = joint_move(args.controller, 0.5, estimator=name)
        est[name] = r
        print(f"  {name:16s} {r['est_mean']:.5f} / {r['est_max']:.5f}   tracking vel err mean {r['vel_mean']:.5f}")
    out = {k: {"ours": float(v), "thesis": THESIS[k]} for k, v in ours.items()}
    for name, r in est.items():
        out[f"estimator_{name}_vel_err_mean_rad_s"] = {"ours": float(r["vel_mean"]),
                                                       "thesis": THESIS["joint_trapezoid_vel_err_mean_rad_s"]}
    out["controller"] = args.controller
    print(json.dumps(out))


if __name__ == "__main__":
    main()
