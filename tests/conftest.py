"""The suite, in folders by area, each with its own helpers and fixtures:

    architecture/  the layers, the exceptions, the base install
    control/       the description and the compiled controller (binding, C++ self-test)
    bridge/        the wire protocols and codecs, the UDP client, the bridge CLI, fuzzing
    hand/          the BarrettHand drivers (serial, CAN) and their emulators
    tracking/      NatNet, frames and markers
    wamd/          wamd on CAN to the puck emulator, the arm contract on it
    lab/           the emulators as processes and the emulated lab, the real environment
    env/           the environments, identification, calibration
    db/            the Grasp Acquisition Database (SQLite and PostgreSQL)
    docs/          the READMEs, run as written
    analysis/      grasp analysis: the quality of the grasp wrench space

Markers for the whole suite: `processes` on every test that starts another
process (wamd, the emulated lab, PostgreSQL, a fuzzer, a vector environment's
workers, a command line run as a subprocess) or runs an emulated device in
wall-clock time (the puck, hand and NatNet emulators, a paced UDP peer), so that

    .venv/bin/python -m pytest -m "not processes"

runs the fast, in-process part alone (the logic, in simulated time). A module
whose every test is such is listed here; a single test says so itself
(``@pytest.mark.processes``)."""

from __future__ import annotations

import pytest

from wam_description.gl import prefer_offscreen_gl

prefer_offscreen_gl()   # tests import mujoco directly, before the packages that choose its OpenGL

# modules whose every test starts processes or runs an emulator in wall-clock time
PROCESS_MODULES = {
    "test_bridge_cli", "test_bridge_emulator_process", "test_bridge_fuzz", "test_arm_move_to",
    "test_hand_cli", "test_hand_realtime", "test_lab_emulated", "test_lab_real", "test_wamd", "test_wamd_arm",
    "test_wamd_auth", "test_wamd_safety", "test_wamd_faults", "test_env_vector", "test_readme",
    # the emulators in threads, in wall-clock time
    "test_bridge_puck_emulator", "test_hand_can", "test_hand_supervisory", "test_tracking_natnet_udp",
    "test_calibration_natnet_source", "test_bridge_udp_client",
}
PROCESS_FIXTURES = {"pg_url"}     # the session's PostgreSQL server


def pytest_collection_modifyitems(config, items):
    for item in items:
        params = getattr(getattr(item, "callspec", None), "params", {})
        if (item.module.__name__.rsplit(".", 1)[-1] in PROCESS_MODULES
                or PROCESS_FIXTURES & set(item.fixturenames)
                or any(isinstance(v, str) and v == "postgresql" for v in params.values())):
            item.add_marker(pytest.mark.processes)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """A failed test that used wamd or the puck emulator (the lab, the wamd
    rigs) shows wamd's log and the emulated arm's events: their faults and
    refusals say why."""
    report = yield
    if report.failed and call.when == "call":
        for name, value in getattr(item, "funcargs", {}).items():
            for what, get in (("wamd log", lambda v: v.wamd.stderr_lines),
                              ("puck emulator events", lambda v: v.pucks.snapshot().events),
                              ("puck emulator events", lambda v: v.emu.snapshot().events)):
                try:
                    lines = list(get(value))[-40:]
                except Exception:      # not such a rig, or its process is gone
                    continue
                report.sections.append((f"{what} ({name})", "\n".join(lines)))
    return report
