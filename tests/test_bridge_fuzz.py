"""Robustness of every wire parser: arbitrary and mutated bytes produce a
value or a ProtocolError subclass, never another exception, and whatever
parses round-trips (the ``fuzz_targets`` harness, driven by Hypothesis and
by a bounded deterministic mutation run). Longer atheris runs use the same
targets: ``python -m wam_bridge.fuzz_targets NAME -runs=1000000``."""

from __future__ import annotations

import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wam_bridge import fuzz_targets
from wam_bridge.errors import ProtocolError
from wam_bridge.udp_protocol import ARM_COMMAND_SIZE, decode_arm_command

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
NAMES = sorted(fuzz_targets.TARGETS)


def test_every_parser_has_a_target_and_seeds():
    assert set(NAMES) == {"arm_command", "arm_feedback", "hand_command", "rich_feedback", "param_request",
                          "param_reply", "feedback",
                          "property_frame", "packed_position", "packed_torques", "can_frame", "cannelloni_packet"}
    for name in NAMES:
        assert fuzz_targets.SEEDS[name]
        for seed in fuzz_targets.SEEDS[name]:
            fuzz_targets._PARSERS[name](seed)  # seeds are valid inputs


@pytest.mark.parametrize("name", NAMES)
@FAST
@given(data=st.binary(max_size=700))
def test_arbitrary_bytes(name, data):
    fuzz_targets.TARGETS[name](data)


@pytest.mark.parametrize("name", NAMES)
@FAST
@given(st.data())
def test_mutated_valid_inputs(name, data):
    seed = data.draw(st.sampled_from(fuzz_targets.SEEDS[name]))
    b = bytearray(seed)
    for _ in range(data.draw(st.integers(1, 4))):
        if b and data.draw(st.booleans()):
            i = data.draw(st.integers(0, len(b) - 1))
            b[i] = data.draw(st.integers(0, 255))
        else:
            i = data.draw(st.integers(0, len(b)))
            b[i:i] = data.draw(st.binary(min_size=0, max_size=3)) if data.draw(st.booleans()) else b""
            if b and data.draw(st.booleans()):
                del b[data.draw(st.integers(0, len(b) - 1))]
    fuzz_targets.TARGETS[name](bytes(b))


@FAST
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=13, max_size=13))
def test_arm_command_of_any_13_doubles(values):
    """Any 104 bytes of doubles decode or raise a ProtocolError, and a
    decoded command has a defined mode and only finite numbers."""
    data = struct.pack("<13d", *values)
    assert len(data) == ARM_COMMAND_SIZE
    try:
        cmd = decode_arm_command(data)
    except ProtocolError:
        return
    assert 0 <= cmd.id <= 31 and all(v == v and abs(v) != float("inf") for v in (*cmd.pos, *cmd.acc, *cmd.vel))


@pytest.mark.parametrize("name", NAMES)
def test_bounded_mutation_run(name):
    """2000 deterministic mutations per target; some must parse, so the run
    reaches past the size checks."""
    ok = fuzz_targets.run_random(name, 2000, seed=1)
    assert ok > 0


def test_a_target_lets_other_exceptions_through():
    """The guard swallows ProtocolError only: a parser bug would surface."""
    def broken(data: bytes) -> None:
        raise IndexError("bug")
    target = fuzz_targets._guard(broken)
    with pytest.raises(IndexError):
        target(b"")
    fuzz_targets._guard(lambda d: (_ for _ in ()).throw(ProtocolError("bad")))(b"")


def test_command_line_random_mode(capsys):
    assert fuzz_targets.main(["hand_command", "--random", "500"]) == 0
    assert "500 inputs, no crash" in capsys.readouterr().out
