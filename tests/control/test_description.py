"""The robot description (control/python/wam_description/wam.toml) holds the thesis's
numbers, its recorded decisions D1 and D2 follow from the thesis's own
printed matrices, the generated models carry them, and a malformed file is
refused with an error naming the file and the field."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import thesis_printed as tp
from wam_env import thesis
from wam_description import DEFAULT_PATH, DescriptionError, load, thesis_products_to_tensor
from wam_description.mjcf import to_mjcf
from wam_description.urdf import to_urdf
from wam_env.kinematics import Kinematics

ARMS = ("wam4", "wam7")


# --------------------------------------------------------------------------
# The thesis's numbers


def test_dh_parameters_are_table_b1():
    robot = load("wam4")
    np.testing.assert_allclose(robot.dh[:, :2], np.array(tp.TABLE_B1)[:, :2], atol=0)
    np.testing.assert_allclose(robot.dh[:, 2], np.array(tp.TABLE_B1)[:, 2] * np.pi, atol=1e-15)
    assert load("wam4", with_hand=False).tool_d == tp.TABLE_B1_D5_WITHOUT_HAND


def test_masses_and_coms_are_table_b2():
    robot = load("wam4")
    for link, (m, x, y, z) in zip(robot.links, tp.TABLE_B2):
        assert link.mass == m
        np.testing.assert_allclose(link.com, np.array([x, y, z]) * 1e-3, rtol=1e-15)
    assert robot.hand.mass == tp.TABLE_B2_HAND_MASS


def test_app_c2_listing_numbers_equal_the_description_but_link2_com_x():
    """The listing's masses, COM inertias, hand and D-H rows are the
    description's; the one difference is link 2's COM x (D1)."""
    robot = load("wam4")
    inp = thesis.C2Inputs.from_robot(robot)
    np.testing.assert_allclose(inp.mass, tp.C2_M, rtol=0)
    np.testing.assert_allclose(inp.inertia_com, tp.C2_DB, rtol=1e-15)
    np.testing.assert_allclose(inp.dh[:, 0], tp.C2_A, atol=0)
    np.testing.assert_allclose(inp.dh[:, 1], tp.C2_D, atol=0)
    np.testing.assert_allclose(inp.dh[:, 2], tp.C2_B, atol=1e-15)
    differs = ~np.isclose(inp.com, tp.C2_C, rtol=1e-12, atol=0)
    assert differs.sum() == 1 and differs[1, 0]
    assert inp.com[1, 0] == -tp.C2_C[1, 0]
    np.testing.assert_allclose(thesis.C2Inputs.from_robot(robot, as_listing=True).com, tp.C2_C, rtol=1e-15)


@pytest.mark.parametrize("arm", ARMS)
def test_home_pose_is_within_the_joint_limits(arm):
    robot = load(arm)
    assert np.all(robot.home >= robot.lower) and np.all(robot.home <= robot.upper)
    assert Kinematics(robot).in_limits(robot.home)


# --------------------------------------------------------------------------
# D1 and D2: §B.1.2's matrices recomputed from App. C.2's COM inertias


def _rounding_bound(m: float, c_mm: np.ndarray) -> np.ndarray:
    """Worst-case effect on M = Db + m·S(c) of the inputs being printed to 4
    decimals (m in kg, c in mm, Db in kg·mm²) plus M's own rounding."""
    h = 0.5e-4
    x, y, z = np.abs(c_mm)
    S = np.array([[y * y + z * z, x * y, x * z], [x * y, x * x + z * z, y * z], [x * z, y * z, x * x + y * y]])
    dS = h * np.array([[2 * (y + z), x + y, x + z], [x + y, 2 * (x + z), y + z], [x + z, y + z, 2 * (x + y)]])
    return h + h * S + m * dS + h


