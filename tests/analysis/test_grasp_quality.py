"""Grasp quality, GraspIt!'s ε and volume (issue 18, item 2): cases whose answer
is derived by hand, degenerate grasps, invariances. Wrench coordinates are
(fx, fy, fz, τx, τy, τz), torques about the centre divided by λ."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wam_gad.analysis import Contact, grasp_quality, max_radius
from wam_gad.analysis.quality import wrench_space_points


def cube_twelve(a: float = 1.0, b: float = 0.5) -> list[Contact]:
    """Twelve frictionless contacts on a cube of half-size a, two per face at
    ±b from the face's centre: on the ±x faces offset along z, on ±y along x,
    on ±z along y."""
    out = []
    for s in (1, -1):
        for o in (1, -1):
            out.append(Contact(np.array([s * a, 0, o * b]), np.array([-s, 0, 0]), friction=0))
            out.append(Contact(np.array([o * b, s * a, 0]), np.array([0, -s, 0]), friction=0))
            out.append(Contact(np.array([0, o * b, s * a]), np.array([0, 0, -s]), friction=0))
    return out


def antipodal(mu: float, torsion: float, r: float = 1.0) -> list[Contact]:
    return [Contact(np.array([r, 0, 0]), np.array([-1, 0, 0]), mu, torsion),
            Contact(np.array([-r, 0, 0]), np.array([1, 0, 0]), mu, torsion)]


def cylinder_three(mu: float = 0.6, torsion: float = 0.01, r: float = 0.04, h: float = 0.01) -> list[Contact]:
    """Three contacts 120° apart around a cylinder of radius r, at heights 0,
    h, -h (a generic grasp: no contact's normal points through the centre's
    line with the others)."""
    out = []
    for k, z in zip(range(3), (0.0, h, -h)):
        a = 2 * math.pi * k / 3 + 0.2
        p = np.array([r * math.cos(a), r * math.sin(a), z])
        out.append(Contact(p, -np.array([math.cos(a + 0.1), math.sin(a + 0.1), 0.05]), mu, torsion))
    return out


# ---------------------------------------------------------------- derived by hand

@pytest.mark.parametrize("b", [0.25, 0.5, 1.5])
def test_twelve_frictionless_contacts_on_a_cube_L1(b):
    """Each face's pair gives wrenches (force ∓1 along its normal, torque ±c,
    c = b/λ) on one coordinate plane: (fx, τy), (fy, τz), (fz, τx). The GWS is
    the hull of three rectangles [-1, 1] × [-c, c] in orthogonal planes, whose
    support function is h(u) = max_k (|u_k,f| + c |u_k,τ|). Its minimum over
    unit u puts a third of |u|² on the shorter side of each rectangle:
    ε = min(1, c)/√3. The hull is the free sum of the three rectangles, so
    vol = Π area_k · (2!)³ / 6! = (4c)³ · 8 / 720."""
    q = grasp_quality(cube_twelve(b=b), np.zeros(3), 1.0)
    c = b
    assert q.force_closure and q.rank == 6
    assert q.epsilon == pytest.approx(min(1.0, c) / math.sqrt(3), abs=1e-12)
    assert q.volume == pytest.approx((4 * c) ** 3 * 8 / 720, rel=1e-12)


def test_twelve_frictionless_contacts_on_a_cube_Linf():
    """L∞: the Minkowski sum of the segments [0, w_i]. In the (fx, τy) plane
    the four wrenches are (∓1, ±c), which sum to 0, so their zonotope is
    centred: [-g1, g1] + [-g2, g2] with g = (1, ±c), the rhombus with vertices
    (±2, 0), (0, ±2c). The GWS is the product of the three rhombi: ε is their
    inradius 2c/√(1 + c²), the volume (8c)³."""
    c = 0.5
    q = grasp_quality(cube_twelve(b=c), np.zeros(3), 1.0, norm="Linf")
    assert q.epsilon == pytest.approx(2 * c / math.sqrt(1 + c * c), abs=1e-12)
    assert q.volume == pytest.approx((8 * c) ** 3, rel=1e-12)


@pytest.mark.parametrize("mu,gamma,edges", [(0.5, 0.3, 8), (1.0, 0.1, 4), (0.3, 0.5, 16)])
def test_two_soft_fingers_antipodal_on_a_sphere(mu, gamma, edges):
    """Contacts at ±r x, normals ∓x, λ = r. Contact A's edges are
    (−1, μc, μs, 0, −μs, μc) (c, s = cos, sin θ_j), B's (1, μc, μs, 0, μs, −μc);
    in the coordinates u = ((fy ± τz), (fz ± τy))/√2, A's lie on an
    edges-gon of circumradius √2 μ in the (u1, u4) plane at fx = −1, B's on one
    in (u2, u3) at fx = +1; the torsions are (∓1, τx = ±g), g = γ/λ. For a
    unit direction d with δ = −dx ≥ 0 (the other sign is the mirror image)
    and a, b, t the lengths of its (u1, u4), (u2, u3) and τx parts, taken at a
    polygon's mid-edge (where its support per unit length is least,
    K = √2 μ cos(π/edges)), the support is h = max(δ + K a, K b − δ, δ + g t).
    The largest |d| with h(d) ≤ h is F(δ) = δ² + (2h² + 2δ²)/K² + (h − δ)²/g²,
    convex in δ ∈ [0, h], so largest at an end: δ = 0 (squeeze in every
    direction, F = 2h²/K² + h²/g²) or δ = h (push along x against one finger,
    F = h² + 4h²/K²). ε is the h where the larger reaches 1:
    ε = min(1/√(2/K² + 1/g²), K/√(4 + K²))."""
    q = grasp_quality(antipodal(mu, gamma), np.zeros(3), 1.0, edges=edges)
    k = math.sqrt(2) * mu * math.cos(math.pi / edges)
    expected = min(1 / math.sqrt(2 / k ** 2 + 1 / gamma ** 2), k / math.sqrt(4 + k ** 2))
    assert q.force_closure
    assert q.epsilon == pytest.approx(expected, abs=1e-12)


# ---------------------------------------------------------------- no closure

def test_two_hard_fingers_cannot_resist_a_torque_about_their_axis():
    """Hard antipodal contacts: every force passes through the x axis, so no
    wrench has a τx component; the wrenches span 5 dimensions and ε = 0."""
    q = grasp_quality(antipodal(0.8, 0.0), np.zeros(3), 1.0)
    assert (q.rank, q.epsilon, q.volume, q.force_closure) == (5, 0.0, 0.0, False)


@pytest.mark.parametrize("contacts", [[], antipodal(0.5, 0.3)[:1], antipodal(0.0, 0.0), cube_twelve()[:6]],
                         ids=["none", "one contact", "frictionless pair", "six frictionless"])
def test_too_few_contacts_give_zero_not_an_exception(contacts):
    """(L∞'s hull always has the origin as a vertex, so it may have a volume
    with the origin on its boundary: ε = 0 all the same.)"""
    for norm in ("L1", "Linf"):
        q = grasp_quality(contacts, np.zeros(3), 1.0, norm=norm)
        assert q.epsilon == 0.0 and not q.force_closure
    assert grasp_quality(contacts, np.zeros(3), 1.0).volume == 0.0


def test_a_grasp_that_pushes_one_way_has_no_closure():
    """Three contacts all pushing +z (fingers under a plate): the wrenches
    span all six dimensions, but with unit normal forces every one has
    fz = 1, so the L1 hull is flat (volume 0, ε = 0); in L∞ the origin is a
    vertex, not inside."""
    cs = [Contact(np.array([math.cos(a), math.sin(a), 0.0]), np.array([0, 0, 1.0]), 0.5, 0.1)
          for a in (0.0, 2.1, 4.2)]
    q = grasp_quality(cs, np.zeros(3), 1.0)
    assert q.rank == 6 and q.volume == 0.0 and q.epsilon == 0.0 and not q.force_closure
    q = grasp_quality(cs, np.zeros(3), 1.0, edges=4, norm="Linf")
    assert q.volume > 0 and q.epsilon == 0.0 and not q.force_closure


# ---------------------------------------------------------------- invariances

@pytest.mark.parametrize("norm,edges", [("L1", 8), ("Linf", 4)])     # L∞ of 3 soft 8-edge contacts: 0.7 s a hull
def test_the_frame_and_the_order_of_contacts_do_not_matter(norm, edges):
    cs = cylinder_three()
    base = grasp_quality(cs, np.zeros(3), 0.05, edges, norm)
    assert base.force_closure
    rng = np.random.default_rng(3)
    for _ in range(5):
        R, t = Rotation.random(random_state=rng).as_matrix(), rng.normal(size=3)
        moved = [Contact(R @ k.position + t, R @ k.normal, k.friction, k.torsion) for k in cs]
        order = rng.permutation(len(moved))
        q = grasp_quality([moved[i] for i in order], t, 0.05, edges, norm)
        assert q.epsilon == pytest.approx(base.epsilon, abs=1e-9)
        assert q.volume == pytest.approx(base.volume, rel=1e-9)


def test_epsilon_has_no_unit_when_torques_are_scaled_by_the_object_size():
    cs, s = cylinder_three(), 7.0
    big = [Contact(s * k.position, k.normal, k.friction, s * k.torsion) for k in cs]
    assert grasp_quality(big, np.zeros(3), s * 0.05).epsilon == pytest.approx(
        grasp_quality(cs, np.zeros(3), 0.05).epsilon, abs=1e-12)


def test_more_friction_and_more_edges_never_lower_epsilon():
    eps = [grasp_quality(cylinder_three(mu=mu), np.zeros(3), 0.05).epsilon for mu in (0.2, 0.4, 0.8)]
    assert eps[0] < eps[1] < eps[2]
    by_edges = [grasp_quality(antipodal(0.5, 0.3), np.zeros(3), 1.0, edges=e).epsilon for e in (4, 8, 32)]
    assert by_edges[0] < by_edges[1] < by_edges[2]


# ---------------------------------------------------------------- inputs

def test_bad_inputs_are_refused_with_their_reason():
    with pytest.raises(ValueError, match="at least 3 edges"):
        grasp_quality(antipodal(0.5, 0.1), np.zeros(3), 1.0, edges=2)
    with pytest.raises(ValueError, match="torque scale must be positive"):
        grasp_quality(antipodal(0.5, 0.1), np.zeros(3), 0.0)
    with pytest.raises(ValueError, match="has no direction"):
        grasp_quality([Contact(np.zeros(3), np.zeros(3))], np.zeros(3), 1.0)
    with pytest.raises(ValueError, match="Minkowski-sum points"):
        wrench_space_points(cube_twelve() + cube_twelve(), np.zeros(3), 1.0, norm="Linf")
    with pytest.raises(ValueError, match="'L1' or 'Linf'"):
        wrench_space_points(antipodal(0.5, 0.1), np.zeros(3), 1.0, norm="L2")


def test_max_radius_is_the_farthest_surface_point_from_the_centre():
    box = np.array([[x, y, z] for x in (-0.03, 0.03) for y in (-0.02, 0.02) for z in (-0.05, 0.05)])
    assert max_radius(box, np.zeros(3)) == pytest.approx(math.sqrt(0.03 ** 2 + 0.02 ** 2 + 0.05 ** 2))
