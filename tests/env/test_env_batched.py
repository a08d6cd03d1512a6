"""The batched environment (issue 17): ``gym.make_vec`` on our ids gives
:class:`WAMVectorEnv`, N worlds whose physics runs on C++ worker threads. Its
steps are those of N single environments with the same seeds, value for
value, with Gymnasium 1.x's autoreset semantics; a refused batch moves no arm."""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import wam_env  # noqa: F401
import wamctl.sim
from wam_env.envs.grasp import WAMGraspEnv
from wam_env.envs.vector import WAMVectorEnv
from wam_env.errors import EnvConfigError, InvalidAction, ResetNeeded
from wam_env.scripted import ScriptedGrasp


def _assert_same_step(batched, single, t: int) -> None:
    (ob, rb, tb, ub, ib), (os_, rs, ts, us, is_) = batched, single
    for k in os_:
        np.testing.assert_array_equal(ob[k], os_[k], err_msg=f"step {t}: observation[{k!r}]")
    np.testing.assert_array_equal(rb, rs, err_msg=f"step {t}: rewards")
    np.testing.assert_array_equal(tb, ts, err_msg=f"step {t}: terminated")
    np.testing.assert_array_equal(ub, us, err_msg=f"step {t}: truncated")
    assert set(ib) == set(is_), f"step {t}: info keys {sorted(set(ib) ^ set(is_))}"
    for k in ("is_success", "_is_success", "faults", "command_refused"):
        if k in is_:
            np.testing.assert_array_equal(ib[k], is_[k], err_msg=f"step {t}: info[{k!r}]")
    if "controller_ticks" in is_:
        for i, (a, b) in enumerate(zip(ib["controller_ticks"], is_["controller_ticks"])):
            if b is not None:
                np.testing.assert_array_equal(a.q, b.q, err_msg=f"step {t}: world {i}'s controller ticks")


@pytest.mark.parametrize("env_id,kwargs", [("WAMGrasp-v0", {"max_episode_steps": 30}),
                                           ("WAMReach-v0", {"max_episode_steps": 25, "arm": "wam7"})])
def test_batched_steps_equal_single_environments_step_by_step_across_resets(env_id, kwargs):
    batched = gym.make_vec(env_id, num_envs=3, **kwargs)
    sync = gym.make_vec(env_id, num_envs=3, vectorization_mode="sync", **kwargs)
    assert isinstance(batched, WAMVectorEnv) and batched.threads == min(3, os.cpu_count())
    ob, _ = batched.reset(seed=11)
    os_, _ = sync.reset(seed=11)
    for k in os_:
        np.testing.assert_array_equal(ob[k], os_[k])
    rng = np.random.default_rng(0)
    resets = 0
    for t in range(200):
        a = rng.uniform(-1, 1, batched.action_space.shape)
        out_b, out_s = batched.step(a), sync.step(a)
        _assert_same_step(out_b, out_s, t)
        resets += int(np.sum(out_s[2] | out_s[3]))
    assert resets >= 3 * (200 // kwargs["max_episode_steps"]) - 3     # every world went through several episodes
    batched.close()
    sync.close()


def test_scripted_grasps_succeed_and_terminate_alike_batched_and_single():
    """Terminations as well as truncations: the scripted grasp over two
    worlds, each world's policy fed its own observation and info."""
    batched = gym.make_vec("WAMGrasp-v0", num_envs=2, objects="box")
    sync = gym.make_vec("WAMGrasp-v0", num_envs=2, vectorization_mode="sync", objects="box")
    policies = [ScriptedGrasp(env) for env in batched.envs]
    obs, info = batched.reset(seed=0)
    os_, _ = sync.reset(seed=0)
    for p, name in zip(policies, info["object"]):
        p.reset({"object": name})
    successes = 0
    for t in range(160):
        a = np.stack([p({k: v[i] for k, v in obs.items()}, {"object": info["object"][i]})
                      for i, p in enumerate(policies)])
        out_b, out_s = batched.step(a), sync.step(a)
        _assert_same_step(out_b, out_s, t)
        obs, _, term, trunc, step_info = out_b
        successes += int(np.sum(term))
        for i in np.flatnonzero(term | trunc):          # the next step resets world i (NEXT_STEP)
            policies[i].reset({})
        if "object" in step_info:
            info = {"object": np.where(step_info.get("_object", False), step_info["object"], info["object"])}
    assert successes >= 2
    batched.close()
    sync.close()


def test_same_step_autoreset_reports_the_final_observation_as_gymnasium_does():
    batched = gym.make_vec("WAMReach-v0", num_envs=2, max_episode_steps=3, autoreset_mode="SameStep")
    sync = gym.make_vec("WAMReach-v0", num_envs=2, vectorization_mode="sync", max_episode_steps=3,
                        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})
    assert batched.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    batched.reset(seed=4)
    sync.reset(seed=4)
    a = np.zeros(batched.action_space.shape)
    for t in range(3):
        out_b, out_s = batched.step(a), sync.step(a)
        _assert_same_step(out_b, out_s, t)
    info = out_b[4]
    assert out_b[3].all() and info["_final_obs"].all()
    for i in range(2):
        np.testing.assert_array_equal(info["final_obs"][i]["observation"], out_s[4]["final_obs"][i]["observation"])
    # the observation returned is the new episode's first one
    assert not np.array_equal(out_b[0]["observation"][0], info["final_obs"][0]["observation"])


