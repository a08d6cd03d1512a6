"""The emulated lab in a process of its own (:mod:`wam_lab.process_proxy`):
what tests and experiment scripts that drive the lab from Python use.

In one process with the caller, the lab's CAN thread (which answers wamd's
position requests every tick and steps the scene) shares the GIL with the
caller's threads — the environment's UDP, NatNet and hand clients, the
experiment's own computation — and with a busy caller it missed wamd's 1.2 ms
reply window for whole bursts (``scripts/bench_puck_emulator.py``). Here the
lab runs in a child (SCHED_FIFO below wamd where permitted, a short switch
interval, the collector frozen), as the real lab's devices run on their own
hardware. ``wam lab-emulate`` is a process of its own and schedules itself
the same way (``process_proxy.schedule_as_emulator``).

``EmulatedLabProcess(config)`` is used as :class:`~.lab.EmulatedLab` is:
attribute reads and method calls go to the child's lab (``lab.addresses()``,
``lab.arm_q()``, ``lab.hand_model.joint_angles()``, ``lab.pucks.snapshot()``,
``lab.wamd.stderr_lines``); values are copies. :meth:`operator` keeps the
caller's random generator in step, as the in-process lab would.
"""

from __future__ import annotations

import functools

import numpy as np

from .process_proxy import ProcessOptions, ProcessProxy
from .lab import EmulatedLab, LabConfig


def _lab(config: LabConfig) -> EmulatedLab:
    return _OperatedLab(config)


class _OperatedLab(EmulatedLab):
    """The child's lab, with the operator taking and returning the random
    generator's state (a Generator crosses the pipe as a copy)."""

    def operate_with_state(self, name: str, state: dict) -> dict:
        bit = getattr(np.random, state["bit_generator"])()
        bit.state = state
        rng = np.random.Generator(bit)
        self.operator(name, rng)
        return rng.bit_generator.state


class EmulatedLabProcess(ProcessProxy):
    """The emulated lab (``config``) in a child process; a context manager
    (module docstring)."""

    def __init__(self, config: LabConfig | None = None, options: ProcessOptions | None = None):
        super().__init__(functools.partial(_lab, config or LabConfig()), options, name="emulated-lab")

    def operator(self, name: str, rng: np.random.Generator) -> None:
        """:meth:`EmulatedLab.operator` in the child; ``rng`` advances here
        exactly as it would have in process."""
        rng.bit_generator.state = self._request("call", ("operate_with_state",),
                                                (name, rng.bit_generator.state), {})


__all__ = ["EmulatedLabProcess"]
