"""Convex parts: the pieces an object is built of, each one MuJoCo geom.

MuJoCo collides only convex shapes (a mesh geom collides as its convex hull),
so a graspable object is a union of convex parts that do not overlap: then
the parts *are* the convex decomposition (exact, not approximate as CoACD's
would be for a scanned mesh), the union of their surfaces is the object's
visual mesh, and mass properties add up over the parts.

A part is a primitive (box, cylinder, sphere, ellipsoid, capsule; MuJoCo's
size convention: half extents, radius and half length) at a position and
orientation in the object's body frame, or a convex polyhedron given by its
vertices and outward triangles in the body frame. Lengths in m, density in
kg/m³, inertia in kg·m² about the centre of mass, in the body frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

KINDS = ("box", "cylinder", "sphere", "ellipsoid", "capsule", "mesh")


@dataclass(frozen=True)
class Part:
    """One convex piece of an object (one MuJoCo geom)."""

    kind: str                                   # one of KINDS
    size: tuple[float, ...] = ()                # MuJoCo geom size; () for a mesh
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)   # w, x, y, z; body frame
    vertices: tuple[tuple[float, float, float], ...] = ()            # mesh: body frame, m
    faces: tuple[tuple[int, int, int], ...] = ()                     # mesh: outward (counter-clockwise) triangles
    density: float | None = None                # kg/m³; None: the object's

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"a part's kind is one of {', '.join(KINDS)}, got {self.kind!r}")
        want = {"box": 3, "cylinder": 2, "sphere": 1, "ellipsoid": 3, "capsule": 2, "mesh": 0}[self.kind]
        if len(self.size) != want or any(s <= 0 for s in self.size):
            raise ValueError(f"a {self.kind} part needs {want} positive sizes, got {self.size}")
        if self.kind == "mesh" and (len(self.vertices) < 4 or len(self.faces) < 4):
            raise ValueError(f"a mesh part needs at least 4 vertices and 4 faces, got {len(self.vertices)} and "
                             f"{len(self.faces)}")

    @property
    def rotation(self) -> np.ndarray:
        """The part's frame in the body frame (3 × 3)."""
        return quat_to_matrix(self.quat)

    def moved(self, offset) -> "Part":
        """The same part with the body frame's origin moved to ``offset``."""
        o = np.asarray(offset, float)
        if self.kind == "mesh":
            return replace(self, vertices=tuple(map(tuple, np.asarray(self.vertices) - o)))
        return replace(self, pos=tuple(np.asarray(self.pos) - o))


