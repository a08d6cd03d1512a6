"""The contact record and an episode's grasp summary (issue 18): what a
:class:`~wam_gad.records.GraspContacts` accepts and refuses, and how
:func:`~wam_gad.analysis.summarise_grasp` reads an episode's contacts (the
hold is the last instant with a contact; first touches per finger; the grip
from the first instant two parts of the hand touch, and the object's slip in
the tool frame while held)."""

from __future__ import annotations

import numpy as np
import pytest

from wam_description.dh import DHChain
from wam_description.geometry import mat_to_quat_wxyz
from wam_gad.analysis import contact_quality, grip_time, object_in_tool, slip, summarise_grasp
from wam_gad.errors import RecordError
from wam_gad.records import GraspContacts, finger_of


def contacts(t: float, links: list[str], angles: list[float], radius: float = 0.05, mu: float = 0.5,
             torsion: float = 0.0) -> GraspContacts:
    """Contacts on the equator of a sphere of ``radius`` at the origin, pushing in."""
    out = np.array([[np.cos(a), np.sin(a), 0.0] for a in angles]).reshape(-1, 3)
    k = len(links)
    return GraspContacts(t=np.full(k, t), link=tuple(links), position=radius * out, normal=-out, force=-out,
                         friction=np.full(k, mu), torsion=np.full(k, torsion), center=np.zeros((k, 3)),
                         length=np.full(k, radius))


def test_a_link_names_its_finger_or_the_palm():
    assert [finger_of(x) for x in ("f1_outer", "f2_inner", "f3_outer", "palm", "wrist")] == \
        ["f1", "f2", "f3", "palm", "palm"]
    c = contacts(0.0, ["f1_outer", "f1_inner", "palm"], [0.0, 0.5, 3.0])
    assert c.per_finger() == {"f1": 2, "f2": 0, "f3": 0, "palm": 1}


@pytest.mark.parametrize("change, message", [
    (dict(normal=np.array([[0.0, 0.0, 2.0]])), "GraspContacts.normal: row 0 is [0.0, 0.0, 2.0], not a unit vector"),
    (dict(force=np.zeros((1, 2))), "GraspContacts.force: 2 columns, expected 3 (x, y, z)"),
    (dict(friction=np.zeros(2)), "GraspContacts.friction: has 2 rows, expected 1 (one per sample)"),
    (dict(link=()), "GraspContacts.link: 0 entries, expected 1"),
])
def test_a_malformed_contact_is_refused_naming_the_field(change, message):
    good = contacts(0.0, ["f1_outer"], [0.0])
    fields = {k: getattr(good, k) for k in good.keys()}
    with pytest.raises(RecordError) as e:
        GraspContacts(**{**fields, **change})
    assert str(e.value) == message


def test_a_mapping_of_fields_is_a_record_and_a_missing_key_is_named():
    good = contacts(0.0, ["f1_outer"], [0.0])
    fields = {k: getattr(good, k) for k in good.keys() if k != "torsion"}
    assert GraspContacts.from_mapping(fields) == good               # torsion left out: hard fingers
    with pytest.raises(RecordError, match=r"contacts: missing keys \['normal'\]; unknown keys \['normals'\]"):
        GraspContacts.from_mapping({**{k: v for k, v in fields.items() if k != "normal"}, "normals": good.normal})


def test_no_contact_no_grasp():
    assert summarise_grasp(GraspContacts.empty()) is None
    assert contact_quality(GraspContacts.empty()).epsilon == 0.0


def test_the_hold_is_the_last_touch_and_first_touches_are_per_finger():
    """F3 touches at 0.1 s, F1 and F2 join at 0.2 s (three hard fingers at
    120°: force closure in the plane only, so ε = 0 in 6-D), the hand lets go
    of F1 at 0.3 s: the hold is 0.3 s, with F2 and F3."""
    episode = GraspContacts.concat([
        contacts(0.1, ["f3_outer"], [np.pi]),
        contacts(0.2, ["f3_outer", "f1_outer", "f2_outer"], [np.pi, np.pi / 3, -np.pi / 3]),
        contacts(0.3, ["f3_outer", "f2_outer"], [np.pi, -np.pi / 3]),
    ])
    g = summarise_grasp(episode)
    assert g.t_hold == 0.3 and g.contacts == 2
    assert g.per_finger == {"f1": 0, "f2": 1, "f3": 1, "palm": 0}
    assert g.first_contact == {"f1": 0.2, "f2": 0.2, "f3": 0.1, "palm": None}
    assert g.epsilon == 0.0 and not g.force_closure
    with pytest.raises(ValueError, match="3 instants; take one with contacts.at"):
        contact_quality(episode)
    assert type(g).from_json(g.to_json()) == g


