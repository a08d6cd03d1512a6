"""Fuzzing harness for every wire parser in ``wam_bridge``.

Each target is an atheris/libFuzzer-style ``TestOneInput(data: bytes)``: it
feeds the bytes to one parser and accepts only two outcomes, a value or a
``ProtocolError`` subclass. Anything else escaping (IndexError, struct.error,
OverflowError, ...) is a bug the fuzzer reports as a crash. A parsed value
must also survive a round trip (encode, decode again, compare), so a parser
that accepts what its encoder cannot reproduce is caught too.

Run one target under atheris (not a dependency; ``pip install atheris``)::

    python -m wam_bridge.fuzz_targets arm_command --write-seeds corpus/arm_command
    python -m wam_bridge.fuzz_targets arm_command -runs=1000000 corpus/arm_command

or, without atheris, a bounded deterministic random/mutation run::

    python -m wam_bridge.fuzz_targets arm_command --random 100000

``TARGETS`` maps names to the functions; ``SEEDS`` gives each a few valid
inputs to start mutating from.
"""

from __future__ import annotations

import argparse
import random
import struct
import sys
from typing import Callable

from . import can_protocol as cp
from . import cannelloni
from . import udp_protocol as up
from .errors import ProtocolError


def _arm_command(data: bytes) -> None:
    cmd = up.decode_arm_command(data)
    assert up.decode_arm_command(up.encode_arm_command(cmd)) == cmd


def _arm_feedback(data: bytes) -> None:
    fb = up.decode_arm_feedback(data)
    assert up.decode_arm_feedback(up.encode_arm_feedback(fb)) == fb


def _hand_command(data: bytes) -> None:
    cmd = up.decode_hand_command(data)
    assert up.decode_hand_command(up.encode_hand_command(cmd)) == cmd


def _rich_feedback(data: bytes) -> None:
    fb = up.decode_rich_feedback(data)
    assert up.decode_rich_feedback(up.encode_rich_feedback(fb)) == fb


def _param_request(data: bytes) -> None:
    req = up.decode_param_request(data)
    assert up.decode_param_request(up.encode_param_request(req)) == req


def _param_reply(data: bytes) -> None:
    rep = up.decode_param_reply(data)
    assert up.decode_param_reply(up.encode_param_reply(rep)) == rep


def _feedback(data: bytes) -> None:
    up.decode_feedback(data)


def _property_frame(data: bytes) -> None:
    op = cp.decode_property(data)
    if isinstance(op, cp.PropertyGet):
        assert cp.decode_property(cp.encode_get(op.prop)) == op
    else:
        assert cp.decode_property(cp.encode_set(op.prop, op.value, width=op.width)) == op


def _packed_position(data: bytes) -> None:
    p, s = cp.decode_packed_position(data)
    assert cp.decode_packed_position(cp.encode_packed_position(p, s)) == (p, s)


def _packed_torques(data: bytes) -> None:
    prop, slots = cp.decode_packed_torques(data)
    assert all(-8192 <= v <= 8191 for v in slots)
    if all(abs(v) <= cp.MAX_PUCK_TORQUE for v in slots):
        assert cp.decode_packed_torques(cp.encode_packed_torques(prop, list(slots))) == (prop, slots)


def _can_frame(data: bytes) -> None:
    """A whole puck frame as a receiver dispatches it: 2 bytes of id (LE),
    then up to 8 data bytes, parsed by what the id says it is."""
    if len(data) < 2:
        raise ProtocolError("need 2 id bytes")
    can_id = int.from_bytes(data[:2], "little")
    frame = cp.Frame(can_id, data[2:])
    addr = frame.address
    if addr.is_group and addr.to == cp.Group.POSITION_REPLY:
        cp.decode_packed_position(frame.data)
    elif addr.is_group and addr.to in (cp.Group.TORQUE_LOWER, cp.Group.TORQUE_UPPER) and len(frame.data) == 8:
        cp.decode_packed_torques(frame.data)
    else:
        cp.decode_property(frame.data)


