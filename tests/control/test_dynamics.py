"""Forward kinematics and gravity agree three ways (the thesis's formulas,
Pinocchio, MuJoCo) to 1e-9; the thesis's G(q) is the holding torque; the
joint-space inertia agrees between Pinocchio and MuJoCo; App. C.2's maximum
inertia is reproduced as listed, its two mistakes are pinned down, and the
gains follow eqs. 2.32-2.33."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

import thesis_printed as tp
from wam_env import thesis
from wam_env.crosscheck import MujocoArm, compare_arm
from wam_description import load
from wam_description.geometry import hand_composite
from wam_description.mjcf import to_mjcf
from wam_env.kinematics import Kinematics

TOL = 1e-9  # the bar, in m and N·m


def _configs(robot, n, seed=0):
    return np.random.default_rng(seed).uniform(robot.lower, robot.upper, size=(n, robot.dof))


# --------------------------------------------------------------------------
# Three ways


@pytest.mark.parametrize("arm,n", [("wam4", 300), ("wam7", 200)])
def test_fk_and_gravity_agree_three_ways(arm, n):
    """Every frame 1..n+1 (position in m, rotation entries) and every joint's
    gravity torque (N·m): thesis D-H product / closed form / App. C.1,
    Pinocchio, MuJoCo."""
    robot = load(arm)
    c = compare_arm(robot, _configs(robot, n))
    assert len(c.fk) == 6 and len(c.gravity) == (6 if arm == "wam4" else 3)
    for s in c.fk + c.gravity:
        assert len(s.values) == n
        assert s.max < TOL, f"{s.name}: {s.max:.3e} {s.unit}"


def test_closed_form_gravity_without_the_hand():
    """d5 = 0.35 and m5 = 0 (App. C.1: 'm_act(5) = 0, if no hand')."""
    robot = load("wam4", with_hand=False)
    kin, mj = Kinematics(robot), MujocoArm(robot)
    for q in _configs(robot, 100, seed=1):
        g = kin.gravity(q)
        np.testing.assert_allclose(thesis.gravity_closed_form(robot, q), g, atol=TOL)
        np.testing.assert_allclose(mj.gravity(q), g, atol=TOL)


def test_gravity_of_joint_1_is_zero():
    """Eq. 2.13: G1 = 0, joint 1's axis is vertical."""
    robot = load("wam4")
    kin = Kinematics(robot)
    for q in _configs(robot, 50, seed=2):
        assert abs(kin.gravity(q)[0]) < 1e-12


# --------------------------------------------------------------------------
# The sign of G


def _potential(robot, q) -> float:
    """V = Σ m_j g z_j over the links and the hand, from the D-H frames."""
    T = thesis.dh_frames(robot, q)
    V = sum(L.mass * robot.gravity * (T[j + 1][:3, :3] @ L.com + T[j + 1][:3, 3])[2]
            for j, L in enumerate(robot.links))
    return V + robot.hand.mass * robot.gravity * (T[-1][:3, :3] @ robot.hand.com + T[-1][:3, 3])[2]


def test_thesis_gravity_is_the_holding_torque_dV_dq():
    """The thesis's G (B.1.3) = ∂V/∂q: the torque to APPLY to hold the arm
    (Pinocchio's generalized gravity), not the load's torque -∂V/∂q."""
    robot = load("wam4")
    h = 1e-6
    for q in _configs(robot, 20, seed=3):
        dV = np.array([(_potential(robot, q + h * e) - _potential(robot, q - h * e)) / (2 * h)
                       for e in np.eye(4)])
        np.testing.assert_allclose(thesis.gravity_closed_form(robot, q), dV, atol=1e-7)


def test_applying_G_holds_the_arm_in_mujoco():
    """ctrl = G(q) leaves MuJoCo's arm with zero acceleration; ctrl = -G
    (the load's sign) does not. (qacc_smooth: the acceleration before
    constraints, so joint friction and contacts do not mask the balance.)"""
    robot = load("wam4")
    model = mujoco.MjModel.from_xml_string(to_mjcf(robot, hand="lumped"))
    data = mujoco.MjData(model)
    q = np.array([0.3, 1.1, -0.4, 1.3])
    data.qpos[:] = q
    data.ctrl[:] = thesis.gravity_closed_form(robot, q)
    mujoco.mj_forward(model, data)
    assert np.abs(data.qacc_smooth).max() < 1e-9
    data.ctrl[:] = -thesis.gravity_closed_form(robot, q)
    mujoco.mj_forward(model, data)
    assert np.abs(data.qacc_smooth).max() > 1.0