def _recompute_b12(c2x_mm: float, sign: float) -> list[np.ndarray]:
    """§B.1.2's M_i (kg·mm²) from App. C.2's Db, with eq. 2.35's off-diagonal
    term taken with ``sign`` and link 2's COM x set to ``c2x_mm``."""
    out = []
    for i, (Db, m, c) in enumerate(zip(tp.C2_DB[:4], tp.C2_M, tp.C2_C[:4])):
        c_mm = c * 1e3
        if i == 1:
            c_mm = np.array([c2x_mm, c_mm[1], c_mm[2]])
        x, y, z = c_mm
        shift = np.array([[y * y + z * z, sign * x * y, sign * x * z],
                          [sign * x * y, x * x + z * z, sign * y * z],
                          [sign * x * z, sign * y * z, x * x + y * y]])
        out.append(Db * 1e6 + m * shift)
    return out


def test_d1_b12_matrices_follow_from_c2_with_link2_com_x_negative():
    """With Table B.2's x2 = -0.2230 and eq. 2.35's + sign, every entry of
    M1..M4 is reproduced within the rounding of the printed inputs."""
    for i, M in enumerate(_recompute_b12(-0.2230, +1.0)):
        err = np.abs(M - tp.B12_M[i])
        bound = _rounding_bound(tp.C2_M[i], np.array(tp.TABLE_B2[i][1:]))
        assert np.all(err <= bound), f"M{i + 1}: error {err} exceeds the rounding bound {bound}"


def test_d1_link2_com_x_positive_does_not_reproduce_m2():
    """App. C.2's +0.2230 misses M2's xy and xz by ~46 and ~29 kg·mm², four
    orders of magnitude beyond the rounding of the inputs."""
    M2 = _recompute_b12(+0.2230, +1.0)[1]
    err = np.abs(M2 - tp.B12_M[1])
    bound = _rounding_bound(tp.C2_M[1], np.array(tp.TABLE_B2[1][1:]))
    assert err[0, 1] > 1000 * bound[0, 1] and err[0, 2] > 1000 * bound[0, 2]
    assert np.isclose(M2[0, 1], -66.53, atol=0.01) and np.isclose(M2[0, 2], -114.83, atol=0.01)


def test_d2_thesis_off_diagonals_are_products_of_inertia():
    """§B.1.2 = App. C.2 + m·xy (the + of eq. 2.35) — the parallel-axis rule of
    products of inertia +∫xy dm; with the tensor's rule (-m·xy) no matrix is
    reproduced."""
    for i, M in enumerate(_recompute_b12(-0.2230, -1.0)):
        off = ~np.eye(3, dtype=bool)
        assert np.max(np.abs(M - tp.B12_M[i])[off]) > 1.0
    np.testing.assert_allclose(thesis.link_inertias_about_frame(load("wam4")) * 1e6,
                               np.array(_recompute_b12(-0.2230, +1.0)), rtol=1e-14)


def _inertia_about_point(I_com, m, com, origin, R_axes):
    """Tensor about ``origin``, in the axes R_axes (columns), all in one frame."""
    r = com - origin
    I = I_com + m * (r @ r * np.eye(3) - np.outer(r, r))
    return R_axes.T @ I @ R_axes


def test_d2_urdf_link_inertia_is_the_thesis_matrix_with_products_negated():
    """Pinocchio's link i (from the URDF), taken about frame i's origin in
    frame i's axes, is §B.1.2's M_i with its off-diagonals negated."""
    model = pin.buildModelFromXML(to_urdf(load("wam4", with_hand=False)))
    for i in range(1, 5):
        Y = model.inertias[i]
        F = model.frames[model.getFrameId(f"frame{i}")].placement
        I = _inertia_about_point(Y.inertia, Y.mass, Y.lever, F.translation, F.rotation) * 1e6
        expect = thesis_products_to_tensor(tp.B12_M[i - 1])
        bound = _rounding_bound(tp.C2_M[i - 1], np.array(tp.TABLE_B2[i - 1][1:]))
        assert np.all(np.abs(I - expect) <= bound), f"link {i}"


