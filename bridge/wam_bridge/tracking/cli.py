"""``wam`` subcommands of the tracking and calibration side.

``add_commands(subparsers)`` adds:

* ``calibrate``: camera-to-robot calibration (thesis §3.2.3); ``--sim`` runs it
  against the D-H kinematics with marker noise and writes the JSON record.
* ``natnet-emulate``: a NatNet server streaming a demo scene over UDP.
* ``natnet-listen``: connect to a NatNet server and print what it streams.

Examples::

    wam calibrate --sim --noise-mm 0.5 --seed 1 --out calib.json
    wam natnet-emulate --unicast --port 1510 --duration 10
    wam natnet-listen --server 127.0.0.1 --unicast --count 5
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np


def _calibrate(args: argparse.Namespace) -> int:
    from scipy.spatial.transform import Rotation

    from ..calibration import (CalibrationError, DHChain, design_by_name, random_camera_pose, run_calibration,
                               simulated_source)
    from .frames import invert_transform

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
    from ..calibration import (ArmMoveConfig, CalibrationError, DHChain, NatNetCalibrationSource, WamdArmMover,
                               design_by_name, run_calibration)
    from ..client import ClientConfig, WamUdpClient, parse_address
    from ..errors import BridgeError
    from ..udp_protocol import ArmCommand
    from .errors import TrackingError
    from .natnet import NatNetClient, NatNetClientConfig

    chain = DHChain.load(args.arm)
    design = design_by_name(args.design, chain.dof)
    try:
        nat_host, nat_port = parse_address(args.natnet)
        with WamUdpClient(ClientConfig(controller=parse_address(args.wamd))) as client:
            client.send_arm_command(ArmCommand.hold())
            if not client.wait_for(1, args.timeout):
                print(f"wam calibrate: no feedback from wamd at {args.wamd} within {args.timeout:g} s (is it running, "
                      f"and this host one of its --peers?)", file=sys.stderr)
                return 1
            mover = WamdArmMover(client, ArmMoveConfig(speed=args.speed, accel=args.accel))
            with NatNetClient(NatNetClientConfig(server_address=nat_host, command_port=nat_port,
                                                 local_address=args.local, multicast=not args.unicast,
                                                 connect_timeout_s=args.timeout)) as nat:
                source = NatNetCalibrationSource(nat, mover, convention=args.convention, settle_s=args.settle,
                                                 frames=args.frames)
                cal = run_calibration(source, design, chain, progress=not args.quiet)
            client.send_arm_command(ArmCommand.hold())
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


def _demo_scene():
    from ..calibration import DHChain, default_marker_offsets, thesis_design
    from ..tracking.frames import apply_transform, make_transform
    from .natnet_emulator import Scene, SceneRigidBody

    chain = DHChain.load("wam4")
    design = thesis_design()
    offsets = default_marker_offsets(design.marker_links)
    q = np.zeros(chain.dof)
    robot_markers = np.array([apply_transform(chain.transform(q, k), s) for k, s in zip(design.marker_links, offsets)])
    cup = np.array([[0.03, 0.0, 0.0], [-0.015, 0.026, 0.0], [-0.015, -0.026, 0.02], [0.0, 0.0, 0.08]])

    def scene(t: float) -> Scene:
        a = 0.5 * t
        R = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
        T = make_transform(R, [0.6 + 0.1 * math.cos(a), 0.1 * math.sin(a), -0.3])
        return Scene([SceneRigidBody(1, "cup", T, cup)], robot_markers)

    return scene


def _emulate(args: argparse.Namespace) -> int:
    from .natnet_emulator import EmulatorConfig, NatNetEmulator

    cfg = EmulatorConfig(version=args.version, rate_hz=args.rate, address=args.address, command_port=args.port,
                         data_port=args.data_port, multicast=not args.unicast, multicast_group=args.group,
                         multicast_interface=args.address, convention=args.convention,
                         marker_noise_m=args.noise_mm * 1e-3, marker_dropout=args.dropout,
                         frame_drop=args.frame_drop, seed=args.seed)
    with NatNetEmulator(_demo_scene(), cfg) as emu:
        host, port = emu.command_address
        mode = "unicast" if args.unicast else f"multicast {args.group}:{args.data_port}"
        print(f"NatNet {emu.version} emulator on {host}:{port} ({mode}, {args.rate:g} Hz); Ctrl-C stops",
              flush=True)
        t_end = time.monotonic() + args.duration if args.duration > 0 else math.inf
        try:
            while time.monotonic() < t_end:
                time.sleep(min(0.2, max(0.0, t_end - time.monotonic())))
        except KeyboardInterrupt:
            pass
        print(f"sent {emu.frames_sent} frames ({emu.frames_dropped} dropped on purpose); requests {emu.requests}")
    return 0


def _listen(args: argparse.Namespace) -> int:
    from .errors import TrackingError
    from .natnet import NatNetClient, NatNetClientConfig

    cfg = NatNetClientConfig(server_address=args.server, command_port=args.port, local_address=args.local,
                             multicast=not args.unicast, version=args.version, connect_timeout_s=args.timeout)
    try:
        with NatNetClient(cfg) as client:
            info = client.server_info
            if info:
                print(f"server {info.application_name!r} {'.'.join(map(str, info.application_version))}, "
                      f"NatNet {info.natnet_version}")
            try:
                models = client.wait_for_model_definitions(args.timeout)
                for rb in models.rigid_bodies:
                    print(f"  rigid body {rb.id} {rb.name!r}: {len(rb.marker_offsets)} markers")
            except TrackingError as e:
                print(f"  no model definitions: {e}")
            last = None
            for _ in range(args.count):
                f = client.wait_for_frame(after=last, timeout=args.timeout)
                last = f.frame_number
                bodies = " ".join(f"[{rb.id} {'ok' if rb.tracking_valid else '--'} "
                                  f"{rb.position[0]:+.3f} {rb.position[1]:+.3f} {rb.position[2]:+.3f}]"
                                  for rb in f.rigid_bodies)
                print(f"frame {f.frame_number} t={f.suffix.timestamp:.3f}s markers={len(f.labeled_markers)} {bodies}")
            s = client.stats
            print(f"{s.frames} frames, {s.malformed} malformed, unknown rigid bodies {sorted(s.unknown_rigid_body_ids)}")
    except TrackingError as e:
        print(f"wam natnet-listen: {e}", file=sys.stderr)
        return 1
    return 0


def add_commands(subparsers) -> None:
    """Register ``calibrate``, ``natnet-emulate`` and ``natnet-listen``."""
    from ..calibration.design import DESIGNS
    from .frames import CameraConvention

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
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_calibrate)

    p = subparsers.add_parser("natnet-emulate", help="stream a demo scene as a NatNet server",
                              description="NatNet server emulator (a rigid body and the calibration markers).")
    p.add_argument("--version", default="4.1", help="NatNet bitstream version (3.0, 3.1, 4.0, 4.1, 4.2)")
    p.add_argument("--rate", type=float, default=100.0, help="frame rate (Hz, default 100)")
    p.add_argument("--address", default="127.0.0.1", help="address to serve on")
    p.add_argument("--port", type=int, default=1510, help="command port (default 1510)")
    p.add_argument("--data-port", type=int, default=1511, help="multicast data port (default 1511)")
    p.add_argument("--group", default="239.255.42.99", help="multicast group")
    p.add_argument("--unicast", action="store_true", help="unicast to connected clients instead of multicast")
    p.add_argument("--convention", default=CameraConvention.MOTIVE_Y_UP.value,
                   choices=[c.value for c in CameraConvention], help="coordinates streamed")
    p.add_argument("--noise-mm", type=float, default=0.2, help="marker noise σ (mm)")
    p.add_argument("--dropout", type=float, default=0.0, help="per-marker occlusion probability")
    p.add_argument("--frame-drop", type=float, default=0.0, help="probability a frame is not sent")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--duration", type=float, default=0.0, help="seconds to run (0: until Ctrl-C)")
    p.set_defaults(func=_emulate)

    p = subparsers.add_parser("natnet-listen", help="print what a NatNet server streams",
                              description="Connect to a NatNet server (Motive or the emulator) and print frames.")
    p.add_argument("--server", default="127.0.0.1", help="server address")
    p.add_argument("--port", type=int, default=1510, help="server command port")
    p.add_argument("--local", default="127.0.0.1", help="local interface address")
    p.add_argument("--unicast", action="store_true", help="unicast (default multicast)")
    p.add_argument("--version", default=None, help="force the NatNet version instead of SERVERINFO's")
    p.add_argument("--count", type=int, default=10, help="frames to print")
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for the server / each frame")
    p.set_defaults(func=_listen)