def test_eq_2_14_least_squares_recovers_c1_to_c6():
    """§2.1.2's identification: stacking [λ; β; γ] rows at several
    configurations and solving A x = G(q) by least squares returns C1..C6."""
    robot = load("wam4")
    kin = Kinematics(robot)
    A, b = [], []
    for q in _configs(robot, 6, seed=4):
        lam, beta, gamma = thesis.gravity_regressors(q)
        A += [lam, np.r_[beta, 0, 0], np.r_[gamma, 0, 0, 0, 0]]
        b += list(kin.gravity(q)[1:])
    x, *_ = np.linalg.lstsq(np.array(A), np.array(b), rcond=None)
    np.testing.assert_allclose(x, thesis.gravity_coefficients(robot), atol=1e-10)


# --------------------------------------------------------------------------
# Joint-space inertia


@pytest.mark.parametrize("arm", ["wam4", "wam7"])
def test_mass_matrix_agrees_with_mujoco(arm):
    """Pinocchio's M(q) equals MuJoCo's: with the hand lumped, and as the arm
    block of the model with finger joints (at 0, the hand moves rigidly)."""
    robot = load(arm)
    kin = Kinematics(robot)
    n = robot.dof
    models = [mujoco.MjModel.from_xml_string(to_mjcf(robot, hand=h)) for h in ("lumped", "full")]
    for q in _configs(robot, 30, seed=5):
        M = kin.mass_matrix(q)
        np.testing.assert_allclose(M, M.T, atol=0)
        assert np.linalg.eigvalsh(M).min() > 0
        for model in models:
            data = mujoco.MjData(model)
            data.qpos[:n] = q
            mujoco.mj_forward(model, data)
            full = np.zeros((model.nv, model.nv))
            mujoco.mj_fullM(model, data, full)
            np.testing.assert_allclose(full[:n, :n], M, atol=1e-12)


def test_inverse_dynamics_at_rest_is_gravity():
    robot = load("wam4")
    kin = Kinematics(robot)
    q = robot.home
    z = np.zeros(4)
    np.testing.assert_allclose(kin.inverse_dynamics(q, z, z), kin.gravity(q), atol=1e-12)
    a = np.array([0.1, -0.2, 0.3, 0.4])
    np.testing.assert_allclose(kin.inverse_dynamics(q, z, a), kin.mass_matrix(q) @ a + kin.gravity(q), atol=1e-12)


def test_replacing_the_hand_inertia_by_its_own_composite_changes_nothing():
    robot = load("wam4")
    a, b = Kinematics(robot), Kinematics(robot, hand_inertia=hand_composite(robot)[2])
    for q in _configs(robot, 10, seed=6):
        np.testing.assert_allclose(b.mass_matrix(q), a.mass_matrix(q), atol=1e-14)
        np.testing.assert_allclose(b.gravity(q), a.gravity(q), atol=1e-13)


# --------------------------------------------------------------------------
# App. C.2 and eqs. 2.32-2.33


def _listing_literal() -> thesis.C2Inputs:
    """App. C.2's inputs transcribed from the thesis (tests/control/thesis_printed.py)."""
    return thesis.C2Inputs(dh=np.column_stack([tp.C2_A, tp.C2_D, tp.C2_B]), mass=np.array(tp.C2_M),
                           com=tp.C2_C.copy(), inertia_com=tp.C2_DB.copy())


def test_c2_listing_reproduced_from_the_printed_inputs():
    """The listing method on the transcribed listing inputs equals the one
    built from the description (as_listing), and the configurations are the listing's."""
    np.testing.assert_array_equal(thesis.THESIS_C2_CONFIGS, tp.C2_QS)
    lit = thesis.max_inertia_c2(_listing_literal(), tp.C2_QS)
    ours = thesis.max_inertia_c2(thesis.C2Inputs.from_robot(load("wam4"), as_listing=True))
    np.testing.assert_allclose(ours, lit, rtol=1e-14)
    assert np.all(lit > 0) and lit[0] > lit[2] > lit[3] * 0.99


