"""One graspable object: its convex parts, material, randomisation ranges,
tracker markers and provenance; and what the scene, the tasks and the
policies ask of its geometry (resting height, top, footprint, lowest point).

The body frame's origin is the centre of the object's bounding box when it
rests in its stable pose (upright, or lying for tools), z up, so that the
tracked position is the grasp's centre and ``top == half_height``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from .parts import Part, bounds, mass_properties, part_mesh, support_z

#: the cross-section the closing fingers meet: a flat-sided one (a box, a
#: prism: a two-sided squeeze), a round one (a prism or a solid of revolution's side), one that
#: narrows above and below (a ball: the fingertips must pass its equator), or
#: a long one lying along its body x axis (a tool: squeezed across that axis)
FAMILIES = ("flat", "round", "ball", "bar")

# Marker centres sit this far outside the surface (a 12.7 mm marker on a base).
MARKER_OFFSET = 0.007


@dataclass(frozen=True)
class ObjectSpec:
    """A graspable object. ``density`` (kg/m³) is its material's, from which
    its nominal mass and inertia follow (None: the thesis-era primitives,
    whose mass is drawn from ``mass_range`` and inertia scaled with it)."""

    name: str
    parts: tuple[Part, ...]
    mass_range: tuple[float, float]     # kg, drawn per episode
    friction_range: tuple[float, float]  # sliding friction, drawn per episode
    rgba: str
    markers: tuple[tuple[float, float, float], ...]   # body frame, m
    # placement: radius from the base axis (m) where the 4-DOF arm reaches
    # the object's top with the approach within about 8° of vertical
    place_radius: tuple[float, float] = (0.50, 0.62)
    family: str = "flat"
    density: float | None = None
    description: str = ""
    source: str = ""                    # where its shape and numbers come from

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"object {self.name!r}: family is one of {FAMILIES}, got {self.family!r}")
        if not self.parts:
            raise ValueError(f"object {self.name!r} has no parts")
        if not 0 < self.mass_range[0] <= self.mass_range[1]:
            raise ValueError(f"object {self.name!r}: mass range must be positive and rising, got {self.mass_range}")

    # ------------------------------------------------------------ geometry
    @cached_property
    def box_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners of the body-frame bounding box (m)."""
        return bounds(self.parts)

    @property
    def half_height(self) -> float:
        """Body origin above the table when resting."""
        return float(-self.box_bounds[0][2])

    @property
    def top(self) -> float:
        """Height of the object's top above its body origin (resting)."""
        return float(self.box_bounds[1][2])

    @property
    def half_extents(self) -> np.ndarray:
        lo, hi = self.box_bounds
        return (hi - lo) / 2

    @cached_property
    def max_radius(self) -> float:
        """Largest distance (m) of the surface from the centre of mass: the
        length that scales torques in the grasp quality (GraspIt!)."""
        com = self.mass_properties[1]
        return max(float(np.max(np.linalg.norm(part_mesh(p, segments=64)[0] - com, axis=1))) for p in self.parts)

    @property
    def geom(self) -> str:
        """MuJoCo's geom type for a one-primitive object, else ``compound``."""
        p = self.parts[0]
        simple = len(self.parts) == 1 and p.kind != "mesh" and not any(p.pos) and p.quat == (1.0, 0.0, 0.0, 0.0)
        return p.kind if simple else "compound"

    @property
    def size(self) -> tuple[float, ...]:
        """A one-primitive object's geom size; a compound's bounding half extents."""
        return self.parts[0].size if self.geom != "compound" else tuple(float(x) for x in self.half_extents)

    def surface_mesh(self, segments: int = 32) -> tuple[np.ndarray, np.ndarray]:
        """The parts' surfaces as one triangle mesh (body frame): vertices (n, 3), triangles (m, 3)."""
        Vs, Fs, n = [], [], 0
        for p in self.parts:
            V, F = part_mesh(p, segments)
            Vs.append(V), Fs.append(F + n)
            n += len(V)
        return np.vstack(Vs), np.vstack(Fs)

    def lowest_point(self, R: np.ndarray, p: np.ndarray) -> float:
        """z (base frame) of the object's lowest point at pose (R, p): what
        "the object is 0.1 m above the table" measures."""
        return float(p[2] + min(support_z(part, R)[0] for part in self.parts))

    # ------------------------------------------------------------ mass
    @cached_property
    def mass_properties(self) -> tuple[float, np.ndarray, np.ndarray]:
        """Mass (kg; the nominal one), centre of mass and inertia about it (kg·m², body frame)."""
        if self.density is not None:
            return mass_properties(self.parts, self.density)
        m, com, inertia = mass_properties(self.parts, 1.0)         # one material: scaled to the nominal mass
        k = float(np.mean(self.mass_range)) / m
        return m * k, com, inertia * k

    @property
    def nominal_mass(self) -> float:
        return float(self.mass_properties[0])

    @property
    def nominal_friction(self) -> float:
        """The middle of its sliding-friction range (a real object's, unknown, taken as this)."""
        return float(np.mean(self.friction_range))

    @cached_property
    def volume(self) -> float:
        """m³, the parts' total (their mass at a density of 1, whatever their materials)."""
        return float(mass_properties([replace(p, density=1.0) for p in self.parts], 1.0)[0])

    def part_density(self, part: Part) -> float:
        """kg/m³ of one part (its own, the object's, or the nominal mass over the volume)."""
        if part.density is not None:
            return part.density
        return self.density if self.density is not None else self.nominal_mass / self.volume


