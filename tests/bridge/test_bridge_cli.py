"""The bridge's `wam` subcommands as a user runs them: separate processes,
real loopback sockets, bounded durations."""

from __future__ import annotations

import json
import math
import os
import re
import socket
import subprocess
import sys
import time

import pytest

from wam_bridge.cannelloni import CannelloniBus
from wam_bridge.puck_host import HostConfig, PuckHost
from wam_bridge.udp_protocol import ArmFeedback, encode_arm_feedback
from wam_bridge.wamd import free_udp_port

WAM = [sys.executable, "-m", "wam_env.cli"]


def _env():
    return dict(os.environ, PYTHONUNBUFFERED="1")


@pytest.mark.parametrize("command", [[], ["emulate-pucks"], ["udp-monitor"]])
def test_help(command):
    out = subprocess.run([*WAM, *command, "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "usage: wam" in out.stdout
    if command:
        assert "--duration" in out.stdout


@pytest.mark.parametrize("compiled", [False, True], ids=["python", "compiled"])
def test_emulate_pucks_process_answers_a_host(compiled):
    """The Python emulator (answering whoever talks first; its events on stdout) and, with
    --compiled, wamemu (told its peer; its events on stderr) serve the same pucks."""
    p_emu, p_host = free_udp_port(), free_udp_port()
    can = f"cannelloni:127.0.0.1:{p_emu}:127.0.0.1:{p_host}" if compiled else "cannelloni:127.0.0.1:0"
    proc = subprocess.Popen([*WAM, "emulate-pucks", *(["--compiled"] if compiled else []), "--can", can,
                             "--wake-ms", "50", "--duration", "20", "--status", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_env())
    bus = None
    try:
        line = proc.stdout.readline()
        if compiled:
            assert "(compiled, " in line, line
            bus = CannelloniBus(f"127.0.0.1:{p_host}", peer=f"127.0.0.1:{p_emu}")
        else:
            m = re.search(r"on cannelloni 127\.0\.0\.1:(\d+)", line)
            assert m, line
            bus = CannelloniBus("127.0.0.1:0", peer=f"127.0.0.1:{m.group(1)}")
        host = PuckHost(bus, HostConfig(wake_time_s=0.2))
        assert sorted(host.enumerate(timeout=0.5)) == [1, 2, 3, 4, 10]
        host.initialise()
        _, q = host.read_positions()
        assert len(q) == 4 and host.get(1, "MT") == 4000
    finally:
        if bus is not None:
            bus.shutdown()
        proc.terminate()  # SIGTERM: the emulator stops cleanly
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert ("wamemu: puck 1 awake (VERS 162)" in err) if compiled else ("event: puck 1 awake (VERS 162)" in out)


def test_emulate_pucks_compiled_names_the_buses_it_takes():
    out = subprocess.run([*WAM, "emulate-pucks", "--compiled", "--can", "cannelloni:127.0.0.1:0"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and out.stderr.count("\n") == 1
    assert "PEER_HOST:PEER_PORT or socketcan:IFACE" in out.stderr


def test_emulate_pucks_refuses_a_bad_bus_spec():
    out = subprocess.run([*WAM, "emulate-pucks", "--can", "cannelloni:nowhere"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2 and "BIND_HOST:BIND_PORT" in out.stderr


def test_udp_monitor_counts_what_arrives():
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.bind(("127.0.0.1", 0))
    proc = subprocess.Popen([*WAM, "udp-monitor", "--bind", "127.0.0.1:0", "--controller",
                             f"127.0.0.1:{sender.getsockname()[1]}", "--duration", "1.5", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    try:
        line = proc.stdout.readline()
        port = int(re.search(r"listening on 127\.0\.0\.1:(\d+)", line).group(1))
        for block in range(1, 201):
            if block in (50, 51):
                continue  # two lost packets
            sender.sendto(encode_arm_feedback(ArmFeedback(block=block, qdes=(0,) * 4, qddes=(0,) * 4,
                                                          q=(math.sin(block),) * 4, qd=(0,) * 4, tau=(0,) * 4)),
                          ("127.0.0.1", port))
            time.sleep(0.001)
        out, err = proc.communicate(timeout=30)
    finally:
        sender.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "198 of 200 captured (99.00 %)" in out
    assert '"missing": 2' in out and '"gaps": 1' in out


def test_wamemu_probe_says_how_late_a_realtime_thread_woke():
    """The machine's own part of the CAN misses (bench_parity runs it beside each hold)."""
    from wam_bridge.wamd import installed_executable
    exe = str(installed_executable("wamemu"))
    out = subprocess.run([exe, "--probe", "0.2", "--rate", "1000", "--priority", "30"], capture_output=True,
                         text=True, timeout=30, check=True)
    r = json.loads(out.stdout)
    assert r["ticks"] == 200 and r["budget_ms"] == pytest.approx(0.75)
    assert 0 <= r["over_budget"] <= 200 and 0 <= r["late_ms_p50"] <= r["late_ms_p99"] <= r["late_ms_max"]
    bad = subprocess.run([exe, "--probe", "0.2", "--priority", "0"], capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "--priority must be in [1, 99] (SCHED_FIFO), got 0" in bad.stderr
