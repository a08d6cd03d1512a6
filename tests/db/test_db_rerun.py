"""Rerun logging, live and from the database (issue 5, item 6): the saved
.rrd is read back with rerun.chunk.RrdReader and its contents checked."""

from __future__ import annotations

from collections import defaultdict

import gymnasium as gym
import numpy as np
import pytest

import gad_testenv
import wam_gad
from gad_support import record_episodes
from wam_env.cli import main as run_wam
from wam_description.dh import DHChain
from wam_gad.rerun_log import RerunLogger, cartesian_w, rotvec_from_matrix
from wam_gad.records import cartesian_width


def read_rrd(path) -> dict[str, list[dict]]:
    """entity path -> list of chunks, each a dict column -> Python values
    (time columns as int64 nanoseconds)."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out: dict[str, list[dict]] = defaultdict(list)
    for ch in RrdReader(path).stream():
        rb = ch.to_record_batch()
        out[ch.entity_path].append({
            name: (col.cast(pa.int64()) if pa.types.is_timestamp(col.type) or pa.types.is_duration(col.type)
                   else col).to_pylist() for name, col in zip(rb.schema.names, rb.columns)})
    return out


def column(chunks: list[dict], name: str) -> list:
    return [v for c in chunks if name in c for v in c[name]]


def by_time(chunks: list[dict], name: str) -> np.ndarray:
    """Rows of ``name`` ordered by the 'time' timeline."""
    rows = [(t, v) for c in chunks if name in c and "time" in c for t, v in zip(c["time"], c[name])]
    rows.sort(key=lambda r: r[0])
    return np.array([r[1] for r in rows], dtype=float)


def check_episode(rrd: dict, ep) -> None:
    n = ep.info.dof
    # the robot from its URDF, the tool frame, and one transform entity per arm joint
    assert "/robot/wam7_bh8" in rrd and "/robot/tool_frame" in rrd and "/tf_static" in rrd
    assert any(p.startswith("/robot/wam7_bh8/visual_geometries/link3/") for p in rrd)
    assert column(rrd["/robot/tool_frame"], "CoordinateFrame:frame") == [["tool"]]
    for j in range(1, n + 1):
        tf = rrd[f"/robot/joint_transforms/j{j}"]
        assert column(tf, "Transform3D:child_frame")[0] == [f"link{j}"]
    # Figures 2.10-2.11: q vs qdes and qd vs qddes per joint, tau per joint; every tick
    for j in range(n):
        pos = by_time(rrd[f"/plots/position/joint{j + 1}"], "Scalars:scalars")
        assert np.array_equal(pos, np.column_stack([ep.ticks.q[:, j], ep.ticks.qdes[:, j]]))
        vel = by_time(rrd[f"/plots/velocity/joint{j + 1}"], "Scalars:scalars")
        assert np.array_equal(vel, np.column_stack([ep.ticks.qd[:, j], ep.ticks.qddes[:, j]]))
        tau = by_time(rrd[f"/plots/torque/joint{j + 1}"], "Scalars:scalars")
        assert np.array_equal(tau[:, 0], ep.ticks.tau[:, j])
    assert column(rrd["/plots/position/joint1"], "SeriesLines:names") == [["q1", "qdes1"]]
    # Figure 2.12: w vs wdes on the Cartesian ticks; the 7-DOF arm's w is the tool position and rotation vector
    from wam_description import load

    assert set(ep.ticks.mode) == {9}                      # Cartesian, x axis (B.4.1)
    T = DHChain.load(ep.info.robot).tool(ep.ticks.q)
    if n < 6:
        w_fk = cartesian_w(T, np.zeros(len(ep.ticks), int))
    else:
        w_fk = np.column_stack([T[:, :3, 3], rotvec_from_matrix(T[:, :3, :3])])
    assert ep.ticks.wdes.shape[1] == w_fk.shape[1] == cartesian_width(n)
    for c in range(w_fk.shape[1]):
        w = by_time(rrd[f"/plots/cartesian/w{c + 1}"], "Scalars:scalars")
        assert np.array_equal(w[:, 1], ep.ticks.wdes[:, c])
        assert np.allclose(w[:, 0], w_fk[:, c])
    # objects and markers
    pose = rrd["/world/objects/object"]
    tr = ep.tracking.trackables[0]
    assert np.allclose(np.array(column(pose, "Transform3D:translation")).reshape(-1, 3), tr.position, atol=1e-6)
    q_xyzw = np.array(column(pose, "Transform3D:quaternion")).reshape(-1, 4)
    assert np.allclose(q_xyzw, tr.quaternion[:, [1, 2, 3, 0]], atol=1e-6)
    raw = column(rrd["/world/markers/raw"], "Points3D:positions")
    assert len(raw) == len(ep.tracking) and np.allclose(raw[0], ep.tracking.raw_markers[0], atol=1e-6)
    assert "/world/objects/object/markers_expected" in rrd and "/world/objects/object/markers_base" in rrd
    # hand: the fingers move the URDF finger joints (f1_outer follows f1_inner by its mimic ratio)
    assert len(column(rrd["/robot/joint_transforms/f1_outer"], "Transform3D:quaternion")) == len(ep.hand)
    assert ["hand command 'GC'"] in column(rrd["/events"], "TextLog:text")
    # contacts: drawn at each step that has them (points by finger, normals, forces), cleared at the others;
    # at the hold, every contact's friction cone (8 edges) and the grasp's summary
    c, g = ep.contacts, ep.record.grasp
    touched = sorted(set(c.t))
    pts = sorted((t, np.array(p)) for ch in rrd["/world/contacts/points"]
                 for t, p in zip(ch["time"], ch["Points3D:positions"]))
    assert [t for t, _ in pts] == [round(t * 1e9) for t in touched]
    assert all(np.allclose(p, c.at(t).position, atol=1e-6) for (_, p), t in zip(pts, touched))
    cleared = column(rrd["/world/contacts"], "time")
    assert len(cleared) == len(ep.steps) - len(touched) and max(cleared) < round(touched[0] * 1e9)
    assert len(column(rrd["/world/contacts/normals"], "Arrows3D:vectors")) == len(touched)
    (cones,) = column(rrd["/world/grasp/cones"], "Arrows3D:vectors")
    assert len(cones) == g.contacts * 8
    assert by_time(rrd["/plots/grasp/epsilon"], "Scalars:scalars")[-1] == pytest.approx(g.epsilon)
    assert [f"grasp at t = {g.t_hold:.2f} s: 3 contacts (f1 1, f2 1, f3 1, palm 0), epsilon {g.epsilon:.4f}, "
            f"volume {g.volume:.3g}"] in column(rrd["/events"], "TextLog:text")


@pytest.fixture
def cartesian_db(tmp_path):
    db = wam_gad.Database(tmp_path / "g.sqlite")
    yield db
    db.close()


def test_live_logging_during_an_episode_saves_what_the_database_holds(cartesian_db, tmp_path):
    logger = RerunLogger.save(tmp_path / "live.rrd")
    env = wam_gad.RecordEpisodes(gym.make(gad_testenv.ENV_ID, n_joints=7, cartesian=True), db=cartesian_db,
                                 policy="goal", rerun=logger)
    env.reset(seed=5)
    done = False
    while not done:
        *_, term, trunc, _ = env.step(env.unwrapped.goal)
        done = term or trunc
    env.close()
    assert logger.paths == [tmp_path / "live.rrd"]
    rrd = read_rrd(logger.paths[0])
    check_episode(rrd, cartesian_db.load_episode(env.experiment_id))
    from rerun.chunk import RrdReader

    reader = RrdReader(logger.paths[0])
    assert [r.recording_id for r in reader.recordings()] == [cartesian_db.experiment(env.experiment_id).uuid]
    assert reader.blueprints(), "the default blueprint is saved with the recording"
    assert ["episode ended: failure"] in column(rrd["/events"], "TextLog:text")


def test_wam_db_replay_saves_the_same_from_the_database(cartesian_db, tmp_path, capsys):
    (eid,) = record_episodes(cartesian_db, 1, make_kwargs={"n_joints": 7, "cartesian": True})
    out = tmp_path / "replay.rrd"
    assert run_wam(["db", "--db", str(cartesian_db.path), "replay", str(eid), "--save", str(out)]) == 0
    assert "saved" in capsys.readouterr().out
    check_episode(read_rrd(out), cartesian_db.load_episode(eid))


def test_an_estimated_contact_is_drawn_with_its_uncertainty(cartesian_db, tmp_path):
    """The real path's contacts are estimates: each is drawn with a sphere of
    its position_sd about it; MuJoCo's, exact, with none."""
    (est,) = record_episodes(cartesian_db, 1, make_kwargs={"estimated": True})
    (exact,) = record_episodes(cartesian_db, 1)
    for eid, drawn in ((est, True), (exact, False)):
        out = tmp_path / f"{eid}.rrd"
        assert run_wam(["db", "--db", str(cartesian_db.path), "replay", str(eid), "--save", str(out)]) == 0
        rrd = read_rrd(out)
        ep = cartesian_db.load_episode(eid)
        if drawn:
            centres = column(rrd["/world/contacts/uncertainty"], "Ellipsoids3D:centers")
            radii = column(rrd["/world/contacts/uncertainty"], "Ellipsoids3D:half_sizes")
            assert len(centres) == len(set(ep.contacts.t)) and np.allclose(np.concatenate(radii), 0.003)
        else:
            assert "/world/contacts/uncertainty" not in rrd


