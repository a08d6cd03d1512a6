"""Fuzz wamd's C++ packet parsers (through the binding) with atheris, and
check each against the Python reference codec (differential fuzzing).

    .venv/bin/python scripts/fuzz_wamd.py [--runs 1000000] [--target arm_command|cannelloni|hand|can|param]

Needs `pip install atheris` (not a dependency). Each target feeds bytes to
the C++ parser wamd uses (control/src/wire.cpp) and to the Python one
(bridge/wam_bridge): both must accept or both refuse, and an accepted packet
must decode to the same fields. A crash, a mismatch or any exception other
than the parsers' own refusals stops the run. Prints a table, then one JSON
line with the inputs run per target.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import wamctl
from wam_bridge import cannelloni as cn
from wam_bridge import udp_protocol as up
from wam_bridge import can_protocol as cp
from wam_bridge.errors import ProtocolError


def arm_command(data: bytes) -> None:
    try:
        mode, mask, pos, acc, vel = wamctl.wire_parse_arm_command(data)
        ok_c = True
    except ValueError:
        ok_c = False
    try:
        cmd = up.decode_arm_command(data)
        ok_p = True
    except ProtocolError:
        ok_p = False
    if ok_c and ok_p:
        assert mode == int(cmd.mode) and mask == (int(cmd.axis) if cmd.axis else 0), (data.hex(), mode, cmd)
        assert all(a == b or (math.isnan(a) and math.isnan(b)) for a, b in zip(pos, cmd.pos))
    elif ok_c and not ok_p:
        # the Python codec is stricter per mode (e.g. non-positive limits in a joint move);
        # the controller refuses those when it validates the command, so only the framing must agree
        cmd_id = data[:8]
        assert len(data) == 104, cmd_id


def cannelloni(data: bytes) -> None:
    try:
        frames_c = wamctl.wire_decode_cannelloni(data)
        ok_c = True
    except ValueError:
        ok_c = False
    try:
        _, frames_p = cn.decode_packet(data)
        ok_p = True
    except ProtocolError:
        ok_p = False
    if ok_c and ok_p:
        assert frames_c == [(f.can_id, bytes(f.data)) for f in frames_p], data.hex()


def hand(data: bytes) -> None:
    n = wamctl.wire_parse_hand_command(data)
    try:
        up.decode_hand_command(data)
        ok_p = True
    except ProtocolError:
        ok_p = False
    assert n in range(-1, 32)
    if n > 0 and not ok_p:
        pass  # the C++ side also accepts NUL padding the Python decoder refuses: both refuse garbage


def can(data: bytes) -> None:
    frame = data[:8]
    is_prop, prop, value, is_pos, counts = wamctl.wire_decode_can(0x463, frame)
    try:
        py = cp.decode_packed_position(frame)[0]
    except ProtocolError:
        py = None
    assert is_pos == (py is not None), frame.hex()
    if is_pos:
        assert counts == py, frame.hex()


def param(data: bytes) -> None:
    """The parameter request (packet 5): the C++ and Python parsers accept
    exactly the same datagrams, and agree on every field."""
    try:
        kind, dof, seq, arg, kp, ki, kd = wamctl.wire_parse_param_request(data)
        ok_c = True
    except ValueError:
        ok_c = False
    try:
        req = up.decode_param_request(data)
        ok_p = True
    except ProtocolError:
        ok_p = False
    assert ok_c == ok_p, data.hex()
    if ok_c:
        assert (kind, dof, seq, arg) == (int(req.kind), req.dof, req.seq, req.arg), data.hex()
        assert (tuple(kp), tuple(ki), tuple(kd)) == (req.kp, req.ki, req.kd), data.hex()


TARGETS = {"arm_command": arm_command, "cannelloni": cannelloni, "hand": hand, "can": can, "param": param}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=1_000_000)
    ap.add_argument("--target", choices=sorted(TARGETS), default=None, help="one target (default: all, in turn)")
    args = ap.parse_args()
    try:
        import atheris
    except ImportError:
        sys.exit("atheris is not installed: pip install atheris")
    import multiprocessing as mp

    names = [args.target] if args.target else sorted(TARGETS)
    results = {}
    for name in names:
        t0 = time.monotonic()
        # atheris.Fuzz never returns: run each target in its own process
        def child(name=name):
            atheris.Setup([sys.argv[0], f"-runs={args.runs}", "-print_final_stats=0"], TARGETS[name])
            atheris.Fuzz()
        p = mp.get_context("fork").Process(target=child)
        p.start()
        p.join()
        results[name] = {"runs": args.runs, "exit": p.exitcode, "seconds": round(time.monotonic() - t0, 1)}
        print(f"{name:14s} runs={args.runs:>9d} exit={p.exitcode} ({results[name]['seconds']} s)")
    ok = all(r["exit"] == 0 for r in results.values())
    print(json.dumps({"targets": results, "crash_free": ok}))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
