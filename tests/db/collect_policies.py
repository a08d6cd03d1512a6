"""Policies for tests/db/test_db_collect.py, imported by name in Ray's worker
processes (``--policy collect_policies:NAME``)."""

from __future__ import annotations

import os
import signal
from pathlib import Path

from wam_env.policies import Policy, load_policy

KILL_MARKER = "WAM_TEST_KILL_MARKER"
KILL_AT_STEP = 10


def scripted_killed_once(env) -> Policy:
    """The scripted grasp, whose first episode anywhere kills its own worker
    process at its 10th step (SIGKILL: nothing ends the record), as a node
    lost mid-episode would; the marker file says it happened."""
    inner = load_policy("scripted", env)
    marker = Path(os.environ[KILL_MARKER])
    steps = [0]

    def act(obs, info):
        steps[0] += 1
        if steps[0] == KILL_AT_STEP:
            try:
                fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)   # once, whichever worker is first
            except FileExistsError:
                pass
            else:
                os.write(fd, str(os.getpid()).encode())
                os.close(fd)
                os.kill(os.getpid(), signal.SIGKILL)
        return inner.act(obs, info)

    return Policy("scripted", act, inner.start)
