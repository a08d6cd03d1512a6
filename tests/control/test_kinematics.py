"""Kinematics (wam_env.kinematics on Pinocchio) and the rotation formulas of
the thesis (wam_env.rotations): the Jacobian of eq. 2.12, the tool
configuration vector u (eqs. 2.3-2.11) with its singular cases, quaternions
(eqs. 3.10-3.13) and the handedness conversions (eqs. 3.11, 3.14)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from wam_env import rotations as rot
from wam_env import thesis
from wam_description import load
from wam_env.kinematics import Kinematics

S = np.diag([1.0, 1.0, -1.0])


@pytest.fixture(scope="module", params=["wam4", "wam7"])
def kin(request) -> Kinematics:
    return Kinematics(arm=request.param)


def _configs(kin: Kinematics, n: int, seed: int = 7) -> np.ndarray:
    return kin.random_configurations(n, np.random.default_rng(seed))


def _axes(n: int = 40, seed: int = 11) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    v = np.vstack([np.eye(3), -np.eye(3), [[1, 1, 1]], [[1, -2, 0.5]], v])
    return v / np.linalg.norm(v, axis=1, keepdims=True)


# --------------------------------------------------------------------------
# Forward kinematics and the Jacobian


def test_tool_frame_is_frame_n_plus_1_at_palm_centre(kin):
    """At q = 0 (arm straight up, thesis B.1.1) the tool sits on the z axis at
    d3 + d_tool (0.55 + 0.44 on the 4-DOF arm) with a = ±0.045 cancelling."""
    T = kin.tool_transform(np.zeros(kin.n))
    height = sum(L.d for L in kin.robot.links) + kin.robot.tool_d
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.0, height], atol=1e-15)
    frames = kin.frame_transforms(np.zeros(kin.n))
    assert frames.shape == (kin.n + 2, 4, 4)
    np.testing.assert_array_equal(frames[0], np.eye(4))
    np.testing.assert_allclose(frames[-1], T, atol=0)


def test_frames_match_the_dh_product(kin):
    for q in _configs(kin, 50):
        np.testing.assert_allclose(kin.frame_transforms(q), thesis.dh_frames(kin.robot, q), atol=1e-14)
        for i in (0, 1, kin.n + 1):
            np.testing.assert_allclose(kin.frame_transform(q, i), thesis.dh_frames(kin.robot, q)[i], atol=1e-14)


def test_jacobian_is_eq_2_12s_construction(kin):
    """Rows 0-2: ∂p_tool/∂q; rows 3-5: the z axes of frames 0..n-1 (eq. 2.12)."""
    for q in _configs(kin, 50):
        J = kin.jacobian(q)
        assert J.shape == (6, kin.n)
        np.testing.assert_allclose(J, thesis.jacobian_eq212(kin.robot, q), atol=1e-14)
        frames = kin.frame_transforms(q)
        np.testing.assert_allclose(J[3:], frames[:-2, :3, 2].T, atol=1e-14)


def test_jacobian_equals_finite_differences_of_fk(kin):
    """Central differences of the tool position (rows 0-2) and of the tool
    rotation, ω = vee-log(R(q ± h e_i) R(q)ᵀ) / 2h (rows 3-5)."""
    h = 1e-6
    for q in _configs(kin, 20, seed=8):
        J = kin.jacobian(q)
        T0 = kin.tool_transform(q)
        for i in range(kin.n):
            e = np.zeros(kin.n); e[i] = h
            Tp, Tm = kin.tool_transform(q + e), kin.tool_transform(q - e)
            np.testing.assert_allclose(J[:3, i], (Tp[:3, 3] - Tm[:3, 3]) / (2 * h), atol=1e-9)
            w = (rot.rotation_vector_from_matrix(Tp[:3, :3] @ T0[:3, :3].T)
                 - rot.rotation_vector_from_matrix(Tm[:3, :3] @ T0[:3, :3].T)) / (2 * h)
            np.testing.assert_allclose(J[3:, i], w, atol=1e-9)


def test_tool_u_is_position_and_rotation_vector(kin):
    for q in _configs(kin, 30):
        T = kin.tool_transform(q)
        u = kin.tool_u(q)
        np.testing.assert_allclose(u[:3], T[:3, 3], atol=0)
        np.testing.assert_allclose(rot.matrix_from_rotation_vector(u[3:]), T[:3, :3], atol=1e-13)
        np.testing.assert_allclose(u[3:], Rotation.from_matrix(T[:3, :3]).as_rotvec(), atol=1e-12)


def test_bad_joint_vectors_are_refused(kin):
    with pytest.raises(ValueError, match="shape"):
        kin.tool_transform(np.zeros(kin.n + 1))
    with pytest.raises(ValueError, match="non-finite"):
        kin.jacobian(np.full(kin.n, np.nan))
    with pytest.raises(ValueError, match="frame index"):
        kin.frame_transform(np.zeros(kin.n), kin.n + 2)


# --------------------------------------------------------------------------
# The tool configuration vector u and its inverse


def test_u_round_trip_random():
    for R in Rotation.random(200, random_state=1):
        T = np.eye(4); T[:3, :3] = R.as_matrix(); T[:3, 3] = np.random.default_rng(0).normal(size=3)
        u = rot.u_from_transform(T)
        np.testing.assert_allclose(rot.transform_from_u(u), T, atol=1e-14)
        np.testing.assert_allclose(rot.u_from_transform(rot.transform_from_u(u)), u, atol=1e-13)
        np.testing.assert_allclose(u[3:], R.as_rotvec(), atol=1e-13)


def test_u_matches_eqs_2_5_and_2_6_where_they_are_well_conditioned():
    for phi in Rotation.random(100, random_state=2).as_rotvec():
        theta = np.linalg.norm(phi)
        if not 0.1 < theta < math.pi - 0.1:
            continue
        R = rot.matrix_from_rotation_vector(phi)
        theta_25 = math.acos((np.trace(R) - 1) / 2)  # eq. 2.5
        k_26 = rot.vee(R) / (2 * math.sin(theta_25))  # eq. 2.6
        k, t = rot.axis_angle_from_matrix(R)
        assert t == pytest.approx(theta_25, abs=1e-12)
        np.testing.assert_allclose(k, k_26, atol=1e-12)


def test_u_at_zero_rotation_is_zero_and_inverts_to_identity():
    u = rot.u_from_transform(np.eye(4))
    np.testing.assert_array_equal(u, np.zeros(6))
    np.testing.assert_array_equal(rot.transform_from_u(np.zeros(6)), np.eye(4))
    k, theta = rot.axis_angle_from_matrix(np.eye(3))
    assert theta == 0.0 and np.linalg.norm(k) == 1.0


@pytest.mark.parametrize("theta", [1e-15, 1e-12, 1e-9, 1e-6, 1e-4, 1.0001e-4, 1e-3])
def test_u_tiny_angles_round_trip(theta):
    """Near θ = 0, eq. 2.6's division by sin θ is replaced by the series of
    θ/sin θ; φ stays exact (relative 1e-12) through the switch at 1e-4."""
    for k in _axes():
        R = rot.matrix_from_axis_angle(k, theta)
        phi = rot.rotation_vector_from_matrix(R)
        np.testing.assert_allclose(phi, theta * k, rtol=0, atol=1e-12 * theta + 1e-30)
        np.testing.assert_allclose(rot.matrix_from_rotation_vector(phi), R, atol=1e-16)


def test_u_at_exactly_pi_gives_a_valid_axis():
    """θ = π: ±K̂ are the same rotation; the result must rebuild R, have
    |φ| = π, and be ±πK̂ (sign canonical: largest component positive)."""
    for k in _axes():
        R = rot.matrix_from_axis_angle(k, math.pi)
        phi = rot.rotation_vector_from_matrix(R)
        assert np.linalg.norm(phi) == pytest.approx(math.pi, abs=1e-14)
        np.testing.assert_allclose(rot.matrix_from_rotation_vector(phi), R, atol=1e-14)
        assert min(np.linalg.norm(phi - math.pi * k), np.linalg.norm(phi + math.pi * k)) < 1e-13
        kk, _ = rot.axis_angle_from_matrix(R)
        assert kk[np.argmax(np.abs(kk))] > 0
    for R, k in [(np.diag([1.0, -1, -1]), [1, 0, 0]), (np.diag([-1.0, 1, -1]), [0, 1, 0]),
                 (np.diag([-1.0, -1, 1]), [0, 0, 1])]:
        np.testing.assert_array_equal(rot.rotation_vector_from_matrix(R), math.pi * np.array(k))


@pytest.mark.parametrize("eps", [1e-9, 1e-12, 1e-6, 1e-3])
def test_u_just_below_pi_keeps_its_sign(eps):
    """θ = π - ε: here eq. 2.6 would divide rounding noise by sin θ ≈ ε; the
    symmetric part gives the axis and vee(R) only its sign, so u round-trips."""
    theta = math.pi - eps
    for k in _axes():
        R = rot.matrix_from_axis_angle(k, theta)
        phi = rot.rotation_vector_from_matrix(R)
        np.testing.assert_allclose(phi, theta * k, atol=1e-13)


def test_rotation_vector_inverse_takes_the_positive_root():
    """Eq. 2.9's ± is resolved as θ = +|φ|: (K̂, θ) and (-K̂, -θ) are one rotation."""
    k, theta = rot.axis_angle_from_rotation_vector([0.0, -0.3, 0.4])
    assert theta == pytest.approx(0.5) and np.allclose(k, [0, -0.6, 0.8])
    np.testing.assert_allclose(rot.matrix_from_axis_angle(k, theta), rot.matrix_from_axis_angle(-k, -theta))


