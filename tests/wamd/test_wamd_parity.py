"""Parity of the two paths on a short joint move (issue 15, item 4): the same
move through the simulated arm in process and through wamd + the compiled
puck emulator (the same description, Table B.3 gains, estimator, wamd's
inertial feed-forward, 500 Hz control, 2 kHz physics) agrees within the
issue's goals: joints ≤ 1 mrad RMS, the tool ≤ 2 mm. ``scripts/bench_parity.py``
measures the §2.5 moves, a hold and the figures; this is the short move.

What differs by design: the in-process plant's one tick of torque latency is
off here (wamd's torques arrive within their tick), and the logs are aligned
at the controller tick whose reference first moved (wamd starts the command
at its next tick)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import wamctl
from wam_bridge.arm import Arrival, WamdArm, WamdArmConfig
from wam_description import load
from wam_description.urdf import to_urdf
from wam_env.sim import Disturbances, SimArm, SimConfig
from wam_env.simulated_arm import SimulatedArm
from wam_lab.emulated_wamd import EmulatedWamd, EmulatedWamdConfig

Q_START = np.array([0.0, 0.4, 0.0, 1.6])     # bent, away from the stops and singularities
MOVE = np.array([0.5, 0.0, 0.0, 0.0])        # J1 by 0.5 rad: a trapezoid at 0.5 rad/s (Fig. 2.10's shape)
V, A = np.array([0.5, 1.0, 1.0, 1.0]), np.ones(4)
SECONDS = 2.0


def move(arm):
    """From rest at Q_START, the move: the log by controller tick from the one before the reference left."""
    arm.move_to(Q_START, np.full(4, 1.0), np.full(4, 2.0), Arrival(tolerance=0.002, still=0.02))
    arm.run(0.3)
    arm.move_joints([Q_START + MOVE], V, A)
    log = arm.run(SECONDS + 0.2)
    moved = np.flatnonzero(np.abs(log.q_des - log.q_des[0]).max(axis=1) > 1e-9)
    assert len(moved), "the reference never moved"
    return log.select(slice(int(moved[0]) - 1, None))


@pytest.fixture(scope="module")
def logs():
    cfg = EmulatedWamdConfig()
    cfg.emulator = dataclasses.replace(cfg.emulator, timestep=0.0005)      # 2 kHz, as the in-process plant
    with EmulatedWamd(cfg) as rig, WamdArm(WamdArmConfig(address=rig.address)) as wamd_arm:
        real = move(wamd_arm)
    sim = move(SimulatedArm(SimArm(SimConfig(physics_hz=2000.0, inertia_ff=True,
                                             disturbances=Disturbances(latency=False)))))
    return real, sim


def test_a_short_joint_move_agrees_within_the_goals(logs):
    real, sim = logs
    # by controller tick from the move's start: a tick wamd skipped (a missed CAN reply) has no row
    k_real = real.block - real.block[0]
    k_sim = sim.block - sim.block[0]
    n = int(round(SECONDS / 0.002))
    _, ri, si = np.intersect1d(k_real[k_real < n], k_sim, return_indices=True)
    assert len(ri) > 0.95 * n
    dq = real.q[ri] - sim.q[si]
    model = wamctl.ArmModel.from_urdf_xml(to_urdf(load("wam4")))
    data = wamctl.ArmData(model)
    tool = lambda q: np.array([wamctl.tool_pose(model, data, row)[0] for row in q])   # noqa: E731
    tool_mm = 1e3 * np.linalg.norm(tool(real.q[ri]) - tool(sim.q[si]), axis=1)
    assert np.abs(real.q[ri][-1] - (Q_START + MOVE)).max() < 0.01          # both arrived: the move was made
    assert np.sqrt(np.mean(dq ** 2)) <= 0.001, f"joint RMS {np.sqrt(np.mean(dq ** 2)):.5f} rad"
    assert tool_mm.max() <= 2.0, f"tool {tool_mm.max():.2f} mm apart"