def test_soft_fingers_at_the_hold_give_the_quality_of_those_contacts():
    """Three soft fingers (torsion 5 mm) at 120° on the sphere's equator:
    the torsions and friction close the grasp; the summary's ε is the hold's."""
    hold = contacts(0.5, ["f1_outer", "f2_outer", "f3_outer"], [0.0, 2 * np.pi / 3, -2 * np.pi / 3], mu=0.8,
                    torsion=0.005)
    g = summarise_grasp(GraspContacts.concat([contacts(0.4, ["palm"], [0.0]), hold]))
    q = contact_quality(hold)
    assert g.force_closure and g.epsilon == q.epsilon > 0 and g.volume == q.volume


# ---------------------------------------------------------------- slip while held

def _tracked(chain: DHChain, t: np.ndarray, q: np.ndarray, rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and quaternions (w, x, y, z) in the base frame of an object
    at ``rel`` (f, 4, 4) in the tool frame of ``q`` (f, dof)."""
    T = chain.tool(q) @ rel
    return T[:, :3, 3], np.array([mat_to_quat_wxyz(R) for R in T[:, :3, :3]])


def test_an_object_carried_rigidly_by_the_moving_hand_does_not_slip():
    """The arm sweeps J1 and J2 while the object rides 12 cm ahead of the
    palm: in the tool frame it does not move, whatever the arm does."""
    chain = DHChain.load("wam4")
    t = np.linspace(0.0, 2.0, 1001)
    q = np.column_stack([0.8 * t, 0.4 + 0.3 * np.sin(t), 0.1 * t, 1.6 - 0.2 * t])
    rel = np.broadcast_to(np.eye(4), (len(t), 4, 4)).copy()
    rel[:, :3, 3] = (0.0, 0.0, 0.12)
    p, quat = _tracked(chain, t, q, rel)
    frames = np.arange(0, len(t), 5)                               # 100 Hz frames of the 500 Hz ticks
    pose = object_in_tool(chain, t, q, t[frames], np.ones(len(frames), bool), p[frames], quat[frames])
    assert np.allclose(pose.position, (0.0, 0.0, 0.12), atol=1e-12)
    assert slip(pose, 0.0, 2.0) == pytest.approx((0.0, 0.0), abs=1e-7)


def test_slip_is_the_largest_motion_in_the_tool_frame_from_the_grip_to_the_hold():
    """The object slides 1 cm down the palm's z and turns 0.2 rad about it
    between 1 s and 1.5 s; before the grip (1 s) it moved more, which does not count;
    an untracked frame is left out."""
    chain = DHChain.load("wam4")
    t = np.linspace(0.0, 2.0, 201)
    q = np.column_stack([0.5 * t, np.full_like(t, 0.5), np.zeros_like(t), np.full_like(t, 1.5)])
    s = np.clip((t - 1.0) / 0.5, 0.0, 1.0)
    s[t < 0.5] = 5.0                                                 # moving freely before the grip
    rel = np.array([np.eye(4)] * len(t))
    rel[:, :3, :3] = np.array([[[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]] for a in 0.2 * s])
    rel[:, :3, 3] = np.column_stack([np.zeros_like(t), np.zeros_like(t), 0.12 - 0.01 * s])
    p, quat = _tracked(chain, t, q, rel)
    tracked = np.ones(len(t), bool)
    tracked[150] = False
    p[150] = np.nan
    pose = object_in_tool(chain, t, q, t, tracked, p, quat)
    assert len(pose.t) == len(t) - 1
    moved, turned = slip(pose, 1.0, 2.0)
    assert moved == pytest.approx(0.01, abs=1e-9) and turned == pytest.approx(0.2, abs=1e-7)
    contacts_ = GraspContacts.concat([contacts(0.8, ["f3_outer"], [np.pi]),
                                      contacts(1.0, ["f3_outer", "f1_outer"], [np.pi, 0.0]),
                                      contacts(2.0, ["f3_outer", "f1_outer"], [np.pi, 0.0])])
    assert grip_time(contacts_) == 1.0
    g = summarise_grasp(contacts_, pose=pose)
    assert (g.grip_t, g.held_s) == (1.0, 1.0)
    assert g.slip_m == pytest.approx(0.01, abs=1e-9) and g.slip_rad == pytest.approx(0.2, abs=1e-7)
    assert summarise_grasp(contacts(0.3, ["f3_outer"], [np.pi]), pose=pose).slip_m is None   # never gripped
