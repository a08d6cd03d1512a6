"""The hand's contacts with the object in simulation (issue 18, item 1): a box
held between the fingers has contacts on both sides of it, with normals into
the box and forces that squeeze it; their grasp wrench space has force
closure. Each step's ``info["contacts"]`` is the database's record, stamped
with the step's time."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import wam_env  # noqa: F401
import wam_gad
from wam_env.scripted import ScriptedGrasp
from wam_gad.analysis import contact_quality
from wam_gad.records import GraspContacts


@pytest.fixture(scope="module")
def held_box():
    """The scripted grasp of the box (seed 0), stopped at the first step the
    box is lifted: its contacts, and the box's pose."""
    env = gym.make("WAMGrasp-v0", objects=("box",))
    policy = ScriptedGrasp(env)
    obs, info = env.reset(seed=0)
    policy.reset(info)
    before = info["contacts"]
    for _ in range(100):
        obs, _, terminated, truncated, info = env.step(policy(obs, info))
        if info["lifted"] or terminated or truncated:
            break
    assert info["lifted"]
    c = info["contacts"]
    assert np.all(c.t == info["controller_ticks"]["t"][-1])      # the step's time, as env_step.t
    env.close()
    return before, c, info["ground_truth"]["object_position"]


def test_an_open_hand_away_from_the_object_touches_nothing(held_box):
    before, _, _ = held_box
    assert isinstance(before, GraspContacts) and len(before) == 0
    assert contact_quality(before).epsilon == 0.0


def test_the_held_box_is_touched_on_both_sides(held_box):
    _, c, box = held_box
    fingers = c.per_finger()
    assert len(c) >= 3 and fingers["f3"] >= 1 and fingers["f1"] + fingers["f2"] >= 1
    # the thumb (f3) faces f1 and f2 across the box: their normals are opposite
    n_thumb = np.mean([n for n, l in zip(c.normal, c.link) if l.startswith("f3")], axis=0)
    n_pair = np.mean([n for n, l in zip(c.normal, c.link) if l.startswith(("f1", "f2"))], axis=0)
    assert n_thumb @ n_pair < -0.8 * np.linalg.norm(n_thumb) * np.linalg.norm(n_pair)


def test_normals_point_into_the_box_and_forces_squeeze_it(held_box):
    _, c, box = held_box
    assert np.allclose(np.linalg.norm(c.normal, axis=1), 1.0)
    assert np.all(np.einsum("ij,ij->i", box - c.position, c.normal) > 0)      # from the contact towards the box
    assert np.all(np.einsum("ij,ij->i", c.force, c.normal) > 0)              # pushing, never pulling
    assert np.all(c.friction > 0) and np.all(c.torsion > 0)                   # condim 4: soft contacts
    # the contacts and the centre are the last physics step's, before its integration: 1 ms before the pose
    assert np.allclose(c.center, box, atol=1e-4)
    assert np.allclose(c.length, np.linalg.norm([0.03, 0.03, 0.05]))


def test_the_grasp_at_the_lift_has_force_closure(held_box):
    _, c, _ = held_box
    q = contact_quality(c)
    assert q.force_closure and q.epsilon > 0.01 and q.contacts == len(c)


def test_a_recorded_grasp_keeps_its_contacts_and_its_quality_at_the_hold(tmp_path):
    """The scripted grasp of the box, recorded: the database has every
    step's contacts and the grasp at the hold, which closes on the box."""
    with wam_gad.Database(tmp_path / "gad.sqlite") as db:
        env = wam_gad.RecordEpisodes(gym.make("WAMGrasp-v0", objects=("box",)), db=db)
        policy = ScriptedGrasp(env)
        obs, info = env.reset(seed=0)
        policy.reset(info)
        seen = []
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs, info))
            seen.append(info["contacts"])
            done = terminated or truncated
        env.close()
        ep = db.load_episode(env.experiment_id)
        assert ep.record.outcome.value == "success"
        assert ep.contacts == GraspContacts.concat([c for c in seen if len(c)])
        g = ep.record.grasp
        assert g.t_hold == ep.steps.t[-1] and g.contacts == len(seen[-1])      # held to the end
        assert g.force_closure and g.epsilon == contact_quality(seen[-1]).epsilon > 0.01
        assert g.per_finger["f3"] >= 1 and g.first_contact["f3"] is not None
        # gripped from the first two-part touch to the end; the box settles in the closing hand by about a
        # centimetre (the fingers keep closing after the first touch), then holds
        assert g.grip_t < g.t_hold and g.held_s > 1.0 and 0.0 < g.slip_m < 0.03 and g.slip_rad < 0.3
        assert [r.id for r in db.experiments(wam_gad.ExperimentFilter(min_epsilon=0.01))] == [ep.id]
