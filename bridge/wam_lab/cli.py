"""``wam`` subcommands of the emulators: the emulated hardware of the test bed,
each behind its real protocol, from the command line.

* ``wam lab-emulate``: the whole lab on one MuJoCo scene (pucks on CAN, the
  hand on a pty, NatNet), optionally with wamd on it.
* ``wam emulate-pucks``: the WAM's pucks and safety module on a CAN bus,
  backed by the MuJoCo arm, for ``wamd`` or any host.
* ``wam hand-emulator``: the BarrettHand BH8-262 on a pseudo-terminal.
* ``wam hand-can-emulator``: the BH8-280's pucks 11-14 on a CAN bus.
* ``wam natnet-emulate``: a NatNet server streaming a demo scene over UDP.

Examples::

    wam lab-emulate --objects box cylinder --place box --wamd
    wam emulate-pucks --can cannelloni:127.0.0.1:20000:127.0.0.1:20001 --auto-activate
    wam emulate-pucks --compiled --can cannelloni:127.0.0.1:20000:127.0.0.1:20001   # wamemu
    wam hand-emulator --time-scale 1 --obstacle 1:60        # prints the pty path
    wam hand-can-emulator --bus cannelloni:127.0.0.1:20001 --obstacle 2:45
    wam natnet-emulate --unicast --port 1510 --duration 10
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time

import numpy as np

from wam_bridge.can_transport import open_bus
from wam_bridge.errors import BridgeError
from wam_bridge.hand.cli_args import parse_obstacle
from wam_bridge.stop_signal import StopSignal
from wam_bridge.tracking.frames import CameraConvention, apply_transform, make_transform
from wam_description.dh import DHChain
from wam_description.objects import OBJECTS
from wam_description.markers import THESIS_MARKER_LINKS, default_marker_offsets

from .compiled_emulator import CompiledPuckEmulator
from .errors import LabError
from .hand.can_emulator import CanHandEmulator, CanHandEmulatorConfig
from .hand.emulator import EmulatorConfig as HandEmulatorConfig
from .hand.emulator import HandEmulator
from .hand.firmware import FirmwareConfig
from .hand.model import KinematicHandConfig
from .lab import EmulatedLab, LabConfig
from .natnet_emulator import EmulatorConfig as NatNetConfig
from .natnet_emulator import NatNetEmulator, Scene, SceneRigidBody
from .process_proxy import ProcessOptions, freeze_after_start, schedule_as_emulator
from .puck_emulator import EmulatorConfig as PuckConfig
from .puck_emulator import PuckEmulator

say = logging.getLogger("wam").info   # status lines: the program's voice (wam_env.cli; --quiet hides them)


def _lab_emulate(args: argparse.Namespace) -> int:
    if args.place and args.place not in args.objects:
        print(f"wam lab-emulate: --place {args.place}: not in the scene's --objects ({' '.join(args.objects)})",
              file=sys.stderr)
        return 2
    cfg = LabConfig(objects=tuple(args.objects), natnet_port=args.natnet_port, natnet_multicast=args.multicast,
                    marker_noise_m=args.noise_mm * 1e-3, arm_markers=not args.no_arm_markers,
                    hand_link=args.hand_link, with_wamd=args.wamd,
                    wamd_listen=args.wamd_listen, seed=args.seed, host_paced=not args.wall_clock_physics)
    # as the tests' lab process: the emulated hardware answers on time under load
    realtime = schedule_as_emulator(ProcessOptions())
    try:
        with EmulatedLab(cfg) as lab:
            freeze_after_start()
            if args.place:
                lab.operator(args.place, lab._rng)
            a = lab.addresses()
            if args.json:
                print(json.dumps(a), flush=True)
            else:
                say(f"emulated lab running (Ctrl-C stops; {'SCHED_FIFO' if realtime else 'normal scheduling'})")
                print(f"  CAN for wamd    : --can {a['wamd_can']}")
                if "wamd" in a:
                    print(f"  wamd commands   : {a['wamd']}  (UDP, thesis B.4 packets)")
                print(f"  BarrettHand     : {a['hand_port']}  (serial, 9600 baud)")
                print(f"  NatNet server   : {a['natnet']}  ({a['natnet_mode']}, {a['natnet_convention']})")
                print(f"  objects         : {', '.join(a['objects'])}", flush=True)
            t_end = time.monotonic() + args.duration if args.duration > 0 else math.inf
            told = 0        # wamd's log lines already shown: its faults and refusals, where the operator looks
            try:
                while time.monotonic() < t_end:
                    lab.check()
                    if lab.wamd is not None:
                        lines = lab.wamd.stderr_lines[told:]
                        told += len(lines)
                        for line in lines:
                            print(line, file=sys.stderr, flush=True)
                    time.sleep(min(0.2, max(0.0, t_end - time.monotonic())))
            except KeyboardInterrupt:
                pass
    except LabError as e:
        print(f"wam lab-emulate: {e}", file=sys.stderr)
        return 1
    return 0


def _emulate_pucks(args) -> int:
    if args.compiled:
        return _emulate_pucks_compiled(args)
    try:
        bus = open_bus(args.can)
    except BridgeError as e:
        print(f"wam emulate-pucks: {e}", file=sys.stderr)
        return 2
    cfg = PuckConfig(arm=args.arm, motor_vers=args.motor_firmware, safety_vers=args.safety_firmware,
                         heartbeat_timeout_s=args.heartbeat_ms / 1e3, wake_time_s=args.wake_ms / 1e3,
                         auto_activate=args.auto_activate, zeroed=args.zeroed, held_until_active=args.held,
                         initial_q=args.initial_q, record=lambda text: say(f"event: {text}"),
                         host_paced_s=args.host_paced_ms / 1e3 if args.host_paced_ms > 0 else None)
    try:
        emu = PuckEmulator(bus, cfg)
    except (ValueError, BridgeError) as e:
        bus.shutdown()
        print(f"wam emulate-pucks: {e}", file=sys.stderr)
        return 2
    where = getattr(bus, "channel_info", args.can)
    say(f"emulating {args.arm} pucks 1-{emu.dof} and safety module 10 on {where}")
    try:
        with emu:
            _serve_with_status(emu, args)
    finally:
        bus.shutdown()
    return 0


def _emulate_pucks_compiled(args) -> int:
    """``--compiled``: the same arm served by wamemu (its events on stderr as "wamemu: ...")."""
    parts = args.can.split(":")
    if not ((parts[0] == "cannelloni" and len(parts) == 5) or (parts[0] == "socketcan" and len(parts) == 2)):
        print(f"wam emulate-pucks: --compiled needs --can cannelloni:BIND_HOST:BIND_PORT:PEER_HOST:PEER_PORT or "
              f"socketcan:IFACE, got {args.can!r}", file=sys.stderr)
        return 2
    cfg = PuckConfig(arm=args.arm, motor_vers=args.motor_firmware, safety_vers=args.safety_firmware,
                     heartbeat_timeout_s=args.heartbeat_ms / 1e3, wake_time_s=args.wake_ms / 1e3,
                     auto_activate=args.auto_activate, zeroed=args.zeroed, held_until_active=args.held,
                     initial_q=args.initial_q,
                     host_paced_s=args.host_paced_ms / 1e3 if args.host_paced_ms > 0 else None)
    try:
        emu = CompiledPuckEmulator(args.can, cfg, events_to_stderr=True).start()
    except (ValueError, LabError, BridgeError) as e:
        print(f"wam emulate-pucks: {e}", file=sys.stderr)
        return 2
    say(f"emulating {args.arm} pucks 1-{emu.dof} and safety module 10 on {args.can} (compiled, "
        f"{'real-time' if emu.realtime_granted else 'best-effort'} scheduling)")
    try:
        _serve_with_status(emu, args)
    finally:
        emu.stop()
    return 0


def _serve_with_status(emu, args) -> None:
    """Until Ctrl-C, SIGTERM or ``--duration``: a status line every ``--status`` seconds."""
    t0 = time.monotonic()
    next_status = t0 + args.status if args.status > 0 else float("inf")
    with StopSignal() as stop:
        while not stop.wait(0.05):
            now = time.monotonic()
            if args.duration > 0 and now - t0 >= args.duration:
                break
            if now >= next_status:
                s = emu.snapshot()
                say(f"status: t={s.sim_time:.1f}s safety={s.safety_mode.name} q={s.q.round(3).tolist()} "
                    f"position requests={s.position_requests} frames rx/tx={s.frames_rx}/{s.frames_tx}")
                next_status = now + args.status


def _hand_emulator(args: argparse.Namespace) -> int:
    inner = [None, None, None]
    for f, rad in args.obstacle or []:
        inner[f - 1] = rad
    model = KinematicHandConfig.from_description(inner_obstacle_rad=tuple(inner))
    cfg = HandEmulatorConfig(time_scale=args.time_scale, pace=not args.no_pace, link=args.link,
                             firmware=FirmwareConfig(initialized=args.initialized), model=model)
    with StopSignal() as stop, HandEmulator(cfg) as emu:
        print(emu.port, flush=True)
        print(f"BarrettHand BH8-262 emulator on {emu.port} (9600 baud after power-up); Ctrl-C to stop",
              file=sys.stderr, flush=True)
        stop.wait(args.duration)
    return 0


def _hand_can_emulator(args: argparse.Namespace) -> int:
    try:
        bus = open_bus(args.bus)
    except BridgeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        emu = CanHandEmulator(bus, CanHandEmulatorConfig(time_scale=args.time_scale, wake_time_s=args.wake_time,
                                                         initialized=args.initialized))
        for f, rad in args.obstacle or []:
            emu.set_obstacle(f, rad)
        with StopSignal() as stop, emu:
            print(getattr(bus, "channel", args.bus), flush=True)
            print(f"BH8-280 hand pucks 11-14 on {args.bus}; Ctrl-C to stop", file=sys.stderr, flush=True)
            stop.wait(args.duration)
    finally:
        bus.shutdown()
    return 0


def _demo_scene():
    chain = DHChain.load("wam4")
    offsets = default_marker_offsets(THESIS_MARKER_LINKS)
    q = np.zeros(chain.dof)
    robot_markers = np.array([apply_transform(chain.transform(q, k), s) for k, s in zip(THESIS_MARKER_LINKS, offsets)])
    cup = np.array([[0.03, 0.0, 0.0], [-0.015, 0.026, 0.0], [-0.015, -0.026, 0.02], [0.0, 0.0, 0.08]])

    def scene(t: float) -> Scene:
        a = 0.5 * t
        R = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
        T = make_transform(R, [0.6 + 0.1 * math.cos(a), 0.1 * math.sin(a), -0.3])
        return Scene([SceneRigidBody(1, "cup", T, cup)], robot_markers)

    return scene


def _natnet_emulate(args: argparse.Namespace) -> int:
    cfg = NatNetConfig(version=args.version, rate_hz=args.rate, address=args.address, command_port=args.port,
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
        say(f"sent {emu.frames_sent} frames ({emu.frames_dropped} dropped on purpose); requests {emu.requests}")
    return 0


def add_commands(subparsers) -> None:
    """Register ``lab-emulate``, ``emulate-pucks``, ``hand-emulator``,
    ``hand-can-emulator`` and ``natnet-emulate``."""
    p = subparsers.add_parser(
        "lab-emulate", help="run the emulated test bed (pucks on CAN, hand on a pty, NatNet) on one MuJoCo scene",
        description="One MuJoCo scene (arm, hand, table, objects) stepping in real time behind the real "
                    "protocols: the puck emulator on a cannelloni CAN tunnel for wamd, the BarrettHand "
                    "emulator on a pseudo-terminal, the NatNet emulator streaming the object and the "
                    "calibration markers. Prints the addresses, ports and pty path a client needs.")
    p.add_argument("--objects", nargs="+", default=["box"], choices=sorted(OBJECTS),
                   help="objects in the scene (default: box)")
    p.add_argument("--place", default=None, choices=sorted(OBJECTS),
                   help="put this object (one of --objects) on the table at start (default: none)")
    p.add_argument("--wamd", action="store_true", help="also start wamd on the lab's CAN bus")
    p.add_argument("--wamd-listen", default="127.0.0.1:0", help="wamd's UDP command address (port 0: a free one)")
    p.add_argument("--natnet-port", type=int, default=0, help="NatNet command port (0: a free one; Motive 1510)")
    p.add_argument("--multicast", action="store_true", help="stream NatNet by multicast (default unicast)")
    p.add_argument("--noise-mm", type=float, default=0.3, help="marker noise σ per axis (mm)")
    p.add_argument("--no-arm-markers", action="store_true", help="no calibration markers on links 1 and 3")
    p.add_argument("--hand-link", default=None, help="also make this symlink to the hand's pty")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--wall-clock-physics", action="store_true",
                   help="the arm's physics runs on the wall clock even when its host misses ticks (a real arm "
                        "under stale torques); default: it waits for the host, at most 1.5 periods")
    p.add_argument("--duration", type=float, default=0.0, help="seconds to run (0: until Ctrl-C)")
    p.add_argument("--json", action="store_true", help="print the addresses as one JSON line")
    p.set_defaults(func=_lab_emulate)

    p = subparsers.add_parser(
        "emulate-pucks", help="emulate the WAM's CAN pucks and safety module (MuJoCo arm)",
        description="Answer as the WAM's motor pucks (1-4 or 1-7) and safety module (node 10) on a CAN bus, "
                    "with the arm simulated in MuJoCo in real time. Prints the bus address, then a status "
                    "line every --status seconds. Ctrl-C or SIGTERM stops it.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--can", default="cannelloni:127.0.0.1:20000",
                   help="bus: cannelloni:BIND_HOST:BIND_PORT[:PEER_HOST:PEER_PORT] (port 0 = ephemeral; no peer = "
                        "answer whoever talks first), or INTERFACE:CHANNEL for any python-can interface, "
                        "e.g. socketcan:can0 or virtual:wam")
    p.add_argument("--arm", choices=("wam4", "wam7"), default="wam4", help="arm configuration")
    p.add_argument("--motor-firmware", type=int, default=162, metavar="VERS",
                   help="VERS the motor pucks report (and whose property ids they use)")
    p.add_argument("--safety-firmware", type=int, default=162, metavar="VERS", help="VERS of the safety module")
    p.add_argument("--heartbeat-ms", type=float, default=100.0,
                   help="safety heartbeat: fault after this long without a position request while active")
    p.add_argument("--wake-ms", type=float, default=300.0, help="a puck is silent this long after SET STAT=2")
    p.add_argument("--auto-activate", action="store_true",
                   help="press Shift+Activate at the first position request after the pucks are awake")
    p.add_argument("--zeroed", action="store_true", help="start with the arm zeroed (safety ZERO = 1)")
    p.add_argument("--held", action="store_true", help="hold the arm still until motor power first comes on")
    p.add_argument("--initial-q", type=float, nargs="+", metavar="RAD", help="start pose (default: home)")
    p.add_argument("--host-paced-ms", type=float, default=0.0, metavar="MS",
                   help="the powered arm's physics waits for a host that misses ticks, at most this long past the "
                        "last answered position request (1.5 of its periods, e.g. 3 at 500 Hz); 0 = the wall "
                        "clock, as a real arm")
    p.add_argument("--duration", type=float, default=0.0, help="seconds to run; 0 = until stopped")
    p.add_argument("--status", type=float, default=5.0, help="seconds between status lines; 0 = none")
    p.add_argument("--compiled", action="store_true",
                   help="serve with the compiled emulator (wamemu: real-time where permitted; --can must then be "
                        "cannelloni with its peer, or socketcan:IFACE)")
    p.set_defaults(func=_emulate_pucks)

    e = subparsers.add_parser(
        "hand-emulator", help="serve an emulated BarrettHand on a pseudo-terminal",
        description="Start a BarrettHand BH8-262 emulator (simulated hand, real serial protocol) on a pty. "
                    "Prints the device path on the first line of stdout; serves until Ctrl-C.")
    e.add_argument("--time-scale", type=float, default=1.0, help="simulated seconds per second for moves")
    e.add_argument("--obstacle", type=parse_obstacle, action="append",
                   help="FINGER:DEGREES: an object that stops that finger's inner link (repeatable)")
    e.add_argument("--link", help="also create this symlink to the pty (a stable path)")
    e.add_argument("--no-pace", action="store_true", help="do not hold bytes to the baud rate")
    e.add_argument("--initialized", action="store_true", help="start as if HI had already run")
    e.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    e.set_defaults(func=_hand_emulator)

    e = subparsers.add_parser(
        "hand-can-emulator", help="serve emulated BH8-280 hand pucks (11-14) on a CAN bus",
        description="Emulated BH8-280 pucks (simulated hand, real puck protocol) on a python-can bus. "
                    "Prints the bus channel on the first line of stdout; serves until Ctrl-C.")
    e.add_argument("--bus", required=True, help="INTERFACE:CHANNEL, e.g. cannelloni:127.0.0.1:20001")
    e.add_argument("--time-scale", type=float, default=1.0, help="simulated seconds per second")
    e.add_argument("--wake-time", type=float, default=0.3, help="seconds a puck is silent while waking")
    e.add_argument("--obstacle", type=parse_obstacle, action="append",
                   help="FINGER:DEGREES: an object that stops that finger's inner link (repeatable)")
    e.add_argument("--initialized", action="store_true", help="start as if HI had already run")
    e.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    e.set_defaults(func=_hand_can_emulator)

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
    p.set_defaults(func=_natnet_emulate)
