"""``wam calibrate``: the camera-to-robot calibration (thesis §3.2.3). ``--sim``
runs it against the D-H kinematics with marker noise; ``--wamd`` moves the
robot (or the emulated lab) through wamd and captures the markers from NatNet.
Both write the JSON record.

Examples::

    wam calibrate --sim --noise-mm 0.5 --seed 1 --out calib.json
    wam calibrate --wamd 127.0.0.1:20001 --natnet 127.0.0.1:1510 --unicast --out calib.json
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
from scipy.spatial.transform import Rotation

from wam_bridge.arm import WamdArm, WamdArmConfig
from wam_bridge.client import parse_address
from wam_bridge.errors import BridgeError
from wam_bridge.tracking.errors import TrackingError
from wam_bridge.tracking.frames import CameraConvention, invert_transform
from wam_bridge.tracking.natnet import NatNetClient, NatNetClientConfig
from wam_description.dh import DHChain

from .arm_moves import ArmMoveConfig, ArmMover
from .design import DESIGNS, design_by_name
from .errors import CalibrationError
from .procedure import run_calibration
from .sources import NatNetCalibrationSource, random_camera_pose, simulated_source


def _calibrate(args: argparse.Namespace) -> int:
    if args.sim == bool(args.wamd):
        print("wam calibrate: give exactly one of --sim (simulated captures) and --wamd HOST:PORT (the robot "
              "through wamd, markers from NatNet --natnet HOST:PORT)", file=sys.stderr)
        return 2
    if args.wamd:
        return _calibrate_robot(args)
    chain = DHChain.load(args.arm)
    design = design_by_name(args.design, chain.dof)
    rng = np.random.default_rng(args.seed)
    truth = random_camera_pose(rng, *args.camera_distance)
    source = simulated_source(design, chain, truth, noise_m=args.noise_mm * 1e-3, dropout=args.dropout,
                              reorder=not args.no_reorder, stray_points=args.stray, seed=args.seed)
    try:
        cal = run_calibration(source, design, chain, progress=not args.quiet)
    except CalibrationError as e:
        print(f"wam calibrate: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    path = cal.save(args.out)
    E = cal.Tcamwam @ invert_transform(truth)
    pos_err = np.linalg.norm(cal.Tcamwam[:3, 3] - truth[:3, 3])
    rot_err = Rotation.from_matrix(E[:3, :3]).magnitude()
    n_used = int(cal.observations[:, 2].sum()) if len(cal.observations) else 0
    print(f"design {design.name}: {len(cal.q)} configurations, {design.n_markers} markers, "
          f"{n_used} observations used; {source.description}")
    print(f"{'':28s}{'ours':>10s}{'thesis':>10s}")
    print(f"{'mean residual (mm)':28s}{cal.errmean * 1e3:10.3f}{1.3:10.1f}")
    print(f"{'max residual (mm)':28s}{cal.errmax * 1e3:10.3f}{4.0:10.1f}")
    print(f"{'position error (mm)':28s}{pos_err * 1e3:10.3f}{'':>10s}   (vs the simulated truth)")
    print(f"{'rotation error (deg)':28s}{math.degrees(rot_err):10.4f}{'':>10s}")
    print(f"{'1-sigma position (mm)':28s}{cal.std_position_m * 1e3:10.3f}{'':>10s}   (from the fit covariance)")
    print(f"saved {path}")
    return 0


def _calibrate_robot(args: argparse.Namespace) -> int:
    """§3.2.3 on the robot: wamd moves the arm along the design's arcs, the
    NatNet client captures the markers on links 1 and 3."""
    chain = DHChain.load(args.arm)
    design = design_by_name(args.design, chain.dof)
    try:
        nat_host, nat_port = parse_address(args.natnet)
        with WamdArm(WamdArmConfig(address=parse_address(args.wamd), tick_timeout_s=args.timeout)) as arm:
            mover = ArmMover(arm, ArmMoveConfig(speed=args.speed, accel=args.accel))
            with NatNetClient(NatNetClientConfig(server_address=nat_host, command_port=nat_port,
                                                 local_address=args.local, multicast=not args.unicast,
                                                 connect_timeout_s=args.timeout)) as nat:
                source = NatNetCalibrationSource(nat, mover, convention=args.convention, settle_s=args.settle,
                                                 frames=args.frames)
                cal = run_calibration(source, design, chain, progress=not args.quiet)
            arm.hold()
    except (CalibrationError, BridgeError, TrackingError) as e:
        print(f"wam calibrate: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    path = cal.save(args.out)
    print(f"design {design.name}: {len(cal.q)} configurations through wamd {args.wamd}, NatNet {args.natnet}")
    print(f"{'':28s}{'ours':>10s}{'thesis':>10s}")
    print(f"{'mean residual (mm)':28s}{cal.errmean * 1e3:10.3f}{1.3:10.1f}")
    print(f"{'max residual (mm)':28s}{cal.errmax * 1e3:10.3f}{4.0:10.1f}")
    print(f"{'1-sigma position (mm)':28s}{cal.std_position_m * 1e3:10.3f}{'':>10s}   (from the fit covariance)")
    print(f"saved {path}")
    return 0


def add_commands(subparsers) -> None:
    """Register ``calibrate``."""
    p = subparsers.add_parser("calibrate", help="camera-to-robot calibration (thesis §3.2.3)",
                              description="Fit T_base^camera and the marker offsets from marker arcs "
                                          "(thesis §3.2.3, eqs. 3.4-3.9) and save the calibration as JSON.")
    p.add_argument("--sim", action="store_true", help="generate the captures from the D-H kinematics and a random "
                                                      "true camera pose instead of the robot")
    p.add_argument("--wamd", default=None, metavar="HOST:PORT",
                   help="the robot: move the arm along the arcs through wamd at this address (with --natnet)")
    p.add_argument("--natnet", default="127.0.0.1:1510", metavar="HOST:PORT", help="NatNet server (with --wamd)")
    p.add_argument("--unicast", action="store_true", help="NatNet unicast (default multicast, Motive's default)")
    p.add_argument("--local", default="127.0.0.1", help="local interface for NatNet")
    p.add_argument("--convention", default=CameraConvention.MOTIVE_Y_UP.value,
                   choices=[c.value for c in CameraConvention], help="coordinates the NatNet server streams")
    p.add_argument("--speed", type=float, default=1.0, help="rad/s of the calibration moves (with --wamd)")
    p.add_argument("--accel", type=float, default=3.0, help="rad/s² of the calibration moves (with --wamd)")
    p.add_argument("--settle", type=float, default=0.3, help="s to wait at each configuration before capturing")
    p.add_argument("--frames", type=int, default=10, help="camera frames averaged per configuration")
    p.add_argument("--timeout", type=float, default=5.0, help="s to wait for wamd's feedback and NatNet")
    p.add_argument("--out", required=True, help="calibration JSON to write")
    p.add_argument("--noise-mm", type=float, default=0.5, help="marker noise, σ per axis (mm; default 0.5)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the camera pose and the noise")
    p.add_argument("--design", choices=sorted(DESIGNS), default="thesis",
                   help="configurations and markers: thesis (18 configurations, 5 markers), extended (68, 7), "
                        "dense (132, 7)")
    p.add_argument("--dropout", type=float, default=0.0, help="probability a marker is missed in a capture")
    p.add_argument("--stray", type=float, default=0.0, help="mean number of stray reflections per capture")
    p.add_argument("--no-reorder", action="store_true", help="keep the markers in order (default: shuffled)")
    p.add_argument("--arm", default="wam4", help="robot description (default wam4)")
    p.add_argument("--camera-distance", type=float, nargs=2, default=(0.5, 2.0), metavar=("MIN", "MAX"),
                   help="range of the robot base's distance from the camera origin (m)")
    p.set_defaults(func=_calibrate)
