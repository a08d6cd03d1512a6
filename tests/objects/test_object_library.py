"""The object library (issue 18 item 3): at least 20 objects, each a union of
non-overlapping convex parts with markers on its surface, whose mass and
inertia MuJoCo computes as trimesh computes them from the same surface, and
which, dropped on the table, comes to rest on it without sinking in."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from wam_description import load
from wam_description.objects import OBJECTS, Part
from wam_description.objects.parts import mesh_mass_properties, part_mesh, primitive_mass_properties
from wam_description.objects.library import catalogue_markdown
from wam_description.scene import SceneConfig, build_mjcf, table_z
from wam_env.cli import main as run_wam
from wam_env.object_thumbnails import render_object

NAMES = sorted(OBJECTS)


@pytest.fixture(scope="module")
def scene():
    """Every object in one compiled scene (parked; a test puts one in play)."""
    robot = load()
    model = mujoco.MjModel.from_xml_string(build_mjcf(robot, SceneConfig(objects=tuple(NAMES)), timestep=0.001))
    return robot, model


def _signed_distance(p: Part, x: np.ndarray) -> np.ndarray:
    """Signed distance (m; < 0 inside) of points ``x`` (n, 3, body frame) to a
    part: exact for the primitives, the largest face-plane distance for a
    polyhedron (exact inside and over its faces, a lower bound off its edges)."""
    if p.kind == "mesh":
        V, F = np.asarray(p.vertices), np.asarray(p.faces)
        n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return np.max(np.einsum("nfk,fk->nf", x[:, None, :] - V[F[:, 0]][None], n), axis=1)
    y = (x - np.asarray(p.pos)) @ p.rotation            # in the part's frame
    if p.kind == "box":
        q = np.abs(y) - np.asarray(p.size)
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
    if p.kind == "sphere":
        return np.linalg.norm(y, axis=1) - p.size[0]
    if p.kind == "ellipsoid":       # scaled: exact in sign, approximate in size
        return (np.linalg.norm(y / np.asarray(p.size), axis=1) - 1.0) * min(p.size)
    r, h = p.size
    if p.kind == "cylinder":
        q = np.column_stack([np.hypot(y[:, 0], y[:, 1]) - r, np.abs(y[:, 2]) - h])
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
    z = np.clip(y[:, 2], -h, h)                         # capsule
    return np.linalg.norm(y - np.column_stack([0 * z, 0 * z, z]), axis=1) - r


# ---------------------------------------------------------------- the library
def test_the_library_has_at_least_twenty_objects_with_provenance():
    assert len(OBJECTS) >= 20
    for name, spec in OBJECTS.items():
        assert spec.name == name and spec.description and spec.source, name
        assert spec.density is not None or name in ("box", "cylinder", "sphere"), name
        assert 0 < spec.mass_range[0] <= spec.nominal_mass <= spec.mass_range[1], name


@pytest.mark.parametrize("name", NAMES)
def test_every_polyhedral_part_is_convex_and_closed_with_outward_faces(name):
    for p in OBJECTS[name].parts:
        V, F = part_mesh(p)
        mesh = trimesh.Trimesh(V, F, process=False)
        assert mesh.is_watertight and mesh.is_winding_consistent, name
        assert mesh.volume > 0, f"{name}: faces point inwards"
        if p.kind == "mesh":       # convex: every vertex on or behind every face's plane
            assert _signed_distance(p, V).max() < 1e-12, name
            assert mesh.volume == pytest.approx(mesh.convex_hull.volume, rel=1e-9), name


@pytest.mark.parametrize("name", NAMES)
def test_parts_do_not_overlap_and_markers_sit_on_the_surface(name):
    """Non-overlapping parts: mass adds up and the parts are the decomposition.
    A point sampled in the bounding box lies inside at most one part (1 mm of
    tolerance at the shared faces). Each marker is outside every part and
    within 5-12 mm of the surface (its centre 7 mm out, MARKER_OFFSET, clear of rims)."""
    spec = OBJECTS[name]
    lo, hi = spec.box_bounds
    x = np.random.default_rng(0).uniform(lo, hi, size=(20000, 3))
    inside = sum((_signed_distance(p, x) < -1e-3).astype(int) for p in spec.parts)
    assert inside.max() <= 1, f"{name}: parts overlap"
    assert (inside > 0).any(), name
    m = np.array(spec.markers)
    assert (np.min([_signed_distance(p, m) for p in spec.parts], axis=0) > 0).all(), f"{name}: a marker is inside"
    V, F = spec.surface_mesh(segments=64)
    surface = trimesh.Trimesh(V, F, process=False).sample(40000, seed=0)
    d = np.min(np.linalg.norm(m[:, None] - surface[None], axis=2), axis=1)
    assert (d > 0.005).all() and (d < 0.012).all(), f"{name}: marker distances {d.round(4)}"
    assert np.linalg.matrix_rank(m[1:] - m[0], tol=1e-3) >= 2, f"{name}: markers collinear"


def test_mass_properties_of_hand_derived_shapes():
    """A 1 × 2 × 3 box: volume 6, inertia diag(6.5, 5, 2.5) at unit density
    (m (b² + c²) / 12, ...); a unit cube's mesh gives 1 and 1/6 about its centre."""
    v, c, I = primitive_mass_properties(Part("box", (0.5, 1.0, 1.5)))
    assert v == pytest.approx(6.0) and np.allclose(I, np.diag([6.5, 5.0, 2.5]))
    V, F = part_mesh(Part("box", (0.5, 0.5, 0.5), (2.0, 0.0, 1.0)))
    v, c, I = mesh_mass_properties(V, F)
    assert v == pytest.approx(1.0) and np.allclose(c, [2.0, 0.0, 1.0]) and np.allclose(I, np.eye(3) / 6)


