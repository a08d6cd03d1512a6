"""The Gymnasium environments as a user meets them: registration, the
checkers of Gymnasium and stable-baselines3, spaces, seeding, the documented
reset distributions, pickling and bad arguments."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import wam_env  # noqa: F401
from wam_description.scene import PLACE_AZIMUTH
from wam_env.envs.grasp import LIFT_HEIGHT
from wam_env.envs.reach import GOAL_X, GOAL_Y, GOAL_Z_ABOVE_TABLE
from wam_env.errors import EnvConfigError, WamEnvError
from wam_gad.records import ControllerTicks, TrackingFrames
from wam_env.registration import ENVS
from wam_description.objects import OBJECTS

CONFIGS = [("WAMReach-v0", {}), ("WAMReach-v0", {"reward_type": "dense", "action_mode": "joint"}),
           ("WAMGrasp-v0", {}), ("WAMGrasp-v0", {"reward_type": "dense"}),
           ("WAMReach-v0", {"arm": "wam7"}), ("WAMGrasp-v0", {"arm": "wam7", "objects": "box"})]


def test_importing_wam_env_registers_every_environment():
    for env_id in ENVS:
        assert env_id in gym.registry
        spec = gym.spec(env_id)
        assert spec.max_episode_steps == ENVS[env_id][2]


@pytest.mark.parametrize("env_id,kwargs", CONFIGS)
def test_gymnasium_and_sb3_checkers_pass(env_id, kwargs):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings():
        # the unbounded observation Box warns, as Gymnasium's own MuJoCo environments do
        warnings.filterwarnings("ignore", message=".*Box observation space.*infinity.*")
        check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env.unwrapped, warn=True)
    env.close()


@pytest.mark.parametrize("arm,mode,n_act,n_obs", [("wam4", "cartesian", 6, 21), ("wam4", "joint", 6, 21),
                                                   ("wam7", "cartesian", 8, 27), ("wam7", "joint", 9, 27)])
def test_spaces_follow_the_documented_tables(arm, mode, n_act, n_obs):
    reach = gym.make("WAMReach-v0", arm=arm, action_mode=mode)
    grasp = gym.make("WAMGrasp-v0", arm=arm, action_mode=mode, objects="box")
    for env, extra in ((reach, 0), (grasp, 12)):
        assert env.action_space.shape == (n_act,)
        assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
        assert env.observation_space["observation"].shape == (n_obs + extra,)
        assert env.observation_space["achieved_goal"].shape == (3,)
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        env.close()


def _episode(env_id: str, seed: int, steps: int, **kwargs):
    env = gym.make(env_id, **kwargs)
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    out = [(obs, info)]
    for _ in range(steps):
        out.append(env.step(env.action_space.sample()))
    env.close()
    return out


def test_the_same_seed_gives_the_same_episode_and_another_seed_another():
    a = _episode("WAMGrasp-v0", 7, 8)
    b = _episode("WAMGrasp-v0", 7, 8)
    c = _episode("WAMGrasp-v0", 8, 8)
    for x, y in zip(a, b, strict=True):
        for k in ("observation", "achieved_goal", "desired_goal"):
            np.testing.assert_array_equal(x[0][k], y[0][k])
        assert x[-1]["tracking"] == y[-1]["tracking"]        # noise, dropouts: the same draws
        if "controller_ticks" in x[-1]:
            assert x[-1]["controller_ticks"] == y[-1]["controller_ticks"]
            assert x[1] == y[1]                               # reward
    assert not np.array_equal(a[-1][0]["observation"], c[-1][0]["observation"])


def test_reach_reset_distribution_is_the_documented_one():
    env = gym.make("WAMReach-v0").unwrapped
    goals, starts = [], []
    for s in range(40):
        obs, info = env.reset(seed=s)
        goals.append(obs["desired_goal"])
        starts.append(info["ground_truth"]["q"])
    goals, starts = np.array(goals), np.array(starts)
    tz = env.table_z
    for g in goals:
        assert GOAL_X[0] <= g[0] <= GOAL_X[1] and GOAL_Y[0] <= g[1] <= GOAL_Y[1]
        assert tz + GOAL_Z_ABOVE_TABLE[0] <= g[2] <= tz + GOAL_Z_ABOVE_TABLE[1]
    # uniform: spread over the box, not stuck at a point
    assert np.ptp(goals[:, 0]) > 0.6 * (GOAL_X[1] - GOAL_X[0])
    assert np.ptp(goals[:, 1]) > 0.6 * (GOAL_Y[1] - GOAL_Y[0])
    # start: the ready pose +- start_noise per joint, at rest, hand open
    dev = np.abs(starts - env.ready_q)
    assert dev.max() <= env.cfg.start_noise + 1e-9 and dev.max() > 0.5 * env.cfg.start_noise
    p, R = env._tool()
    assert np.linalg.norm(env.ik.fk(env.ready_q)[0] - [0.5, 0.0, -0.1]) < 1e-4


def test_grasp_reset_places_objects_within_the_documented_ranges():
    env = gym.make("WAMGrasp-v0").unwrapped
    seen = set()
    for s in range(45):
        obs, info = env.reset(seed=s)
        name = info["object"]
        seen.add(name)
        spec = OBJECTS[name]
        gt = info["ground_truth"]
        p = gt["object_position"]
        r, phi = np.hypot(p[0], p[1]), np.arctan2(p[1], p[0])
        assert spec.place_radius[0] - 1e-9 <= r <= spec.place_radius[1] + 1e-9
        assert PLACE_AZIMUTH[0] <= phi <= PLACE_AZIMUTH[1]
        assert p[2] == pytest.approx(env.table_z + spec.half_height)          # resting upright on the table
        q = gt["object_quaternion"]                                            # x, y, z, w: a yaw only
        assert abs(q[0]) < 1e-12 and abs(q[1]) < 1e-12
        assert spec.mass_range[0] <= gt["object_mass"] <= spec.mass_range[1]
        assert spec.friction_range[0] <= gt["object_friction"] <= spec.friction_range[1]
        # the goal: lift 0.1 m above the tracked resting position
        assert obs["desired_goal"][2] == pytest.approx(obs["achieved_goal"][2] + LIFT_HEIGHT, abs=1e-9)
        # tracked, not the truth: calibration error (1 mm, 1 mrad at ~2 m) and marker noise
        assert 0 < np.linalg.norm(obs["achieved_goal"] - p) < 0.012
    assert seen == {"box", "cylinder", "sphere"}


def test_observation_holds_measurements_and_info_holds_the_truth():
    env = gym.make("WAMGrasp-v0", objects="box", marker_noise=0.002, calibration_error=(0.0, 0.0))
    obs, info = env.reset(seed=3)
    for _ in range(3):
        obs, r, term, trunc, info = env.step(np.zeros(6))
    o = obs["observation"]
    gt = info["ground_truth"]
    tracked = o[21:24]
    assert not np.array_equal(tracked, gt["object_position"])                 # marker noise reaches the observation
    assert np.linalg.norm(tracked - gt["object_position"]) < 0.01
    assert not np.array_equal(o[:4], gt["q"])                                  # encoder quantisation
    assert np.abs(o[:4] - gt["q"]).max() < 1e-3
    assert isinstance(info["controller_ticks"], ControllerTicks)
    assert isinstance(info["tracking"], TrackingFrames)


def test_the_step_records_are_the_databases_record_types():
    """One record type (issue 13): info["controller_ticks"] and info["tracking"]
    are the wam_gad batches the recorder stores, read by name or by attribute."""
    env = gym.make("WAMGrasp-v0", objects="cylinder")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(6))
    ticks = info["controller_ticks"]
    assert type(ticks) is ControllerTicks and ControllerTicks.from_mapping(ticks) is ticks
    assert set(ticks.keys()) == {"t", "block", "mode", "q", "qd", "qdes", "qddes", "wdes", "wddes", "tau"}
    assert len(ticks) == 50 and ticks["q"] is ticks.q                          # 0.1 s at 500 Hz
    assert ticks["q"].shape == (50, 4) and ticks["wdes"].shape == (50, 4)
    np.testing.assert_array_equal(ticks["block"], np.arange(1, 51))           # a fresh block count per episode
    np.testing.assert_allclose(np.diff(ticks["t"]), 0.002)
    assert not ticks.q.flags.writeable                                         # a record owns its data
    tr = info["tracking"]
    assert type(tr) is TrackingFrames and TrackingFrames.from_mapping(tr) is tr
    assert set(tr.keys()) == {"t", "frame_updated", "raw_markers", "trackables"}
    assert len(tr["raw_markers"]) == 10 and all(m.shape == (4, 3) for m in tr.raw_markers)   # 100 Hz, four markers
    np.testing.assert_allclose(tr["t"], 0.01 * np.arange(1, 11))
    cyl = tr["trackables"]["cylinder"]
    assert cyl is tr.track("cylinder")
    assert set(cyl.keys()) == {"name", "marker_base", "tracked", "position", "quaternion", "marker_actual",
                               "marker_expected", "marker_error"}
    assert cyl["quaternion"].shape == (10, 4) and cyl["marker_expected"].shape == (10, 4, 3)
    seen = ~np.isnan(cyl["marker_error"])
    assert seen.any() and np.nanmax(cyl["marker_error"]) < 0.01               # eq. 3.18: matched markers are close
    assert dict(ticks).keys() == set(ticks.keys())                             # usable as a mapping
    assert pickle.loads(pickle.dumps(ticks)) == ticks and pickle.loads(pickle.dumps(tr)) == tr
    with pytest.raises(KeyError, match="ControllerTicks has no field 'qdd'; its fields: t, block"):
        ticks["qdd"]


def test_a_seven_dof_episode_records_its_six_cartesian_values(tmp_path):
    """The 7-DOF arm's Cartesian set point is a full pose (6 values), stored and read back as such."""
    from wam_gad import Database, RecordEpisodes
    env = RecordEpisodes(gym.make("WAMReach-v0", arm="wam7"), db=str(tmp_path / "gad.sqlite"), policy="zeros")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.full(8, 0.2))
    assert info["controller_ticks"].wdes.shape == (50, 6)
    eid = env.experiment_id
    env.close()
    with Database(str(tmp_path / "gad.sqlite")) as db:
        ep = db.load_episode(eid)
    np.testing.assert_array_equal(ep.ticks.wdes, info["controller_ticks"].wdes)


