"""Frame conversions (thesis §3.2.1, §3.3) against hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wam_bridge.tracking.errors import FrameConversionError
from wam_bridge.tracking.frames import (CameraConvention, base_T_object, camera_T_object, camera_to_stream_points,
                                        camera_to_stream_quaternion, make_transform, matrix_to_quaternion,
                                        quaternion_to_matrix, stream_to_camera_points, stream_to_camera_quaternion)
from wam_bridge.tracking.markers import (correlate_markers, expected_markers, fit_rigid_transform, marker_errors)
from wam_bridge.tracking.natnet_types import (Frame, FrameSuffix, ModelDefinitions, NatNetVersion, RigidBody,
                                              RigidBodyDescription)
from wam_bridge.tracking.observation import MarkerObject, TrackingPipeline

L, Y, Z = CameraConvention.LEFT_HANDED, CameraConvention.MOTIVE_Y_UP, CameraConvention.Z_UP
s45 = math.sqrt(0.5)


def test_thesis_example_marker_2_1_3_becomes_2_1_minus_3():
    """§3.2.1: "(2, 1, 3) ... in this right-handed frame is (2, 1, -3)" (eq. 3.14)."""
    assert stream_to_camera_points([2, 1, 3], L).tolist() == [2, 1, -3]


def test_left_handed_quaternion_hand_case():
    """A rotation about x by +90° in left-handed coordinates takes y to z_L.
    In the z-flipped frame z_L is -z_R, so it takes y to -z_R: Rx(-90°)."""
    q_left = [s45, 0.0, 0.0, s45]
    R_left = quaternion_to_matrix(q_left)
    assert np.allclose(R_left @ [0, 1, 0], [0, 0, 1])
    q_right = stream_to_camera_quaternion(q_left, L)
    assert np.allclose(q_right, [-s45, 0.0, 0.0, s45])  # (-e1, -e2, e3, e4)
    assert np.allclose(quaternion_to_matrix(q_right) @ [0, 1, 0], [0, 0, -1])


def test_left_handed_pose_maps_marker_base_positions_onto_the_markers():
    """The check that decides eq. 3.11's sign: object pose and marker base
    positions given in left-handed coordinates, converted, must put the
    markers where the converted raw markers are (eqs. 3.15, 3.17, 3.18)."""
    rng = np.random.default_rng(3)
    F = np.diag([1.0, 1.0, -1.0])
    for _ in range(20):
        R_left = Rotation.random(random_state=rng).as_matrix()
        p_left = rng.normal(size=3)
        mb_left = rng.normal(scale=0.05, size=(4, 3))
        markers_left = mb_left @ R_left.T + p_left  # what the left-handed tracker measures
        q_left = Rotation.from_matrix(R_left).as_quat()  # obeys eq. 3.12 in its own coordinates
        T = camera_T_object(p_left, q_left, L)
        me = expected_markers(T, stream_to_camera_points(mb_left, L))
        assert np.allclose(me, stream_to_camera_points(markers_left, L), atol=1e-12)
        # eq. 3.11 as printed, (e1, e2, -e3, e4), gives the inverse rotation
        printed = np.array([q_left[0], q_left[1], -q_left[2], q_left[3]])
        Tp = make_transform(quaternion_to_matrix(printed), F @ p_left)
        err = marker_errors(expected_markers(Tp, mb_left @ F), markers_left @ F)
        assert err.max() > 1e-3


def test_y_up_to_z_up_hand_cases():
    # Motive Y-up (x right, y up, z toward the viewer) -> Z-up: (x, y, z) -> (x, -z, y)
    assert np.allclose(stream_to_camera_points([1, 2, 3], Y), [1, -3, 2])
    # a turn about Motive's vertical (y) is a turn about z in the Z-up frame
    a = 0.7
    q = stream_to_camera_quaternion([0, math.sin(a / 2), 0, math.cos(a / 2)], Y)
    assert np.allclose(q, [0, 0, math.sin(a / 2), math.cos(a / 2)])
    assert np.allclose(stream_to_camera_points([4, 5, 6], Z), [4, 5, 6])


@pytest.mark.parametrize("conv", list(CameraConvention))
def test_conversions_invert(conv):
    rng = np.random.default_rng(1)
    p = rng.normal(size=(5, 3))
    q = Rotation.random(5, random_state=rng).as_quat()
    assert np.allclose(camera_to_stream_points(stream_to_camera_points(p, conv), conv), p)
    back = camera_to_stream_quaternion(stream_to_camera_quaternion(q, conv), conv)
    assert np.allclose(np.abs(np.sum(back * q, axis=1)), 1.0)


def test_eq_3_12_matches_scipy_and_eq_3_13_survives_half_turns():
    rng = np.random.default_rng(2)
    q = Rotation.random(50, random_state=rng).as_quat()
    assert np.allclose(quaternion_to_matrix(q), Rotation.from_quat(q).as_matrix())
    half_turn = quaternion_to_matrix([0.0, s45, s45, 0.0])  # e4 = 0: eq. 3.13 divides by zero
    q_back = matrix_to_quaternion(half_turn)
    assert np.allclose(quaternion_to_matrix(q_back), half_turn)


def test_eq_3_16_hand_computed():
    """Camera 1 m along x0, turned 90° about z0; object 1 m along the camera's
    y. In base coordinates the object is at the origin, turned 90°."""
    Rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T_bc = make_transform(Rz90, [1.0, 0.0, 0.0])
    T_co = make_transform(np.eye(3), [0.0, 1.0, 0.0])
    T_bo = base_T_object(T_bc, T_co)
    assert np.allclose(T_bo[:3, 3], [0.0, 0.0, 0.0]) and np.allclose(T_bo[:3, :3], Rz90)
    # and with the object pose straight from a left-handed stream
    T_co_l = camera_T_object([0.0, 1.0, -0.5], [0, 0, 0, 1], L)
    assert np.allclose(base_T_object(T_bc, T_co_l)[:3, 3], [0.0, 0.0, 0.5])
    with pytest.raises(FrameConversionError, match="T_base\\^camera"):
        base_T_object(np.diag([1.0, 1.0, -1.0, 1.0]), T_co)


def test_optimal_assignment_where_nearest_neighbour_fails():
    """Expected markers at x = 0 and 1, measured at 0.9 and -1.05. Marker by
    marker, the first takes 0.9 (its nearest) and leaves the second 2.05 away,
    beyond the gate; the optimal pairing is 0 <-> -1.05 and 1 <-> 0.9."""
    expected = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    measured = np.array([[0.9, 0, 0], [-1.05, 0, 0]])
    a = correlate_markers(expected, measured, gate=1.5)
    assert a.tolist() == [1, 0]
    assert np.allclose(marker_errors(expected, measured, a), [1.05, 0.1])
    assert correlate_markers(expected, measured, gate=1.0).tolist() == [-1, 0]
    assert np.isnan(marker_errors(expected, measured, np.array([-1, 0]))[0])


def test_rigid_fit_recovers_a_pose_and_refuses_collinear_markers():
    rng = np.random.default_rng(4)
    model = rng.normal(scale=0.05, size=(5, 3))
    T = make_transform(Rotation.random(random_state=rng).as_matrix(), [0.3, -0.2, 1.0])
    obs = expected_markers(T, model)
    obs[2] = np.nan  # occluded
    fit = fit_rigid_transform(model, obs)
    assert np.allclose(fit.T, T, atol=1e-12) and fit.rms < 1e-12
    with pytest.raises(FrameConversionError, match="collinear"):
        fit_rigid_transform([[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]], [[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]])
    with pytest.raises(FrameConversionError, match="at least 3"):
        fit_rigid_transform(model[:2], obs[:2])


def test_simulation_path_solves_pose_from_noisy_markers():
    """observe_markers: noisy camera markers -> rigid fit -> eq. 3.16 -> m_e,
    m_a, m_err, as an environment would produce its tracked-object observation."""
    rng = np.random.default_rng(5)
    T_bc = make_transform(Rotation.random(random_state=rng).as_matrix(), [0.5, 1.0, 2.0])
    T_bo = make_transform(Rotation.random(random_state=rng).as_matrix(), [0.6, 0.1, 0.05])
    mb = np.array([[0.03, 0, 0], [-0.015, 0.026, 0], [-0.015, -0.026, 0.02], [0, 0, 0.08]])  # object frame
    markers_cam = expected_markers(np.linalg.inv(T_bc) @ T_bo, mb) + rng.normal(0, 0.0003, (4, 3))
    pipe = TrackingPipeline(T_bc, Y)
    obs = pipe.observe_markers([MarkerObject("cup", 1, camera_to_stream_points(mb, Y),
                                             camera_to_stream_points(markers_cam, Y))])
    cup = obs.trackables["cup"]
    assert cup.tracking_valid and np.linalg.norm(cup.tpos - T_bo[:3, 3]) < 2e-3
    assert np.all(cup.merr < 2e-3) and np.allclose(cup.mapos, expected_markers(T_bc, markers_cam))
    hidden = camera_to_stream_points(markers_cam, Y)
    hidden[1:] = np.nan
    cup2 = pipe.observe_markers([MarkerObject("cup", 1, camera_to_stream_points(mb, Y), hidden)]).trackables["cup"]
    assert not cup2.tracking_valid and np.allclose(cup2.T_base_object, cup.T_base_object)


def test_a_solve_the_markers_do_not_bear_out_is_rejected_at_the_last_accepted_pose():
    """Two markers swapped (mislabelled): the fit is a wrong pose with centimetres of error; the
    pipeline reports it untracked, rejected, at the last accepted pose (issue 15, item 2)."""
    mb = np.array([[0.03, 0, 0], [-0.015, 0.026, 0], [-0.015, -0.026, 0.02], [0, 0, 0.08]])
    T_bo = make_transform(Rotation.from_euler("z", 0.3).as_matrix(), [0.6, 0.1, 0.05])
    seen = camera_to_stream_points(expected_markers(T_bo, mb), Y)
    pipe = TrackingPipeline(np.eye(4), Y)
    good = pipe.observe_markers([MarkerObject("cup", 1, camera_to_stream_points(mb, Y), seen)]).trackables["cup"]
    assert good.tracking_valid and not good.rejected
    swapped = seen[[0, 2, 1, 3]]
    bad = pipe.observe_markers([MarkerObject("cup", 1, camera_to_stream_points(mb, Y), swapped)]).trackables["cup"]
    assert bad.rejected and not bad.tracking_valid and pipe.rejected == {"cup": 1}
    assert bad.mean_error > 0.005
    np.testing.assert_allclose(bad.T_base_object, good.T_base_object, atol=1e-12)
    assert bad.last_track == good.last_track


def test_a_stream_without_markers_is_judged_by_the_solves_mean_error_alone():
    v = NatNetVersion(4, 1)
    desc = RigidBodyDescription("cup", 1, -1, (0, 0, 0), None, ((0.03, 0, 0), (0, 0.03, 0), (0, 0, 0.03)), (1, 2, 3), ())
    suffix = FrameSuffix(0, 0, 0.0, 0, 0, 0, None, None, 0)

    def frame(mean_error):
        return Frame(v, 1, (), (), (RigidBody(1, (0.5, 0.1, 0.2), (0, 0, 0, 1), mean_error, 0x01),), (), suffix)

    pipe = TrackingPipeline(np.eye(4), Y)
    models = ModelDefinitions(v, rigid_bodies=(desc,))
    assert pipe.observe(frame(0.0003), models).trackables["cup"].tracking_valid
    assert pipe.observe(frame(0.02), models).trackables["cup"].rejected

