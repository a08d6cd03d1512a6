"""One environment step in C++ (wamctl.sim.run_frames): the control ticks cut at
the motion-capture frames, the hand's set-point loop between frames (thesis
§2.6) and the object's true pose after each frame (§3.1.2)."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import wamctl
import wamctl.sim
import wam_env  # noqa: F401


def _env():
    env = gym.make("WAMGrasp-v0", objects="box")
    env.reset(seed=0)
    return env.unwrapped


def test_run_frames_is_frames_of_ticks_with_the_pose_after_each():
    u = _env()
    tpf, F = u.cfg.ticks_per_frame, 3
    qa = u.index.object_qpos["box"]
    out = wamctl.sim.run_frames(u.controller, u.arm.plant, tpf, F, 0.01, None, qa)
    assert out["frames"] == F and len(out["t"]) == F * tpf
    np.testing.assert_allclose(np.diff(out["t"]), 1.0 / u.cfg.control_hz, atol=1e-12)
    # the last row is the pose now: position, then R of the free joint's quaternion (row-major)
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, u.data.qpos[qa + 3:qa + 7])
    np.testing.assert_array_equal(out["object_pose"][-1, :3], u.data.qpos[qa:qa + 3])
    np.testing.assert_allclose(out["object_pose"][-1, 3:], R, atol=1e-15)
    assert np.all(np.isfinite(out["object_pose"]))


def test_the_hand_servo_ramps_at_its_speed_one_step_per_frame_and_stops_when_there():
    u = _env()
    a0 = u._hand_act[0]
    servo = wamctl.sim.HandServo(a0, u._hand_qpos[:3], [2.0, 2.0, 2.0, 1.5], 0.15)
    servo.command(0.3, 0.2)
    assert servo.target == [0.3, 0.3, 0.3, 0.2]
    u.data.ctrl[a0:a0 + 4] = 0.0
    wamctl.sim.run_frames(u.controller, u.arm.plant, u.cfg.ticks_per_frame, 2, 0.01, servo, -1)
    # two frames of 10 ms at 2 rad/s (fingers) and 1.5 rad/s (spread)
    np.testing.assert_allclose(u.data.ctrl[a0:a0 + 4], [0.04, 0.04, 0.04, 0.03], atol=1e-12)
    wamctl.sim.run_frames(u.controller, u.arm.plant, u.cfg.ticks_per_frame, 20, 0.01, servo, -1)
    np.testing.assert_allclose(u.data.ctrl[a0:a0 + 4], [0.3, 0.3, 0.3, 0.2], atol=1e-12)   # arrived, no overshoot


@pytest.mark.parametrize("kw,match", [
    (dict(act0=-1), "act0"), (dict(rate=[2.0, 0.0, 2.0, 1.0]), "rate"), (dict(stall_lag=0.0), "stall_lag")])
def test_a_malformed_hand_servo_is_refused(kw, match):
    args = dict(act0=4, finger_qpos=[4, 6, 8], rate=[2.0, 2.0, 2.0, 1.5], stall_lag=0.15) | kw
    with pytest.raises(ValueError, match=match):
        wamctl.sim.HandServo(**args)


def test_run_frames_refuses_addresses_outside_the_model():
    u = _env()
    with pytest.raises(ValueError, match="object_qpos"):
        wamctl.sim.run_frames(u.controller, u.arm.plant, 10, 1, 0.01, None, u.model.nq - 3)
    far = wamctl.sim.HandServo(u.model.nu - 2, [0, 1, 2], [1.0] * 4, 0.1)
    with pytest.raises(ValueError, match="actuators"):
        wamctl.sim.run_frames(u.controller, u.arm.plant, 10, 1, 0.01, far, -1)
    with pytest.raises(ValueError, match="finite"):
        far.command(float("nan"), 0.0)