def _cannelloni_packet(data: bytes) -> None:
    seq, frames = cannelloni.decode_packet(data)
    assert cannelloni.decode_packet(cannelloni.encode_packet(frames, seq)) == (seq, frames)


def _guard(parser: Callable[[bytes], None]) -> Callable[[bytes], None]:
    def TestOneInput(data: bytes) -> None:  # noqa: N802 (the libFuzzer name)
        try:
            parser(data)
        except ProtocolError:
            pass

    TestOneInput.__name__ = f"TestOneInput_{parser.__name__.lstrip('_')}"
    TestOneInput.__doc__ = parser.__doc__
    return TestOneInput


_PARSERS: dict[str, Callable[[bytes], None]] = {
    "arm_command": _arm_command,
    "arm_feedback": _arm_feedback,
    "hand_command": _hand_command,
    "rich_feedback": _rich_feedback,
    "param_request": _param_request,
    "param_reply": _param_reply,
    "feedback": _feedback,
    "property_frame": _property_frame,
    "packed_position": _packed_position,
    "packed_torques": _packed_torques,
    "can_frame": _can_frame,
    "cannelloni_packet": _cannelloni_packet,
}
TARGETS: dict[str, Callable[[bytes], None]] = {name: _guard(fn) for name, fn in _PARSERS.items()}


def _seeds() -> dict[str, list[bytes]]:
    fb = up.ArmFeedback(block=1, qdes=(0, -2, 0, 3.13), qddes=(0,) * 4, q=(0, -2, 0, 3.13), qd=(0,) * 4,
                        tau=(0, 12, 0, -5))
    rich = up.RichFeedback(block=2, dof=4, mode=up.WireMode.JOINT, q=(0,) * 4, qd=(0,) * 4, tau=(0,) * 4,
                           qdes=(0,) * 4, qddes=(0,) * 4, hand_q=(0.1, 0.1, 0.1, 0))
    reply = up.ParamReply(kind=up.ParamKind.SET_GAINS, seq=1, dof=4, accepted=True, block=10,
                          kp=(900,) * 4, ki=(0,) * 4, kd=(10,) * 4)
    refused = up.ParamReply(kind=up.ParamKind.SET_GAINS, seq=2, dof=4, accepted=False, block=11,
                            kp=(900,) * 4, ki=(0,) * 4, kd=(10,) * 4, reason="gains: a gain is above its maximum")
    return {
        "arm_command": [up.encode_arm_command(up.ArmCommand.joint_move((0, -2, 0, 3.13), (1,) * 4, (1,) * 4)),
                        up.encode_arm_command(up.ArmCommand.cartesian_move("z", 0.4, (0, 3.1, 0), 0.1, 0.5, 1, 1)),
                        up.encode_arm_command(up.ArmCommand.hold())],
        "arm_feedback": [up.encode_arm_feedback(fb)],
        "hand_command": [up.encode_hand_command("GM 1000")],
        "rich_feedback": [up.encode_rich_feedback(rich)],
        "param_request": [up.encode_param_request(up.ParamRequest.set_gains((900, 2500, 600, 500), (1250,) * 4,
                                                                            (10, 20, 10, 2.5), seq=1)),
                          up.encode_param_request(up.ParamRequest.rich_feedback(True, seq=2)),
                          up.encode_param_request(up.ParamRequest.query_gains(seq=3))],
        "param_reply": [up.encode_param_reply(reply), up.encode_param_reply(refused)],
        "feedback": [up.encode_arm_feedback(fb), up.encode_rich_feedback(rich), up.encode_param_reply(reply)],
        "property_frame": [bytes([171, 0, 160, 15]), bytes([48]), cp.encode_set(48, -123456)],
        "packed_position": [cp.encode_packed_position(-36832), cp.encode_packed_position(5, -7)],
        "packed_torques": [cp.encode_packed_torques(42, [100, -200, 8191, -8191])],
        "can_frame": [struct.pack("<H", 0x400) + bytes([171, 0, 160, 15]),
                      struct.pack("<H", 0x463) + cp.encode_packed_position(100),
                      struct.pack("<H", 0x401) + cp.encode_packed_torques(42, [1, 2, 3, 4])],
        "cannelloni_packet": [cannelloni.encode_packet([cannelloni.TunnelFrame(0x400, bytes([171, 0, 160, 15]))], 1),
                              cannelloni.encode_packet([cannelloni.TunnelFrame(0x12345, bytes(12), extended=True,
                                                                               fd=True)], 2)],
    }