def centred(parts, markers=()) -> tuple[tuple[Part, ...], tuple[tuple[float, float, float], ...]]:
    """Parts (and markers) built with z = 0 at the table, moved so that the
    body origin is the centre of their bounding box."""
    lo, hi = bounds(parts)
    c = (lo + hi) / 2
    return tuple(p.moved(c) for p in parts), tuple(tuple(float(x) for x in np.asarray(m) - c) for m in markers)


def cap_markers(r: float, z: float, side_r: float, side_z: float) -> tuple:
    """Three markers on a round top (an asymmetric triangle) and one on the side."""
    z = z + MARKER_OFFSET
    s = side_r + MARKER_OFFSET
    return ((0.55 * r, 0.2 * r, z), (-0.4 * r, 0.5 * r, z), (-0.15 * r, -0.6 * r, z),
            (s * np.cos(0.7), s * np.sin(0.7), side_z))


def box_markers(hx: float, hy: float, hz: float) -> tuple:
    """Three markers on a box's top face and one on its +x side (box centred at the origin)."""
    z = hz + MARKER_OFFSET
    return ((0.6 * hx, 0.4 * hy, z), (-0.55 * hx, 0.5 * hy, z), (0.1 * hx, -0.6 * hy, z),
            (hx + MARKER_OFFSET, -0.2 * hy, 0.3 * hz))


def ball_markers(r: float) -> tuple:
    rr = r + MARKER_OFFSET
    out = []
    for polar, az in ((0.35, 0.3), (0.5, 2.3), (0.45, 4.1), (1.1, 5.5)):
        out.append((rr * np.sin(polar) * np.cos(az), rr * np.sin(polar) * np.sin(az), rr * np.cos(polar)))
    return tuple(out)


def bar_markers(r: float, x0: float, x1: float, z_axis: float) -> tuple:
    """Markers along the top of a bar lying along x (a handle): three near
    its top line at different x and turns, one further round its side."""
    rr = r + MARKER_OFFSET
    at = lambda x, a: (x, rr * np.sin(a), z_axis + rr * np.cos(a))  # noqa: E731
    return (at(x0 + 0.15 * (x1 - x0), 0.35), at(x0 + 0.5 * (x1 - x0), -0.4), at(x0 + 0.8 * (x1 - x0), 0.1),
            at(x0 + 0.3 * (x1 - x0), 1.2))


__all__ = ["FAMILIES", "MARKER_OFFSET", "ObjectSpec", "ball_markers", "bar_markers", "box_markers", "cap_markers",
           "centred"]