def test_disabled_autoreset_refuses_a_step_of_an_ended_world_until_it_is_reset_by_mask():
    venv = WAMVectorEnv(WAMGraspEnv, 2, max_episode_steps=2, autoreset_mode=AutoresetMode.DISABLED, objects="box")
    venv.reset(seed=0)
    a = np.zeros(venv.action_space.shape)
    venv.step(a)
    _, _, _, trunc, _ = venv.step(a)
    assert trunc.all()
    with pytest.raises(ResetNeeded, match=r"worlds \[0, 1\] ended.*reset_mask"):
        venv.step(a)
    obs, info = venv.reset(options={"reset_mask": np.array([True, False])})
    assert info["_is_success"].tolist() == [True, False]          # world 0's reset info only
    with pytest.raises(ResetNeeded, match=r"worlds \[1\]"):
        venv.step(a)
    venv.reset(options={"reset_mask": np.array([False, True])})
    venv.step(a)
    venv.close()


def test_one_bad_action_refuses_the_whole_batch_and_no_arm_moves():
    venv = WAMVectorEnv(WAMGraspEnv, 2, objects="box")
    venv.reset(seed=1)
    q0 = [env.data.qpos[:env.n].copy() for env in venv.envs]
    rest0 = [np.array(env.controller.rest_target) for env in venv.envs]
    a = np.full(venv.action_space.shape, 0.5)
    a[1, 0] = np.nan
    with pytest.raises(InvalidAction, match=r"world 1: action has non-finite entries at index \[0\]"):
        venv.step(a)
    for env, q, rest in zip(venv.envs, q0, rest0):     # world 0's good action was not handed on either
        np.testing.assert_array_equal(env.data.qpos[:env.n], q)
        np.testing.assert_array_equal(np.array(env.controller.rest_target), rest)
    with pytest.raises(ValueError, match=r"shape \(2, 6\).*got \(6,\)"):
        venv.step(a[0])
    venv.close()


def test_seeds_worlds_as_gymnasium_does_and_refuses_bad_arguments():
    venv = gym.make_vec("WAMGrasp-v0", num_envs=2, objects="box")
    a, _ = venv.reset(seed=[5, 6])
    b, _ = venv.reset(seed=5)                                     # int: world i gets seed + i
    np.testing.assert_array_equal(a["observation"], b["observation"])
    with pytest.raises(ValueError, match="one per world"):
        venv.reset(seed=[1, 2, 3])
    venv.close()
    for bad, match in (({"num_envs": 0}, "num_envs"), ({"num_envs": 2, "threads": -1}, "threads"),
                       ({"num_envs": 2, "autoreset_mode": "Later"}, "autoreset_mode")):
        with pytest.raises(EnvConfigError, match=match):
            WAMVectorEnv(WAMGraspEnv, **bad)


def test_a_world_cannot_run_twice_at_once_and_a_dropped_run_is_waited_for():
    env = gym.make("WAMReach-v0").unwrapped
    env.reset(seed=0)
    pool = wamctl.sim.StepPool(1)
    p = env._begin_step(np.zeros(env.action_space.shape))
    args = (env.controller, env.arm.plant, env.cfg.ticks_per_frame, p.frames, 0.01, env.hand_servo, p.object_qpos)
    run = pool.start(*args)
    with pytest.raises(ValueError, match="still running"):
        pool.start(*args)
    log = run.result()
    assert log["frames"] == p.frames and log["q"].shape == (p.frames * env.cfg.ticks_per_frame, env.n)
    with pytest.raises(RuntimeError, match="taken already"):
        run.result()
    del run
    pool.start(*args)         # dropped unread: its destructor waits, so the world is free again
    pool.start(*args).result()


