"""Grasp quality as GraspIt! computes it (Miller & Allen 2004, after Ferrari &
Canny 1992): the grasp wrench space (GWS) of a set of contacts and its ε and
volume.

- A contact pushes along its inward normal n with unit normal force; Coulomb
  friction μ bounds the tangential force, and the cone is linearised by
  ``edges`` forces f_j = n + μ (cos θ_j t1 + sin θ_j t2), θ_j = 2πj/edges.
  A soft finger (``torsion`` γ > 0, in metres: the torsional moment per unit
  normal force it can resist) adds the two pure torsions (n, ±γ n): its
  friction limit (|f_t|/μ)² + (τ_n/γ)² ≤ 1 sampled at the tangent circle and
  the poles.
- A force f at p makes the wrench w = (f, (p − c) × f / λ): torques about the
  object's centre c, divided by its characteristic length λ, GraspIt!'s
  choice: the object's maximum radius (the largest distance from c to its
  surface, :func:`max_radius`), so that ε has no unit and does not change
  with the object's size.
- L1 (GraspIt!'s default, a bound on the sum of the normal forces): the GWS is
  the convex hull of the union of every contact's wrenches. L∞ (a bound on
  each normal force): the hull of their Minkowski sum, each contact also
  contributing nothing (the origin).
- L1 takes about 2 ms (3 soft fingers, 8 edges: 30 points, 911 facets);
  L∞'s sum has Π (k_i + 1) points, and the same grasp (1331 points, 980 of
  them vertices) takes Qhull 0.7 s here, which is why GraspIt! defaults to L1.
- ε is the radius of the largest ball about the origin inside the GWS (the
  smallest distance from the origin to a facet, Qhull's through
  ``scipy.spatial``); 0 when the origin is not strictly inside: no force
  closure, including every degenerate hull (fewer contacts than closure
  needs, a frictionless pair, wrenches in a lower-dimensional space).
- ε and the volume do not depend on the frame the contacts are given in nor
  on their order: the tangent basis of each cone is taken from the geometry
  (the contact's offset from c, else from the other contacts), not from the
  frame's axes, except where the geometry gives none (a contact whose normal
  points through c with every other contact on that line: then the cone's
  polygon turns with the frame, and the result by at most its linearisation
  error, 1 − cos(π/edges)).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np

Norm = Literal["L1", "Linf"]
MAX_MINKOWSKI_POINTS = 200_000   # L∞: (edges + 1) ** contacts points; beyond, refuse rather than stall


@dataclass(frozen=True)
class Contact:
    """One contact on the object, in any frame (the same as ``center``'s)."""

    position: np.ndarray          # (3,) m
    normal: np.ndarray            # (3,) the direction the finger pushes: into the object (normalised here)
    friction: float = 0.5         # Coulomb μ (0: frictionless)
    torsion: float = 0.0          # m, torsional moment per unit normal force (0: a hard finger)


@dataclass(frozen=True)
class GraspQuality:
    epsilon: float                # largest ball about the origin in the GWS (0: no force closure)
    volume: float                 # of the GWS (0 where it is degenerate)
    force_closure: bool           # the origin strictly inside
    rank: int                     # dimension the wrenches span (6 for closure)
    contacts: int
    norm: str
    edges: int


def max_radius(vertices: np.ndarray, center: np.ndarray) -> float:
    """GraspIt!'s torque scale λ: the largest distance (m) from the object's
    centre to a point of its surface (its mesh's vertices)."""
    v = np.asarray(vertices, float).reshape(-1, 3)
    return float(np.max(np.linalg.norm(v - np.asarray(center, float), axis=1)))


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not n > 0 or not np.isfinite(n):
        raise ValueError(f"contact normal {np.asarray(v).tolist()} has no direction")
    return v / n


def _tangent(n: np.ndarray, hints: Sequence[np.ndarray], scale: float) -> np.ndarray:
    for h in hints:
        t = h - n * float(h @ n)
        if np.linalg.norm(t) > 1e-9 * scale:
            return _unit(t)
    a = np.eye(3)[int(np.argmin(np.abs(n)))]        # the geometry gives none: the frame's least-aligned axis
    return _unit(a - n * float(a @ n))


def contact_wrenches(contacts: Sequence[Contact], center: np.ndarray, length: float,
                     edges: int = 8) -> list[np.ndarray]:
    """Each contact's primitive wrenches, (edges (+2 for a soft finger), 6):
    forces (N per unit normal force) then torques divided by ``length``."""
    if edges < 3:
        raise ValueError(f"edges={edges}: a friction cone needs at least 3 edges")
    if not length > 0:
        raise ValueError(f"length={length}: the torque scale must be positive (m)")
    c = np.asarray(center, float)
    ps = [np.asarray(k.position, float).reshape(3) for k in contacts]
    theta = 2 * np.pi * np.arange(edges) / edges
    out = []
    for i, k in enumerate(contacts):
        if k.friction < 0 or k.torsion < 0:
            raise ValueError(f"contact {i}: friction and torsion must be >= 0")
        n, p = _unit(np.asarray(k.normal, float).reshape(3)), ps[i]
        others = [q for j, q in enumerate(ps) if j != i]
        t1 = _tangent(n, [p - c] + ([np.mean(others, axis=0) - p] if others else []), length)
        t2 = np.cross(n, t1)
        if k.friction == 0:
            forces = n[None, :]                      # frictionless: the normal force alone
        else:
            forces = n + k.friction * (np.cos(theta)[:, None] * t1 + np.sin(theta)[:, None] * t2)
        w = np.hstack([forces, np.cross(p - c, forces) / length])
        if k.torsion > 0:
            w = np.vstack([w, np.hstack([n, k.torsion * n / length]), np.hstack([n, -k.torsion * n / length])])
        out.append(w)
    return out


def wrench_space_points(contacts: Sequence[Contact], center: np.ndarray, length: float, edges: int = 8,
                        norm: Norm = "L1") -> np.ndarray:
    """The points whose convex hull is the GWS, (N, 6)."""
    per = contact_wrenches(contacts, center, length, edges)
    if not per:
        return np.zeros((0, 6))
    if norm == "L1":
        return np.vstack(per)
    if norm != "Linf":
        raise ValueError(f"norm={norm!r}: 'L1' or 'Linf'")
    count = int(np.prod([len(w) + 1 for w in per], dtype=object))
    if count > MAX_MINKOWSKI_POINTS:
        raise ValueError(f"L-infinity GWS of {len(per)} contacts: {count} Minkowski-sum points (more than "
                         f"{MAX_MINKOWSKI_POINTS}); use norm='L1' or fewer cone edges")
    sums = np.zeros((1, 6))
    for w in per:                                   # each contact: nothing, or one of its wrenches
        choices = np.vstack([np.zeros((1, 6)), w])
        sums = (sums[:, None, :] + choices[None, :, :]).reshape(-1, 6)
    return sums


def _hull(points: np.ndarray):
    """Qhull without pre-merging first (Q0: a third of the time on a grasp's
    few points, the same facets), with scipy's merging where that fails.
    scipy.spatial is imported here, not with the module: it takes 0.4 s, and
    everything that reads the database imports this module (the site's and
    the CLI's start)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        return ConvexHull(points, qhull_options="Q0")
    except QhullError:
        return ConvexHull(points)


def grasp_quality(contacts: Sequence[Contact], center: np.ndarray, length: float, edges: int = 8,
                  norm: Norm = "L1") -> GraspQuality:
    """ε and volume of the grasp wrench space (module docstring)."""
    pts = wrench_space_points(contacts, center, length, edges, norm)
    rank = int(np.linalg.matrix_rank(pts, tol=1e-12)) if len(pts) else 0
    none = GraspQuality(0.0, 0.0, False, rank, len(contacts), norm, edges)
    if rank < 6 or len(pts) < 7:
        return none
    from scipy.spatial import QhullError

    try:
        hull = _hull(pts)
    except QhullError:                               # flat: every point on one hyperplane
        return none
    offsets = hull.equations[:, -1]                  # n·x + offset <= 0 inside, |n| = 1
    distance = -offsets
    inside = bool(np.all(distance > 1e-12))
    return GraspQuality(float(distance.min()) if inside else 0.0, float(hull.volume), inside, rank,
                        len(contacts), norm, edges)


__all__ = ["Contact", "GraspQuality", "contact_wrenches", "grasp_quality", "max_radius", "wrench_space_points",
           "MAX_MINKOWSKI_POINTS"]
