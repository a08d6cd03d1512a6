"""`wam` subcommands of the core package: `demo`, `model`."""

from __future__ import annotations

import argparse
import logging
import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
from scipy.spatial.transform import Rotation

from wam_description import load
from wam_description.mjcf import to_mjcf
from wam_description.objects import OBJECTS
from wam_description.objects.library import catalogue, catalogue_markdown
from wam_description.urdf import to_urdf
from wam_gad import RecordEpisodes
from wam_gad.db import Database
from wam_gad.rerun_log import RerunLogger
from wam_gad.viewer import NO_DISPLAY, has_display, rerun_executable

from .scripted import ScriptedGrasp
from .sim import SimArm, SimConfig

say = logging.getLogger("wam").info   # status lines: the program's voice (wam_env.cli; --quiet hides them)


def add_commands(sub: argparse._SubParsersAction) -> None:
    g = sub.add_parser("demo", help="a scripted grasp episode in simulation, recorded to the database and to Rerun",
                       description="Run one scripted grasp episode on WAMGrasp-v0 (the compiled controller under "
                                   "MuJoCo, tracked object from simulated motion capture), record it to the grasp "
                                   "database (embedded SQLite by default, or --db URL) and to a Rerun .rrd file.")
    g.add_argument("--out", type=Path, default=Path("out"), help="directory for the .rrd (default: out/)")
    g.add_argument("--db", default=None, help="database URL or path (default: WAM_GAD_URL or the embedded SQLite)")
    g.add_argument("--object", default="box", choices=list(OBJECTS), metavar="NAME",
                   help="the object to grasp, one of the library's (`wam objects` lists them)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--spawn", action="store_true", help="then open the recording in a Rerun viewer window")
    g.set_defaults(func=grasp_demo)
    p = sub.add_parser("tracking-demo", help="the thesis's Section 2.5 moves on the simulated WAM, with a plot",
                       description="Run the compiled controller on the simulated 4-DOF WAM (MuJoCo, all "
                                   "disturbances on): a joint move, a via-point blend and a Cartesian straight line; "
                                   "prints tracking errors and saves a plot.")
    p.add_argument("--out", type=Path, default=Path("out"), help="directory for the plot (default: out/)")
    p.add_argument("--arm", default="wam4", choices=["wam4", "wam7"])
    p.set_defaults(func=demo)
    m = sub.add_parser("model", help="export the generated URDF / MJCF of the robot description",
                       description="Write the URDF and MJCF generated from control/python/wam_description/wam.toml.")
    m.add_argument("--arm", default="wam4", choices=["wam4", "wam7"])
    m.add_argument("--out", type=Path, default=Path("out"))
    m.set_defaults(func=export_model)
    o = sub.add_parser("objects", help="the object library: sizes, masses, sources; thumbnails",
                       description="List the graspable objects (wam_description.objects; issue 18): shape family, "
                                   "size, convex parts, density, nominal mass and the range drawn per episode, "
                                   "what each is and where its numbers come from. --thumbnails renders each on "
                                   "the table (MuJoCo, offscreen) with a contact sheet objects.png.")
    o.add_argument("--format", choices=["text", "markdown", "json"], default="text",
                   help="a table, the Markdown of the library's README, or one JSON object per line")
    o.add_argument("--thumbnails", type=Path, default=None, metavar="DIR",
                   help="also write DIR/NAME.png for each object and DIR/objects.png (default: none)")
    o.add_argument("--size", type=int, default=240, help="thumbnail size in pixels")
    o.set_defaults(func=list_objects)


