"""The simulated arm of the compiled core: the MuJoCo plant under the
controller (``SimPlant``, with a real WAM's encoder and torque quantisation,
friction and latency), the BarrettHand's set-point loop on MuJoCo's servos
(``HandServo``), and the C++ loops that run controller, plant and physics
together without the GIL (``run``, ``run_nolog``, ``run_frames``: one
environment step; ``StepPool.start``: one world's step queued on worker
threads, for the batched environment).

A module apart from :mod:`wamctl` (the controller core, which ``wamd`` and the
drivers use) because it loads MuJoCo's library: ``import wamctl`` needs no
simulator, ``import wamctl.sim`` needs the ``[sim]`` extra.
"""

from __future__ import annotations

import importlib.util

if importlib.util.find_spec("mujoco") is None:   # its wheel carries the libmujoco the plant links
    raise ModuleNotFoundError("wamctl.sim needs MuJoCo: pip install 'wam-testbed[sim]'", name="mujoco")

from ._wamctl_sim import HandServo, PendingRun, PlantConfig, SimPlant, StepPool, run, run_frames, run_nolog

__all__ = ["HandServo", "PendingRun", "PlantConfig", "SimPlant", "StepPool", "run", "run_frames", "run_nolog"]
