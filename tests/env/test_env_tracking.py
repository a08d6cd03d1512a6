"""The simulated motion-capture path (thesis §3.1.2-§3.4.2): markers in the
left-handed camera frame, rigid-body fit, eqs. 3.14-3.18, held poses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wam_env.errors import MotionCaptureError
from wam_env.rotations import quat_left_to_right, quat_multiply, quat_from_matrix, transform_left_to_right
from wam_description.objects import OBJECTS
import wamctl
from wam_env.tracking import MarkerTracker, TrackerConfig

from mocap_reference import ReferenceMarkerTracker, horn_fit, reference_record

BOX = np.array(OBJECTS["box"].markers)


def _poses(n: int, seed: int = 0):
    rot = Rotation.random(n, random_state=seed)
    p = np.random.default_rng(seed).uniform([0.4, -0.3, -0.3], [0.7, 0.3, 0.0], (n, 3))
    return rot, p


def _tracker(**kw) -> MarkerTracker:
    tr = MarkerTracker(TrackerConfig(**kw), {"box": BOX})
    tr.start(np.random.default_rng(0))
    return tr


def test_noise_free_tracking_recovers_the_true_pose_through_the_left_handed_camera():
    tr = _tracker(marker_noise=0.0, marker_dropout=0.0, calibration_error=(0.0, 0.0))
    rot, p = _poses(20)
    fr = tr.observe(np.arange(20) * 0.01, {"box": (rot.as_matrix(), p)}, np.random.default_rng(1))
    np.testing.assert_allclose(fr.position["box"], p, atol=1e-12)
    np.testing.assert_allclose(fr.quaternion["box"], rot.as_quat(canonical=True), atol=1e-12)
    assert np.all(fr.quaternion["box"][:, 3] >= 0)                     # x, y, z, w with w >= 0
    assert np.all(fr.tracked["box"]) and np.all(fr.frame_updated)
    np.testing.assert_allclose(fr.marker_error["box"], 0.0, atol=1e-12)  # eq. 3.18
    # raw markers in the base frame are the markers' true positions
    expect = np.einsum("fij,kj->fki", rot.as_matrix(), BOX) + p[:, None]
    np.testing.assert_allclose(fr.markers, expect, atol=1e-12)


def test_what_the_camera_reports_is_left_handed():
    tr = _tracker(marker_noise=0.0, marker_dropout=0.0, calibration_error=(0.0, 0.0))
    rot, p = _poses(1)
    left = tr.camera_view("box", rot.as_matrix(), p)[0]
    T = tr.T_base_camera_true
    right = (left * [1, 1, -1])                                         # eq. 3.14
    np.testing.assert_allclose(T[:3, :3] @ right.T + T[:3, 3:4], (rot.as_matrix()[0] @ BOX.T) + p[0][:, None],
                               atol=1e-12)
    # the mirror image is not a rotation of the object's markers: a fit of the
    # unflipped base markers to it leaves residuals
    q, t = horn_fit(BOX, left[None], np.ones((1, len(BOX))))
    R = Rotation.from_quat(q[0]).as_matrix()
    assert np.abs(left - (BOX @ R.T + t[0])).max() > 1e-3


def test_the_fast_quaternion_path_is_eqs_311_to_316_of_the_rotations_module():
    """The tracker folds §3.3.2's reflection and eq. 3.16 into one product;
    it must equal the step-by-step path with wam_env.rotations."""
    tr = _tracker(marker_noise=0.0, marker_dropout=0.0, calibration_error=(0.002, 0.003))
    rot, p = _poses(5, seed=3)
    left = tr.camera_view("box", rot.as_matrix(), p)
    q_l, p_l = horn_fit(BOX * [1, 1, -1], left, np.ones((5, len(BOX))))
    T_bc = tr.T_base_camera
    fr = tr.observe(np.zeros(5), {"box": (rot.as_matrix(), p)}, np.random.default_rng(0))
    for f in range(5):
        q_r = quat_left_to_right(q_l[f])
        q = quat_multiply(quat_from_matrix(T_bc[:3, :3]), q_r)
        q = q if q[3] >= 0 else -q
        np.testing.assert_allclose(fr.quaternion["box"][f], q, atol=1e-12)
        T_l = np.eye(4)
        T_l[:3, :3] = Rotation.from_quat(q_l[f]).as_matrix()
        T_l[:3, 3] = p_l[f]
        T_bo = T_bc @ transform_left_to_right(T_l)                       # eqs. 3.15, 3.16
        np.testing.assert_allclose(fr.position["box"][f], T_bo[:3, 3], atol=1e-12)


def test_marker_noise_gives_sub_millimetre_poses():
    tr = _tracker(marker_noise=0.0003, marker_dropout=0.0, calibration_error=(0.0, 0.0))
    rot, p = _poses(400, seed=5)
    fr = tr.observe(np.zeros(400), {"box": (rot.as_matrix(), p)}, np.random.default_rng(2))
    err = np.linalg.norm(fr.position["box"] - p, axis=1)
    # four markers: the centroid averages the noise; the body origin is off the centroid
    assert 0.0001 < np.median(err) < 0.001
    assert np.nanmedian(fr.marker_error["box"]) < 0.001


def test_dropped_markers_are_nan_and_a_frame_without_three_holds_the_last_pose():
    tr = _tracker(marker_noise=0.0, marker_dropout=0.45, calibration_error=(0.0, 0.0))
    rot, p = _poses(200, seed=7)
    fr = tr.observe(np.arange(200) * 0.01, {"box": (rot.as_matrix(), p)}, np.random.default_rng(3))
    seen = ~np.isnan(fr.markers[..., 0])
    assert 0.4 < 1 - seen.mean() < 0.5
    fitted = seen.sum(axis=1) >= 3
    np.testing.assert_array_equal(fr.tracked["box"], fitted)
    assert fitted.any() and (~fitted).any()
    idx = np.flatnonzero(fitted)
    np.testing.assert_allclose(fr.position["box"][idx], p[idx], atol=1e-12)
    for f in np.flatnonzero(~fitted):
        before = idx[idx < f]
        if len(before):                                  # §3.4.2: copied from the last available update
            np.testing.assert_array_equal(fr.position["box"][f], fr.position["box"][before[-1]])
            assert np.all(np.isnan(fr.marker_error["box"][f]))
    # a dropped marker is unmatched (NaN), a seen one is matched (eq. 3.18)
    err = fr.marker_error["box"][idx]
    np.testing.assert_array_equal(np.isnan(err), ~seen[idx])


def test_a_lost_frame_is_flagged_and_a_held_pose_is_reported_until_the_next_fit():
    tr = _tracker(marker_noise=0.0, marker_dropout=0.0, frame_dropout=0.5, calibration_error=(0.0, 0.0))
    rot, p = _poses(40, seed=9)
    R = rot.as_matrix()
    fr = tr.observe(np.arange(40) * 0.01, {"box": (R, p)}, np.random.default_rng(4))
    assert (~fr.frame_updated).any() and fr.frame_updated.any()
    np.testing.assert_array_equal(fr.tracked["box"], fr.frame_updated)
    last = fr.position["box"][-1]
    # a session whose cameras lose every frame keeps reporting the seeded (last) pose
    tr2 = MarkerTracker(TrackerConfig(marker_noise=0.0, marker_dropout=0.0, frame_dropout=0.9999999,
                                      calibration_error=(0.0, 0.0)), {"box": BOX})
    tr2.start(np.random.default_rng(0))
    tr2.seed_pose("box", last, fr.quaternion["box"][-1])
    fr2 = tr2.observe(np.array([0.5]), {"box": (R[:1], p[:1])}, np.random.default_rng(5))
    assert not fr2.tracked["box"][0]
    np.testing.assert_array_equal(fr2.position["box"][0], last)


def test_calibration_error_moves_every_pose_by_the_same_rigid_transform():
    tr = _tracker(marker_noise=0.0, marker_dropout=0.0, calibration_error=(0.002, 0.002))
    rot, p = _poses(10, seed=11)
    fr = tr.observe(np.zeros(10), {"box": (rot.as_matrix(), p)}, np.random.default_rng(6))
    E = tr.T_base_camera @ np.linalg.inv(tr.T_base_camera_true)        # estimated vs true T_base^camera
    assert not np.allclose(E, np.eye(4))
    np.testing.assert_allclose(fr.position["box"], p @ E[:3, :3].T + E[:3, 3], atol=1e-12)


@pytest.mark.parametrize("markers,match", [(BOX[:2], "at least 3 markers"),
                                           (np.array([[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0.0]]), "collinear")])
def test_unusable_marker_layouts_are_refused(markers, match):
    with pytest.raises(MotionCaptureError, match=match):
        MarkerTracker(TrackerConfig(), {"thing": markers})


def test_every_object_in_the_scene_has_a_usable_marker_layout():
    MarkerTracker(TrackerConfig(), {n: np.array(s.markers) for n, s in OBJECTS.items()})


@pytest.mark.parametrize("kw", [{"rate_hz": 0}, {"marker_noise": -1e-3}, {"frame_dropout": 1.0},
                                {"calibration_error": (0.001,)}])
def test_bad_tracker_settings_are_refused(kw):
    with pytest.raises(MotionCaptureError):
        TrackerConfig(**kw)


# ---------------------------------------------------------------- the C++ path is the numpy reference

@pytest.mark.parametrize("kw", [
    dict(marker_noise=0.0003, marker_dropout=0.02, frame_dropout=0.0, calibration_error=(0.001, 0.001)),
    dict(marker_noise=0.001, marker_dropout=0.45, frame_dropout=0.2, calibration_error=(0.003, 0.002)),
    dict(marker_noise=0.0, marker_dropout=0.0, frame_dropout=0.0, calibration_error=(0.0, 0.0)),
])
def test_the_compiled_tracker_gives_the_numpy_references_frames_from_the_same_draws(kw):
    """wamctl.mocap_observe replaced the numpy arithmetic (tests/env/mocap_reference.py);
    with the same generator state both draw the same noise and dropouts, so
    every output agrees to round-off, across calls (held poses carry over)."""
    cfg = TrackerConfig(**kw)
    fast, ref = MarkerTracker(cfg, {"box": BOX}), ReferenceMarkerTracker(cfg, {"box": BOX})
    fast.start(np.random.default_rng(3))
    ref.start(np.random.default_rng(3))
    np.testing.assert_array_equal(fast.T_base_camera, ref.T_base_camera)
    g1, g2 = np.random.default_rng(8), np.random.default_rng(8)
    rot, p = _poses(60, seed=13)
    R = rot.as_matrix()
    for chunk in np.array_split(np.arange(60), 6):        # six environment steps of ten frames
        t = chunk * 0.01
        a = fast.observe(t, {"box": (R[chunk], p[chunk])}, g1)
        b = ref.observe(t, {"box": (R[chunk], p[chunk])}, g2)
        np.testing.assert_array_equal(a.frame_updated, b["frame_updated"])
        np.testing.assert_array_equal(a.tracked["box"], b["tracked"]["box"])
        np.testing.assert_allclose(a.markers, b["markers"], atol=1e-12)
        np.testing.assert_allclose(a.position["box"], b["position"]["box"], atol=1e-12)
        np.testing.assert_allclose(a.quaternion["box"], b["quaternion"]["box"], atol=1e-12)
        np.testing.assert_allclose(a.marker_error["box"], b["marker_error"]["box"], atol=1e-12)
        rec = reference_record(BOX, b, "box", cfg.match_radius)
        np.testing.assert_allclose(a.marker_expected["box"], rec["expected"], atol=1e-12)
        np.testing.assert_allclose(a.marker_actual["box"], rec["actual"], atol=1e-12)
        np.testing.assert_allclose(a.marker_match_error["box"], rec["dist"], atol=1e-12)


def test_the_compiled_horn_fit_is_the_numpy_one():
    rng = np.random.default_rng(0)
    rot, p = _poses(30, seed=2)
    for f in range(30):
        seen = rot[f].apply(BOX) + p[f] + rng.normal(0, 0.001, BOX.shape)
        w = np.ones(len(BOX))
        w[f % len(BOX)] = 0.0 if f % 3 == 0 else 1.0
        q, t = wamctl.horn_fit(BOX, seen, w)
        q_ref, t_ref = horn_fit(BOX, seen[None], w[None])
        np.testing.assert_allclose(q, q_ref[0], atol=1e-12)
        np.testing.assert_allclose(t, t_ref[0], atol=1e-12)
    with pytest.raises(ValueError, match="three"):
        wamctl.horn_fit(BOX, BOX, np.array([1.0, 1.0, 0.0, 0.0]))
