"""The hand's contacts estimated where nothing measures them (issue 18, item 1;
:mod:`wam_gad.analysis.contact_estimate`): the shapes' signed distances, the
strain gauges' model, the tracked pose's error, and the estimate itself
against MuJoCo's own contacts of a simulated grasp — from exact inputs, from
the noisy measured ones, and from a hand that reports its motors ahead of
its fingers, as the real one does under load.

Positions are compared on the object (in its frame): the estimate places its
contacts through the tracked pose, and the grasp's quality is about the
object."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import wam_env  # noqa: F401  (registers the environments)
from wam_description import load
from wam_description.objects import OBJECTS
from wam_description.objects.parts import Part, box, part_mesh
from wam_env.scripted import ScriptedGrasp
from wam_gad.analysis import ContactEstimator, EstimateConfig, StrainModel, TrackedPose, tracked_pose
from wam_gad.analysis.contact_estimate import _PartDistance
from wam_gad.records import GraspContacts, TrackableTrack

EXACT = EstimateConfig(samples=1, object_position_sd=0.0, object_rotation_sd=0.0, arm_joint_sd=0.0, hand_joint_sd=0.0,
                       spread_sd=0.0, strain_error=0.0)
NO_STRAIN = np.full(3, np.nan)


@pytest.fixture(scope="module")
def held_box():
    """The scripted grasp of the box (seed 0) in simulation, three steps after
    it is lifted: what the test bed would measure, the truth, and MuJoCo's
    contacts."""
    env = gym.make("WAMGrasp-v0", objects=("box",))
    policy = ScriptedGrasp(env)
    obs, info = env.reset(seed=0)
    policy.reset(info)
    lifted = 0
    for _ in range(100):
        obs, _, terminated, truncated, info = env.step(policy(obs, info))
        lifted += bool(info["lifted"])
        if lifted == 3 or terminated or truncated:
            break
    assert lifted == 3
    gt = info["ground_truth"]
    x, y, z, w = gt["object_quaternion"]
    truth = TrackedPose(Rotation.from_quat([x, y, z, w]).as_matrix(), gt["object_position"])
    env.close()
    return {"q": info["controller_ticks"]["q"][-1], "q_true": gt["q"], "hand": info["hand"].position[-1],
            "truth": truth, "track": info["tracking"].track("box"), "mujoco": info["contacts"]}


def on_object(pose: TrackedPose, points: np.ndarray) -> np.ndarray:
    return (points - pose.p) @ pose.R


def per_link(c: GraspContacts) -> dict[str, np.ndarray]:
    links = np.array(c.link)
    return {l: c.position[links == l].mean(axis=0) for l in sorted(set(c.link))}


# --------------------------------------------------------------------------- shapes

@pytest.mark.parametrize("part, point, distance, normal", [
    (box(0.03, 0.02, 0.05), (0.05, 0.0, 0.0), 0.02, (1, 0, 0)),
    (box(0.03, 0.02, 0.05), (0.0, -0.01, 0.0), -0.01, (0, -1, 0)),
    (box(0.03, 0.02, 0.05), (0.04, 0.03, 0.0), np.sqrt(2) * 0.01, (np.sqrt(0.5), np.sqrt(0.5), 0)),
    (Part("cylinder", (0.04, 0.05)), (0.0, 0.06, 0.0), 0.02, (0, 1, 0)),
    (Part("cylinder", (0.04, 0.05)), (0.0, 0.0, -0.07), 0.02, (0, 0, -1)),
    (Part("cylinder", (0.04, 0.05)), (0.05, 0.0, 0.06), np.sqrt(2) * 0.01, (np.sqrt(0.5), 0, np.sqrt(0.5))),
    (Part("sphere", (0.03,)), (0.0, 0.0, 0.01), -0.02, (0, 0, 1)),
    (Part("capsule", (0.01, 0.05)), (0.02, 0.0, 0.03), 0.01, (1, 0, 0)),
    (Part("capsule", (0.01, 0.05)), (0.0, 0.0, 0.08), 0.02, (0, 0, 1)),
    (Part("box", (0.03, 0.02, 0.05), pos=(0.1, 0, 0), quat=(np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4))),
     (0.1, 0.04, 0.0), 0.01, (0, 1, 0)),   # turned 90° about z: its 0.03 half extent along y
])
def test_signed_distance_of_each_kind_of_part(part, point, distance, normal):
    """Distances by hand: outside a face, the gap; inside, minus the depth to
    the nearest face; off an edge, the distance to the edge (√2 · 1 cm here)."""
    d, n = _PartDistance(part)(np.array([point], float))
    assert d[0] == pytest.approx(distance, abs=1e-12)
    np.testing.assert_allclose(n[0], normal, atol=1e-12)


def test_a_mesh_part_is_exact_over_its_faces_and_inside():
    """A mesh part's distance is its face planes' largest: exact inside and
    over a face (where the nearest point is on the face), as the box's own."""
    b = box(0.03, 0.02, 0.05)
    V, F = part_mesh(b)
    mesh = Part("mesh", vertices=tuple(map(tuple, V)), faces=tuple(map(tuple, F)))
    rng = np.random.default_rng(0)
    inside = rng.uniform(-1, 1, (200, 3)) * [0.03, 0.02, 0.05]
    over_face = inside * [1, 1, 0] + [0, 0, 0.05 + 0.01]
    for X in (inside, over_face):
        d_mesh, n_mesh = _PartDistance(mesh)(X)
        d_box, n_box = _PartDistance(b)(X)
        np.testing.assert_allclose(d_mesh, d_box, atol=1e-12)
        np.testing.assert_allclose(n_mesh, n_box, atol=1e-12)