def quat_to_matrix(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# ---------------------------------------------------------------- building parts
def frustum(r0: float, z0: float, r1: float, z1: float, segments: int, *, phase: float = 0.0) -> Part:
    """The band of a solid of revolution between heights z0 < z1 with radii
    r0, r1 (m; one may be 0, a cone): a convex polyhedron whose rings are
    regular ``segments``-gons, a vertex at angle ``phase``."""
    if not z1 > z0 or r0 < 0 or r1 < 0 or r0 == r1 == 0:
        raise ValueError(f"a frustum needs z1 > z0 and a positive radius, got r {r0}, {r1}; z {z0}, {z1}")
    a = phase + 2 * np.pi * np.arange(segments) / segments
    ring = lambda r, z: [(r * np.cos(t), r * np.sin(t), z) for t in a] if r > 0 else [(0.0, 0.0, z)]  # noqa: E731
    bottom, top = ring(r0, z0), ring(r1, z1)
    V = bottom + top
    nb, s = len(bottom), segments
    F: list[tuple[int, int, int]] = []
    if nb > 1:
        F += [(0, k + 1, k) for k in range(1, s - 1)]                      # bottom cap, facing −z
    if len(top) > 1:
        F += [(nb, nb + k, nb + k + 1) for k in range(1, s - 1)]            # top cap, facing +z
    for k in range(s):
        k1 = (k + 1) % s
        b0, b1 = (k, k1) if nb > 1 else (0, 0)
        t0, t1 = (nb + k, nb + k1) if len(top) > 1 else (nb, nb)
        if b0 != b1:
            F.append((b0, b1, t1 if t0 != t1 else t0))
        if t0 != t1:
            F.append((b0, t1, t0))
    return Part("mesh", vertices=tuple(V), faces=tuple(F))


def revolved(profile, segments: int = 24) -> list[Part]:
    """A solid of revolution about z from its profile ``[(r, z), ...]`` (z
    rising, m; two points at one height are a step, a cap's rim): one frustum
    per band, so any profile, convex or not (a bottle's neck), is an exact
    union of convex parts."""
    pts = [(float(r), float(z)) for r, z in profile]
    return [frustum(r0, z0, r1, z1, segments) for (r0, z0), (r1, z1) in zip(pts, pts[1:]) if z1 > z0]


def wall(outer, thickness: float, segments: int = 24) -> list[Part]:
    """The wall of a hollow vessel (a mug, a cup, a bowl) from its outer
    profile ``[(r, z), ...]``: per band and per angular segment one convex
    piece between the outer and the inner surface (``thickness`` m inside,
    measured horizontally). Its faces are planar (chords at two heights), so
    each piece is exactly the hull of its 8 corners."""
    parts: list[Part] = []
    a = 2 * np.pi * np.arange(segments + 1) / segments
    for (r0, z0), (r1, z1) in zip(outer, outer[1:]):
        for k in range(segments):
            c = [(np.cos(a[k]), np.sin(a[k])), (np.cos(a[k + 1]), np.sin(a[k + 1]))]
            # corners: outer/inner at z0 (0-3), then at z1 (4-7)
            V = []
            for r, z in ((r0, z0), (r1, z1)):
                ri = r - thickness
                V += [(r * c[0][0], r * c[0][1], z), (r * c[1][0], r * c[1][1], z),
                      (ri * c[1][0], ri * c[1][1], z), (ri * c[0][0], ri * c[0][1], z)]
            F = [(0, 2, 1), (0, 3, 2), (4, 5, 6), (4, 6, 7),           # bottom, top
                 (0, 1, 5), (0, 5, 4), (2, 3, 7), (2, 7, 6),           # outer, inner
                 (1, 2, 6), (1, 6, 5), (3, 0, 4), (3, 4, 7)]           # the two radial sides
            parts.append(Part("mesh", vertices=tuple(V), faces=tuple(F)))
    return parts


def box(hx: float, hy: float, hz: float, at=(0.0, 0.0, 0.0)) -> Part:
    return Part("box", (hx, hy, hz), tuple(map(float, at)))


def cylinder_along_x(r: float, half_length: float, at=(0.0, 0.0, 0.0)) -> Part:
    """A cylinder lying along the body's x axis (a handle, a pen)."""
    s = np.sqrt(0.5)
    return Part("cylinder", (r, half_length), tuple(map(float, at)), (s, 0.0, s, 0.0))


# ---------------------------------------------------------------- geometry
def part_mesh(p: Part, segments: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """The part's surface as triangles in the body frame: (V (n, 3), F (m, 3))."""
    if p.kind == "mesh":
        return np.asarray(p.vertices, float), np.asarray(p.faces, int)
    if p.kind == "box":
        hx, hy, hz = p.size
        V = np.array([[x, y, z] for z in (-hz, hz) for y in (-hy, hy) for x in (-hx, hx)])
        F = np.array([(0, 2, 3), (0, 3, 1), (4, 5, 7), (4, 7, 6), (0, 1, 5), (0, 5, 4),
                      (2, 6, 7), (2, 7, 3), (0, 4, 6), (0, 6, 2), (1, 3, 7), (1, 7, 5)])
    elif p.kind == "cylinder":
        r, h = p.size
        m = frustum(r, -h, r, h, segments)
        V, F = np.asarray(m.vertices), np.asarray(m.faces)
    else:   # sphere, ellipsoid, capsule: a UV sphere, scaled or stretched
        n = segments
        th = np.linspace(0, np.pi, n // 2 + 1)[1:-1]
        ph = 2 * np.pi * np.arange(n) / n
        V = [(0.0, 0.0, -1.0)] + [(np.sin(t) * np.cos(f), np.sin(t) * np.sin(f), -np.cos(t)) for t in th for f in ph] \
            + [(0.0, 0.0, 1.0)]
        V = np.array(V)
        rings, F = len(th), []
        F += [(0, 1 + (k + 1) % n, 1 + k) for k in range(n)]
        for i in range(rings - 1):
            for k in range(n):
                a, b = 1 + i * n + k, 1 + i * n + (k + 1) % n
                F += [(a, b, b + n), (a, b + n, a + n)]
        top, last = len(V) - 1, 1 + (rings - 1) * n
        F += [(top, last + k, last + (k + 1) % n) for k in range(n)]
        F = np.array(F)
        if p.kind == "sphere":
            V = V * p.size[0]
        elif p.kind == "ellipsoid":
            V = V * np.asarray(p.size)
        else:
            r, h = p.size
            V = V * r + np.where(V[:, 2:3] > 0, 1.0, -1.0) * np.array([0.0, 0.0, h])
    return V @ p.rotation.T + np.asarray(p.pos), F


def support_z(p: Part, R: np.ndarray) -> tuple[float, float]:
    """The part's lowest and highest z (m) relative to the body origin when
    the body is turned by ``R`` (3 × 3): exact for every kind."""
    Rp = R @ p.rotation
    c = R @ np.asarray(p.pos)
    if p.kind == "mesh":
        z = (np.asarray(p.vertices) @ R.T)[:, 2]
        return float(z.min()), float(z.max())
    u = Rp[2]                        # the world z axis in the part's frame
    if p.kind == "box":
        e = float(np.abs(u) @ np.asarray(p.size))
    elif p.kind == "sphere":
        e = p.size[0]
    elif p.kind == "ellipsoid":
        e = float(np.linalg.norm(u * np.asarray(p.size)))
    elif p.kind == "cylinder":
        r, h = p.size
        e = h * abs(u[2]) + r * float(np.hypot(u[0], u[1]))
    else:   # capsule
        r, h = p.size
        e = h * abs(u[2]) + r
    return float(c[2] - e), float(c[2] + e)


def bounds(parts, R: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners (m) of the parts' axis-aligned bounding box in the body frame."""
    R = np.eye(3) if R is None else R
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for axis in range(3):
        P = np.roll(np.eye(3), -axis + 2, axis=0) @ R    # rows permuted so that `axis` is the third
        for p in parts:
            a, b = support_z(p, P)
            lo[axis], hi[axis] = min(lo[axis], a), max(hi[axis], b)
    return lo, hi


# ---------------------------------------------------------------- mass properties
def mesh_mass_properties(V: np.ndarray, F: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Volume (m³), centroid and inertia per unit density about the centroid
    of a closed, outward-oriented triangle mesh: the divergence theorem over
    the tetrahedra from the origin to each face (Tonon 2004's integrals)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    d = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0              # signed tetrahedron volumes
    vol = float(d.sum())
    com = (d[:, None] * (a + b + c)).sum(0) / (4.0 * vol)
    # second moments ∫ x_i x_j dV over each tetrahedron (origin, a, b, c)
    s = a + b + c
    S = (np.einsum("k,ki,kj->ij", d, a, a) + np.einsum("k,ki,kj->ij", d, b, b)
         + np.einsum("k,ki,kj->ij", d, c, c) + np.einsum("k,ki,kj->ij", d, s, s)) / 20.0
    S -= vol * np.outer(com, com)                                      # about the centroid
    return vol, com, np.trace(S) * np.eye(3) - S


def primitive_mass_properties(p: Part) -> tuple[float, np.ndarray, np.ndarray]:
    """Volume, centre and inertia per unit density (body frame) of a primitive part."""
    if p.kind == "box":
        hx, hy, hz = p.size
        v = 8 * hx * hy * hz
        I = v / 3 * np.diag([hy * hy + hz * hz, hx * hx + hz * hz, hx * hx + hy * hy])
    elif p.kind == "sphere":
        r = p.size[0]
        v = 4 / 3 * np.pi * r ** 3
        I = 0.4 * v * r * r * np.eye(3)
    elif p.kind == "ellipsoid":
        a, b, c = p.size
        v = 4 / 3 * np.pi * a * b * c
        I = v / 5 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    elif p.kind == "cylinder":
        r, h = p.size
        v = np.pi * r * r * 2 * h
        I = v * np.diag([r * r / 4 + (2 * h) ** 2 / 12] * 2 + [r * r / 2])
    elif p.kind == "capsule":
        r, h = p.size
        vc, vs = np.pi * r * r * 2 * h, 4 / 3 * np.pi * r ** 3
        v = vc + vs
        # cylinder + two hemispheres (each hemisphere's centre 3r/8 beyond the cylinder's end)
        ix = vc * (r * r / 4 + h * h / 3) + vs * (0.4 * r * r + h * h + 0.75 * h * r)
        I = np.diag([ix, ix, vc * r * r / 2 + vs * 0.4 * r * r])
    else:
        raise ValueError(f"not a primitive: {p.kind}")
    R = p.rotation
    return float(v), np.asarray(p.pos, float), R @ I @ R.T


def mass_properties(parts, density: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass (kg), centre of mass and inertia about it (kg·m², body frame) of
    non-overlapping parts, each of its own density or else ``density`` (kg/m³)."""
    ms, coms, Is = [], [], []
    for p in parts:
        v, c, I = mesh_mass_properties(*part_mesh(p)) if p.kind == "mesh" else primitive_mass_properties(p)
        rho = density if p.density is None else p.density
        ms.append(v * rho), coms.append(c), Is.append(I * rho)
    ms, coms = np.array(ms), np.array(coms)
    m = ms.sum()
    com = (ms[:, None] * coms).sum(0) / m
    inertia = np.zeros((3, 3))
    for mk, c, I in zip(ms, coms, Is):
        d = c - com
        inertia += I + mk * (d @ d * np.eye(3) - np.outer(d, d))      # parallel axis
    return float(m), com, inertia


__all__ = ["KINDS", "Part", "bounds", "box", "cylinder_along_x", "frustum", "mass_properties", "mesh_mass_properties",
           "part_mesh", "primitive_mass_properties", "quat_to_matrix", "revolved", "support_z", "wall"]
