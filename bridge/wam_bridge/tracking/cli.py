"""``wam natnet-listen``: connect to a NatNet server (Motive, or the emulator
``wam natnet-emulate``) and print what it streams.

Example::

    wam natnet-listen --server 127.0.0.1 --unicast --count 5
"""

from __future__ import annotations

import sys

from .errors import TrackingError
from .natnet import NatNetClient, NatNetClientConfig


def _listen(args: argparse.Namespace) -> int:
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
    """Register ``natnet-listen``."""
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
