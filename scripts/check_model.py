#!/usr/bin/env python3
"""Check the robot model three ways and print the thesis's inertia-based gains.

Over N random configurations within the joint limits (seeded):
- forward kinematics of every D-H frame and the tool frame: the thesis's D-H
  product (eq. 2.2), Pinocchio and MuJoCo, for the 4-DOF and the 7-DOF arm;
- gravity torques: the closed form of App. B.1.3 (4-DOF only), App. C.1's
  Σ g m ∂z/∂q, Pinocchio's generalized gravity and MuJoCo's qfrc_bias at zero
  velocity (hand bodies and finger joints in, fingers open).

Then App. C.2's maximum joint inertias (as the listing computes them, and
correctly) and the gains of eqs. 2.32-2.33 derived from them.

The last line of the output is one JSON object:
{"fk_max_err_m": ..., "gravity_max_err_nm": ..., "cxx_vs_py_max_err": ..., "n_configs": N}

Usage:
    .venv/bin/python scripts/check_model.py [--configs 1000] [--seed 0] [--kp1 900]
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from scipy.optimize import minimize
from tqdm import tqdm

from wam_env import thesis
from wam_env.crosscheck import ArmComparison, compare_arm
from wam_description import load
from wam_env.kinematics import Kinematics
from wam_env.cli import OneLineParser


def cxx_vs_python_max_err(configs: np.ndarray) -> float | None:
    """HOOK for the lead: the largest disagreement between the C++ core's
    model (through the ``wamctl`` binding) and the Python side
    (``wam_env.kinematics.Kinematics``) over ``configs``: FK (m), Jacobian and
    gravity (N·m), to be compared to 1e-9 (issue 2, item 6).

    Returns None while the binding has no ``wamctl.ArmModel``; once it has,
    this function must be filled in (it raises until then rather than report
    a number nobody computed).
    """
    import pinocchio as pin

    import wamctl
    from wam_description import load
    from wam_description.urdf import to_urdf

    xml = to_urdf(load("wam4"))
    cm = wamctl.ArmModel.from_urdf_xml(xml)
    cd = wamctl.ArmData(cm)
    pm = pin.buildModelFromXML(xml)
    pd = pm.createData()
    tool = pm.getFrameId("tool")
    err = 0.0
    for q in configs:
        g_py = pin.computeGeneralizedGravity(pm, pd, q)
        pin.computeJointJacobians(pm, pd, q)
        pin.updateFramePlacements(pm, pd)
        J_py = pin.getFrameJacobian(pm, pd, tool, pin.LOCAL_WORLD_ALIGNED)
        p, R, J = wamctl.tool_kinematics(cm, cd, q)
        err = max(err, np.abs(wamctl.gravity(cm, cd, q) - g_py).max(),
                  np.abs(p - pd.oMf[tool].translation).max(), np.abs(R - pd.oMf[tool].rotation).max(),
                  np.abs(J - J_py).max())
    return float(err)


def print_comparison(c: ArmComparison) -> None:
    print(f"\n{c.arm}: {c.n_configs} random configurations within the joint limits")
    width = max(len(s.name) for s in c.fk + c.gravity)
    print(f"  {'comparison':{width}s}  {'max':>10s}  {'mean':>10s}  unit")
    for s in c.fk + c.gravity:
        unit = "(matrix entries)" if s.unit == "1" else s.unit
        print(f"  {s.name:{width}s}  {s.max:10.3e}  {s.mean:10.3e}  {unit}")


def max_inertia_over_joint_space(kin: Kinematics, configs: np.ndarray, starts: int = 5
                                 ) -> tuple[np.ndarray, np.ndarray]:
    """max_q M_jj(q) within the joint limits per joint: the largest of
    ``configs`` (Kinematics.max_joint_inertia), then a bounded local search
    (L-BFGS-B) from each of the ``starts`` best sampled configurations, since
    M_jj has several local maxima. Returns (max_j, argmax rows)."""
    best, arg = kin.max_joint_inertia(configs)
    diag = np.array([np.diag(kin.mass_matrix(q)) for q in configs])
    bounds = list(zip(kin.robot.lower, kin.robot.upper))
    for j in range(kin.n):
        for i in np.argsort(diag[:, j])[-starts:]:
            res = minimize(lambda q: -kin.mass_matrix(q)[j, j], configs[i], method="L-BFGS-B", bounds=bounds)
            if -res.fun > best[j]:
                best[j], arg[j] = -res.fun, res.x
    return best, arg


def inertia_report(configs: np.ndarray, kp1: float) -> None:
    robot = load("wam4")
    kin = Kinematics(robot)
    kin_sphere = Kinematics(robot, hand_inertia=robot.hand.inertia_diag * np.eye(3))
    qs = thesis.THESIS_C2_CONFIGS
    listing = thesis.max_inertia_c2(thesis.C2Inputs.from_robot(robot, as_listing=True), qs)
    listing_d1 = thesis.max_inertia_c2(thesis.C2Inputs.from_robot(robot), qs)
    corrected = thesis.max_inertia_c2(thesis.C2Inputs.from_robot(robot), qs, method="corrected")
    pin_sphere = np.array([kin_sphere.mass_matrix(q[:4])[j, j] for j, q in enumerate(qs)])
    pin_at_qs = np.array([kin.mass_matrix(q[:4])[j, j] for j, q in enumerate(qs)])
    ours, arg = max_inertia_over_joint_space(kin, np.vstack([configs, qs[:, :4]]))

    print("\nMaximum joint inertia, wam4 (kg·mm², as the listing prints it), App. C.2 / eq. 2.36")
    print("  A  App. C.2 listing as printed (x2 = +0.2230, eq. 2.35 from frame origins, hand sphere 0.006)")
    print("  B  the listing with Table B.2's x2 = -0.2230 (D1)")
    print("  C  done correctly: COM tensors (D2) rotated, shifted from each COM; hand sphere 0.006")
    print("  D  Pinocchio M_jj at the listing's qs, hand sphere 0.006 (must equal C)")
    print("  E  Pinocchio M_jj at the listing's qs, the model's hand (composite of its bodies, D4)")
    print(f"  F  Pinocchio max M_jj over the joint space (the {len(configs)} configurations + qs, then local searches)")
    print(f"  {'joint':>5s}  {'qs (listing)':>26s}  {'A':>11s}  {'B':>11s}  {'C':>11s}  {'D':>11s}  {'E':>11s}  {'F':>11s}   argmax F")
    for j in range(robot.dof):
        qtxt = "[" + ", ".join(f"{x:.2f}" for x in qs[j, :4]) + "]"
        atxt = "[" + ", ".join(f"{x:+.3f}" for x in arg[j]) + "]"
        cols = (listing[j], listing_d1[j], corrected[j], pin_sphere[j], pin_at_qs[j], ours[j])
        print(f"  {j + 1:5d}  {qtxt:>26s}  " + "  ".join(f"{1e6 * x:11.2f}" for x in cols) + f"   {atxt}")
    print(f"  max |C - D| = {np.max(np.abs(corrected - pin_sphere)):.2e} kg·m²;  "
          f"the listing's method overstates by {100 * np.max(listing_d1 / corrected - 1):.1f}% at most")

    print(f"\nGains for critical damping at one ω_n, Kp1 = {kp1:g} (eqs. 2.32-2.33; App. C.2 getGains)")
    print(f"  {'joint':>5s}  {'Kp thesis':>10s}  {'Kd thesis':>10s}  {'Kp ours':>10s}  {'Kd ours':>10s}  "
          f"{'Kp B.3':>8s}  {'Kd B.3':>8s}")
    g_thesis = thesis.gains_from_inertia(listing, kp1)
    g_ours = thesis.gains_from_inertia(ours, kp1)
    for j in range(robot.dof):
        print(f"  {j + 1:5d}  {g_thesis.kp[j]:10.4f}  {g_thesis.kd[j]:10.4f}  {g_ours.kp[j]:10.4f}  "
              f"{g_ours.kd[j]:10.4f}  {robot.gains.kp[j]:8.1f}  {robot.gains.kd[j]:8.1f}")
    print(f"  ω_n: thesis {g_thesis.wn:.4f} rad/s, ours {g_ours.wn:.4f} rad/s "
          "(thesis = listing A; ours = F; B.3 = the gains the thesis runs, Table B.3)")


def main(argv: list[str] | None = None) -> int:
    parser = OneLineParser(
        description="Cross-check FK and gravity (thesis formulas, Pinocchio, MuJoCo) and print "
                    "the App. C.2 maximum inertias and gains. Last output line: one JSON object.")
    parser.add_argument("--configs", type=int, default=1000, metavar="N",
                        help="random configurations per arm (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--kp1", type=float, default=None,
                        help="joint 1's Kp for the inertia-based gains (default: Table B.3's, from the description)")
    args = parser.parse_args(argv)
    if args.configs < 1:
        parser.error("--configs must be at least 1")

    rng = np.random.default_rng(args.seed)
    comparisons = []
    configs = {}
    for arm in ("wam4", "wam7"):
        robot = load(arm)
        configs[arm] = rng.uniform(robot.lower, robot.upper, size=(args.configs, robot.dof))
        comparisons.append(compare_arm(
            robot, configs[arm],
            progress=lambda it, arm=arm: tqdm(it, desc=f"{arm} FK/gravity", unit="config", file=sys.stderr)))
    for c in comparisons:
        print_comparison(c)

    kp1 = args.kp1 if args.kp1 is not None else float(load("wam4").gains.kp[0])
    inertia_report(configs["wam4"], kp1)

    cxx = cxx_vs_python_max_err(configs["wam4"])
    print(f"\nC++ core vs Python: {'not available (wamctl has no ArmModel yet)' if cxx is None else f'{cxx:.3e}'}")
    result = {
        "fk_max_err_m": max(c.max_position_error() for c in comparisons),
        "gravity_max_err_nm": max(c.max_gravity_error() for c in comparisons),
        "cxx_vs_py_max_err": cxx,
        "n_configs": args.configs,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
