"""The NatNet half of the real calibration: markers collected from the NatNet
client (real UDP, the emulator as the camera system) while a callback moves
the arm; here the callback moves a simulated arm whose markers the
emulator's scene reads."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wam_description.dh import DHChain
from wam_description.markers import default_marker_offsets
from wam_env.calibration import (CalibrationSourceError, NatNetCalibrationSource, random_camera_pose, run_calibration,
                                 thesis_design)
from wam_bridge.tracking.frames import CameraConvention, apply_transform, invert_transform
from wam_bridge.tracking.natnet import NatNetClient, NatNetClientConfig
from wam_lab.natnet_emulator import EmulatorConfig, NatNetEmulator, Scene

CHAIN = DHChain.load("wam4")
DESIGN = thesis_design()
OFFSETS = default_marker_offsets(DESIGN.marker_links)


class SimulatedArm:
    """Stands in for wamd: move() sets the joint angles the scene shows."""

    def __init__(self):
        self.q = np.zeros(CHAIN.dof)
        self.lock = threading.Lock()
        self.moves = 0

    def move(self, q: np.ndarray) -> None:
        with self.lock:
            self.q = np.array(q, dtype=float)
            self.moves += 1

    def scene(self, t: float) -> Scene:
        with self.lock:
            q = self.q.copy()
        markers = np.array([apply_transform(CHAIN.transform(q, k), s) for k, s in zip(DESIGN.marker_links, OFFSETS)])
        return Scene((), markers)


@pytest.mark.parametrize("convention", [CameraConvention.MOTIVE_Y_UP, CameraConvention.LEFT_HANDED])
def test_calibration_through_natnet_recovers_the_camera_pose(convention):
    truth = random_camera_pose(np.random.default_rng(21))  # T_base^camera
    arm = SimulatedArm()
    emu_cfg = EmulatorConfig(command_port=0, multicast=False, version="4.1", convention=convention,
                             T_camera_base=invert_transform(truth), marker_noise_m=0.0005, marker_dropout=0.05,
                             seed=3)
    with NatNetEmulator(arm.scene, emu_cfg) as emu:
        host, port = emu.command_address
        with NatNetClient(NatNetClientConfig(server_address=host, command_port=port, multicast=False)) as client:
            source = NatNetCalibrationSource(client, arm.move, convention=convention, settle_s=0.0, frames=5)
            cal = run_calibration(source, DESIGN, CHAIN, progress=False)
    assert arm.moves == 18
    assert cal.camera_convention == convention.value and cal.source.startswith("NatNet 127.0.0.1")
    # five frames averaged per configuration: better than one frame's 0.5 mm
    assert np.linalg.norm(cal.Tcamwam[:3, 3] - truth[:3, 3]) < 0.003
    assert math.degrees(Rotation.from_matrix(cal.Tcamwam[:3, :3] @ truth[:3, :3].T).magnitude()) < 0.1
    assert cal.errmean < 0.0008
    assert all(f == 5 for f in cal.extra["frames_per_capture"])


def test_a_stream_that_stops_is_a_clear_error():
    arm = SimulatedArm()
    emu = NatNetEmulator(arm.scene, EmulatorConfig(command_port=0, multicast=False, version="4.1")).start()
    host, port = emu.command_address
    client = NatNetClient(NatNetClientConfig(server_address=host, command_port=port, multicast=False)).connect()
    try:
        client.wait_for_frame(timeout=2.0)
        emu.stop()
        source = NatNetCalibrationSource(client, arm.move, settle_s=0.0, frames=3, frame_timeout_s=0.3)
        with pytest.raises(CalibrationSourceError, match="q = \\[0.0, 0.0, 0.0, 0.0\\]"):
            source.capture(0, np.zeros(4))
    finally:
        client.close()