# --------------------------------------------------------------------------
# Quaternions, order (x, y, z, w)


def test_eq_3_12_matches_scipy():
    q = Rotation.random(300, random_state=3).as_quat()  # SciPy: (x, y, z, w)
    np.testing.assert_allclose(rot.matrix_from_quat(q), Rotation.from_quat(q).as_matrix(), atol=1e-15)


def test_eq_3_10_matches_scipy_and_inverts():
    for k in _axes():
        for theta in (0.0, 1e-8, 0.7, 2.5, math.pi):
            q = rot.quat_from_axis_angle(k, theta)
            np.testing.assert_allclose(q, Rotation.from_rotvec(theta * k).as_quat(canonical=False), atol=1e-15)
            kk, tt = rot.axis_angle_from_quat(q)
            assert tt == pytest.approx(theta, abs=1e-15)
            if theta > 1e-6:
                np.testing.assert_allclose(kk, k, atol=1e-12)


def test_quat_from_matrix_matches_scipy_everywhere_including_180_degrees():
    Rs = list(Rotation.random(300, random_state=4).as_matrix())
    Rs += [rot.matrix_from_axis_angle(k, math.pi) for k in _axes()]
    Rs += [rot.matrix_from_axis_angle(k, math.pi - 1e-9) for k in _axes()]
    for R in Rs:
        q = rot.quat_from_matrix(R)
        assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1, abs=1e-15)
        np.testing.assert_allclose(rot.matrix_from_quat(q), R, atol=1e-15)
        qs = Rotation.from_matrix(R).as_quat()
        assert min(np.abs(q - qs).max(), np.abs(q + qs).max()) < 1e-15


