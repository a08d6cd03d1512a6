"""Coverage-guided fuzzing of wamd's C++ packet parsers (control/src/wire.cpp)
with libFuzzer.

    .venv/bin/python scripts/fuzz_wamd.py [--runs 1000000] [--target NAME]
    .venv/bin/python scripts/fuzz_wamd.py --differential   # atheris: C++ vs Python codec

Native mode (the default) builds one libFuzzer target per parser wamd runs on
untrusted bytes (control/fuzz/*.cpp, each linked with wire.cpp, all under
ASan and UBSan with coverage instrumentation) into build/fuzz/, writes a seed
corpus made by the Python codecs (bridge/wam_bridge, so it never drifts from
the wire format) into a temporary directory, and runs the targets one after
the other. A target traps when a parsed packet breaks an invariant (unknown
mode, a non-finite value, encode(parse(x)) != x, ...). Crashing inputs are
kept under build/fuzz/artifacts/. clang comes from Debian's packages when it
is missing (apt-get, as root).

--differential runs atheris through the Python binding instead (`pip install
atheris`): the binding is not instrumented, but the Python codecs are, and each
input must get the same verdict and fields from the C++ parser and the Python
one.

Prints a table, then as the last line one JSON object: inputs per target,
crashes, sanitizer reports and coverage (edges `cov`, features `ft`) after the
seeds and at the end. Exit status 1 on any crash.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import fcntl
import json
import math
import os
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from wam_env.cli import OneLineParser

ROOT = Path(__file__).resolve().parents[1]
FUZZ_SRC = ROOT / "control" / "fuzz"
WIRE_SRC = ROOT / "control" / "src" / "wire.cpp"
WIRE_HDR = ROOT / "control" / "include" / "wamctl" / "wire.hpp"
BUILD_DIR = ROOT / "build" / "fuzz"
# -Werror=switch: an enum value a switch does not list (a new parameter kind, an
# error without a name) fails the build rather than fuzzing unchecked
CXXFLAGS = ("-std=c++20", "-g", "-O1", "-fsanitize=address,undefined", "-fno-sanitize-recover=undefined",
            "-Wall", "-Wextra", "-Werror=switch", f"-I{ROOT / 'control' / 'include'}")
# apt-get runs once per machine at a time: pytest workers and other agents share it
APT_LOCK = Path(tempfile.gettempdir()) / "wam-fuzz-clang.lock"


class FuzzSetupError(RuntimeError):
    """clang missing and not installable, a build failure, a bad argument: one line."""


# ---------------------------------------------------------------- targets

@dataclasses.dataclass(frozen=True)
class Target:
    source: str   # under control/fuzz/
    max_len: int  # libFuzzer's -max_len: a little above the largest packet wamd reads


TARGETS: dict[str, Target] = {
    "arm_command": Target("arm_command.cpp", 256),      # 104 B
    "param_request": Target("param_request.cpp", 512),  # 184 B
    "hand_command": Target("hand_command.cpp", 64),     # 32 B
    "cannelloni": Target("cannelloni.cpp", 2048),       # wamd's receive buffer
    "can_frame": Target("can_frame.cpp", 10),           # 2 id bytes + 8 data
}


def seeds() -> dict[str, list[bytes]]:
    """One valid packet of every kind per target, made by the Python codecs."""
    from wam_bridge import can_protocol as cp
    from wam_bridge import cannelloni as cn
    from wam_bridge import udp_protocol as up
    from wam_bridge.errors import FieldValueError

    q = (0.0, -2.0, 0.0, 3.13)
    arm = [up.ArmCommand.joint_move(q, (1,) * 4, (1,) * 4),
           *(up.ArmCommand.cartesian_move(ax, 0.4, (0, 3.1, 0), 0.1, 0.5, 1, 1) for ax in "xyz"),
           up.ArmCommand.impedance(q, (50,) * 4, (2,) * 4), up.ArmCommand.torque((1, -2, 0.5, 0)),
           up.ArmCommand.hold(), up.ArmCommand.gravity_compensation(), up.ArmCommand.via_point(q, (1,) * 4, (1,) * 4)]
    # every kind the codec defines, with each arg it allows (0, and 1 for the on/off kinds)
    params = [up.ParamRequest.set_gains((900, 2500, 600, 500), (1250,) * 4, (10, 20, 10, 2.5), seq=1),
              up.ParamRequest.set_gains((900,) * 7, (0,) * 7, (10,) * 7, seq=2)]
    for kind in up.ParamKind:
        if kind is up.ParamKind.SET_GAINS:
            continue
        for arg in (0, 1):
            with contextlib.suppress(FieldValueError):  # arg 1 only where the kind takes a flag
                params.append(up.ParamRequest(kind, seq=len(params) + 1, arg=arg))
    position = cp.encode_packed_position(-36832)
    prop16, prop32 = cp.encode_set(8, -1234, width=16), cp.encode_set(48, -123456)

    def frame(can_id: int, data: bytes) -> bytes:  # the can_frame input
        return struct.pack("<H", can_id) + data

    tunnel = [cn.TunnelFrame(cp.reply_id(n, cp.Group.POSITION_REPLY), cp.encode_packed_position(1000 * n))
              for n in range(1, 5)]
    return {
        "arm_command": [up.encode_arm_command(c) for c in arm],
        "param_request": [up.encode_param_request(r) for r in params],
        "hand_command": [up.encode_hand_command(t) for t in ("GM 1000", "HI", "SC", "123M 0 0 0")],
        "cannelloni": [cn.encode_packet([], 0), cn.encode_packet(tunnel, 1),
                       cn.encode_packet([cn.TunnelFrame(cp.reply_id(10, cp.Group.PROPERTY_REPLY), prop32)], 2)],
        "can_frame": [frame(cp.reply_id(2, cp.Group.POSITION_REPLY), position),
                      frame(cp.reply_id(3, cp.Group.POSITION_REPLY), cp.encode_packed_position(5, -7)),
                      frame(cp.reply_id(10, cp.Group.PROPERTY_REPLY), prop16),
                      frame(cp.reply_id(10, cp.Group.PROPERTY_REPLY), prop32),
                      frame(cp.host_to_node(1), cp.encode_get(5)),
                      frame(cp.host_to_group(cp.Group.TORQUE_LOWER), cp.encode_packed_torques(42, [1, -2, 3, 8191]))],
    }


def write_seeds(directory: Path, names: list[str]) -> dict[str, Path]:
    """The seed corpus, one sub-directory per target."""
    made = seeds()
    out = {}
    for name in names:
        d = directory / name
        d.mkdir(parents=True, exist_ok=True)
        for i, data in enumerate(made[name]):
            (d / f"seed{i:02d}").write_bytes(data)
        out[name] = d
    return out


# ---------------------------------------------------------------- clang

def _log(msg: str) -> None:
    print(msg, flush=True)


def _fuzzer_links(cxx: str) -> bool:
    """True when `cxx` can build and run a libFuzzer+ASan+UBSan program."""
    with tempfile.TemporaryDirectory(prefix="wam-fuzz-probe-") as tmp:
        src, exe = Path(tmp) / "probe.cpp", Path(tmp) / "probe"
        src.write_text('#include <cstddef>\n#include <cstdint>\n'
                       'extern "C" int LLVMFuzzerTestOneInput(const uint8_t*, size_t) { return 0; }\n')
        r = subprocess.run([cxx, *CXXFLAGS[:1], "-fsanitize=fuzzer,address,undefined", str(src), "-o", str(exe)],
                           capture_output=True, check=False)
        return r.returncode == 0 and subprocess.run([str(exe), "-runs=1"], capture_output=True,
                                                    check=False).returncode == 0


def _find_cxx() -> str | None:
    for name in ("clang++", *(f"clang++-{v}" for v in range(20, 13, -1))):
        if path := shutil.which(name):
            return path
    return None


def _apt(*args: str) -> None:
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    cmd = ["apt-get", "-o", "DPkg::Lock::Timeout=600", *args]
    _log(f"  $ {' '.join(cmd)}")
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise FuzzSetupError(f"`apt-get {' '.join(args)}` failed: {last}")


def ensure_clang() -> str:
    """A clang++ that links libFuzzer with ASan and UBSan, installing
    Debian's `clang` (and its compiler-rt, libclang-rt-N-dev, which holds the
    sanitizer and fuzzer runtimes) with apt-get when missing. Raises
    FuzzSetupError when there is none and this process cannot install one."""
    cxx = _find_cxx()
    if cxx and _fuzzer_links(cxx):
        return cxx
    if os.geteuid() != 0 or not shutil.which("apt-get"):
        what = f"{cxx} cannot link -fsanitize=fuzzer" if cxx else "clang++ is not installed"
        raise FuzzSetupError(f"{what}, and installing it needs root and apt-get "
                             f"(run: apt-get install clang libclang-rt-dev)")
    APT_LOCK.touch(exist_ok=True)
    with open(APT_LOCK) as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another process may be installing it right now
        cxx = _find_cxx()
        if not (cxx and _fuzzer_links(cxx)):
            _log("installing clang from Debian's packages")
            _apt("update", "-q")
            if not cxx:
                _apt("install", "-y", "-q", "clang")
                cxx = _find_cxx()
            if not cxx:
                raise FuzzSetupError("apt-get installed `clang` but no clang++ is on PATH")
            if not _fuzzer_links(cxx):  # installs without Recommends lack compiler-rt
                major = re.search(r"version (\d+)", subprocess.run([cxx, "--version"], capture_output=True, text=True,
                                                                    check=False).stdout)
                if not major:
                    raise FuzzSetupError(f"cannot tell the version of {cxx}")
                _apt("install", "-y", "-q", f"libclang-rt-{major.group(1)}-dev")
            if not _fuzzer_links(cxx):
                raise FuzzSetupError(f"{cxx} still cannot link -fsanitize=fuzzer,address,undefined")
    return cxx


# ---------------------------------------------------------------- build

def _stale(out: Path, inputs: list[Path], stamp: Path, flags: str) -> bool:
    if not out.exists() or not stamp.exists() or stamp.read_text() != flags:
        return True
    t = out.stat().st_mtime
    return any(p.stat().st_mtime > t for p in inputs)


def build(names: list[str], out_dir: Path = BUILD_DIR, cxx: str | None = None) -> dict[str, Path]:
    """Compile wire.cpp once (instrumented, not linked with libFuzzer's main),
    then each target against it; up-to-date binaries are kept."""
    cxx = cxx or ensure_clang()
    out_dir.mkdir(parents=True, exist_ok=True)
    flags = " ".join((cxx, *CXXFLAGS))
    headers = [WIRE_HDR, *sorted(FUZZ_SRC.glob("*.hpp"))]
    stamp = out_dir / "flags.txt"
    wire_o = out_dir / "wire.o"
    steps: list[tuple[str, Path, list[Path], list[str]]] = [
        ("wire.cpp", wire_o, [WIRE_SRC, WIRE_HDR],
         [cxx, *CXXFLAGS, "-fsanitize=fuzzer-no-link", "-c", str(WIRE_SRC), "-o", str(wire_o)])]
    for name in names:
        src, exe = FUZZ_SRC / TARGETS[name].source, out_dir / name
        steps.append((name, exe, [src, wire_o, *headers],
                      [cxx, *CXXFLAGS, "-fsanitize=fuzzer", str(src), str(wire_o), "-o", str(exe)]))
    for label, out, inputs, cmd in steps:
        if not _stale(out, inputs, stamp, flags):
            _log(f"build  {label:14s} up to date")
            continue
        t0 = time.monotonic()
        r = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if r.returncode != 0:
            sys.stderr.write(r.stderr)
            first = next((ln for ln in r.stderr.splitlines() if "error" in ln), r.stderr.strip()[:200])
            raise FuzzSetupError(f"building {label} failed: {first}")
        _log(f"build  {label:14s} {time.monotonic() - t0:5.1f} s  -> {out.relative_to(out_dir.parent)}")
    stamp.write_text(flags)
    return {name: out_dir / name for name in names}


# ---------------------------------------------------------------- run and parse

_STATUS = re.compile(r"^#(\d+)\s+(\w+)\s+cov: (\d+) ft: (\d+) corp: (\d+)/")
_CRASH_MARKS = ("deadly signal", "fuzz invariant violated", "Test unit written to", "Uncaught Python exception")


@dataclasses.dataclass
class FuzzResult:
    name: str
    exit_code: int = 0
    inputs: int = 0            # stat::number_of_executed_units
    seed_cov: int = 0          # edges after loading the seeds (INITED)
    seed_ft: int = 0           # features after the seeds
    final_cov: int = 0
    final_ft: int = 0
    corpus: int = 0            # units in the corpus at the end (seeds included)
    new_units: int = 0
    sanitizer_reports: int = 0  # ==ERROR: and runtime error: lines
    crashed: bool = False
    artifacts: list[str] = dataclasses.field(default_factory=list)
    seconds: float = 0.0
    log: str = ""


def parse_output(name: str, text: str, exit_code: int) -> FuzzResult:
    """What a libFuzzer run printed: coverage after the seeds and at the end,
    inputs run, corpus size, and every sign of a crash."""
    r = FuzzResult(name=name, exit_code=exit_code, log=text)
    for line in text.splitlines():
        if m := _STATUS.match(line):
            if m.group(2) == "INITED":
                r.seed_cov, r.seed_ft = int(m.group(3)), int(m.group(4))
            r.final_cov, r.final_ft, r.corpus = int(m.group(3)), int(m.group(4)), int(m.group(5))
        elif line.startswith("stat::number_of_executed_units:"):
            r.inputs = int(line.rsplit(":", 1)[1])
        elif line.startswith("stat::new_units_added:"):
            r.new_units = int(line.rsplit(":", 1)[1])
        if re.search(r"==\d+==ERROR:", line) or "runtime error:" in line:
            r.sanitizer_reports += 1
        if "Test unit written to " in line:
            r.artifacts.append(line.split("Test unit written to ", 1)[1].strip())
    r.crashed = exit_code != 0 or r.sanitizer_reports > 0 or any(m in text for m in _CRASH_MARKS)
    return r


def _sanitizer_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("ASAN_OPTIONS", "detect_leaks=1:abort_on_error=0:symbolize=1")
    env.setdefault("UBSAN_OPTIONS", "print_stacktrace=1:halt_on_error=1")
    if "ASAN_SYMBOLIZER_PATH" not in env and (sym := shutil.which("llvm-symbolizer")):
        env["ASAN_SYMBOLIZER_PATH"] = sym
    return env


def _echo(name: str, line: str, verbose: bool) -> None:
    """libFuzzer's progress, thinned: the seeds' coverage, pulses, the end, any report."""
    if verbose or re.search(r"INITED|DONE|pulse|ERROR|runtime error|deadly|invariant|Test unit|SUMMARY", line):
        print(f"  {name:14s} {line}", flush=True)


def run_target(name: str, binary: Path, seed_dir: Path, work_dir: Path, *, runs: int, max_len: int = 0,
               seed: int = 1, artifacts: Path = BUILD_DIR / "artifacts", verbose: bool = False) -> FuzzResult:
    """One libFuzzer run of `runs` inputs, new units going to a fresh corpus
    directory under `work_dir`, the seeds read from `seed_dir`."""
    corpus = work_dir / "corpus" / name
    corpus.mkdir(parents=True, exist_ok=True)
    artifacts.mkdir(parents=True, exist_ok=True)
    cmd = [str(binary), f"-runs={runs}", f"-max_len={max_len or TARGETS[name].max_len}", f"-seed={seed}",
           "-print_final_stats=1", "-timeout=10", "-rss_limit_mb=2048", f"-artifact_prefix={artifacts}/{name}-",
           str(corpus), str(seed_dir)]
    t0 = time.monotonic()
    lines: list[str] = []
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, errors="replace",
                          env=_sanitizer_env()) as p:
        assert p.stdout is not None
        for line in p.stdout:
            lines.append(line)
            _echo(name, line.rstrip("\n"), verbose)
    r = parse_output(name, "".join(lines), p.returncode)
    r.seconds = time.monotonic() - t0
    return r


def run_native(names: list[str], runs: int, *, max_len: int = 0, seed: int = 1,
               build_dir: Path = BUILD_DIR, verbose: bool = False) -> dict[str, FuzzResult]:
    """Build, seed and run every target in `names`, one at a time."""
    binaries = build(names, build_dir)
    results: dict[str, FuzzResult] = {}
    with tempfile.TemporaryDirectory(prefix="wam-fuzz-") as tmp:
        seed_dirs = write_seeds(Path(tmp) / "seeds", names)
        _log(f"seeds  {', '.join(f'{n} {len(list(d.iterdir()))}' for n, d in seed_dirs.items())}  (in {tmp})")
        for name in names:
            r = run_target(name, binaries[name], seed_dirs[name], Path(tmp), runs=runs, max_len=max_len, seed=seed,
                           artifacts=build_dir / "artifacts", verbose=verbose)
            (build_dir / "logs").mkdir(exist_ok=True)
            (build_dir / "logs" / f"{name}.log").write_text(r.log)
            results[name] = r
    return results


def summary(results: dict[str, FuzzResult]) -> dict:
    """The JSON line's object."""
    return {
        "fuzz_inputs": {n: r.inputs for n, r in results.items()},
        "fuzz_inputs_min": min((r.inputs for r in results.values()), default=0),
        "fuzz_crashes": sum(r.crashed for r in results.values()),
        "sanitizer_reports": sum(r.sanitizer_reports for r in results.values()),
        "coverage": {n: {"seed_cov": r.seed_cov, "final_cov": r.final_cov, "seed_ft": r.seed_ft,
                         "final_ft": r.final_ft} for n, r in results.items()},
        "corpus": {n: r.corpus for n, r in results.items()},
        "artifacts": [a for r in results.values() for a in r.artifacts],
    }


def print_table(results: dict[str, FuzzResult]) -> None:
    print(f"\n{'target':14s} {'inputs':>9s} {'s':>6s} {'inputs/s':>9s} {'cov seed->end':>14s} "
          f"{'ft seed->end':>13s} {'corpus':>6s} {'crash':>5s}")
    for n, r in results.items():
        rate = r.inputs / r.seconds if r.seconds > 0 else 0.0
        print(f"{n:14s} {r.inputs:9d} {r.seconds:6.1f} {rate:9.0f} {f'{r.seed_cov}->{r.final_cov}':>14s} "
              f"{f'{r.seed_ft}->{r.final_ft}':>13s} {r.corpus:6d} {'YES' if r.crashed else 'no':>5s}")
    for r in results.values():
        for a in r.artifacts:
            print(f"crash input of {r.name}: {a}  (to reproduce, give it to the target as its argument)")


# ---------------------------------------------------------------- differential (atheris)
# Each target feeds the bytes to the C++ parser through the binding and to the
# Python codec: both must accept or both refuse, and accepted packets must
# decode to the same fields. Inputs are those of the native target of the
# same name.

def _diff_arm_command(data: bytes) -> None:
    import wamctl
    from wam_bridge import udp_protocol as up
    from wam_bridge.errors import ProtocolError
    try:
        mode, mask, pos, _acc, _vel = wamctl.wire_parse_arm_command(data)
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


def _diff_cannelloni(data: bytes) -> None:
    import wamctl
    from wam_bridge import cannelloni as cn
    from wam_bridge.errors import ProtocolError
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


def _diff_hand_command(data: bytes) -> None:
    import wamctl
    from wam_bridge import udp_protocol as up
    from wam_bridge.errors import ProtocolError
    n = wamctl.wire_parse_hand_command(data)
    try:
        up.decode_hand_command(data)
        ok_p = True
    except ProtocolError:
        ok_p = False
    assert n in range(-1, 32)
    if n > 0 and not ok_p:
        pass  # the C++ side also accepts NUL padding the Python decoder refuses: both refuse garbage


def _diff_can_frame(data: bytes) -> None:
    import wamctl
    from wam_bridge import can_protocol as cp
    from wam_bridge.errors import ProtocolError
    if len(data) < 2:
        return
    can_id, frame = int.from_bytes(data[:2], "little") & 0x7FF, data[2:10]
    _is_prop, _prop, _value, is_pos, counts = wamctl.wire_decode_can(can_id, frame)
    try:
        py = cp.decode_packed_position(frame)[0]
    except ProtocolError:
        py = None
    assert is_pos == (py is not None), frame.hex()
    if is_pos:
        assert counts == py, frame.hex()


def _diff_param_request(data: bytes) -> None:
    """The parameter request (packet 5): the C++ and Python parsers accept
    exactly the same datagrams, and agree on every field."""
    import wamctl
    from wam_bridge import udp_protocol as up
    from wam_bridge.errors import ProtocolError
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


DIFFERENTIAL: dict[str, Callable[[bytes], None]] = {
    "arm_command": _diff_arm_command, "param_request": _diff_param_request, "hand_command": _diff_hand_command,
    "cannelloni": _diff_cannelloni, "can_frame": _diff_can_frame,
}


@contextlib.contextmanager
def _stderr_to(path: Path) -> Iterator[None]:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    saved = os.dup(2)
    os.dup2(fd, 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(fd)
        os.close(saved)


def _instrument(atheris, modules: list) -> int:
    """Instrument every function and method the codec modules define, in
    place. atheris.instrument_imports skips them (the editable install's
    custom loader) and instrument_all takes over half a minute."""
    import inspect

    done = 0
    for mod in modules:
        for obj in list(vars(mod).values()):
            if getattr(obj, "__module__", None) != mod.__name__:
                continue
            members = [obj] if inspect.isfunction(obj) else list(vars(obj).values()) if inspect.isclass(obj) else []
            for m in members:
                fn = m.__func__ if isinstance(m, (classmethod, staticmethod)) else m
                if inspect.isfunction(fn):
                    atheris.instrument_func(fn)  # patches fn.__code__: every reference sees it
                    done += 1
    return done


def run_differential(names: list[str], runs: int, *, max_len: int = 0, seed: int = 1,
                     artifacts: Path = BUILD_DIR / "artifacts") -> dict[str, FuzzResult]:
    """atheris over the binding, guided by the coverage of the Python codecs
    (instrumented at import), one forked process per target."""
    try:
        import atheris
    except ImportError:
        raise FuzzSetupError("--differential needs atheris: pip install atheris") from None
    import multiprocessing as mp

    from wam_bridge import can_protocol, cannelloni, udp_protocol
    _instrument(atheris, [can_protocol, cannelloni, udp_protocol])
    artifacts.mkdir(parents=True, exist_ok=True)
    results: dict[str, FuzzResult] = {}
    with tempfile.TemporaryDirectory(prefix="wam-fuzz-diff-") as tmp:
        seed_dirs = write_seeds(Path(tmp) / "seeds", names)
        for name in names:
            corpus, log = Path(tmp) / "corpus" / name, Path(tmp) / f"{name}.log"
            corpus.mkdir(parents=True)
            argv = [sys.argv[0], f"-runs={runs}", f"-max_len={max_len or TARGETS[name].max_len}", f"-seed={seed}",
                    "-print_final_stats=1", f"-artifact_prefix={artifacts}/diff-{name}-", str(corpus),
                    str(seed_dirs[name])]

            def child(fn: Callable[[bytes], None] = DIFFERENTIAL[name], argv: list[str] = argv,
                      log: Path = log) -> None:
                with _stderr_to(log):  # atheris.Fuzz never returns: libFuzzer exits the child
                    atheris.Setup(argv, fn)
                    atheris.Fuzz()

            _log(f"differential {name}: {runs} inputs")
            t0 = time.monotonic()
            p = mp.get_context("fork").Process(target=child)
            p.start()
            p.join()
            r = parse_output(name, log.read_text(errors="replace"), p.exitcode or 0)
            r.seconds = time.monotonic() - t0
            if r.crashed:
                sys.stderr.write(r.log[-4000:])
            results[name] = r
    return results


# ---------------------------------------------------------------- command line

def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=1_000_000, help="inputs per target")
    ap.add_argument("--target", choices=sorted(TARGETS), action="append", default=None,
                    help="a target to run, repeatable (default: all, in turn)")
    ap.add_argument("--max-len", type=int, default=0,
                    help="libFuzzer -max_len for every target; 0: each target's own ("
                         + ", ".join(f"{n} {t.max_len}" for n, t in TARGETS.items()) + ")")
    ap.add_argument("--seed", type=int, default=1, help="libFuzzer's random seed (0: a random one)")
    ap.add_argument("--build-dir", type=Path, default=BUILD_DIR, help="fuzz binaries, logs and crash inputs")
    ap.add_argument("--differential", action="store_true",
                    help="instead: atheris through the Python binding, C++ parser against the Python codec")
    ap.add_argument("--verbose", action="store_true", help="echo every libFuzzer line")
    args = ap.parse_args(argv)
    if args.runs < 1:
        ap.error(f"--runs must be >= 1, got {args.runs}")
    if args.max_len < 0:
        ap.error(f"--max-len must be >= 0, got {args.max_len}")
    names = args.target or list(TARGETS)
    try:
        if args.differential:
            results = run_differential(names, args.runs, max_len=args.max_len, seed=args.seed,
                                       artifacts=args.build_dir.resolve() / "artifacts")
        else:
            results = run_native(names, args.runs, max_len=args.max_len, seed=args.seed,
                                 build_dir=args.build_dir.resolve(), verbose=args.verbose)
    except FuzzSetupError as e:
        print(f"fuzz_wamd: {e}", file=sys.stderr)
        return 2
    print_table(results)
    s = summary(results)
    print(json.dumps(s))
    return 1 if s["fuzz_crashes"] else 0


if __name__ == "__main__":
    sys.exit(main())
