"""The real-robot path end to end against the emulated lab: ``wam calibrate``
through wamd and NatNet, then ``WAMGraspReal-v0`` (wamd over cannelloni CAN,
the BarrettHand on a pty, NatNet over UDP) with random actions, the scripted
grasp, and an episode recorded into the Grasp Acquisition Database with the
calibration it ran with.

The lab runs in a process of its own (:class:`wam_lab.EmulatedLabProcess`),
as the real lab's devices do not share the experiment's computer. Everything
here runs in wall-clock time: one calibration and three short episodes."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np

import wamctl
import pytest
from scipy.spatial.transform import Rotation

import wam_env  # noqa: F401  (registers the environments)
from wam_env.calibration import Calibration
from wam_env.envs import GraspTask, WAMRealEnv, WAMSimEnv
from wam_lab import EmulatedLabProcess, LabConfig


@pytest.fixture(scope="module")
def lab():
    with EmulatedLabProcess(LabConfig(objects=("box",), with_wamd=True, seed=0)) as lab:
        yield lab


@pytest.fixture(scope="module")
def calibration(lab, tmp_path_factory):
    """`wam calibrate` against the lab: the thesis's design (§3.2.3) driven
    through wamd, the markers read over NatNet; the saved JSON's path."""
    a = lab.addresses()
    out = tmp_path_factory.mktemp("cal") / "calibration.json"
    run = subprocess.run([sys.executable, "-m", "wam_env.cli", "calibrate", "--wamd", a["wamd"], "--natnet", a["natnet"],
                          "--unicast", "--frames", "5", "--settle", "0.2", "--out", str(out), "--quiet"],
                         capture_output=True, text=True, timeout=240)
    if run.returncode != 0:
        snap = lab.pucks.snapshot()
        stats = lab.wamd.stats[-1] if lab.wamd.stats else None
        pytest.fail(f"wam calibrate failed: {run.stderr[-2000:]}\nwamd log: {lab.wamd.stderr_lines[-5:]}\n"
                    f"wamd stats: {stats}\nemulator: {snap.position_requests} position requests, "
                    f"{snap.late_requests} answered too late, physics lag {snap.lag_s:.3f} s")
    return out


@pytest.fixture(scope="module")
def env(lab, calibration):
    a = lab.addresses()
    env = gym.make("WAMGraspReal-v0", objects="box", calibration=str(calibration), operator=lab.operator,
                   backend=dict(wamd=a["wamd"], hand_port=a["hand_port"], natnet=a["natnet"], natnet_multicast=False))
    yield env
    env.close()


def test_wam_calibrate_through_wamd_and_natnet_recovers_the_labs_true_camera_pose(lab, calibration):
    cal = Calibration.load(calibration)
    truth = lab.T_base_camera
    position_error = np.linalg.norm(cal.Tcamwam[:3, 3] - truth[:3, 3])
    angle_error = Rotation.from_matrix(cal.Tcamwam[:3, :3].T @ truth[:3, :3]).magnitude()
    print(f"calibration error: {1e3 * position_error:.2f} mm, {np.degrees(angle_error):.3f} deg")
    # 0.3 mm marker noise (the lab's default) over the 18 configurations of the design
    assert position_error < 0.003 and np.degrees(angle_error) < 0.2, (position_error, np.degrees(angle_error))
    assert cal.errmean < 0.002 and cal.source.startswith("NatNet 127.0.0.1:")
    assert not lab.pucks.snapshot().fault("VELOCITY")     # the long calibration moves stayed under VL2


_EXIT_SCRIPT = """
import sys, gymnasium as gym, wam_env
wamd, hand, natnet, cal = sys.argv[1:]
env = gym.make("WAMGraspReal-v0", objects="box", calibration=cal,
               backend=dict(wamd=wamd, hand_port=hand, natnet=natnet, natnet_multicast=False))
obs, info = env.reset(seed=0)
env.step(env.action_space.sample() * 0.1)
print("stepped", flush=True)
# no close(): the interpreter's exit must end the devices quietly too
"""


@pytest.mark.filterwarnings("ignore:env kwarg operator")
def test_a_real_env_process_exits_without_native_leak_messages(lab, calibration, tmp_path):
    """Before the module's env holds wamd's session (tests run in file order)."""
    a = lab.addresses()
    lab.operator("box", np.random.default_rng(0))
    run = subprocess.run([sys.executable, "-c", _EXIT_SCRIPT, a["wamd"], a["hand_port"], a["natnet"],
                          str(calibration)], capture_output=True, text=True, timeout=240)
    assert run.returncode == 0 and "stepped" in run.stdout, run.stderr[-3000:]
    assert "nanobind" not in run.stderr and "leaked" not in run.stderr, run.stderr[-3000:]


