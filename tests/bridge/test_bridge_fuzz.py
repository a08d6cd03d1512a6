"""Robustness of every wire parser: arbitrary and mutated bytes produce a
value or a ProtocolError subclass, never another exception, and whatever
parses round-trips (the ``fuzz_targets`` harness, driven by Hypothesis and
by a bounded deterministic mutation run). Longer atheris runs use the same
targets: ``python -m wam_bridge.fuzz_targets NAME -runs=1000000``. The last
section builds wamd's C++ parsers as libFuzzer targets (control/fuzz/) and
runs each briefly, as scripts/fuzz_wamd.py does for 1e6 inputs."""

from __future__ import annotations

import importlib.util
import os
import struct
import subprocess
import sys
from pathlib import Path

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


# ---------------------------------------------------------------- libFuzzer on wamd's C++ parsers
# The same build/seed/run/parse code as scripts/fuzz_wamd.py (loaded from the
# script: it is the one place that logic lives), for a short run per target.

ROOT = Path(__file__).resolve().parents[2]
NATIVE_RUNS = 20_000


def _load_fuzz_script():
    spec = importlib.util.spec_from_file_location("fuzz_wamd", ROOT / "scripts" / "fuzz_wamd.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["fuzz_wamd"] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def fuzz_wamd():
    """The script as a module, with a clang++ that links libFuzzer (installed
    from Debian's packages when missing, which needs root: CI runs as root)."""
    mod = _load_fuzz_script()
    try:
        mod.ensure_clang()
    except mod.FuzzSetupError as e:
        if os.geteuid() == 0:
            raise
        pytest.skip(f"libFuzzer unavailable and not root to install clang: {e}")
    return mod


def test_the_seed_corpus_has_a_valid_packet_of_every_kind():
    """Made by the Python codecs; every seed is one the C++ parser accepts, and
    between them they cover every arm mode and every parameter kind."""
    import wamctl
    from wam_bridge import udp_protocol as up

    fz = _load_fuzz_script()
    seeds = fz.seeds()
    assert set(seeds) == set(fz.TARGETS) == {"arm_command", "param_request", "hand_command", "cannelloni",
                                              "can_frame"}
    assert all((fz.FUZZ_SRC / t.source).is_file() for t in fz.TARGETS.values())
    assert {wamctl.wire_parse_arm_command(s)[0] for s in seeds["arm_command"]} == {int(m) for m in up.WireMode}
    assert {wamctl.wire_parse_param_request(s)[0] for s in seeds["param_request"]} == {int(k) for k in up.ParamKind}
    assert all(s.startswith(up.PARAM_REQUEST_MAGIC) for s in seeds["param_request"])
    assert all(wamctl.wire_parse_hand_command(s) > 0 for s in seeds["hand_command"])
    assert [len(wamctl.wire_decode_cannelloni(s)) for s in seeds["cannelloni"]] == [0, 4, 1]
    kinds = [wamctl.wire_decode_can(int.from_bytes(s[:2], "little"), s[2:]) for s in seeds["can_frame"]]
    assert any(k[3] for k in kinds) and any(k[0] and len(s) == 6 for k, s in zip(kinds, seeds["can_frame"]))
    assert any(k[0] and len(s) == 8 for k, s in zip(kinds, seeds["can_frame"]))


def test_libfuzzer_runs_every_target_without_a_crash_and_past_its_seeds(fuzz_wamd, tmp_path):
    """Each target built from wire.cpp with ASan+UBSan runs NATIVE_RUNS inputs
    with no report, and reaches code its seeds did not: the coverage
    instrumentation works (the atheris run through the binding had none)."""
    results = fuzz_wamd.run_native(list(fuzz_wamd.TARGETS), NATIVE_RUNS, build_dir=tmp_path / "fuzz")
    summary = fuzz_wamd.summary(results)
    assert summary["fuzz_crashes"] == 0 and summary["sanitizer_reports"] == 0, summary
    assert summary["fuzz_inputs_min"] == NATIVE_RUNS, summary
    for name, r in results.items():
        assert r.seed_cov > 0 and r.final_cov > r.seed_cov and r.final_ft > r.seed_ft, (name, r.log[-2000:])
        assert r.corpus > 1 and (tmp_path / "fuzz" / "logs" / f"{name}.log").is_file()


def test_libfuzzer_output_parsing_catches_a_sanitizer_report(fuzz_wamd, tmp_path):
    """A target with signed overflow behind the parameter magic: the real
    libFuzzer/UBSan output is parsed as a crash with its input kept."""
    src, exe = tmp_path / "overflow.cpp", tmp_path / "overflow"
    src.write_text('#include <climits>\n#include <cstddef>\n#include <cstdint>\n#include <cstring>\n'
                   'extern "C" int LLVMFuzzerTestOneInput(const uint8_t* d, size_t n) {\n'
                   '  volatile int x = INT_MAX;\n'
                   '  if (n >= 5 && std::memcmp(d, "WAMP", 4) == 0 && d[4]) x = x + d[4];\n'
                   '  return x == 0;\n}\n')
    cxx = fuzz_wamd.ensure_clang()
    subprocess.run([cxx, *fuzz_wamd.CXXFLAGS, "-fsanitize=fuzzer", str(src), "-o", str(exe)], check=True)
    seeds = tmp_path / "seeds"
    seeds.mkdir()
    (seeds / "magic").write_bytes(b"WAMP\x01")
    r = fuzz_wamd.run_target("param_request", exe, seeds, tmp_path, runs=1000, artifacts=tmp_path / "artifacts")
    assert r.crashed and r.exit_code != 0 and r.sanitizer_reports >= 1, r.log
    assert "signed integer overflow" in r.log
    assert [Path(a).read_bytes() for a in r.artifacts] == [b"WAMP\x01"]
    assert fuzz_wamd.summary({"param_request": r})["fuzz_crashes"] == 1