def test_eq_3_13_as_printed_agrees_with_shepperd_where_e4_is_large_and_fails_at_180():
    for R in Rotation.random(200, random_state=5).as_matrix():
        q = rot.quat_from_matrix(R)
        if q[3] > 0.3:
            np.testing.assert_allclose(rot.quat_from_matrix_eq313(R), q, atol=1e-15)
    with pytest.raises(ValueError, match="singular"):
        rot.quat_from_matrix_eq313(rot.matrix_from_axis_angle(np.array([1.0, 0, 0]), math.pi))
    # near 180°, eq. 3.13 divides by ε4 ~ 5e-9 and loses ~8 digits; Shepperd does not
    R = rot.matrix_from_axis_angle(_axes()[10], math.pi - 1e-8)
    assert np.abs(rot.matrix_from_quat(rot.quat_from_matrix(R)) - R).max() < 1e-15


def test_quat_order_conversions_match_mujoco():
    """MuJoCo's mju_mat2Quat is (w, x, y, z); xyzw_to_wxyz bridges the two."""
    for R in Rotation.random(50, random_state=6).as_matrix():
        q_mj = np.zeros(4)
        mujoco.mju_mat2Quat(q_mj, R.reshape(-1))
        q = rot.quat_from_matrix(R)
        assert min(np.abs(rot.xyzw_to_wxyz(q) - q_mj).max(), np.abs(rot.xyzw_to_wxyz(q) + q_mj).max()) < 1e-15
        np.testing.assert_array_equal(rot.wxyz_to_xyzw(rot.xyzw_to_wxyz(q)), q)


