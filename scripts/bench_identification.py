"""Benchmark of issue 8: every identification procedure on the simulated arm
(friction, encoder and torque quantisation, latency on), each recovered
parameter beside the plant's true value, then one JSON line.

    .venv/bin/python scripts/bench_identification.py [--quick]

Truth: gravity coefficients from the plant's masses and COMs (App. B.1.3
closed form; the MuJoCo arm's gravity equals it to 1e-14), friction from the
links' coulomb/viscous (MuJoCo frictionloss/damping), base dynamic parameters
from the description (the plant's hand is the full jointed hand, the model's
the lumped composite). Gravity is run twice: on the nominal plant (truth =
the controller's model) and on a plant with 0.5 kg more in the hand (truth ≠
model: the procedure must find the plant, not echo the model).

JSON keys: gravity_coef_max_rel_err (max over both plants of the
coefficients above 0.1 N·m — C1, C2, C4, C5; C3 = -7e-4 N·m and C6 = -0.011
N·m are below the puck torque quantum, 0.017 N·m at joint 2, and are
reported by absolute error and standard error instead),
friction_fv_max_rel_err, friction_fc_max_rel_err (break-away torque, the
issue's f_c), dynamics_heldout_torque_rmse_nm; and supporting figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wam_env import thesis  # noqa: E402
from wam_description import load  # noqa: E402
from wam_description.mjcf import to_mjcf  # noqa: E402
from wam_env.identification import SafetyLimits  # noqa: E402
from wam_env.simulated_arm import SimulatedArm  # noqa: E402
from wam_env.identification import dynamics as dy  # noqa: E402
from wam_env.identification import friction as fr  # noqa: E402
from wam_env.identification import gains as gn  # noqa: E402
from wam_env.identification import gravity as gv  # noqa: E402
from wam_env.kinematics import Kinematics  # noqa: E402
from wam_env.sim import SimArm, SimConfig  # noqa: E402
from wam_env.cli import OneLineParser  # noqa: E402

ROBOT = load("wam4")


def sim(plant=ROBOT) -> SimulatedArm:
    mjcf = None if plant is ROBOT else to_mjcf(plant, timestep=1 / 2000.0)
    return SimulatedArm(SimArm(mjcf=mjcf))


def bench_gravity(quick: bool) -> dict:
    K, settle, window = (8, 2.0, 1.0) if quick else (16, 3.0, 3.0)
    configs = gv.design_configurations(K, rng=0)
    cond = float(np.linalg.cond(gv.stacked_regressor(configs)))
    heavy = dataclasses.replace(ROBOT, hand=dataclasses.replace(ROBOT.hand, mass=ROBOT.hand.mass + 0.5))
    out = {"condition_number": cond, "configurations": K}
    worst_sig, worst_all, small_abs = 0.0, 0.0, 0.0
    for label, plant in (("nominal plant", ROBOT), ("plant +0.5 kg in the hand", heavy)):
        t0 = time.time()
        est = gv.estimate(gv.measure_holding_torques(sim(plant), configs, settle=settle, window=window), ROBOT)
        true = thesis.gravity_coefficients(plant)
        rel = np.abs(est.C - true) / np.abs(true)
        sig = np.abs(true) > 0.1
        print(f"\nGravity (eq. 2.14), {label}: {K} configurations, cond(A) = {cond:.3f}, "
              f"{time.time() - t0:.1f} s wall")
        print(f"  {'':3}{'identified':>12} {'± stderr':>9} {'true':>12} {'model':>12} {'rel err':>9}")
        for n, c, s, tr, m, r in zip(gv.NAMES, est.C, est.stderr, true, est.C_model, rel):
            print(f"  {n:3}{c:12.5f} {s:9.5f} {tr:12.5f} {m:12.5f} {r:9.2e}")
        print(f"  residual rms {est.residual_rms:.4f} N·m; friction reaction averaged out "
              f"{np.round(est.friction_reaction, 4)} N·m; one-sided max rel err (sig.) "
              f"below {np.max((np.abs(est.C_from_below - true) / np.abs(true))[sig]):.2e}, "
              f"above {np.max((np.abs(est.C_from_above - true) / np.abs(true))[sig]):.2e}")
        worst_sig = max(worst_sig, float(np.max(rel[sig])))
        worst_all = max(worst_all, float(np.max(rel)))
        small_abs = max(small_abs, float(np.max(np.abs(est.C - true)[~sig])))
        out[label] = {"C": est.C.tolist(), "stderr": est.stderr.tolist(), "true": true.tolist()}
    out.update(max_rel_sig=worst_sig, max_rel_all6=worst_all, small_abs=small_abs)
    return out


def bench_friction(quick: bool) -> dict:
    s = fr.FrictionSettings(speeds=(0.3, 0.6, 0.9), ramp_rate=0.3) if quick else fr.FrictionSettings()
    t0 = time.time()
    model, datas = fr.identify(sim(), ROBOT, settings=s)
    print(f"\nFriction (eq. 2.15, Fig. 2.1), {time.time() - t0:.1f} s wall")
    print(f"  {'joint':>5} {'fc brk':>8} {'fc dyn':>8} {'true fc':>8} {'fv':>8} {'± fv':>7} {'true fv':>8} "
          f"{'points':>6} {'drift rad':>9}")
    fv_err, fc_err, fcd_err = [], [], []
    for f, d in zip(model.joints, datas):
        L = ROBOT.links[f.joint]
        fv_err.append(abs(f.fv - L.viscous) / L.viscous)
        fc_err.append(abs(f.fc - L.coulomb) / L.coulomb)
        fcd_err.append(abs(f.fc_dynamic - L.coulomb) / L.coulomb)
        print(f"  {f.joint + 1:>5} {f.fc:8.4f} {f.fc_dynamic:8.4f} {L.coulomb:8.3f} {f.fv:8.4f} {f.fv_stderr:7.4f} "
              f"{L.viscous:8.3f} {f.points:6d} {d.other_joint_drift:9.4f}")
        if d.rejected:
            print(f"        rejected runs: {'; '.join(d.rejected)}")
    return {"fv": max(fv_err), "fc": max(fc_err), "fc_dynamic": max(fcd_err), "model": model.to_json()}


def bench_dynamics(quick: bool) -> dict:
    s = dy.ExcitationSettings(period=8.0, periods=1.5, maxiter=15) if quick else dy.ExcitationSettings(
        period=10.0, periods=4.0, validation_periods=1.0, maxiter=40)
    t0 = time.time()
    model, val, extra = dy.identify(sim(), ROBOT, settings=s, rng=0)
    print(f"\nDynamics (§3.2.4): {len(model.beta)} base parameters of {extra['regressor'].p}, "
          f"cond {model.condition_number:.1f}, {time.time() - t0:.1f} s wall")
    print(f"  {'base parameter':58s} {'identified':>10} {'± stderr':>9} {'true':>10}")
    for n, b, se, m in zip(model.names, model.beta, model.stderr, model.beta_model):
        print(f"  {n[:58]:58s} {b:10.4f} {se:9.4f} {m:10.4f}")
    print(f"  held-out torque RMSE {val.rmse:.3f} N·m, per joint {np.round(val.rmse_per_joint, 3)} "
          f"(peak |τ| {np.round(val.max_abs_torque, 1)} N·m); the description's own parameters on the same "
          f"data {val.rmse_model:.3f} N·m")
    # a cross-check: the gravity the identified dynamics implies, as eq. 2.14's coefficients
    reg = extra["regressor"]
    Q = np.random.default_rng(7).uniform(ROBOT.lower, ROBOT.upper, (60, 4))
    A = gv.stacked_regressor(Q)
    b = np.concatenate([model.gravity(reg, q)[1:] for q in Q])
    C_dyn, *_ = np.linalg.lstsq(A, b, rcond=None)
    print(f"  gravity implied by the identified dynamics, C1..C6: {np.round(C_dyn, 4)}")
    return {"rmse": val.rmse, "rmse_model": val.rmse_model, "rmse_per_joint": val.rmse_per_joint.tolist(),
            "base_parameters": len(model.beta), "C_from_dynamics": C_dyn.tolist()}


def bench_gains(quick: bool) -> dict:
    kin = Kinematics(ROBOT)
    grid = gn.configuration_set(ROBOT, "grid", step=0.2 if quick else 0.1)
    M_grid, arg = gn.max_inertia(grid, kin.mass_matrix)
    M_thesis, _ = gn.max_inertia(gn.configuration_set(ROBOT, "thesis"), kin.mass_matrix)
    G = gn.critically_damped_gains(M_grid, kp1=float(ROBOT.gains.kp[0]))
    print(f"\nGains (§2.4.2): maximum inertia over {len(grid)} grid configurations vs App. C.2's by inspection")
    for j in range(4):
        print(f"  joint {j + 1}: {M_grid[j]:.4f} kg·m² at {np.round(arg[j], 2)} (App. C.2 configs: {M_thesis[j]:.4f})"
              f" -> Kp {G.kp[j]:7.2f}  Kd {G.kd[j]:6.3f}   (Table B.3: Kp {ROBOT.gains.kp[j]:.0f}, "
              f"Kd {ROBOT.gains.kd[j]:.1f})")
    print(f"  ω_n = {G.wn:.3f} rad/s (Kp1 = {ROBOT.gains.kp[0]:.0f})")
    limits = SafetyLimits(accel_limit=20.0)
    sets = {"Table B.3": (ROBOT.gains.kp, ROBOT.gains.ki, ROBOT.gains.kd),
            "eqs. 2.32-2.33": (G.kp, np.zeros(4), G.kd)}
    out = {"max_inertia_grid": M_grid.tolist(), "max_inertia_c2_configs": M_thesis.tolist(), "kp": G.kp.tolist(),
           "kd": G.kd.tolist(), "wn": G.wn, "steps": {}}
    # the Kalman velocity estimator and the thesis's (backward Euler, §2.1.4: the controller's default)
    for estimator in ("kalman", "backward_euler"):
        arm = SimulatedArm(SimArm(SimConfig(estimator=estimator)))
        # eqs. 2.32-2.33's Kd is above the controller's default maximum (4 x
        # Table B.3, what wamd refuses): this comparison raises the maxima
        arm.configure(**{f"{k}_max": 4 * np.maximum(a, b) for k, a, b in
                         zip(("kp", "ki", "kd"), sets["Table B.3"], sets["eqs. 2.32-2.33"])})
        results = {}
        for name, gains in sets.items():
            ms, logs = gn.step_report(arm, gains, limits=limits)
            results[name] = (ms, logs)
            print(gn.format_table(ms, f"  step responses (0.05 rad), {name}, {estimator} velocity estimator"))
        out["steps"][estimator] = {name: [m.as_dict() for m in ms] for name, (ms, _) in results.items()}
        png = gn.plot_steps(results, Path(f"out/bench_identification_steps_{estimator}.png"))
        print(f"  plot: {png}")
    return out


def main() -> int:
    ap = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter runs (a smoke test, looser numbers)")
    args = ap.parse_args()
    t0 = time.time()
    g = bench_gravity(args.quick)
    f = bench_friction(args.quick)
    d = bench_dynamics(args.quick)
    k = bench_gains(args.quick)
    print(f"\ntotal {time.time() - t0:.1f} s wall")
    result = {
        "gravity_coef_max_rel_err": g["max_rel_sig"],
        "friction_fv_max_rel_err": f["fv"],
        "friction_fc_max_rel_err": f["fc"],
        "dynamics_heldout_torque_rmse_nm": d["rmse"],
        "gravity_coef_max_rel_err_all_six": g["max_rel_all6"],
        "gravity_small_coef_max_abs_err_nm": g["small_abs"],
        "gravity_condition_number": g["condition_number"],
        "friction_fc_dynamic_max_rel_err": f["fc_dynamic"],
        "dynamics_heldout_rmse_description_params_nm": d["rmse_model"],
        "max_joint_inertia_kgm2": {"grid_search": [round(x, 4) for x in k["max_inertia_grid"]],
                                   "app_c2_configurations": [round(x, 4) for x in k["max_inertia_c2_configs"]]},
        "step_overshoot": {est: {key: [round(m["overshoot"], 3) if m["stable"] else "unstable"
                                       for m in k["steps"][est][name]]
                                 for key, name in (("table_b3", "Table B.3"), ("eqs_2_32_2_33", "eqs. 2.32-2.33"))}
                           for est in k["steps"]},
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