# ---------------------------------------------------------------------- SB3
def test_the_sb3_adapter_steps_as_dummy_vec_env_over_single_environments():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    from wam_env.sb3 import BatchedVecEnv
    kw = {"objects": "box", "max_episode_steps": 12}
    ours = BatchedVecEnv.make("WAMGrasp-v0", 2, seed=3, env_kwargs=kw)
    peer = make_vec_env("WAMGrasp-v0", n_envs=2, seed=3, env_kwargs=kw, vec_env_cls=DummyVecEnv)
    oa, ob = ours.reset(), peer.reset()
    for k in ob:
        assert oa[k].dtype == ob[k].dtype and oa[k].shape == ob[k].shape
        np.testing.assert_array_equal(oa[k], ob[k])
        assert all(ours.observation_space[k].contains(row) for row in oa[k])
    rng = np.random.default_rng(1)
    ends = 0
    for t in range(30):
        a = rng.uniform(-1, 1, (2, *ours.action_space.shape)).astype(np.float32)
        (oa, ra, da, ia), (ob, rb, db, ib) = ours.step(a), peer.step(a)
        for k in ob:
            np.testing.assert_array_equal(oa[k], ob[k], err_msg=f"step {t}: {k}")
        assert ra.dtype == rb.dtype and da.dtype == db.dtype
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(da, db)
        for x, y in zip(ia, ib):
            assert x["TimeLimit.truncated"] == y["TimeLimit.truncated"] and x["is_success"] == y["is_success"]
            assert ("terminal_observation" in x) == ("terminal_observation" in y)
            if "terminal_observation" in y:
                np.testing.assert_array_equal(x["terminal_observation"]["observation"],
                                              y["terminal_observation"]["observation"])
        ends += int(db.sum())
    assert ends == 4                                    # two episodes of 12 steps ended in each world
    # HER relabels through compute_reward in the worlds themselves
    r = ours.env_method("compute_reward", oa["achieved_goal"], oa["desired_goal"], [{}, {}], indices=[0])[0]
    assert r.shape == (2,)
    assert ours.get_attr("n") == [4, 4] and ours.env_is_wrapped(gym.Wrapper) == [False, False]
    ours.close()
    peer.close()


def test_sac_with_her_trains_on_four_worlds_filling_one_buffer_column_each():
    from stable_baselines3 import SAC, HerReplayBuffer
    from stable_baselines3.common.vec_env import VecMonitor

    from wam_env.sb3 import BatchedVecEnv
    venv = VecMonitor(BatchedVecEnv.make("WAMReach-v0", 4, seed=0))
    model = SAC("MultiInputPolicy", venv, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
                learning_starts=240, batch_size=64, policy_kwargs=dict(net_arch=[32, 32]), seed=0, device="cpu")
    model.learn(total_timesteps=480)          # the first episodes end at 4 × 50 steps: HER samples from then on
    buf = model.replay_buffer
    assert model.num_timesteps >= 480 and buf.pos == 120 and len(model.ep_info_buffer) >= 8
    # four worlds, four different trajectories: each column's goals are its own world's
    goals = buf.observations["desired_goal"][:50, :, :]
    assert len({tuple(np.round(goals[0, j], 6)) for j in range(4)}) == 4
    assert (buf.ep_length[:100] == 50).all()                    # whole 50-step episodes, column by column
    venv.close()


def test_her_keeps_only_the_scalar_step_infos_a_fall_penalty_reads():
    """``LightInfoHerReplayBuffer``: the infos a grasp reward reads, kept and
    relabelled, without each step's ticks and camera frames."""
    from stable_baselines3 import SAC

    from wam_env.sb3 import BatchedVecEnv, LightInfoHerReplayBuffer
    venv = BatchedVecEnv.make("WAMGrasp-v0", 2, seed=0, env_kwargs=dict(objects="box", fall_penalty=19.0))
    model = SAC("MultiInputPolicy", venv, replay_buffer_class=LightInfoHerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future", copy_info_dict=True),
                learning_starts=210, batch_size=32, policy_kwargs=dict(net_arch=[32, 32]), seed=0, device="cpu")
    model.learn(total_timesteps=220)          # the first episodes end at 2 × 100 steps
    buf = model.replay_buffer
    kept = [info for row in buf.infos[:buf.pos] for info in row]
    assert len(kept) == 2 * buf.pos and all({"object_fell", "tool_to_object"} <= info.keys() for info in kept)
    assert all(isinstance(v, (bool, int, float, str, np.floating, np.integer)) for info in kept for v in info.values())
    batch = buf.sample(64)                    # relabelled goals, rewards recomputed from the kept infos
    assert batch.rewards.shape == (64, 1) and set(np.unique(batch.rewards)) <= {-20.0, -19.0, -1.0, 0.0}   # −19: fell, goal relabelled reached
    venv.close()


