"""Markers for the whole suite: `processes` on every test that starts another
process (wamd, the puck, hand and NatNet emulators, the emulated lab, PostgreSQL,
a fuzzer, a command line run as a subprocess), so that

    .venv/bin/python -m pytest -m "not processes"

runs the in-process part alone."""

from __future__ import annotations

import pytest

# modules whose every test starts processes
PROCESS_MODULES = {
    "test_bridge_cli", "test_bridge_emulator_process", "test_bridge_fuzz", "test_arm_move_to",
    "test_hand_cli", "test_hand_realtime", "test_lab_emulated", "test_lab_real", "test_wamd", "test_wamd_arm",
    "test_wamd_auth", "test_wamd_safety",
}
PROCESS_FIXTURES = {"pg_url"}     # the session's PostgreSQL server


def pytest_collection_modifyitems(config, items):
    for item in items:
        params = getattr(getattr(item, "callspec", None), "params", {})
        if (item.module.__name__.rsplit(".", 1)[-1] in PROCESS_MODULES
                or PROCESS_FIXTURES & set(item.fixturenames)
                or any(isinstance(v, str) and v == "postgresql" for v in params.values())):
            item.add_marker(pytest.mark.processes)