def test_d2_mjcf_link_inertia_is_the_thesis_matrix_with_products_negated():
    model = mujoco.MjModel.from_xml_string(to_mjcf(load("wam4")))
    for i in range(1, 5):
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"link{i}")
        s = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"frame{i}")
        Rq = np.zeros(9); mujoco.mju_quat2Mat(Rq, model.body_iquat[b])
        Rq = Rq.reshape(3, 3)
        I_com = Rq @ np.diag(model.body_inertia[b]) @ Rq.T
        Rs = np.zeros(9); mujoco.mju_quat2Mat(Rs, model.site_quat[s])
        I = _inertia_about_point(I_com, model.body_mass[b], model.body_ipos[b], model.site_pos[s],
                                 Rs.reshape(3, 3)) * 1e6
        expect = thesis_products_to_tensor(tp.B12_M[i - 1])
        bound = _rounding_bound(tp.C2_M[i - 1], np.array(tp.TABLE_B2[i - 1][1:]))
        assert np.all(np.abs(I - expect) <= bound), f"link {i}"


# --------------------------------------------------------------------------
# The hand and the MuJoCo model


@pytest.mark.parametrize("arm", ARMS)
def test_hand_bodies_sum_to_the_thesis_hand_with_fingers_open(arm):
    """Subtree of body `tool`: 1.2 kg with its COM at [0, 0, -0.04] m in
    frame n+1 (App. C.1's m5, c5), at any arm configuration."""
    robot = load(arm)
    model = mujoco.MjModel.from_xml_string(to_mjcf(robot))
    data = mujoco.MjData(model)
    tool = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "tool")
    assert model.body_subtreemass[tool] == pytest.approx(1.2, abs=1e-12)
    rng = np.random.default_rng(3)
    for q in [np.zeros(robot.dof), robot.home, rng.uniform(robot.lower, robot.upper)]:
        data.qpos[:] = 0.0
        data.qpos[: robot.dof] = q
        mujoco.mj_forward(model, data)
        R = data.xmat[tool].reshape(3, 3)
        com_local = R.T @ (data.subtree_com[tool] - data.xpos[tool])
        np.testing.assert_allclose(com_local, [0.0, 0.0, -0.04], atol=1e-12)


@pytest.mark.parametrize("arm", ARMS)
def test_mujoco_models_step_without_warnings(arm):
    """Both arms load and simulate (gravity compensated by the Pinocchio
    model, fingers closing, spread turning) with every warning counter at 0."""
    robot = load(arm)
    model = mujoco.MjModel.from_xml_string(to_mjcf(robot))
    data = mujoco.MjData(model)
    kin = Kinematics(robot)
    data.qpos[: robot.dof] = robot.home
    mujoco.mj_forward(model, data)
    n_act = model.nu
    for step in range(600):
        q = data.qpos[: robot.dof].copy()
        ctrl = np.zeros(n_act)
        ctrl[: robot.dof] = np.clip(kin.gravity(q), -robot.effort_limit, robot.effort_limit)
        ctrl[robot.dof: robot.dof + 3] = 1.0  # finger servos toward 1 rad
        ctrl[robot.dof + 3] = 0.5  # spread
        data.ctrl[:] = ctrl
        mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos))
    counts = {mujoco.mjtWarning(i).name: data.warning[i].number for i in range(len(data.warning))}
    assert all(v == 0 for v in counts.values()), counts
    # the fingers moved, so the hand's joints and servos are wired
    f1 = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "f1_inner")
    assert data.qpos[model.jnt_qposadr[f1]] > 0.3


# --------------------------------------------------------------------------
# Malformed descriptions


def _first(text: str, pattern: str, repl: str) -> str:
    new, n = re.subn(pattern, repl, text, count=1, flags=re.M)
    assert n == 1, f"pattern {pattern!r} not found in wam.toml"
    return new


