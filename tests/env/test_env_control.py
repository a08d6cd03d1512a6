"""What a step does underneath: the action becomes one controller command
executed at 500 Hz (blended with the next step's); the hand loop; bad
actions; divergence."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import wamctl
import wam_env  # noqa: F401
from wam_env.errors import InvalidAction, ResetNeeded


def _reach(**kw):
    env = gym.make("WAMReach-v0", **kw)
    obs, info = env.reset(seed=0)
    return env, obs


def test_a_cartesian_step_moves_the_tool_by_max_step_per_unit_action():
    env, obs = _reach()
    p0 = obs["achieved_goal"].copy()
    a = np.array([1.0, 0.0, 0.0, 0.0, -1.0, -1.0])
    obs, *_ = env.step(a)
    obs, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0, 0.0, -1.0, -1.0]))   # let the arm settle
    d = obs["achieved_goal"] - p0
    assert d[0] == pytest.approx(env.unwrapped.cfg.max_step, abs=0.003)
    assert abs(d[1]) < 0.003 and abs(d[2]) < 0.003
    # the controller ran the step as a joint trapezoid (4-DOF: no 3-D Cartesian mode)
    ticks = info["controller_ticks"]
    assert set(np.unique(ticks["mode"])) <= {wamctl.Mode.JOINT.value}
    assert np.all(np.isnan(ticks["wdes"])) and ticks["wdes"].shape == (50, 4)


def test_the_fourth_4dof_entry_turns_j3_and_keeps_the_tool_in_place():
    env, obs = _reach()
    obs, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0, 0.0, -1.0, -1.0]))
    p0, q3 = obs["achieved_goal"].copy(), obs["observation"][2]
    q3_ref = info["controller_ticks"]["qdes"][-1, 2]
    for _ in range(3):
        obs, *_ = env.step(np.array([0.0, 0.0, 0.0, 1.0, -1.0, -1.0]))
    obs, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0, 0.0, -1.0, -1.0]))
    step = env.unwrapped.cfg.max_rot_step
    # the controller's reference turned J3 by 3 steps: each step continues the last one's move, so
    # none is cut short (before, a step's move started afresh from where the last one's reference
    # had got to, and lost what its profile had left: 0.7 mrad of J3's); the arm follows (J3 has the
    # most friction)
    assert info["controller_ticks"]["qdes"][-1, 2] - q3_ref == pytest.approx(3 * step, abs=1e-5)
    assert obs["observation"][2] - q3 == pytest.approx(3 * step, abs=0.06)
    assert np.linalg.norm(obs["achieved_goal"] - p0) < 0.006


def test_the_compiled_4dof_action_mapping_is_workspace_clip_ik_and_a_steps_trapezoid():
    """wamctl.command_position_joint (one C++ call per step) does what its
    Python spelling does: clip the tool target to the workspace, solve
    ArmIK.position_joint (2 iterations), a trapezoid covering the step's
    profile (1.5 steps: blend_steps)."""
    env, obs = _reach()
    u = env.unwrapped
    cfg = u.cfg
    rng = np.random.default_rng(4)
    for _ in range(10):
        a = rng.uniform(-1, 1, 4)
        q_ref = u._q_ref.copy()
        p_ref, _ = u.ik.tool_pose(q_ref)
        target = u._clip_workspace(p_ref + a[:3] * cfg.max_step)
        j3 = float(np.clip(q_ref[2] + a[3] * cfg.max_rot_step, u.ik.lower[2], u.ik.upper[2]))
        q, _ = u.ik.position_joint(q_ref, target, 2, j3)
        v, acc = u._trapezoid_limits(q - q_ref, u._v_cap, cfg.max_joint_accel)
        by_hand = wamctl.Controller(u.arm.arm_model, u.ctrl_config)
        compiled = wamctl.Controller(u.arm.arm_model, u.ctrl_config)
        for c in (by_hand, compiled):
            c.reset(q_ref)
        by_hand.move_joints(q, v, acc)
        plan = wamctl.plan_position_joint(u.ik.model, u.ik.data, u._position_joint_action, q_ref, a)
        for got, want in zip(plan, (q, v, acc)):            # what a real backend sends to wamd
            np.testing.assert_allclose(got, want, atol=1e-12)
        assert wamctl.command_position_joint(compiled, u.ik.model, u.ik.data, u._position_joint_action, q_ref,
                                             a) is None
        for _ in range(round(cfg.step_profile_s * cfg.control_hz) + 5):
            by_hand.tick(q_ref)
            compiled.tick(q_ref)
            np.testing.assert_allclose(compiled.output["q_des"], by_hand.output["q_des"], atol=1e-12)
        np.testing.assert_allclose(compiled.output["q_des"], q, atol=1e-12)   # arrived at the IK's solution
        env.step(np.r_[a, -1.0, -1.0])


def test_the_7dof_arm_steps_through_the_controllers_6d_cartesian_mode():
    env, obs = _reach(arm="wam7")
    _, _, _, _, info = env.step(np.r_[0.5, 0.0, -0.5, 0.0, 0.0, 0.3, -1.0, -1.0])
    ticks = info["controller_ticks"]
    assert np.all(ticks["mode"] == wamctl.Mode.CARTESIAN.value)
    assert ticks["wdes"].shape == (50, 6) and np.all(np.isfinite(ticks["wdes"]))


def test_joint_mode_moves_each_joint_by_max_joint_step():
    env, obs = _reach(action_mode="joint")
    q0 = obs["observation"][:4].copy()
    a = np.array([1.0, -1.0, 0.5, 0.0, -1.0, -1.0])
    env.step(a)
    obs, *_ = env.step(np.r_[np.zeros(4), -1.0, -1.0])
    np.testing.assert_allclose(obs["observation"][:4] - q0, 0.1 * a[:4], atol=0.01)


@pytest.mark.parametrize("blend", [True, False])
def test_consecutive_steps_blend_into_one_motion_and_add_to_the_last_target(blend):
    """blend_steps (the default): a step's joint move lasts 1.5 steps and the next step's starts in
    its deceleration, so a constant action moves the reference at one speed, with no stop (and no
    10 Hz) at each step; either way a step adds to the last step's target (the controller's
    rest_target), not to where the reference has got to."""
    env, obs = _reach(action_mode="joint", blend_steps=blend)
    q0 = env.unwrapped._q_ref.copy()
    a = np.array([0.3, 0.0, 0.0, 0.0, -1.0, -1.0])
    speeds = []
    for _ in range(5):
        obs, _, _, _, info = env.step(a)
        speeds.append(info["controller_ticks"]["qddes"][:, 0])
    np.testing.assert_allclose(env.unwrapped._q_ref - q0, [5 * 0.3 * 0.1, 0, 0, 0], atol=1e-9)
    between = np.concatenate(speeds[1:4])                  # steps 2-4: the motion between its start and end
    if blend:
        assert between.min() > 0.9 * between.max()
    else:
        assert between.min() < 0.01 * between.max()        # rest to rest within each step


def test_a_step_adds_to_the_last_target_but_never_winds_it_up_ahead_of_a_lagging_arm():
    """_step_base: on plan, the next step adds to the last step's target (the reference has a
    quarter of the move left); an arm that fell behind (wamd advancing on fewer ticks than the wall
    clock's, a capped profile) gets its next step from at most 0.3 of the move ahead of it."""
    env, _ = _reach(action_mode="joint")
    u = env.unwrapped
    base = u._q_ref.copy()
    delta = np.array([0.03, -0.02, 0.01, 0.0])
    goal = base + delta
    np.testing.assert_allclose(u._step_base(base, goal, base + 0.75 * delta), goal)          # on plan
    np.testing.assert_allclose(u._step_base(base, goal, base + 0.2 * delta), base + 0.5 * delta)   # behind
    np.testing.assert_allclose(u._step_base(base, goal, base), base + 0.3 * delta)           # not moved at all


def test_a_step_can_be_told_to_last_as_long_as_a_real_one_did():
    """set_next_step_duration (a real episode's twin, wam db resim): the next
    step runs that long (whole mocap frames), the one after it dt again; the
    task's clock counts a step either way."""
    env, _ = _reach()
    u = env.unwrapped
    a = np.zeros(env.action_space.shape)
    u.set_next_step_duration(0.234)
    _, _, _, _, info = env.step(a)
    assert len(info["controller_ticks"]["t"]) == 115             # 23 frames of 5 ticks at 500 Hz
    assert len(info["tracking"].t) == 23
    assert info["ground_truth"]["time"] == pytest.approx(0.23)
    _, _, _, _, info = env.step(a)
    assert len(info["controller_ticks"]["t"]) == u.cfg.ticks_per_step
    assert info["tracking"].t[0] == pytest.approx(0.24)              # the camera's clock carries on
    with pytest.raises(ValueError, match="seconds must be finite and positive"):
        u.set_next_step_duration(0.0)


def test_out_of_range_actions_are_clipped_like_gymnasiums_clipaction():
    a_big = np.array([5.0, -3.0, 2.0, 9.0, 4.0, -7.0])
    runs = []
    for a in (a_big, np.clip(a_big, -1, 1)):
        env, _ = _reach()
        runs.append(env.step(a))
    np.testing.assert_array_equal(runs[0][0]["observation"], runs[1][0]["observation"])


@pytest.mark.parametrize("bad,match", [(np.array([np.nan, 0, 0, 0, 0, 0]), r"non-finite entries at index \[0\]"),
                                       (np.array([0, 0, np.inf, 0, -np.inf, 0]), r"index \[2, 4\]"),
                                       (np.zeros(5), r"shape \(6,\)")])
def test_nan_inf_or_misshapen_actions_raise_a_clear_error_and_change_nothing(bad, match):
    env, obs = _reach()
    t0 = env.unwrapped.data.time
    with pytest.raises(InvalidAction, match=match):
        env.step(bad)
    assert env.unwrapped.data.time == t0                       # nothing was simulated
    obs2, *_ = env.step(np.zeros(6))                            # and the episode goes on
    assert np.all(np.isfinite(obs2["observation"]))


def test_step_before_reset_is_refused():
    env = gym.make("WAMReach-v0", disable_env_checker=True).unwrapped
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(6))