def test_c2_corrected_equals_pinocchio_with_the_thesis_hand_sphere():
    """Done right, eq. 2.36 is M_jj(q): the corrected sum at each listing
    configuration equals Pinocchio's CRBA diagonal with the 0.006 kg·m² hand."""
    robot = load("wam4")
    kin = Kinematics(robot, hand_inertia=robot.hand.inertia_diag * np.eye(3))
    corrected = thesis.max_inertia_c2(thesis.C2Inputs.from_robot(robot), method="corrected")
    at_qs = [kin.mass_matrix(q[:4])[j, j] for j, q in enumerate(thesis.THESIS_C2_CONFIGS)]
    np.testing.assert_allclose(corrected, at_qs, atol=1e-12)


def test_c2_listing_is_right_only_when_the_coms_sit_on_the_frame_origins():
    """The listing shifts the inertia about frame k's ORIGIN by that origin's
    position; the parallel-axis theorem needs the COM. With every COM at its
    frame origin and diagonal inertias the listing and the correct sum agree;
    with the real COMs the listing overstates every joint's inertia."""
    inp = thesis.C2Inputs.from_robot(load("wam4"))
    diag = np.array([np.diag(np.diag(I)) for I in inp.inertia_com])
    at_origin = dataclasses.replace(inp, com=np.zeros_like(inp.com), inertia_com=diag)
    np.testing.assert_allclose(thesis.max_inertia_c2(at_origin), thesis.max_inertia_c2(at_origin, method="corrected"),
                               rtol=1e-14)
    listing, correct = thesis.max_inertia_c2(inp), thesis.max_inertia_c2(inp, method="corrected")
    assert np.all(listing > correct * 1.1)


def test_c2_listing_rotates_products_of_inertia_as_a_tensor():
    """With COMs on the origins but real products of inertia, the listing
    equals the correct sum for the matrices with NEGATED off-diagonals: it
    rotates the thesis's products-of-inertia matrix as if it were the tensor (D2)."""
    inp = thesis.C2Inputs.from_robot(load("wam4"))
    flipped = np.array([2 * np.diag(np.diag(I)) - I for I in inp.inertia_com])
    a = dataclasses.replace(inp, com=np.zeros_like(inp.com))
    b = dataclasses.replace(inp, com=np.zeros_like(inp.com), inertia_com=flipped)
    np.testing.assert_allclose(thesis.max_inertia_c2(a), thesis.max_inertia_c2(b, method="corrected"), rtol=1e-14)
    assert not np.allclose(thesis.max_inertia_c2(a), thesis.max_inertia_c2(a, method="corrected"), rtol=1e-9)


def test_max_joint_inertia_over_a_set_bounds_the_listing_configurations():
    robot = load("wam4")
    kin = Kinematics(robot)
    qs = thesis.THESIS_C2_CONFIGS[:, :4]
    best, arg = kin.max_joint_inertia(np.vstack([_configs(robot, 300, seed=7), qs]))
    at_qs = np.array([kin.mass_matrix(q)[j, j] for j, q in enumerate(qs)])
    assert np.all(best >= at_qs)
    np.testing.assert_allclose([kin.mass_matrix(arg[j])[j, j] for j in range(4)], best, rtol=1e-15)
    # joint 4's inertia (links distal to it are rigid about z3) does not depend on q
    assert best[3] == pytest.approx(at_qs[3], rel=1e-12)
    with pytest.raises(ValueError):
        kin.max_joint_inertia([])


def test_gains_of_eqs_2_32_and_2_33_are_critically_damped_at_one_frequency():
    M = thesis.max_inertia_c2(thesis.C2Inputs.from_robot(load("wam4"), as_listing=True))
    g = thesis.gains_from_inertia(M, tp.TABLE_B3_KP[0])
    assert g.kp[0] == pytest.approx(900.0, rel=1e-15)
    np.testing.assert_allclose(g.kp / M, g.wn ** 2, rtol=1e-14)  # eq. 2.32, one ω_n
    np.testing.assert_allclose(g.kd, np.sqrt(4 * M * g.kp), rtol=1e-14)  # eq. 2.33
    for j in range(4):  # M s² + Kd s + Kp has the double root -ω_n (ζ = 1)
        roots = np.roots([M[j], g.kd[j], g.kp[j]])
        np.testing.assert_allclose(roots.real, -g.wn, rtol=1e-6)
        assert np.abs(roots.imag).max() < 1e-6 * g.wn
    with pytest.raises(ValueError):
        thesis.gains_from_inertia([-1.0, 1.0], 900.0)