BROKEN = {
    "missing mass": (lambda t: _first(t, r"^\s*mass = 8\.3936.*\n", ""), "arm.wam4.link[0].mass", "missing"),
    "negative mass": (lambda t: _first(t, r"mass = 8\.3936", "mass = -8.3936"), "arm.wam4.link[0].mass", "positive"),
    "NaN mass": (lambda t: _first(t, r"mass = 4\.8487", "mass = nan"), "arm.wam4.link[1].mass", "finite"),
    "wrong matrix shape": (
        lambda t: _first(t, r"inertia_com_kgmm2 = \[\[95157\.4294, 246\.1404, -95\.0183\],",
                         "inertia_com_kgmm2 = [[95157.4294, 246.1404],"),
        "arm.wam4.link[0].inertia_com_kgmm2", "matrix"),
    "non-square matrix": (
        lambda t: _first(t, r"\[-95\.0183, -962\.6725, 59290\.5997\]\]", "[-95.0183, -962.6725, 59290.5997], [1, 2, 3]]"),
        "arm.wam4.link[0].inertia_com_kgmm2", "3x3"),
    "upper below lower": (lambda t: _first(t, r"upper = 2\.6 ", "upper = -3.0 "), "arm.wam4.link[0].upper", "lower"),
    "non-PD inertia": (lambda t: _first(t, r"\[\[95157\.4294,", "[[-95157.4294,"),
                       "arm.wam4.link[0].inertia_com_kgmm2", "positive definite"),
    "missing transmission": (
        lambda t: _first(t, r"^\s*\[arm\.wam4\.transmission\]\n(.*\n)*?(?=\s*#.*Geometry)", ""),
        "arm.wam4.transmission", "missing"),
    "home outside limits": (lambda t: _first(t, r"home = \[0\.0, -2\.0, 0\.0, 3\.13\]", "home = [0.0, -2.5, 0.0, 3.13]"),
                            "arm.wam4.home", "outside"),
    "missing hand mass": (lambda t: _first(t, r"^mass = 1\.2 .*\n", ""), "hand.mass", "missing"),
    "string where a number belongs": (lambda t: _first(t, r"d = 0\.55", 'd = "0.55"'), "arm.wam4.link[2].d", "number"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_malformed_description_names_file_and_field(case, tmp_path: Path):
    mutate, field, why = BROKEN[case]
    path = tmp_path / "broken.toml"
    path.write_text(mutate(DEFAULT_PATH.read_text()))
    with pytest.raises(DescriptionError) as e:
        load("wam4", path=path)
    msg = str(e.value)
    assert str(path) in msg and f"'{field}'" in msg and why in msg, msg


def test_unknown_arm_is_refused_naming_the_configurations():
    with pytest.raises(DescriptionError) as e:
        load("wam5")
    msg = str(e.value)
    assert str(DEFAULT_PATH) in msg and "'arm.wam5'" in msg and "wam4" in msg and "wam7" in msg


def test_bad_toml_is_refused_naming_file_and_line(tmp_path: Path):
    path = tmp_path / "bad.toml"
    path.write_text(DEFAULT_PATH.read_text() + "\nmass = = 3\n")
    with pytest.raises(DescriptionError) as e:
        load("wam4", path=path)
    assert str(path) in str(e.value) and "not valid TOML" in str(e.value) and "line" in str(e.value)


def test_missing_file_is_refused(tmp_path: Path):
    with pytest.raises(DescriptionError, match="cannot read"):
        load("wam4", path=tmp_path / "nope.toml")


def test_the_shipped_description_loads_for_both_arms_with_and_without_hand():
    for arm in ARMS:
        for hand in (True, False):
            robot = load(arm, with_hand=hand)
            assert robot.dof == {"wam4": 4, "wam7": 7}[arm]
            assert dataclasses.replace(robot).source == DEFAULT_PATH
