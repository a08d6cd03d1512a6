"""`wam identify gravity|friction|dynamics|gains`: the identification
procedures as commands (issue 8). Wire in with ``add_commands(subparsers)``.

Every command runs against an arm chosen by ``--arm`` (alias ``--target``):
``sim``, the simulated WAM in process (all disturbances on), or ``wamd``,
the arm behind a running wamd at ``--wamd-address`` (the real WAM, or the
puck emulator), over the UDP protocol (:mod:`.wamd_arm`). ``--local-wamd``
starts wamd and the puck emulator on this machine first, to try a procedure
on the whole real path without hardware. Results go to
``--out`` as JSON (plus the adjusted URDF for gravity and PNG plots); when a
procedure stops on a fault or safety trip, what it had measured is written
to ``<out>/partial_<command>.json`` and the command exits with status 2.

Example::

    wam identify gravity --configs 12 --out out/identify
    wam identify friction --joints 1,4
    wam identify dynamics --period 10 --periods 2
    wam identify gains --kp1 900 --steps
    wam identify gravity --arm wamd --wamd-address 127.0.0.1:5000
    wam identify gravity --arm wamd --local-wamd --configs 4
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import sys
from pathlib import Path

import mujoco  # noqa: F401  every procedure plans its configurations in MuJoCo (workspace.py): [sim]
import numpy as np

TARGETS = ("sim", "wamd")


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help="system identification and gain selection (thesis §2.1.2, §2.1.3, §2.4, §3.2.4)",
                       description="Identify the arm's gravity coefficients, joint friction and dynamic parameters, "
                                   "and select and measure PID gains, on the simulated arm (or a bridged wamd).")
    isub = p.add_subparsers(dest="identify_command", metavar="PROCEDURE")
    isub.required = True

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("--arm", "--target", dest="target", choices=TARGETS, default="sim",
                       help="the arm to run on: sim (in process) or wamd (over UDP) (default: sim)")
        q.add_argument("--wamd-address", default="127.0.0.1:5000", metavar="HOST:PORT",
                       help="wamd's UDP command address, with --arm wamd (default 127.0.0.1:5000)")
        q.add_argument("--local-wamd", action="store_true",
                       help="with --arm wamd: start wamd and the puck emulator (MuJoCo) on this machine, "
                            "on loopback, and run there (no hardware)")
        q.add_argument("--out", type=Path, default=Path("out/identify"), help="directory for the results")
        q.add_argument("--speed-limit", type=float, default=1.0, help="joint speed limit, rad/s (default 1.0)")
        q.add_argument("--joint-margin", type=float, default=0.1,
                       help="stay this far inside the joint limits, rad (default 0.1)")
        q.add_argument("--payload", type=float, default=0.0,
                       help="sim only: extra mass (kg) in the simulated hand, so the plant differs from the "
                            "controller's model (default 0)")
        q.add_argument("--seed", type=int, default=0, help="random seed of the experiment design")

    g = isub.add_parser("gravity", help="C1..C6 of eq. 2.14 from holding torques",
                        description="Hold the arm at configurations chosen for a well-conditioned eq. 2.14, "
                                    "approached from both sides; solve for C1..C6 (App. B.1.3). Writes "
                                    "gravity.json and gravity_adjusted.urdf (the controller's gravity model).")
    common(g)
    g.add_argument("--configs", type=int, default=12, help="number of configurations (>= 3, default 12)")
    g.add_argument("--settle", type=float, default=2.0, help="hold before recording, s (default 2)")
    g.add_argument("--window", type=float, default=1.0, help="recording window per hold, s (default 1)")
    g.set_defaults(func=_with_arm(run_gravity))

    f = isub.add_parser("friction", help="f_c and f_v per joint (eq. 2.15, Fig. 2.1)",
                        description="Break-away torque ramps and constant-torque runs to dynamic equilibrium in "
                                    "both directions; writes friction.json (ControllerConfig fc, fv, dead zone, "
                                    "blend) and friction.png.")
    common(f)
    f.add_argument("--joints", default=None, help="comma-separated joints, 1-based (default: all)")
    f.add_argument("--speeds", default="0.15,0.3,0.45,0.6,0.75,0.9",
                   help="target equilibrium speeds as fractions of the speed limit")
    f.add_argument("--ramp-rate", type=float, default=0.2, help="break-away ramp, N·m/s (default 0.2)")
    f.set_defaults(func=_with_arm(run_friction))

    d = isub.add_parser("dynamics", help="base dynamic parameters from an optimised excitation (§3.2.4)",
                        description="Design two finite-Fourier-series excitations (identification, validation), "
                                    "stream them, estimate the base parameters with Pinocchio's regressor and "
                                    "report the held-out torque RMSE; writes dynamics.json.")
    common(d)
    d.add_argument("--period", type=float, default=10.0, help="excitation period, s (default 10)")
    d.add_argument("--periods", type=float, default=2.0, help="identification run length in periods (default 2)")
    d.add_argument("--harmonics", type=int, default=5, help="Fourier harmonics per joint (default 5)")
    d.add_argument("--maxiter", type=int, default=40, help="optimiser iterations (default 40)")
    d.set_defaults(func=_with_arm(run_dynamics))

    k = isub.add_parser("gains", help="maximum-inertia critically damped gains (eqs. 2.32-2.33) and step responses",
                        description="Search the maximum joint inertias over a configuration set, compute the "
                                    "critically damped gains of eqs. 2.32-2.33, and measure step responses of "
                                    "Table B.3's gains and the computed ones; writes gains.json and steps.png.")
    common(k)
    k.add_argument("--set", dest="config_set", choices=("grid", "random", "thesis"), default="grid",
                   help="configuration set for the maximum inertia (default grid)")
    k.add_argument("--grid-step", type=float, default=0.2, help="grid step, rad (default 0.2)")
    k.add_argument("--dynamics", type=Path, default=None,
                   help="identified dynamics.json: take M(q) from it instead of the description")
    grp = k.add_mutually_exclusive_group()
    grp.add_argument("--kp1", type=float, default=None, help="joint 1's Kp, fixes ω_n (default 900, Table B.3)")
    grp.add_argument("--wn", type=float, default=None, help="natural frequency ω_n, rad/s")
    k.add_argument("--ki", type=float, default=0.0, help="integral gain for the computed set (default 0: PD)")
    k.add_argument("--steps", action=argparse.BooleanOptionalAction, default=True,
                   help="measure step responses (default on)")
    k.add_argument("--amplitude", type=float, default=0.05, help="step size, rad (default 0.05)")
    k.add_argument("--step-accel", type=float, default=20.0, help="step acceleration, rad/s² (default 20)")
    k.set_defaults(func=_with_arm(run_gains))


# --------------------------------------------------------------------------


def _limits(args, accel: float | None = None):
    from .safety import SafetyLimits
    kw = {"speed_limit": args.speed_limit, "joint_margin": args.joint_margin}
    if accel is not None:
        kw["accel_limit"] = accel
    return SafetyLimits(**kw)


def _with_arm(func):
    """Run ``func(args)`` with a place (``args.resources``) for what the arm
    needs closed afterwards: the UDP client, a local wamd and emulator."""
    @functools.wraps(func)
    def wrapper(args) -> int:
        with contextlib.ExitStack() as stack:
            args.resources = stack
            return func(args)
    return wrapper


def _wamd_arm(args):
    from wam_bridge.client import parse_address
    from wam_bridge.errors import BridgeError
    from wam_bridge.arm import WamdArm, WamdArmConfig
    stack = getattr(args, "resources", None) or contextlib.ExitStack()
    try:
        if args.local_wamd:
            from wam_lab.emulated_wamd import EmulatedWamd
            print("starting wamd and the puck emulator on loopback ...", file=sys.stderr)
            address = stack.enter_context(EmulatedWamd()).address
        else:
            address = parse_address(args.wamd_address)
        return stack.enter_context(WamdArm(WamdArmConfig(address=address)))
    except BridgeError as e:
        raise SystemExit(f"wam identify: cannot use wamd: {e}") from None


def _arm(args):
    """The arm and the description of what it is meant to be (the model)."""
    from wam_description import load
    robot = load("wam4")
    if args.local_wamd and args.target != "wamd":
        raise SystemExit("--local-wamd needs --arm wamd")
    if args.target == "wamd":
        if args.payload:
            raise SystemExit("--payload is for the simulated arm only")
        return _wamd_arm(args), robot
    if args.target != "sim":
        raise SystemExit(f"target {args.target!r} is not available")
    from wam_description.mjcf import to_mjcf
    from ..sim import SimArm, SimConfig
    from ..simulated_arm import SimulatedArm
    cfg = SimConfig()
    mjcf = None
    if args.payload:
        plant = dataclasses.replace(robot, hand=dataclasses.replace(robot.hand, mass=robot.hand.mass + args.payload))
        mjcf = to_mjcf(plant, timestep=1.0 / cfg.physics_hz)
    return SimulatedArm(SimArm(cfg, mjcf=mjcf)), robot


def _jsonable(obj):
    from wam_bridge.arm import ArmLog
    if isinstance(obj, ArmLog):
        return obj.to_dict()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, np.integer)):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None  # strict JSON has no NaN/inf
    return obj


def _failed(args, name: str, e) -> int:
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"partial_{name}.json"
    path.write_text(json.dumps({"error": str(e), "type": type(e).__name__, "partial": _jsonable(e.partial)},
                               allow_nan=False))
    print(f"wam identify {name}: stopped: {e}\n  measured data so far: {path}", file=sys.stderr)
    return 2


def _bar(total: int, desc: str, quiet: bool):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr, disable=quiet)


# --------------------------------------------------------------------------


def run_gravity(args) -> int:
    from .. import thesis
    from . import gravity
    from .errors import IdentificationError
    from .workspace import Workspace
    if args.configs < 3:
        print("--configs must be at least 3", file=sys.stderr)
        return 1
    arm, robot = _arm(args)
    limits = _limits(args)
    ws = Workspace(robot, limits=limits)
    configs = gravity.design_configurations(args.configs, workspace=ws, rng=args.seed)
    print(f"{len(configs)} configurations, cond(A) = {np.linalg.cond(gravity.stacked_regressor(configs)):.3f}")
    try:
        with _bar(len(configs), "gravity holds", args.quiet) as bar:
            samples = gravity.measure_holding_torques(arm, configs, limits=limits, settle=args.settle,
                                                      window=args.window, workspace=ws, progress=bar.update)
    except IdentificationError as e:
        return _failed(args, "gravity", e)
    est = gravity.estimate(samples, robot)
    print(f"{'':4}{'identified':>12} {'± stderr':>10} {'model':>12}")
    for n, c, s, m in zip(gravity.NAMES, est.C, est.stderr, est.C_model):
        print(f"{n:4}{c:12.5f} {s:10.5f} {m:12.5f}")
    print(f"residual rms {est.residual_rms:.4f} N·m; friction reaction removed by the two approaches "
          f"{np.round(est.friction_reaction, 4)} N·m")
    if args.payload:
        plant = dataclasses.replace(robot, hand=dataclasses.replace(robot.hand, mass=robot.hand.mass + args.payload))
        print(f"plant (payload {args.payload} kg): {np.round(thesis.gravity_coefficients(plant), 5)}")
    args.out.mkdir(parents=True, exist_ok=True)
    print(est.save(args.out / "gravity.json"))
    urdf = args.out / "gravity_adjusted.urdf"
    urdf.write_text(gravity.adjusted_urdf(robot, est))
    print(urdf)
    print(f"(the controller's gravity model: SimulatedArm.use_model_urdf(...) in process, "
          f"`wam wamd --urdf {urdf}` on the arm)")
    return 0


def run_friction(args) -> int:
    from . import friction
    from .errors import IdentificationError
    arm, robot = _arm(args)
    try:
        joints = list(range(robot.dof)) if args.joints is None else [int(j) - 1 for j in args.joints.split(",")]
        speeds = tuple(float(x) for x in args.speeds.split(","))
        settings = friction.FrictionSettings(speeds=speeds, ramp_rate=args.ramp_rate)
    except ValueError as e:
        print(f"bad --joints/--speeds/--ramp-rate: {e}", file=sys.stderr)
        return 1
    if any(not 0 <= j < robot.dof for j in joints) or any(not 0 < s <= 1 for s in speeds):
        print(f"--joints must be within 1..{robot.dof} and --speeds within (0, 1]", file=sys.stderr)
        return 1
    try:
        with _bar(len(joints), "friction joints", args.quiet) as bar:
            model, datas = friction.identify(arm, robot, joints=joints, limits=_limits(args), settings=settings,
                                             progress=bar.update)
    except IdentificationError as e:
        return _failed(args, "friction", e)
    print(f"{'joint':>5} {'fc (break-away)':>16} {'fc,dyn':>8} {'fv':>8} {'± fv':>8} {'points':>6}   model fc, fv")
    for f in model.joints:
        L = robot.links[f.joint]
        print(f"{f.joint + 1:>5} {f.fc:16.4f} {f.fc_dynamic:8.4f} {f.fv:8.4f} {f.fv_stderr:8.4f} {f.points:6d}"
              f"   {L.coulomb:.3f}, {L.viscous:.3f}")
    args.out.mkdir(parents=True, exist_ok=True)
    print(model.save(args.out / "friction.json"))
    print(friction.plot(datas, model, args.out / "friction.png"))
    return 0


def run_dynamics(args) -> int:
    from . import dynamics
    from .errors import IdentificationError
    arm, robot = _arm(args)
    s = dynamics.ExcitationSettings(period=args.period, periods=args.periods, harmonics=args.harmonics,
                                    maxiter=args.maxiter)
    try:
        with _bar(2 * args.maxiter, "excitation design (iterations)", args.quiet) as bar:
            model, val, _ = dynamics.identify(arm, robot, limits=_limits(args), settings=s, rng=args.seed,
                                              progress=bar.update)
    except IdentificationError as e:
        return _failed(args, "dynamics", e)
    print(f"{len(model.beta)} base parameters, cond {model.condition_number:.1f}")
    for n, b, se, m in zip(model.names, model.beta, model.stderr, model.beta_model):
        print(f"  {n[:58]:58s} {b:10.4f} ± {se:7.4f}   model {m:10.4f}")
    print(f"held-out torque RMSE {val.rmse:.3f} N·m (per joint {np.round(val.rmse_per_joint, 3)}); "
          f"the description's parameters on the same data: {val.rmse_model:.3f} N·m")
    args.out.mkdir(parents=True, exist_ok=True)
    model.meta["validation"] = {"rmse_nm": val.rmse, "rmse_per_joint_nm": val.rmse_per_joint.tolist(),
                                "rmse_description_nm": val.rmse_model}
    print(model.save(args.out / "dynamics.json"))
    return 0


def run_gains(args) -> int:
    from . import dynamics, gains
    from .errors import IdentificationError
    from ..kinematics import Kinematics
    arm, robot = _arm(args)
    configs = gains.configuration_set(robot, args.config_set, step=args.grid_step, rng=args.seed)
    if args.dynamics is not None:
        dm = dynamics.DynamicModel.load(args.dynamics)
        reg = dynamics.RegressorModel(robot, friction=dm.friction)
        inertia = lambda q: dm.mass_matrix(reg, q)  # noqa: E731
        source = str(args.dynamics)
    else:
        inertia = Kinematics(robot).mass_matrix
        source = "description"
    M, arg = gains.max_inertia(configs, inertia)
    if args.wn is not None:
        G = gains.critically_damped_gains(M, wn=args.wn)
    else:
        G = gains.critically_damped_gains(M, kp1=900.0 if args.kp1 is None else args.kp1)
    print(f"maximum inertia over {len(configs)} configurations ({args.config_set}, M from {source}):")
    for j in range(robot.dof):
        print(f"  joint {j + 1}: {M[j]:.4f} kg·m² at q = {np.round(arg[j], 3)}  ->  Kp {G.kp[j]:.2f}, Kd {G.kd[j]:.3f}")
    print(f"  ω_n = {G.wn:.3f} rad/s")
    out = {"max_inertia": M.tolist(), "argmax": arg.tolist(), "wn": G.wn, "kp": G.kp.tolist(), "kd": G.kd.tolist(),
           "ki": [args.ki] * robot.dof, "inertia_source": source, "configuration_set": args.config_set}
    args.out.mkdir(parents=True, exist_ok=True)
    if args.steps:
        limits = _limits(args, accel=args.step_accel)
        g = robot.gains
        sets = {"Table B.3": (g.kp, g.ki, g.kd), "eqs. 2.32-2.33": (G.kp, np.full(robot.dof, args.ki), G.kd)}
        results = {}
        try:
            with _bar(len(sets) * robot.dof, "step responses", args.quiet) as bar:
                for name, gs in sets.items():
                    results[name] = gains.step_report(arm, gs, amplitude=args.amplitude, limits=limits,
                                                      progress=bar.update)
        except IdentificationError as e:
            return _failed(args, "gains", e)
        for name, (ms, _) in results.items():
            print(gains.format_table(ms, name))
        out["steps"] = {name: [m.as_dict() for m in ms] for name, (ms, _) in results.items()}
        print(gains.plot_steps(results, args.out / "steps.png"))
    path = args.out / "gains.json"
    path.write_text(json.dumps(_jsonable(out), indent=2) + "\n")
    print(path)
    return 0


__all__ = ["add_commands"]