SEEDS = _seeds()


def mutate(rng: random.Random, data: bytes) -> bytes:
    """One random mutation (flip, set, insert, delete, splice of a double)."""
    b = bytearray(data)
    op = rng.randrange(6)
    if op == 0 and b:
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
    elif op == 1 and b:
        b[rng.randrange(len(b))] = rng.choice([0, 0xFF, 0x7F, 0x80, rng.randrange(256)])
    elif op == 2:
        b.insert(rng.randrange(len(b) + 1), rng.randrange(256))
    elif op == 3 and b:
        del b[rng.randrange(len(b))]
    elif op == 4 and len(b) >= 8:
        i = rng.randrange(len(b) - 7)
        b[i:i + 8] = struct.pack("<d", rng.choice([float("nan"), float("inf"), -float("inf"), -0.0, 1e308,
                                                   5e-324, 9.0, 17.0, 25.0, 7.0, 8.0, 255.0, 256.0]))
    else:
        b = bytearray(rng.randbytes(rng.randrange(0, 2 * max(len(b), 8))))
    return bytes(b)


def run_random(name: str, n: int, seed: int = 0) -> int:
    """Feed ``n`` inputs (mutations of the seeds, and pure random bytes) to
    one target; returns how many parsed successfully. Any non-ProtocolError
    propagates."""
    rng = random.Random(seed)
    parser = _PARSERS[name]
    corpus = list(SEEDS[name])
    ok = 0
    for _ in range(n):
        data = mutate(rng, rng.choice(corpus))
        for _ in range(rng.randrange(3)):
            data = mutate(rng, data)
        try:
            parser(data)
        except ProtocolError:
            continue
        ok += 1
        if len(corpus) < 256:
            corpus.append(data)  # a valid input: mutate around it too
    return ok


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m wam_bridge.fuzz_targets",
                                description="Fuzz one wam_bridge parser (atheris if installed, else random).")
    p.add_argument("target", choices=sorted(TARGETS))
    p.add_argument("--random", type=int, metavar="N", help="run N random/mutated inputs without atheris")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--write-seeds", metavar="DIR", help="write the target's seed inputs into DIR (a libFuzzer corpus)")
    args, rest = p.parse_known_args(argv)
    if args.write_seeds:
        import pathlib
        d = pathlib.Path(args.write_seeds)
        d.mkdir(parents=True, exist_ok=True)
        for i, data in enumerate(SEEDS[args.target]):
            (d / f"seed{i}").write_bytes(data)
        print(f"{len(SEEDS[args.target])} seeds written to {d}")
        return 0
    if args.random is not None:
        ok = run_random(args.target, args.random, args.seed)
        print(f"{args.target}: {args.random} inputs, no crash; {ok} parsed and round-tripped")
        return 0
    try:
        import atheris
    except ImportError:
        print("atheris is not installed; use --random N, or pip install atheris", file=sys.stderr)
        return 2
    # Coverage feedback over everything imported (the parsers included). It
    # takes about a minute to instrument numpy & co. at start-up; instrumenting
    # only wam_bridge by re-importing it under atheris.instrument_imports()
    # gave no coverage counters in atheris 3.0.
    atheris.instrument_all()
    atheris.Setup([sys.argv[0], *rest], TARGETS[args.target])
    atheris.Fuzz()
    return 0


if __name__ == "__main__":
    sys.exit(main())