def test_one_rrd_per_episode_when_saving_several(cartesian_db, tmp_path):
    logger = RerunLogger.save(tmp_path / "ep.rrd")
    record_episodes(cartesian_db, 2, rerun=logger)
    assert logger.paths == [tmp_path / "ep.rrd", tmp_path / "ep-2.rrd"]
    assert all(p.stat().st_size > 0 for p in logger.paths)


def test_the_tool_kinematics_match_the_urdf_rerun_draws(tmp_path):
    """Compose the URDF joint transforms Rerun computes (base -> j1 ... jn ->
    tool) and compare with the D-H forward kinematics used for w (eq. 2.2)."""
    from rerun.urdf import UrdfTree
    from wam_description import load
    from wam_description.urdf import to_urdf

    def mat(tf) -> np.ndarray:
        x, y, z, w = tf.quaternion.as_arrow_array().to_pylist()[0]
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, tf.translation.as_arrow_array().to_pylist()[0]
        return T

    for arm in ("wam4", "wam7"):
        robot = load(arm)
        path = tmp_path / f"{arm}.urdf"
        path.write_text(to_urdf(robot, hand="full"))
        tree = UrdfTree.from_file_path(path)
        q = np.random.default_rng(3).uniform(-1, 1, (5, robot.dof))
        fk = DHChain.from_robot(robot).tool(q)
        for k in range(len(q)):
            T = np.eye(4)
            for j in range(1, robot.dof + 1):
                T = T @ mat(tree.get_joint_by_name(f"j{j}").compute_transform(q[k, j - 1], clamp=False))
            T = T @ mat(tree.get_joint_by_name("tool_fixed").compute_transform(0.0))
            assert np.allclose(T, fk[k], atol=1e-5), arm  # Rerun stores float32