def test_scripted_demonstrations_fill_a_two_world_her_buffer_episode_by_episode():
    from stable_baselines3 import SAC, HerReplayBuffer

    from wam_env.demonstrations import DemoSet, add_scripted_demonstrations
    from wam_env.sb3 import BatchedVecEnv
    venv = BatchedVecEnv.make("WAMGrasp-v0", 2, seed=0, env_kwargs={"objects": "box"})
    model = SAC("MultiInputPolicy", venv, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
                learning_starts=10, batch_size=32, policy_kwargs=dict(net_arch=[32, 32]), seed=0, device="cpu")
    demos = BatchedVecEnv.make("WAMGrasp-v0", 2, env_kwargs={"objects": "box"})
    kept = DemoSet()
    stats = add_scripted_demonstrations(model, demos, 3, seed=0, progress=False, keep=kept)
    buf = model.replay_buffer
    assert stats.episodes >= 3 and stats.successes == stats.episodes and stats.transitions == 2 * buf.pos
    # every stored transition belongs to a closed episode (the one still running was cut as a time-out)
    assert (buf.ep_length[:buf.pos] > 0).all() and buf.dones[buf.pos - 1].all()
    # each world's column holds its own successes: the sparse reward 0 ends them
    ends = np.argwhere(buf.dones[:buf.pos].astype(bool) & ~buf.timeouts[:buf.pos].astype(bool))
    assert len(ends) >= 3 and (buf.rewards[ends[:, 0], ends[:, 1]] == 0.0).all()
    # the pairs kept for cloning are those ended episodes' steps, each with its own observation
    rows = [(t, c) for c in (0, 1) for t in range(int(ends[ends[:, 1] == c, 0].max()) + 1)
            if (ends[:, 1] == c).any()]
    obs, actions = kept.arrays()
    assert len(kept) == len(rows)
    order = lambda a: np.lexsort(np.round(a, 5).T)                  # noqa: E731  (the worlds end in any order)
    want_a = np.array([buf.actions[t, c] for t, c in rows])
    want_o = np.array([buf.observations["observation"][t, c] for t, c in rows])
    np.testing.assert_allclose(actions[order(actions)], want_a[order(want_a)], atol=1e-6)
    np.testing.assert_allclose(obs["observation"][order(obs["observation"])], want_o[order(want_o)], atol=1e-5)
    model.learn(total_timesteps=40)
    assert model.num_timesteps >= 40
    demos.close()
    venv.close()


def test_a_world_that_needs_a_reset_refuses_the_batch_before_any_arm_moves():
    venv = WAMVectorEnv(WAMGraspEnv, 2, objects="box")
    venv.reset(seed=2)
    venv.envs[1]._needs_reset = True                            # as after a divergence
    q0 = venv.envs[0].data.qpos.copy()
    with pytest.raises(ResetNeeded, match=r"world 1 needs reset\(\).*no world was stepped"):
        venv.step(np.full(venv.action_space.shape, 0.5))
    np.testing.assert_array_equal(venv.envs[0].data.qpos, q0)
    venv.close()


def test_an_error_mid_step_waits_for_every_world_and_each_then_needs_a_reset(monkeypatch):
    venv = WAMVectorEnv(WAMGraspEnv, 3, objects="box")
    venv.reset(seed=3)
    world1 = venv.envs[1]

    def broken(pending, run):
        raise RuntimeError("observation failed")

    monkeypatch.setattr(world1, "_end_step", broken)
    with pytest.raises(RuntimeError, match="observation failed"):
        venv.step(np.full(venv.action_space.shape, 0.5))
    # the step failed as a whole: every world ran its physics (waited for), none may go on unreset
    assert [e._needs_reset for e in venv.envs] == [True, True, True]
    monkeypatch.undo()
    with pytest.raises(ResetNeeded, match="world 0"):
        venv.step(np.zeros(venv.action_space.shape))
    venv.reset(seed=4)                                          # no world is still busy on the pool
    obs, *_ = venv.step(np.zeros(venv.action_space.shape))
    assert np.isfinite(obs["observation"]).all()
    venv.close()