def test_a_diverging_simulation_truncates_with_a_warning_and_needs_a_reset():
    env = gym.make("WAMGrasp-v0", objects="box")
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    v = u.index.object_qvel["box"]
    u.data.qfrc_applied[v + 2] = 1e16                           # a force no solver survives
    with pytest.warns(RuntimeWarning, match="diverged"):
        obs2, r, term, trunc, info = env.step(np.zeros(6))
    assert trunc and info["diverged"]
    assert len(info["controller_ticks"]["t"]) < 50              # the short log MuJoCo left
    for k in obs2:
        assert np.all(np.isfinite(obs2[k]))                     # the last valid observation
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(6))
    obs3, _ = env.reset(seed=1)                                 # a reset recovers a valid state
    obs4, _, _, trunc4, info4 = env.step(np.zeros(6))
    assert not trunc4 and not info4["diverged"]


def test_a_refused_command_is_reported_and_the_arm_holds():
    env, obs = _reach(action_mode="joint")
    # drive J2 forward, the tool down towards the table: the controller's table guard refuses the path
    refused = None
    for _ in range(15):
        obs, _, _, _, info = env.step(np.array([0.0, 1.0, 0.0, 0.0, -1.0, -1.0]))
        refused = refused or info["command_refused"]
    assert refused is not None and "table" in refused
    tool_z = info["ground_truth"]["tool_position"][2]
    assert tool_z > env.unwrapped.table_z + 0.015