def test_an_environment_pickles_as_its_arguments():
    env = gym.make("WAMGrasp-v0", objects="box", marker_noise=0.001).unwrapped
    env.reset(seed=1)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.cfg == env.cfg
    o1, _ = clone.reset(seed=5)
    o2, _ = env.reset(seed=5)
    np.testing.assert_array_equal(o1["observation"], o2["observation"])


@pytest.mark.parametrize("kwargs,match", [({"arm": "wam5"}, "arm must be one of"),
                                          ({"objects": ("box", "teapot")}, "unknown object 'teapot'"),
                                          ({"physics_hz": 1234}, "integer multiple"),
                                          ({"policy_hz": 30}, "integer multiple|divide"),
                                          ({"marker_dropout": 1.0}, r"marker_dropout must be in \[0, 1\)"),
                                          ({"controller": "fast"}, r"controller must be one of \('full', 'thesis', 'wamd'\)"),
                                          ({"speed": 2}, "unknown environment argument")])
def test_bad_arguments_name_what_is_wrong(kwargs, match):
    with pytest.raises(EnvConfigError, match=match) as e:
        gym.make("WAMGrasp-v0", **kwargs)
    assert isinstance(e.value, WamEnvError) and isinstance(e.value, ValueError)


@pytest.mark.parametrize("controller, expected", [
    ("full", ("moving_average", True, True, True)), ("thesis", ("backward_euler", False, False, False)),
    ("wamd", ("backward_euler", True, False, False))])   # wamd's own defaults: a real episode's twin runs as the arm did
