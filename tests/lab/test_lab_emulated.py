"""The emulated lab (wam_lab): one MuJoCo scene behind the real
protocols — wamd over cannelloni CAN to the puck emulator, the BarrettHand on
a pty, NatNet over UDP — and the real-robot environment's connection errors."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from wam_bridge import udp_protocol as up
from wam_bridge.client import ClientConfig, WamUdpClient, parse_address
from wam_lab import EmulatedLabProcess, LabConfig


@pytest.fixture(scope="module")
def lab():
    # in a process of its own, as the lab's devices are (wam_lab.process)
    with EmulatedLabProcess(LabConfig(objects=("box",), with_wamd=True, seed=0)) as lab:
        yield lab


def test_a_joint_move_through_wamd_moves_the_labs_arm_and_every_feedback_packet_is_captured(lab):
    client = WamUdpClient(ClientConfig(controller=parse_address(lab.addresses()["wamd"]))).start()
    try:
        client.send_arm_command(up.ArmCommand.hold())
        assert client.wait_for(50, 10.0)
        target = np.array([0.0, -0.9, 0.0, 2.2])
        client.send_arm_command(up.ArmCommand.joint_move(target, [0.6] * 4, [1.0] * 4))
        end = time.monotonic() + 15.0
        while time.monotonic() < end and np.abs(np.array(client.latest().packet.q) - target).max() > 0.01:
            time.sleep(0.05)
        assert np.abs(np.array(client.latest().packet.q) - target).max() < 0.01, lab.wamd.stderr_lines[-3:]
        assert np.abs(lab.arm_q() - target).max() < 0.01          # the scene's arm itself is there
        s = client.stats().thesis
        assert s.missing == 0 and s.captured_pct == 100.0
    finally:
        client.close()


def test_the_hand_driver_closes_the_scenes_fingers_over_the_pty(lab):
    from wam_bridge.hand.supervisory import BarrettHand
    with BarrettHand(lab.hand_port) as hand:
        hand.move_to(8000, motors="G")
        counts = hand.positions()
    rad = lab.hand_model.joint_angles()
    assert counts[:3] == pytest.approx([8000] * 3, abs=5)
    # the MuJoCo fingers follow the servo targets the firmware's motors set
    assert rad[:3] == pytest.approx([8000 / hand.units.counts_per_rad(1)] * 3, abs=0.05)


def test_natnet_streams_the_placed_object_in_the_true_camera_frame(lab):
    from wam_bridge.tracking.natnet import NatNetClient, NatNetClientConfig
    from wam_bridge.tracking.observation import TrackingPipeline
    lab.place_object("box", (0.55, 0.05, -0.296), 0.3)
    host, port = lab.natnet_address
    with NatNetClient(NatNetClientConfig(server_address=host, command_port=port, multicast=False)) as nat:
        models = None
        end = time.monotonic() + 5.0
        while time.monotonic() < end and (models is None or models.rigid_body(1) is None):
            nat.request_model_definitions()
            time.sleep(0.1)
            models = nat.model_definitions
        frame = nat.wait_for_frame(timeout=2.0)
        obs = TrackingPipeline(lab.T_base_camera, lab.config.convention).observe(frame, models)
    p_true, _ = lab.object_pose("box")
    assert obs.trackables["box"].tracking_valid
    assert np.linalg.norm(obs.trackables["box"].tpos - p_true) < 0.002   # eqs. 3.14-3.16 with the true T_base^camera
    assert len(obs.raw_markers) == 4 + 5                                  # the box's 4 + the arm's 5 calibration markers
    lab.clear_table()


def test_the_real_environment_names_the_device_it_cannot_reach(tmp_path):
    import gymnasium as gym

    import wam_env  # noqa: F401
    from wam_env.calibration import Calibration
    from wam_bridge.wamd import free_udp_port
    from wam_env.envs.real import RealBackendError
    path = Calibration(Tcamwam=np.eye(4), errmean=0.0, errmax=0.0, residual=np.zeros((0, 3)), camera_convention="y_up",
                       marker_links=(1,), marker_offsets=np.zeros((1, 3)), euler_zyx=np.zeros(3)).save(tmp_path / "c.json")
    with pytest.raises(RealBackendError, match="no feedback from wamd at 127.0.0.1:"):
        gym.make("WAMGraspReal-v0", objects="box", calibration=str(path),
                 backend=dict(wamd=f"127.0.0.1:{free_udp_port()}", connect_timeout_s=0.3))
    from wam_env.errors import EnvConfigError
    with pytest.raises(EnvConfigError, match="needs calibration="):
        gym.make("WAMGraspReal-v0", objects="box")


def test_wam_lab_emulate_prints_what_a_client_needs():
    out = subprocess.run([sys.executable, "-m", "wam_env.cli", "lab-emulate", "--duration", "0.5", "--json"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    a = json.loads(out.stdout.strip().splitlines()[0])
    assert a["wamd_can"].startswith("cannelloni:127.0.0.1:") and a["hand_port"].startswith("/dev/pts/")
    assert a["natnet"].startswith("127.0.0.1:")