def test_quat_product_inverse_and_slerp_match_scipy():
    a, b = Rotation.random(2, random_state=7)
    qa, qb = a.as_quat(), b.as_quat()
    np.testing.assert_allclose(rot.matrix_from_quat(rot.quat_multiply(qa, qb)),
                               rot.matrix_from_quat(qa) @ rot.matrix_from_quat(qb), atol=1e-15)
    np.testing.assert_allclose(rot.matrix_from_quat(rot.quat_multiply(qa, qb)), (a * b).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(rot.matrix_from_quat(rot.quat_inverse(qa)), a.as_matrix().T, atol=1e-15)
    np.testing.assert_allclose(rot.quat_multiply(qa, rot.quat_inverse(qa)), [0, 0, 0, 1], atol=1e-15)
    slerp = Slerp([0, 1], Rotation.from_quat([qa, qb]))
    for t in np.linspace(0, 1, 11):
        q = rot.quat_slerp(qa, qb, t)
        np.testing.assert_allclose(rot.matrix_from_quat(q), slerp([t]).as_matrix()[0], atol=1e-14)
        # -b is the same rotation: slerp takes the short arc either way
        np.testing.assert_allclose(rot.matrix_from_quat(rot.quat_slerp(qa, -qb, t)),
                                   rot.matrix_from_quat(q), atol=1e-14)
    np.testing.assert_allclose(rot.quat_slerp(qa, qa, 0.3), qa, atol=1e-15)


def test_quaternion_input_errors():
    with pytest.raises(ValueError, match="unit norm"):
        rot.matrix_from_quat([0, 0, 0, 2.0])
    with pytest.raises(ValueError, match="shape"):
        rot.quat_multiply([0, 0, 1], [0, 0, 0, 1])
    with pytest.raises(ValueError, match="3x3"):
        rot.quat_from_matrix(np.eye(4))


# --------------------------------------------------------------------------
# Left-handed tracking data to right-handed frames (§3.2.1, §3.3.2)


def test_position_z_flip_is_the_thesis_example():
    """§3.2.1: marker (2, 1, 3) in the left-handed camera frame is (2, 1, -3)."""
    np.testing.assert_array_equal(rot.position_left_to_right([2.0, 1.0, 3.0]), [2.0, 1.0, -3.0])


def test_z_flip_of_both_frames_is_S_R_S_and_maps_the_markers():
    """Flip z of the camera and of the object frame: the rotation between
    them becomes S R S, and every marker lands where eq. 3.14 puts it."""
    rng = np.random.default_rng(9)
    for R_l in Rotation.random(50, random_state=8).as_matrix():
        p_l = rng.normal(size=3)
        q_l = rot.quat_from_matrix(R_l)  # the tracker's quaternion, eq. 3.12 gives R_l
        R_r = rot.matrix_from_quat(rot.quat_left_to_right(q_l))
        np.testing.assert_allclose(R_r, S @ R_l @ S, atol=1e-15)
        np.testing.assert_allclose(R_r, rot.rotation_left_to_right(R_l), atol=1e-15)
        T_l = np.eye(4); T_l[:3, :3] = R_l; T_l[:3, 3] = p_l
        T_r = rot.transform_left_to_right(T_l)
        assert np.linalg.det(T_r[:3, :3]) == pytest.approx(1.0)
        for m_obj_l in rng.normal(size=(4, 3)):  # marker base positions, left-handed object frame
            m_cam_l = R_l @ m_obj_l + p_l
            m_cam_r = T_r[:3, :3] @ rot.position_left_to_right(m_obj_l) + T_r[:3, 3]
            np.testing.assert_allclose(m_cam_r, rot.position_left_to_right(m_cam_l), atol=1e-14)


def test_eq_3_11_as_printed_is_S_R_transpose_S():
    """Eq. 3.11 (ε1, ε2, -ε3, ε4) keeps the angle while flipping K̂'s z; a
    reflection reverses a rotation's sense, so it yields S Rᵀ S, not S R S
    (they differ unless R is symmetric, e.g. about z: Rz(θ) -> Rz(-θ))."""
    for R_l in Rotation.random(50, random_state=10).as_matrix():
        q_l = rot.quat_from_matrix(R_l)
        R_311 = rot.matrix_from_quat(rot.quat_left_to_right_eq311(q_l))
        np.testing.assert_allclose(R_311, S @ R_l.T @ S, atol=1e-15)
        assert np.abs(R_311 - S @ R_l @ S).max() > 1e-3
    Rz = rot.matrix_from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.4)
    np.testing.assert_allclose(rot.matrix_from_quat(rot.quat_left_to_right_eq311(rot.quat_from_matrix(Rz))),
                               Rz.T, atol=1e-15)