# --------------------------------------------------------------------------- inputs

def test_the_strain_model_turns_a_reading_into_load_and_lead():
    h = load().hand
    m = StrainModel.from_description()
    assert m.load([h.strain_offset])[0] == 0.0 and m.load([h.strain_offset + h.strain_full_scale])[0] == 1.0
    assert m.load([h.strain_offset + 2 * h.strain_full_scale])[0] == 1.0          # saturated: at least full
    assert m.lead([h.strain_offset + h.strain_full_scale / 2])[0] == pytest.approx(0.5 * h.motor_force / h.motor_kp)
    assert np.isnan(m.load([np.nan])[0]) and m.lead([np.nan])[0] == 0.0          # no gauge: the link's angle
    # the BH8-280's 12-bit gauge reads 16 times the BH8-262's
    m280 = StrainModel.from_description(scale=16.0)
    assert m280.load([16 * (h.strain_offset + h.strain_full_scale / 4)])[0] == pytest.approx(0.25)


def test_the_tracked_pose_error_follows_from_its_marker_residuals():
    """k = 4 markers at 5 cm from their centroid with residuals of 1 mm:
    σ = √(4 · 1² / (3·4 − 6)) = 0.816 mm per axis; the centroid σ/√4, the
    rotation σ/(√4 · 0.05)."""
    mb = 0.05 * np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], float)
    def track(errors, tracked=True):
        return TrackableTrack(name="box", marker_base=mb, tracked=[tracked], position=[[0.5, 0.1, 0.0]],
                              quaternion=[[1.0, 0, 0, 0]], marker_actual=mb[None], marker_expected=mb[None],
                              marker_error=[errors])
    p = tracked_pose(track([1e-3] * 4))
    sigma = np.sqrt(4e-6 / 6)
    assert p.position_sd == pytest.approx(sigma / 2) and p.rotation_sd == pytest.approx(sigma / (2 * 0.05))
    np.testing.assert_allclose(p.R, np.eye(3))
    np.testing.assert_allclose(p.p, [0.5, 0.1, 0.0])
    assert tracked_pose(track([1e-3, np.nan, np.nan, np.nan])).position_sd == 0.0   # too few to say: the config's
    assert tracked_pose(track([1e-3] * 4, tracked=False)) is None