@pytest.mark.parametrize("name", NAMES)
def test_mass_and_inertia_in_mujoco_match_the_mesh_within_one_percent(scene, name):
    """MuJoCo's compiled body (from the geoms and their densities) against
    trimesh's mass properties of the same surface, part by part: mass, centre
    of mass (within 1 % of the object's size) and the inertia tensor (within
    1 % of its largest principal moment), positive definite."""
    _, model = scene
    spec = OBJECTS[name]
    b = model.body(name).id
    parts = []
    for p in spec.parts:
        mesh = trimesh.Trimesh(*part_mesh(p, segments=256), process=False)
        mesh.density = spec.part_density(p)
        parts.append(mesh)
    mass = sum(m.mass for m in parts)
    com = sum(m.mass * m.center_mass for m in parts) / mass
    frame = np.eye(4)
    frame[:3, 3] = com
    inertia = sum(m.moment_inertia_frame(frame) for m in parts)
    if spec.density is None:                            # a thesis-era primitive: its nominal mass
        inertia *= spec.nominal_mass / mass
        mass = spec.nominal_mass
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, model.body_iquat[b])
    R = R.reshape(3, 3)
    I_mj = R @ np.diag(model.body_inertia[b]) @ R.T
    assert model.body_mass[b] == pytest.approx(mass, rel=0.01), name
    assert np.linalg.norm(model.body_ipos[b] - com) <= 0.01 * 2 * spec.max_radius, name
    assert np.abs(I_mj - inertia).max() <= 0.01 * np.linalg.eigvalsh(inertia).max(), name
    assert np.linalg.eigvalsh(I_mj).min() > 0, name
    # and the description's own numbers (the provenance table's) agree with both
    m, c, I = spec.mass_properties
    assert m == pytest.approx(mass, rel=0.01) and np.abs(I - inertia).max() <= 0.01 * np.abs(inertia).max(), name