def test_eq_3_11_is_the_z_flip_for_a_tracker_whose_quaternion_gives_R_transpose():
    """If the tracker's quaternion, through eq. 3.12, gives R_lᵀ (its angles
    measured by the right-hand rule in the left-handed frame), eq. 3.11 is exact."""
    for R_l in Rotation.random(50, random_state=12).as_matrix():
        q_tracker = rot.quat_from_matrix(R_l.T)
        np.testing.assert_allclose(rot.matrix_from_quat(rot.quat_left_to_right_eq311(q_tracker)),
                                   S @ R_l @ S, atol=1e-15)


def test_kinematics_default_arm_is_the_thesis_arm():
    assert Kinematics().robot.arm == "wam4" and Kinematics().n == 4
    assert Kinematics(load("wam7")).n == 7


# ---------------------------------------------------------------- the environments' IK (wam_env.ik)

def _position_joint_numpy(ik, q0, position, joint, value, iterations):
    """The numpy form of ArmIK.position_joint (the reference of its C++ hot path):
    DLS on the position rows of eq. 2.12, the joint's value in the null space."""
    cfg = ik.config
    q = np.clip(np.asarray(q0, dtype=float), ik.lower, ik.upper)
    I3, In = np.eye(3), np.eye(ik.n)
    for _ in range(iterations):
        p, _, J = ik.fk(q)
        J1 = J[:3]
        J1p = np.linalg.solve(J1 @ J1.T + cfg.damping * I3, J1).T
        dq1 = J1p @ (position - p)
        N = In - J1p @ J1
        jn = In[joint] @ N
        dq2 = jn * ((value - q[joint] - dq1[joint]) / (jn @ jn + cfg.secondary_damping))
        q = np.clip(q + dq1 + N @ dq2, ik.lower, ik.upper)
    return q, float(np.linalg.norm(position - ik.fk(q)[0]))


@pytest.mark.parametrize("iterations", [1, 2, 8])
def test_position_joint_ik_is_its_numpy_reference_and_converges(iterations):
    import wamctl
    from wam_description.urdf import to_urdf
    from wam_env.ik import ArmIK
    ik = ArmIK(wamctl.ArmModel.from_urdf_xml(to_urdf(load("wam4"))))
    rng = np.random.default_rng(iterations)
    for _ in range(20):
        q0 = rng.uniform(ik.lower, ik.upper)
        target = ik.fk(np.clip(q0 + rng.normal(0, 0.05, 4), ik.lower, ik.upper))[0]
        value = float(q0[2] + rng.normal(0, 0.05))
        q, err = ik.position_joint(q0, target, 2, value, iterations=iterations)
        q_ref, err_ref = _position_joint_numpy(ik, q0, target, 2, value, iterations)
        np.testing.assert_allclose(q, q_ref, atol=1e-10)
        assert err == pytest.approx(err_ref, abs=1e-10)
        assert np.all(q >= ik.lower) and np.all(q <= ik.upper)
    # from nearby, a few iterations reach the target
    q0 = np.array([0.2, 0.6, 0.1, 1.8])
    target = ik.fk(q0 + [0.03, -0.02, 0.0, 0.04])[0]
    assert ik.position_joint(q0, target, 2, 0.1, iterations=8)[1] < 1e-5
