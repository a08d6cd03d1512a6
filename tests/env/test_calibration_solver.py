"""Camera-to-robot calibration (thesis §3.2.3): kinematics, recovery of a
known camera pose, correspondence under reordering / missing markers /
stray reflections, degenerate data, and the saved record."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wam_description.dh import DHChain, dh_transform
from wam_description.markers import default_marker_offsets
from wam_env.calibration import (Calibration, CalibrationDesign, CalibrationFileError, Capture,
                                 DegenerateCalibrationError, Sweep, collect, dense_design, fit, label_captures,
                                 random_camera_pose, run_calibration, simulated_source, thesis_design)
from wam_env.calibration.solver import _Problem, initial_guess
from wam_bridge.tracking.frames import invert_transform

CHAIN = DHChain.load("wam4")
THESIS = thesis_design()


def rot_err_deg(A, B) -> float:
    return math.degrees(Rotation.from_matrix(A[:3, :3] @ B[:3, :3].T).magnitude())


def test_dh_transform_hand_computed():
    """Eq. 2.2 with Table B.1: at q = 0 the arm points straight up, the elbow
    frame 3 sits 0.55 m up and 0.045 m along x0; turning joint 1 by 90°
    carries that offset to y0."""
    T = CHAIN.transform(np.zeros(4), 3)
    assert np.allclose(T[:3, 3], [0.045, 0.0, 0.55])
    assert np.allclose(CHAIN.transform([math.pi / 2, 0, 0, 0], 3)[:3, 3], [0.0, 0.045, 0.55])
    # joint 2 at +90° tips the upper arm over: z1 = (0, 1, 0) at q1 = 0 in base coordinates
    assert np.allclose(CHAIN.transform(np.zeros(4), 1)[:3, 2], [0, 1, 0])
    assert np.allclose(dh_transform(0.0, 0.0, 0.0, [0.0, math.pi])[1, :3, :3], np.diag([-1.0, -1.0, 1.0]))


def test_thesis_design_is_the_thesis_procedure():
    """§3.2.3.1: joint 1 then joint 2 from -π/2 to π/2 every π/8 (9 + 9);
    4 markers on link 1 and one on link 3, only the latter used in joint 2."""
    cfg = THESIS.configurations()
    assert len(cfg) == 18 and [s for s, _ in cfg] == [0] * 9 + [1] * 9
    assert np.allclose(THESIS.sweeps[0].angles(), np.arange(-4, 5) * math.pi / 8)
    assert THESIS.marker_links == (1, 1, 1, 1, 3)
    assert [THESIS.uses(1, m) for m in range(5)] == [False] * 4 + [True]
    # 3C(M+1) equations for 6 + 3M unknowns (M counts every marker)
    assert sum(THESIS.uses(s, m) for s, _ in cfg for m in range(5)) * 3 == 3 * 9 * 5 + 3 * 9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_zero_noise_recovers_the_camera_pose_to_1e_9(seed):
    truth = random_camera_pose(np.random.default_rng(seed))
    src = simulated_source(THESIS, CHAIN, truth, noise_m=0.0, seed=seed)
    cal = run_calibration(src, THESIS, CHAIN, progress=False)
    assert np.max(np.abs(cal.Tcamwam - truth)) < 1e-9
    assert cal.errmax < 1e-9
    # the offsets: link-1 markers are interchangeable; the link-3 one is marker 5
    true = default_marker_offsets(THESIS.marker_links)
    assert np.max(np.abs(cal.marker_offsets[4] - true[4])) < 1e-9
    for s in cal.marker_offsets[:4]:
        assert np.min(np.max(np.abs(true[:4] - s), axis=1)) < 1e-9


def test_initial_guess_alone_is_close_from_any_pose():
    """The arcs' geometry already lands near the answer, so the fit converges
    wherever the camera is (here: the pose that puts Ω_y at the z-y-x
    singularity, 90°)."""
    R = Rotation.from_euler("ZYX", [0.3, math.pi / 2, -0.4]).as_matrix()
    truth = np.eye(4)
    truth[:3, :3], truth[:3, 3] = R, [0.4, -1.2, 0.9]
    src = simulated_source(THESIS, CHAIN, truth, noise_m=0.0005, seed=4)
    caps = collect(src, THESIS, progress=False)
    lab = label_captures(caps, THESIS, CHAIN)
    used = np.array([THESIS.uses(caps[c].sweep, m) for c, m in zip(lab.capture, lab.marker)])
    T0, _ = initial_guess(lab, THESIS, CHAIN, used)
    assert rot_err_deg(T0, truth) < 1.0 and np.linalg.norm(T0[:3, 3] - truth[:3, 3]) < 0.02
    sol = fit(caps, THESIS, CHAIN).solution
    assert rot_err_deg(sol.T_base_camera, truth) < 0.2 and abs(sol.euler_zyx[1]) == pytest.approx(math.pi / 2, abs=0.01)


def test_analytic_jacobian_matches_finite_differences():
    truth = random_camera_pose(np.random.default_rng(9))
    caps = collect(simulated_source(THESIS, CHAIN, truth, noise_m=0.0005, seed=9), THESIS, progress=False)
    lab = label_captures(caps, THESIS, CHAIN)
    used = np.array([THESIS.uses(caps[c].sweep, m) for c, m in zip(lab.capture, lab.marker)])
    prob = _Problem(lab, THESIS, CHAIN, used, Rotation.random(random_state=1).as_matrix())
    x = np.random.default_rng(2).normal(scale=0.3, size=6 + 15)
    J = prob.jacobian(x)
    h = 1e-6
    num = np.column_stack([(prob.residual(x + h * e) - prob.residual(x - h * e)) / (2 * h) for e in np.eye(len(x))])
    assert np.max(np.abs(J - num)) < 1e-7


def test_half_millimetre_noise_within_goals_with_more_configurations():
    """At σ = 0.5 mm per axis the dense design (132 configurations, 7
    markers) recovers the pose within the issue's goals (≤ 0.5 mm, ≤ 0.1°).
    The mean residual sits on its noise floor σ·sqrt(8/π)·sqrt(1-P/N), which
    at this σ is 0.79 mm, above the 0.7 mm goal: no estimator can go below
    the noise; at 0.5 mm 3-D RMS it is under 0.7 mm."""
    design = dense_design()
    rng = np.random.default_rng(11)
    for k in range(2):
        truth = random_camera_pose(rng)
        cal = run_calibration(simulated_source(design, CHAIN, truth, noise_m=0.0005, seed=k), design, CHAIN,
                              progress=False)
        assert np.linalg.norm(cal.Tcamwam[:3, 3] - truth[:3, 3]) < 0.0005
        assert rot_err_deg(cal.Tcamwam, truth) < 0.1
        n_eq, n_par = cal.residual.size, 6 + 3 * design.n_markers
        floor = 0.0005 * math.sqrt(8 / math.pi) * math.sqrt(1 - n_par / n_eq)
        assert abs(cal.errmean - floor) < 0.1 * floor
    truth = random_camera_pose(rng)
    cal = run_calibration(simulated_source(THESIS, CHAIN, truth, noise_m=0.0005 / math.sqrt(3), seed=5), THESIS,
                          CHAIN, progress=False)
    assert cal.errmean < 0.0007 and cal.errmax < 0.004


def test_thesis_design_at_half_millimetre_noise():
    """The thesis's 18 configurations at σ = 0.5 mm: residuals as the thesis
    reports them or better (1.3 mm mean, 4 mm max); the pose is a few tenths
    of a millimetre to ~2 mm off (see the benchmark)."""
    rng = np.random.default_rng(12)
    for k in range(3):
        truth = random_camera_pose(rng)
        cal = run_calibration(simulated_source(THESIS, CHAIN, truth, noise_m=0.0005, seed=20 + k), THESIS, CHAIN,
                              progress=False)
        assert cal.errmean < 0.0013 and cal.errmax < 0.004
        assert np.linalg.norm(cal.Tcamwam[:3, 3] - truth[:3, 3]) < 0.004 and rot_err_deg(cal.Tcamwam, truth) < 0.2
        assert cal.std_position_m > 0


def test_correspondence_survives_reordering_missing_markers_and_strays():
    truth = random_camera_pose(np.random.default_rng(13))
    src = simulated_source(THESIS, CHAIN, truth, noise_m=0.0005, seed=13, reorder=True)
    caps = collect(src, THESIS, progress=False)
    rng = np.random.default_rng(0)
    damaged = []
    for i, c in enumerate(caps):
        pts = c.points
        if i % 3 == 1:  # one marker missing
            pts = np.delete(pts, rng.integers(len(pts)), axis=0)
        if i % 4 == 2:  # a stray reflection
            pts = np.vstack([pts, pts.mean(axis=0) + rng.uniform(-0.3, 0.3, 3)])
        damaged.append(Capture(c.sweep, c.q, pts[rng.permutation(len(pts))]))
    res = fit(damaged, THESIS, CHAIN)
    # every observation kept belongs to one true marker, the same for each label
    rig = src.rig
    for m in range(5):
        sel = res.labelled.marker == m
        truths = set()
        for c, p in zip(res.labelled.capture[sel], res.labelled.points[sel]):
            d = np.linalg.norm(rig.marker_positions_camera(damaged[c].q) - p, axis=1)
            assert d.min() < 0.003
            truths.add(int(np.argmin(d)))
        assert len(truths) == 1 and (m != 4 or truths == {4})
    assert np.linalg.norm(res.solution.T_base_camera[:3, 3] - truth[:3, 3]) < 0.005
    assert res.labelled.missing  # the removed markers are recorded as failures


def test_nearest_neighbour_would_mislabel_these_captures():
    """Link-1 markers 2-4 cm apart on a band 15 cm from the axis: a π/8 step
    of joint 1 moves each by 6 cm, so the thesis's 'shortest distance between
    marker locations over each frame' pairs them wrongly; the rigid
    constellation does not."""
    phi, h = np.array([0.0, 0.17, 0.41, 0.55]), np.array([0.10, 0.13, 0.09, 0.14])
    offsets = np.vstack([np.column_stack([0.15 * np.cos(phi), h, 0.15 * np.sin(phi)]), [[0.04, 0.16, 0.06]]])
    truth = random_camera_pose(np.random.default_rng(14))
    src = simulated_source(THESIS, CHAIN, truth, noise_m=0.0, seed=1, marker_offsets=offsets)
    a = src.rig.marker_positions_camera(THESIS.sweeps[0].configurations()[0])
    b = src.rig.marker_positions_camera(THESIS.sweeps[0].configurations()[1])
    nearest = np.argmin(np.linalg.norm(a[:, None] - b[None], axis=-1), axis=1)
    assert not np.array_equal(nearest, np.arange(5))
    sol = fit(collect(src, THESIS, progress=False), THESIS, CHAIN).solution
    assert np.max(np.abs(sol.T_base_camera - truth)) < 1e-9


# --------------------------------------------------------------------------
# Degenerate data


def test_collinear_markers_are_refused():
    links = (1, 1, 1, 1, 3)
    offsets = np.array([[0.05, 0.1, 0.0], [0.1, 0.1, 0.0], [0.15, 0.1, 0.0], [0.2, 0.1, 0.0], [0.04, 0.16, 0.06]])
    src = simulated_source(THESIS, CHAIN, random_camera_pose(np.random.default_rng(1)), noise_m=0.0,
                           marker_offsets=offsets)
    with pytest.raises(DegenerateCalibrationError, match="collinear"):
        run_calibration(src, THESIS, CHAIN, progress=False)


def test_too_few_configurations():
    design = CalibrationDesign("short", THESIS.marker_links,
                               (Sweep(1, 0.0, math.pi / 8, math.pi / 8, (0.0,) * 4), THESIS.sweeps[1]))
    src = simulated_source(design, CHAIN, random_camera_pose(np.random.default_rng(2)), noise_m=0.0)
    with pytest.raises(DegenerateCalibrationError, match="too few configurations: the joint-1 sweep has 2"):
        run_calibration(src, design, CHAIN, progress=False)


def test_missing_joint_2_arc_names_the_unobservable_z():
    design = CalibrationDesign("no-joint-2", THESIS.marker_links, (THESIS.sweeps[0],))
    src = simulated_source(design, CHAIN, random_camera_pose(np.random.default_rng(3)), noise_m=0.0005)
    with pytest.raises(DegenerateCalibrationError, match=r"height \(z\).*joint-2 arc is missing"):
        run_calibration(src, design, CHAIN, progress=False)
    # the link-3 marker seen in only two joint-2 configurations: the same, from the solver
    caps = collect(simulated_source(THESIS, CHAIN, random_camera_pose(np.random.default_rng(3)), noise_m=0.0),
                   THESIS, progress=False)
    few = [c if c.sweep == 0 or i in (9, 17) else Capture(c.sweep, c.q, c.points[:0]) for i, c in enumerate(caps)]
    with pytest.raises(DegenerateCalibrationError, match="joint-2 arc is missing"):
        fit(few, THESIS, CHAIN)


def test_too_few_link_1_markers():
    with pytest.raises(DegenerateCalibrationError, match="2 marker"):
        design = CalibrationDesign("two", (1, 1, 3), THESIS.sweeps)
        run_calibration(simulated_source(design, CHAIN, np.eye(4), noise_m=0.0), design, CHAIN, progress=False)


# --------------------------------------------------------------------------
# The record


def test_record_round_trip_and_field_errors(tmp_path):
    truth = random_camera_pose(np.random.default_rng(4))
    cal = run_calibration(simulated_source(THESIS, CHAIN, truth, noise_m=0.0005, seed=4), THESIS, CHAIN,
                          progress=False)
    path = cal.save(tmp_path / "calib.json")
    back = Calibration.load(path)
    assert np.array_equal(back.Tcamwam, cal.Tcamwam) and back.errmean == cal.errmean and back.errmax == cal.errmax
    assert np.array_equal(back.residual, cal.residual) and back.marker_links == (1, 1, 1, 1, 3)
    assert back.q.shape == (18, 4) and len(back.pcam) == 18 and back.camera_convention == "z_up"
    assert np.allclose(back.T_base_camera, truth, atol=0.005)
    d = json.loads(path.read_text())
    assert {"Tcamwam", "errmean", "errmax", "residual"} <= set(d)  # the B.3 tformData fields

    bad = dict(d, Tcamwam=(np.diag([1.0, 1.0, -1.0, 1.0])).tolist())
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(CalibrationFileError, match="field 'Tcamwam'"):
        Calibration.load(tmp_path / "bad.json")
    del d["errmax"]
    (tmp_path / "short.json").write_text(json.dumps(d))
    with pytest.raises(CalibrationFileError, match="field 'errmax' missing"):
        Calibration.load(tmp_path / "short.json")
    (tmp_path / "junk.json").write_text("{")
    with pytest.raises(CalibrationFileError, match="not valid JSON"):
        Calibration.load(tmp_path / "junk.json")
    with pytest.raises(CalibrationFileError, match="no such"):
        Calibration.load(tmp_path / "absent.json")