def test_the_controller_presets_set_the_estimator_and_feed_forwards(controller, expected):
    env = gym.make("WAMGrasp-v0", controller=controller)
    c = env.unwrapped.sim_config
    assert (c.estimator, c.inertia_ff, c.friction_comp, c.coriolis_comp) == expected
    env.close()


# --------------------------------------------------------------------------- reset(options=...) (issue 19, item 5)

def test_reset_options_place_the_object_given_and_where_given():
    env = gym.make("WAMGrasp-v0")
    _, info = env.reset(seed=0, options={"object": "sphere", "object_pose": (0.55, 0.1, 0.3)})
    assert info["object"] == "sphere"
    p = info["ground_truth"]["object_position"]
    assert p[:2] == pytest.approx([0.55, 0.1], abs=2e-3)
    # without options the seeded draw is what it always was (the options do not shift the stream)
    _, a = env.reset(seed=4)
    _, b = env.reset(seed=4, options={"object": a["object"]})
    np.testing.assert_array_equal(a["ground_truth"]["object_position"], b["ground_truth"]["object_position"])
    env.close()


def test_the_simulation_starts_the_arm_where_asked():
    """arm_q (the simulation's own option: a real episode re-simulated from
    where it began) sets the start joints; the seeded draws stay the same."""
    env = gym.make("WAMGrasp-v0", objects="box")
    q = [0.1, 0.6, -0.05, 2.0]
    _, a = env.reset(seed=2)
    _, b = env.reset(seed=2, options={"arm_q": q})
    np.testing.assert_allclose(b["ground_truth"]["q"], q, atol=1e-12)
    np.testing.assert_array_equal(a["ground_truth"]["object_position"], b["ground_truth"]["object_position"])
    env.close()