# --------------------------------------------------------------------------- the estimate

def test_from_exact_inputs_the_estimate_finds_mujocos_links_on_the_object(held_box):
    """The true joints, the true pose, no noise: every link MuJoCo reports is
    found and no other, each within its patch of MuJoCo's points (a finger's
    pad flat on a face: MuJoCo reports some of the patch's corners, the
    estimate its centre and, as ``position_sd``, its RMS radius), normals
    within 35° (F3's inner link is on the box's top edge, where any normal
    between the two faces' is one; MuJoCo picks one, the estimate averages
    its patch's); the draws' spread is nil."""
    est = ContactEstimator("box", config=EXACT).estimate(1.0, held_box["q_true"], held_box["hand"], NO_STRAIN,
                                                         held_box["truth"])
    mj = held_box["mujoco"]
    assert set(est.link) == set(mj.link) and len(est) == len(set(mj.link))
    truth, mine = per_link(mj), per_link(est)
    for link in truth:
        err = np.linalg.norm(on_object(held_box["truth"], truth[link]) - on_object(held_box["truth"], mine[link]))
        sd = est.position_sd[est.link.index(link)]
        assert 0 < sd < 0.01 and err < 2 * sd + 0.001, (link, err, sd)
        n_mj = np.mean(mj.normal[np.array(mj.link) == link], axis=0)
        n_est = est.normal[est.link.index(link)]
        assert n_mj @ n_est / np.linalg.norm(n_mj) > np.cos(np.radians(35)), link
    assert np.all(est.t == 1.0) and np.all(est.normal_sd == 0.0)
    np.testing.assert_allclose(est.center[0], held_box["truth"].p, atol=1e-9)     # the box's centre is its origin


def test_from_the_measured_inputs_errors_stay_within_the_stated_uncertainty(held_box):
    """The encoders' joints and the tracker's pose (0.3 mm marker noise, a
    1 mm / 1 mrad calibration error): the same links, each contact within
    three of its stated standard deviations of MuJoCo's on the object."""
    pose = tracked_pose(held_box["track"])
    est = ContactEstimator("box").estimate(1.0, held_box["q"], held_box["hand"], NO_STRAIN, pose)
    mj = held_box["mujoco"]
    assert set(est.link) == set(mj.link)
    truth = per_link(mj)
    for i, link in enumerate(est.link):
        err = np.linalg.norm(on_object(held_box["truth"], truth[link]) - on_object(pose, est.position[i]))
        assert 0 < est.position_sd[i] < 0.01 and err < 3 * est.position_sd[i], (link, err, est.position_sd[i])
    assert np.all(est.normal_sd > 0)
    # no strain reading: no force estimated
    assert np.all(est.force == 0.0) and np.all(np.isnan(est.force_sd))


def test_a_motor_ahead_of_its_finger_is_closed_back_onto_the_object(held_box):
    """The real hand reports its motors, which lead the fingers under load
    (here by the full load's 0.15 rad, the gauges at full scale): each
    pressing finger is closed from open until it meets the object, and the
    contacts come out as from the fingers' own angles."""
    h = load().hand
    lead = h.motor_force / h.motor_kp
    motors = held_box["hand"] + np.array([lead, lead, lead, 0.0])
    full = np.full(3, h.strain_offset + h.strain_full_scale)
    pose = tracked_pose(held_box["track"])
    est = ContactEstimator("box").estimate(1.0, held_box["q"], motors, full, pose)
    mj = held_box["mujoco"]
    assert set(est.link) == set(mj.link)
    truth = per_link(mj)
    for i, link in enumerate(est.link):
        err = np.linalg.norm(on_object(held_box["truth"], truth[link]) - on_object(pose, est.position[i]))
        assert err < 3 * est.position_sd[i] + 0.002, (link, err, est.position_sd[i])
    # taken at their word, the motors' angles put the fingers into the box, their contacts off by centimetres
    naive = ContactEstimator("box", config=EXACT).estimate(1.0, held_box["q"], motors, NO_STRAIN, pose)
    def mean_error(c: GraspContacts) -> float:
        return float(np.mean([np.linalg.norm(on_object(held_box["truth"], truth[l]) - on_object(pose, c.position[i]))
                              for i, l in enumerate(c.link) if l in truth]))
    assert mean_error(naive) > mean_error(est) + 0.004, (mean_error(naive), mean_error(est))