def test_axis_angle_of_rotations():
    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    R = np.stack([np.eye(3), rz(0.3), rz(np.pi - 1e-9), rz(-2.0)])
    assert np.allclose(rotvec_from_matrix(R), [[0, 0, 0], [0, 0, 0.3], [0, 0, np.pi - 1e-9], [0, 0, -2.0]])
    T = np.broadcast_to(np.eye(4), (2, 4, 4)).copy()
    T[:, :3, 3] = [[0.6, 0.1, 0.2], [0.5, -0.1, 0.3]]
    # B.4.1: the mask selects x (9), y (17) or z (25); w = [p_axis, K̂θ]
    assert np.allclose(cartesian_w(T, np.array([0, 2])), [[0.6, 0, 0, 0], [0.3, 0, 0, 0]])


def test_the_demo_recording_shows_the_workcell(tmp_path, capsys):
    """`make demo`'s .rrd (issue 14, item 2): the robot from its URDF moving at
    the transform rate, the hand's fingers, the table, the object's shape at its
    tracked pose, the tool's actual and desired paths, plots named q1/qdes1."""
    assert run_wam(["demo", "--db", str(tmp_path / "gad.sqlite"), "--out", str(tmp_path / "out")]) == 0
    rrd = read_rrd(tmp_path / "out" / "demo_grasp_box_seed0.rrd")
    with wam_gad.Database(tmp_path / "gad.sqlite") as db:
        ep = db.load_episode(1)
    assert any(p.startswith("/robot/wam4_bh8/visual_geometries/link3/") for p in rrd)
    # the arm's transforms at every controller tick
    j1 = rrd["/robot/joint_transforms/j1"]
    assert len(column(j1, "Transform3D:quaternion")) == len(ep.ticks)
    assert len(column(rrd["/robot/joint_transforms/f1_outer"], "Transform3D:quaternion")) == len(ep.hand)
    table = rrd["/world/table"]
    assert column(table, "Boxes3D:half_sizes")[0][0][:2] == pytest.approx([0.65, 0.60])
    box = np.array(column(rrd["/world/objects/box/geometry"], "Mesh3D:vertex_positions")[0]).reshape(-1, 3)
    assert box.min(axis=0) == pytest.approx([-0.03, -0.03, -0.05]) and box.max(axis=0) == pytest.approx([0.03, 0.03, 0.05])
    assert column(rrd["/world/objects/box/geometry"], "CoordinateFrame:frame") == [["object:box"]]
    path = np.array(column(rrd["/world/tool_path/actual"], "LineStrips3D:strips")[0][0])
    assert len(path) == len(ep.ticks) and (np.ptp(path, axis=0) > 0.05).any()   # the tool went somewhere
    assert "/world/tool_path/desired" in rrd
    assert column(rrd["/plots/position/joint1"], "SeriesLines:names") == [["q1", "qdes1"]]
    experiment = column(rrd["/experiment"], "TextDocument:text")[0][0]
    assert "robot: wam4 (4 DOF), controller: pid_torque" in experiment and "policy: scripted" in experiment