def test_the_real_env_passes_the_gymnasium_and_sb3_checkers_with_back_to_back_resets(env):
    """Gymnasium's check_env, but its two seed-determinism checks: a robot in
    the loop (here emulated in real time) cannot give the same observation
    twice for one seed; every other check runs, and SB3's in full."""
    from gymnasium.utils import env_checker as gc
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    e = env.unwrapped
    gc.check_observation_space(e.observation_space)
    gc.check_action_space(e.action_space)
    gc.check_reset_return_info_deprecation(e)
    gc.check_reset_return_type(e)
    gc.check_reset_options(e)
    gc.check_seed_deprecation(e)
    gc.check_returned_data_not_reused(e)
    gc.check_space_limit(e.observation_space, "observation")
    gc.check_space_limit(e.action_space, "action")
    for seed in range(4):                     # reset after reset, no step between (issue 19)
        obs, info = e.reset(seed=seed)
        assert e.observation_space.contains(obs) and info["object"] == "box"
    sb3_check_env(e, warn=False)


def test_random_actions_through_the_real_path_give_valid_observations_and_every_feedback_packet(env, lab):
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert info["experiment"]["source"] == "real" and "ground_truth" not in info
    blocks = []
    for _ in range(5):
        # half-range steps: a full-range random step asks J3 for about half its fault speed, and the Python
        # emulator, falling behind on a loaded machine (issue 15), has been seen to let the arm overshoot
        # past it (wamd: "FAULT velocity: J3 at 3.695 rad/s for 3 ticks, limit 3.000")
        obs, reward, terminated, truncated, info = env.step(0.5 * env.action_space.sample())
        assert env.observation_space.contains(obs) and np.isfinite(reward)
        ticks = info["controller_ticks"]
        assert len(ticks["block"]) > 0 and np.isfinite(ticks["q"]).all()
        # wamd's own record of each tick: a joint move or the hold after it, no fault
        assert set(np.unique(ticks["mode"])) <= {wamctl.Mode.JOINT.value, wamctl.Mode.HOLD.value}
        assert info["faults"] == 0
        blocks.append(ticks["block"])
    blocks = np.concatenate(blocks)
    # wamd numbers its feedback by controller tick: the steps hold them in order, each once
    assert (np.diff(blocks) >= 1).all(), np.unique(np.diff(blocks))
    # and every one but, on a starved machine (two busy loops beside the suite), one tick's packets in about
    # 15 000 that wamd did not send and the kernel did not drop: not yet explained (issue 15's wire-level
    # measurement is where to look); a step that lost its feedback would miss tens
    rich = env.unwrapped.wamd_arm.client.stats().rich
    assert rich.missing <= max(1, rich.expected // 10_000), rich
    assert not lab.pucks.snapshot().fault("VELOCITY")


def test_the_real_env_is_the_grasp_task_over_the_lab_and_builds_no_simulator(env, lab):
    """Task × backend (issue 13): the grasp task's class over the real backend,
    with no MuJoCo model; its local check takes the tracked resting object as
    an obstacle the hand may reach and the arm may not, as the simulation does."""
    u = env.unwrapped
    assert isinstance(u, GraspTask) and isinstance(u, WAMRealEnv) and not isinstance(u, WAMSimEnv)
    assert not hasattr(u, "model") and not hasattr(u, "data")
    env.reset(seed=1)
    box = {o.name: o for o in u._guard.obstacles}["box"]
    assert box.grasp_target
    p, _ = lab.object_pose("box")
    np.testing.assert_allclose(box.center, p, atol=0.01)


def test_the_scripted_grasp_lifts_the_box_and_estimates_its_contacts_through_the_real_path(env, lab):
    """The grasp, judged from the tracked pose; and the hand's contacts,
    estimated each step from wamd's joints, the hand's motor positions and
    strain gauges and the tracked pose (nothing measures them here), against
    the lab's true scene at the hold: on the object, where the lab's MuJoCo
    has them, within their stated uncertainty."""
    import mujoco
    from wam_description import load
    from wam_description.scene import SceneConfig, build_mjcf
    from wam_env.contacts import hand_object_contacts, subtree
    from wam_env.scripted import ScriptedGrasp
    from wam_gad.analysis import contact_quality, tracked_pose
    policy = ScriptedGrasp(env.unwrapped)
    obs, info = env.reset(seed=0)
    policy.reset(info)
    assert len(info["contacts"]) == 0                 # the hand open above the table
    strain = []
    for _ in range(150):       # 15 s of wall-clock steps; the grasp takes about 6
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        if "hand" in info:
            strain.append(info["hand"].strain[-1])
        if info["is_success"] or terminated or truncated:
            break
    assert info["is_success"], (info.get("lifted"), info.get("hold_time"), info.get("object_fell"))
    # judged from the tracked pose; the lab's truth agrees that the box is up
    p, _ = lab.object_pose("box")
    assert p[2] > env.unwrapped.table_z + 0.1
    # the strain gauges are read with the positions: the squeeze loads every finger
    assert np.all(strain[-1] > load().hand.strain_offset + 20), strain[-1]
    # the lab's true contacts now (the box held still), in a model of the lab's scene
    m = mujoco.MjModel.from_xml_string(build_mjcf(load(), SceneConfig(objects=("box",), sleep=False), timestep=0.001))
    d = mujoco.MjData(m)
    d.qpos[:] = lab.scene_qpos()
    mujoco.mj_forward(m, d)
    b = m.body("box").id
    truth = hand_object_contacts(m, d, subtree(m, m.body("palm").id), [m.geom("box").id], b, 0.1, 0.0)
    est = info["contacts"]
    assert est.per_finger()["f1"] and est.per_finger()["f2"] and est.per_finger()["f3"]
    assert set(est.link) >= set(truth.link) - {"f3_inner"}   # F3's inner link: on the box's edge, or just off it
    track = info["tracking"].track("box")
    pose = tracked_pose(track, int(np.flatnonzero(track.tracked)[-1]))
    R_true, p_true = d.xmat[b].reshape(3, 3), d.xpos[b]
    links = np.array(truth.link)
    for i, link in enumerate(est.link):
        if link in truth.link:
            on_box = (truth.position[links == link].mean(axis=0) - p_true) @ R_true
            err = np.linalg.norm(on_box - (est.position[i] - pose.p) @ pose.R)
            assert err < 3 * est.position_sd[i] + 0.002, (link, err, est.position_sd[i])
    fingers = [i for i, link in enumerate(est.link) if link.endswith(("_inner", "_outer"))]
    assert np.all(est.position_sd > 0) and np.all(np.linalg.norm(est.force[fingers], axis=1) > 0)
    assert contact_quality(est).force_closure and contact_quality(truth).force_closure


@pytest.mark.filterwarnings("ignore:env kwarg operator")   # the operator hook is a live callable: not stored, rightly
def test_an_episode_recorded_from_the_real_env_references_its_calibration(env, calibration, tmp_path):
    import wam_gad
    from wam_env.calibration_file import load_saved_calibration
    from wam_gad.gym_wrapper import RecordEpisodes
    _, record = load_saved_calibration(calibration)
    db_path = tmp_path / "gad.sqlite"
    rec = RecordEpisodes(env, db=str(db_path), experiment_type="grasp", policy="random")
    rec.reset(seed=5)
    for _ in range(3):
        rec.step(env.action_space.sample())
    eid = rec.experiment_id
    rec.close()          # ends the episode (aborted: neither success nor a fall) and closes the env, the module's last use
    with wam_gad.Database(str(db_path)) as db:
        ep = db.load_episode(eid)
    i = ep.info
    assert getattr(i.source, "value", i.source) == "real"
    # the experiment as the real test bed ran it: wamd's measured rate and the gains wamd reports
    assert (i.robot, i.dof, i.with_hand, i.controller, i.object, i.policy) == ("wam4", 4, True, "pid_torque", "box",
                                                                            "random")
    assert i.control_rate_hz == 500.0 and len(i.gains["kp"]) == 4
    assert i.robot_config["devices"]["wamd"] == env.unwrapped.backend.wamd and "mass" not in i.robot_config["object"]
    assert ep.info.calibration is not None and ep.info.calibration.uuid == record["uuid"]
    assert np.allclose(ep.info.calibration.T_cam_base, Calibration.load(calibration).Tcamwam)
    assert ep.ticks is not None and len(ep.ticks.block) > 0 and (np.diff(ep.ticks.block) == 1).all()
    # re-simulated in its twin (issue 15, item 5): the same three steps from where it began, compared
    from wam_env.resim import resimulate
    res = resimulate(eid, str(db_path))
    assert (res.twin_of, res.env_id, res.steps_run) == ("WAMGraspReal-v0", "WAMGrasp-v0", 3)
    assert res.distance is not None and res.distance.n_aligned > 0 and res.object_divergence is not None