def test_reach_takes_its_goal_as_an_option():
    env = gym.make("WAMReach-v0")
    obs, _ = env.reset(seed=0, options={"goal": (0.5, 0.1, -0.1)})
    np.testing.assert_allclose(obs["desired_goal"], [0.5, 0.1, -0.1])
    env.close()


@pytest.mark.parametrize("env_id,options,match", [
    ("WAMGrasp-v0", {"object": "banana"}, r"object 'banana' is not one of this environment's objects \['box'"),
    ("WAMGrasp-v0", {"colour": "red"}, r"unknown option\(s\) 'colour'; WAMGraspEnv accepts object: .*; object_pose:"),
    ("WAMGrasp-v0", {"object_pose": (3.0, 0.0, 0.0)}, r"object_pose \(3, 0\) is outside the workspace"),
    ("WAMGrasp-v0", {"object_pose": "here"}, r"object_pose is \(x, y, yaw\) in m and rad, got 'here'"),
    ("WAMGrasp-v0", ["object"], r"reset\(options=...\) takes a dict, got list"),
    ("WAMGrasp-v0", {"arm_q": [0.0, 9.0, 0.0, 2.0]},
     r"arm_q J2 = 9.0000 rad is outside its limits \[-1.9700, 1.9700\]"),
    ("WAMGrasp-v0", {"arm_q": [0.0]}, r"arm_q is 4 finite joint angles \(rad\), got \[0.0\]"),
    ("WAMReach-v0", {"goal": (0.5, 0.0)}, r"goal must be \(x, y, z\) inside the workspace"),
    ("WAMReach-v0", {"object": "box"}, r"unknown option\(s\) 'object'; WAMReachEnv accepts goal:"),
])
def test_reset_refuses_unknown_or_bad_options_before_anything_moves(env_id, options, match):
    env = gym.make(env_id)
    with pytest.raises(EnvConfigError, match=match) as e:
        env.reset(seed=0, options=options)
    assert "\n" not in str(e.value)
    env.close()