def test_the_force_balances_each_fingers_motor_torque(held_box):
    """At full load (the motors a full load's lead ahead, as the real hand
    reports them) each finger's motor pushes with its full torque, 3 N·m:
    its contacts' forces are along their normals (pushing); no contact is
    farther than a finger's length (0.12 m) from its joint, so a finger's
    forces sum to at least 3 / 0.12 = 25 N; the palm, untouched, takes none."""
    h = load().hand
    lead = h.motor_force / h.motor_kp
    motors = held_box["hand"] + np.array([lead, lead, lead, 0.0])
    full = np.full(3, h.strain_offset + h.strain_full_scale)
    est = ContactEstimator("box").estimate(1.0, held_box["q"], motors, full, tracked_pose(held_box["track"]))
    assert set(est.link) == set(held_box["mujoco"].link)
    F = np.linalg.norm(est.force, axis=1)
    # the mean of the draws' forces, each along its own draw's normal: within a few degrees of the mean
    # normal (18°; a contact on the box's edge, as F3's inner link's here, turns its normal with the draws)
    assert np.all(np.einsum("ij,ij->i", est.force, est.normal) > 0.95 * F)
    for finger in ("f1", "f2", "f3"):
        rows = [i for i, f in enumerate(est.finger) if f == finger]
        assert rows and F[rows].sum() > h.motor_force / (h.inner_length + h.outer_length), finger
    assert np.all(np.isfinite(est.force_sd)) and "palm" not in est.link


@pytest.mark.parametrize("name", sorted(OBJECTS))
def test_every_object_of_the_library_gives_a_valid_estimate_even_deep_in_the_hand(held_box, name):
    """Each library object where the box is held, the fingers reported closed
    far past it (as a hand pressing hard reports its motors): the estimate is
    a valid record (unit normals into the object, finite positions and
    uncertainties), with and without the gauges."""
    motors = np.array([1.4, 1.4, 1.4, held_box["hand"][3]])
    full = np.full(3, load().hand.strain_offset + load().hand.strain_full_scale)
    est = ContactEstimator(name)
    for strain in (full, NO_STRAIN):
        c = est.estimate(1.0, held_box["q"], motors, strain, held_box["truth"])
        assert np.allclose(np.linalg.norm(c.normal, axis=1), 1.0) and np.isfinite(c.position).all()
        assert np.isfinite(c.position_sd).all() and np.isfinite(c.normal_sd).all()


def test_the_estimate_is_repeatable_and_nothing_far_away_touches(held_box):
    pose = tracked_pose(held_box["track"])
    est = ContactEstimator("box")
    a = est.estimate(1.0, held_box["q"], held_box["hand"], NO_STRAIN, pose)
    assert a == est.estimate(1.0, held_box["q"], held_box["hand"], NO_STRAIN, pose)     # seeded draws
    far = TrackedPose(pose.R, pose.p + [0.0, 0.6, 0.0])
    assert len(est.estimate(1.0, held_box["q"], held_box["hand"], NO_STRAIN, far)) == 0


def test_the_estimators_configuration_is_checked():
    with pytest.raises(ValueError, match="samples"):
        EstimateConfig(samples=0)
    with pytest.raises(ValueError, match="tolerance"):
        EstimateConfig(tolerance=-0.001)
    with pytest.raises(KeyError, match="unknown object 'teapot'"):
        ContactEstimator("teapot")