@pytest.mark.parametrize("name", NAMES)
def test_dropped_on_the_table_it_comes_to_rest_without_sinking_in(scene, name):
    """Released 1 cm above its resting height, turned 0.7 rad, for 2 s: it
    comes to rest on the table, its lowest point within 0.5 mm of the top
    (MuJoCo's soft contact at rest), upright as it was, where it fell. At the
    impact (0.44 m/s) no contact is more than 4 mm deep: MuJoCo's default
    contact (solref 0.02 s, mass-normalised) gives every object the same 3 mm."""
    robot, model = scene
    spec = OBJECTS[name]
    b, tz = model.body(name).id, table_z(robot)
    model = _with_object_in_play(model, b)
    data = mujoco.MjData(model)
    a = model.jnt_qposadr[model.joint(f"{name}_free").id]
    data.qpos[a:a + 3] = (0.5, 0.0, tz + spec.half_height + 0.01)
    data.qpos[a + 3:a + 7] = (np.cos(0.35), 0.0, 0.0, np.sin(0.35))
    table = model.geom("table").id
    deepest = 0.0
    for _ in range(int(2.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
        for c in data.contact[:data.ncon]:
            if table in (c.geom1, c.geom2):
                deepest = min(deepest, float(c.dist))
    assert np.isfinite(data.qpos).all(), name
    assert deepest > -0.004, f"{name} sank {-deepest * 1000:.1f} mm into the table at the impact"
    v = model.jnt_dofadr[model.joint(f"{name}_free").id]
    assert np.linalg.norm(data.qvel[v:v + 6]) < 1e-3, f"{name} still moving"
    R = data.xmat[b].reshape(3, 3)
    assert spec.lowest_point(R, data.qpos[a:a + 3]) == pytest.approx(tz, abs=0.0005), name
    assert R[2, 2] > np.cos(np.radians(3)) and np.allclose(data.qpos[a:a + 2], (0.5, 0.0), atol=0.003), name


def _with_object_in_play(model: mujoco.MjModel, body: int) -> mujoco.MjModel:
    """A copy of the scene with ``body`` under gravity and colliding; every
    other object stays parked, and the arm floats (gravity-compensated) so
    that it stands still without a controller."""
    m = model.__copy__()
    m.body_gravcomp[:] = 1.0
    m.body_gravcomp[body] = 0.0
    objects = {m.body(n).id for n in NAMES}
    for g in range(m.ngeom):
        if m.geom_bodyid[g] in objects and m.geom_bodyid[g] != body:
            m.geom_contype[g] = m.geom_conaffinity[g] = 0
    return m


# ---------------------------------------------------------------- the table and the pictures
def test_the_readme_table_is_the_catalogue():
    """The objects README's table is `wam objects --format markdown`, current."""
    readme = (Path(__file__).resolve().parents[2] / "control/python/wam_description/objects/README.md").read_text()
    assert catalogue_markdown() in readme, "regenerate the table: wam objects --format markdown"


def test_wam_objects_lists_every_object_and_renders_thumbnails(tmp_path, capsys):
    assert run_wam(["objects", "--format", "json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["name"] for r in rows] == list(OBJECTS)
    mug = next(r for r in rows if r["name"] == "mug")
    assert mug["parts"] > 20 and mug["density_kg_m3"] == 2300 and 300 < mug["mass_g"] < 400
    image = render_object("mug", size=96)
    assert image.shape == (96, 96, 3)
    centre = image[32:64, 32:64].reshape(-1, 3).astype(float)
    grey = (np.ptp(centre, axis=1) < 25) & (centre.mean(axis=1) > 90)   # the mug's pale glaze, not the brown table
    assert grey.mean() > 0.3, "the mug is not in the middle of its thumbnail"
    assert run_wam(["objects", "--thumbnails", str(tmp_path), "--size", "64"]) == 0
    assert {p.name for p in tmp_path.iterdir()} == {f"{n}.png" for n in OBJECTS} | {"objects.png"}