def test_the_hand_closes_at_its_speed_and_stops_each_finger_on_the_object():
    env = gym.make("WAMGrasp-v0", objects="box")
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    a = np.zeros(6)
    a[4] = 1.0
    obs, *_ = env.step(a)
    fingers = obs["observation"][17:20]
    # 0.1 s at 2 rad/s: 0.2 rad, not the servo's jump
    np.testing.assert_allclose(fingers, 0.2, atol=0.03)
    for _ in range(15):
        obs, *_ = env.step(a)
    # no object: the fingers close until they meet each other (a stall, as on an object) and stop there
    f = obs["observation"][17:20]
    assert np.all(f > 1.5) and np.all(f < u.hand_closed)
    assert np.all(u.data.ctrl[u._hand_act[:3]] - f <= u.cfg.finger_stall_lag + 0.03)
    a[4] = -1.0
    for _ in range(15):
        obs, *_ = env.step(a)
    np.testing.assert_allclose(obs["observation"][17:20], 0.0, atol=0.03)


def test_controller_faults_are_reported_and_cleared_at_the_next_step():
    env, obs = _reach()
    u = env.unwrapped
    # a bad encoder reading latches a fault (the plant's qpos made NaN would diverge MuJoCo; feed the
    # controller directly instead)
    u.controller.tick(np.full(4, np.nan))
    assert u.controller.faults & wamctl.FAULT_BAD_MEASUREMENT
    obs, _, _, _, info = env.step(np.zeros(6))
    assert info["faults_cleared"] & wamctl.FAULT_BAD_MEASUREMENT
    assert np.all(np.isfinite(obs["observation"]))


def test_dense_and_sparse_rewards_follow_compute_reward_for_batches():
    env = gym.make("WAMReach-v0", reward_type="dense").unwrapped
    ag = np.array([[0.5, 0, 0], [0.5, 0, 0]])
    dg = np.array([[0.5, 0, 0.005], [0.5, 0.3, 0.4]])
    np.testing.assert_allclose(env.compute_reward(ag, dg, [{}, {}]), [-0.005, -0.5])
    sparse = gym.make("WAMReach-v0").unwrapped
    np.testing.assert_array_equal(sparse.compute_reward(ag, dg, [{}, {}]), [0.0, -1.0])
    grasp = gym.make("WAMGrasp-v0", reward_type="dense", objects="box").unwrapped
    ag = np.array([[0.5, 0, -0.2], [0.5, 0, -0.3]])
    dg = np.array([[0.5, 0, -0.2], [0.5, 0, -0.2]])
    r = grasp.compute_reward(ag, dg, np.array([{"tool_to_object": 0.0}, {"tool_to_object": 0.1}]))
    np.testing.assert_allclose(r, [1.0, -0.1 - 10 * 0.1])
    with pytest.raises(KeyError, match="copy_info_dict"):
        grasp.compute_reward(ag, dg, [{}, {}])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sparse_grasp = gym.make("WAMGrasp-v0", objects="box").unwrapped
        np.testing.assert_array_equal(sparse_grasp.compute_reward(ag, dg, [{}, {}]), [0.0, -1.0])