def grasp_demo(args: argparse.Namespace) -> int:
    """`make demo`: one scripted grasp, recorded to the database and to Rerun."""
    if args.spawn and not has_display():
        print(f"wam demo: --spawn opens a viewer window, and {NO_DISPLAY}; the recording is saved anyway: "
              "look at it with `wam view FILE.rrd`", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    db = Database(args.db)
    rrd = args.out / f"demo_grasp_{args.object}_seed{args.seed}.rrd"
    logger = RerunLogger.save(rrd)
    env = gym.make("WAMGrasp-v0", objects=(args.object,))
    policy = ScriptedGrasp(env)
    env = RecordEpisodes(env, db, experiment_type="scripted-grasp", description="make demo: scripted grasp",
                         policy="scripted", object=args.object, rerun=logger)
    obs, info = env.reset(seed=args.seed)
    policy.reset(info)
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        steps += 1
        if terminated or truncated:
            break
    experiment = getattr(env, "experiment_id", None)
    env.close()
    summary = {"success": bool(info.get("is_success", False)), "steps": steps, "object": args.object,
               "experiment_id": experiment, "database": db.display_url,     # no password in what is printed
               "rrd": str(rrd)}
    say(f"scripted grasp of the {args.object}: {'success' if summary['success'] else 'failure'} in {steps} steps; "
          f"recorded as experiment {experiment} in {summary['database']}; look at it with: wam view {rrd}")
    print(json.dumps(summary))
    if args.spawn:
        subprocess.Popen([str(rerun_executable()), str(rrd)], start_new_session=True)
    return 0


def list_objects(args: argparse.Namespace) -> int:
    """`wam objects`: the library's provenance table, and thumbnails."""
    rows = catalogue()
    if args.format == "markdown":
        print(catalogue_markdown(), end="")
    elif args.format == "json":
        for r in rows:
            print(json.dumps(r))
    else:
        print(f"{'object':14s} {'family':6s} {'size (mm)':>17s} {'parts':>5s} {'kg/m³':>9s} {'mass g':>7s}  what it is")
        for r in rows:
            size = "×".join(f"{x:g}" for x in r["size_mm"])
            rho = r["density_text"]
            print(f"{r['name']:14s} {r['family']:6s} {size:>17s} {r['parts']:5d} {rho:>9s} {r['mass_g']:7g}  "
                  f"{r['description']}")
    if args.thumbnails is not None:
        if args.size < 32:
            raise SystemExit(f"wam objects: --size must be at least 32 pixels, got {args.size}")
        from .object_thumbnails import write_thumbnails
        say(f"rendering {len(rows)} thumbnails into {args.thumbnails}/ ...")
        paths = write_thumbnails(args.thumbnails, size=args.size)
        say(f"wrote {len(paths) - 1} thumbnails and the contact sheet {paths[-1]}")
    return 0


def export_model(args: argparse.Namespace) -> int:
    robot = load(args.arm)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, text in ((f"{args.arm}.urdf", to_urdf(robot)), (f"{args.arm}_full.urdf", to_urdf(robot, hand="full")),
                       (f"{args.arm}.xml", to_mjcf(robot))):
        (args.out / name).write_text(text)
        print(args.out / name)
    return 0


def demo(args: argparse.Namespace) -> int:
    arm = SimArm(SimConfig(arm=args.arm, inertia_ff=True, friction_comp=True, coriolis_comp=True))
    q0 = np.zeros(arm.dof)
    q0[1], q0[3] = 0.4, 1.6
    arm.reset(q0)
    logs = [arm.run(0.5)]
    target = q0.copy()
    target[0] += 1.0
    arm.controller.move_joints(target, [0.5] + [1.0] * (arm.dof - 1), [1.0] * arm.dof)  # Fig. 2.10
    logs.append(arm.run(3.0))
    vias = np.array([target + d for d in ([0, -0.3, 0.3, -0.3] + [0] * (arm.dof - 4),
                                          [-0.5, -0.5, 0.0, 0.3] + [0] * (arm.dof - 4))])
    arm.controller.move_joints(vias, [0.6] * arm.dof, [1.0] * arm.dof, True)  # blended via points
    logs.append(arm.run(3.5))
    p, R = arm.tool_pose(arm.plant.measure())
    axis = 0 if arm.dof < 6 else -1
    arm.controller.move_cartesian(p + [0.15, 0, 0], Rotation.from_matrix(R).as_rotvec(), axis, 0.2, 0.2, 0.5, 0.5)
    logs.append(arm.run(2.5))
    log = {k: np.concatenate([l[k] for l in logs]) for k in logs[0]}
    e = np.abs(log["q"] - log["q_des"])
    summary = {"ticks": int(len(log["t"])), "sim_seconds": float(log["t"][-1]),
               "pos_err_max_rad": float(e.max()), "pos_err_mean_rad": float(e.mean()),
               "faults": int(log["faults"].max())}
    args.out.mkdir(parents=True, exist_ok=True)
    png = args.out / "demo_tracking.png"
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(arm.dof, 2, figsize=(11, 2.2 * arm.dof), sharex=True)
        for j in range(arm.dof):
            axes[j, 0].plot(log["t"], log["q_des"][:, j], label="q_des")
            axes[j, 0].plot(log["t"], log["q"][:, j], "--", label="q")
            axes[j, 0].set_ylabel(f"joint {j + 1} (rad)")
            axes[j, 1].plot(log["t"], log["qd_des"][:, j], label="qd_des")
            axes[j, 1].plot(log["t"], log["qd_est"][:, j], lw=0.6, label="qd (estimated)")
        axes[0, 0].legend(); axes[0, 1].legend()
        axes[-1, 0].set_xlabel("t (s)"); axes[-1, 1].set_xlabel("t (s)")
        fig.tight_layout()
        fig.savefig(png, dpi=90)
        summary["plot"] = str(png)
    except ModuleNotFoundError:
        summary["plot"] = None
    say(f"controller on the simulated {args.arm}: {summary['ticks']} ticks at 500 Hz, "
          f"max |q - q_des| = {summary['pos_err_max_rad']:.5f} rad, faults = {summary['faults']}")
    print(json.dumps(summary))
    return 0 if summary["faults"] == 0 else 1
