"""The object library (issue 18 item 3; thesis §4.1 "different object
geometries"): the thesis-era box, cylinder and sphere, and everyday objects
generated here from their dimensions: cans, bottles, jars, a mug, a cup, a
bowl, boxes of several aspect ratios, balls, prisms and tools.

Every shape is procedural (this module is its source; nothing to download,
the licence is the project's), made of non-overlapping convex parts
(:mod:`.parts`): the parts are the collision geometry, exact rather than an
approximate decomposition, and the mass and inertia follow from them and the
stated density. A density is the object's *effective* one: a full can's
contents and its tin together over the can's volume. Dimensions are those of
the everyday object named (a 330 ml can is 66 mm across and 115 mm tall);
the README beside this module tables them all (``wam objects``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .parts import Part, bounds, box, cylinder_along_x, mass_properties, revolved, wall
from .spec import MARKER_OFFSET, ObjectSpec, ball_markers, bar_markers, box_markers, cap_markers, centred

SEGMENTS = 24
WOOD, STEEL = 650.0, 7850.0   # kg/m³
FRICTION = (0.6, 1.2)
SPREAD = 0.3          # ± of the nominal mass drawn per episode, for the library's objects


def _around(m: float) -> tuple[float, float]:
    return (round(m * (1 - SPREAD), 4), round(m * (1 + SPREAD), 4))


def _place(height: float) -> tuple[float, float]:
    """Placement radii (m): a taller object's top is reached nearer the base
    with the approach near vertical (the thesis-era cylinder, 0.20 m, used 0.45-0.57)."""
    return (0.45, 0.57) if height > 0.14 else (0.50, 0.62)


def _object(name: str, parts, markers, *, density: float, rgba: str, family: str, description: str,
            source: str) -> ObjectSpec:
    parts, markers = centred(parts, markers)
    lo, hi = bounds(parts)
    return ObjectSpec(name, parts, _around(mass_properties(parts, density)[0]), FRICTION, rgba, markers,
                      _place(hi[2] - lo[2]), family, density, description, source)


def _radius_at(profile, z: float) -> float:
    rs, zs = zip(*profile)
    return float(np.interp(z, zs, rs))


def _side_markers(profile) -> tuple:
    """Markers on the side of a solid of revolution or a vessel: three high up
    at different azimuths and heights, one low (asymmetric: the fit is unique)."""
    h = profile[-1][1]
    out = []
    for az, f in ((0.6, 0.85), (2.2, 0.75), (4.0, 0.8), (5.2, 0.3)):
        # clear of any rim within a marker's size above or below (a lid's edge)
        r = max(_radius_at(profile, z) for z in np.linspace(f * h - 0.008, f * h + 0.008, 17)) + MARKER_OFFSET
        out.append((r * np.cos(az), r * np.sin(az), f * h))
    return tuple(out)


def _revolved(name: str, profile, *, density: float, rgba: str, family: str = "round", description: str,
              source: str) -> ObjectSpec:
    """A solid of revolution standing on its base."""
    return _object(name, revolved(profile, SEGMENTS), _side_markers(profile), density=density, rgba=rgba,
                   family=family, description=description, source=source)


def _vessel(name: str, outer, *, thickness: float, bottom: float, density: float, rgba: str, description: str,
            source: str, extra=()) -> ObjectSpec:
    """An open vessel: a solid base ``bottom`` m thick and a wall ``thickness`` m thick."""
    r_b = _radius_at(outer, bottom)
    base = revolved([(outer[0][0], 0.0), (r_b, bottom)], SEGMENTS)
    rest = [(r_b, bottom)] + [(r, z) for r, z in outer if z > bottom]
    parts = base + wall(rest, thickness, SEGMENTS) + list(extra)
    return _object(name, parts, _side_markers(outer), density=density, rgba=rgba, family="round",
                   description=description, source=source)


def _box(name: str, lx: float, ly: float, lz: float, *, density: float, rgba: str, description: str,
         source: str) -> ObjectSpec:
    hx, hy, hz = lx / 2, ly / 2, lz / 2
    return _object(name, [box(hx, hy, hz, (0.0, 0.0, hz))], [np.add(m, (0, 0, hz)) for m in box_markers(hx, hy, hz)],
                   density=density, rgba=rgba, family="flat", description=description, source=source)


def _prism(name: str, sides: int, r: float, h: float, *, density: float, rgba: str, description: str,
           source: str) -> ObjectSpec:
    """A right prism on a regular ``sides``-gon of circumradius ``r``."""
    parts = revolved([(r, 0.0), (r, h)], sides)
    ri = r * np.cos(np.pi / sides)                      # the faces' distance from the axis
    side = (ri + MARKER_OFFSET) * np.array([np.cos(np.pi / sides), np.sin(np.pi / sides)])
    markers = cap_markers(0.8 * ri, h, 0.0, 0.4 * h)[:3] + ((side[0], side[1], 0.4 * h),)
    return _object(name, parts, markers, density=density, rgba=rgba, family="flat" if sides <= 4 else "round",
                   description=description, source=source)


def _ball(name: str, r: float, *, density: float, rgba: str, description: str, source: str,
          squash: float = 1.0) -> ObjectSpec:
    """A ball (``squash`` < 1: an ellipsoid flattened along z) resting on the table."""
    c = r * squash
    part = Part("sphere", (r,), (0.0, 0.0, r)) if squash == 1.0 else Part("ellipsoid", (r, r, c), (0.0, 0.0, c))
    markers = [(x, y, c + z * squash) for x, y, z in ball_markers(r)]
    return _object(name, [part], markers, density=density, rgba=rgba, family="ball", description=description,
                   source=source)


def _mug() -> ObjectSpec:
    ro, h = 0.041, 0.095
    y = 0.007
    handle = [box(0.015, y, 0.005, (ro + 0.015, 0.0, 0.075)),           # top bar
              box(0.015, y, 0.005, (ro + 0.015, 0.0, 0.025)),           # bottom bar
              box(0.005, y, 0.02, (ro + 0.025, 0.0, 0.05))]             # grip
    return _vessel("mug", [(ro, 0.0), (ro, h)], thickness=0.005, bottom=0.007, density=2300.0,
                   rgba="0.90 0.88 0.82 1", extra=handle,
                   description="ceramic mug, Ø 82 × 95 mm, 5 mm wall, a handle",
                   source="dimensions of a standard 300 ml mug; stoneware density")


def _tool(name: str, parts, r_handle: float, x0: float, x1: float, *, density: float, rgba: str, description: str,
          source: str) -> ObjectSpec:
    return _object(name, parts, bar_markers(r_handle, x0, x1, r_handle), density=density, rgba=rgba,
                   family="bar", description=description, source=source)


def _library() -> dict[str, ObjectSpec]:
    objs: list[ObjectSpec] = [
        # the thesis-era primitives, unchanged (sizes fixed; mass drawn from the range)
        ObjectSpec("box", (Part("box", (0.03, 0.03, 0.05)),), (0.10, 0.40), FRICTION, "0.80 0.35 0.20 1",
                   box_markers(0.03, 0.03, 0.05), family="flat",
                   description="6 × 6 × 10 cm box standing on its square face", source="the first build's primitive"),
        ObjectSpec("cylinder", (Part("cylinder", (0.033, 0.10)),), (0.20, 0.60), FRICTION, "0.30 0.55 0.85 0.9",
                   cap_markers(0.033, 0.10, 0.033, 0.04), (0.45, 0.57), family="round",
                   description="Ø 6.6 cm × 20 cm, a 0.5 L water bottle", source="the first build's primitive"),
        ObjectSpec("sphere", (Part("sphere", (0.04,)),), (0.05, 0.25), FRICTION, "0.25 0.70 0.30 1",
                   ball_markers(0.04), (0.51, 0.62), family="ball", description="Ø 8 cm ball",
                   source="the first build's primitive"),
        # cans and bottles (solids of revolution)
        _revolved("soda_can", [(0.026, 0.0), (0.033, 0.008), (0.033, 0.103), (0.027, 0.115)], density=930.0,
                  rgba="0.80 0.10 0.12 1", description="330 ml drinks can, Ø 66 × 115 mm, full",
                  source="EN 330 ml can dimensions; 0.35 kg full"),
        _revolved("food_can", [(0.035, 0.0), (0.037, 0.004), (0.037, 0.106), (0.035, 0.110)], density=900.0,
                  rgba="0.70 0.72 0.74 1", description="400 g food tin, Ø 74 × 110 mm",
                  source="a standard 73 × 110 mm tin; 0.42 kg full"),
        _revolved("water_bottle", [(0.028, 0.0), (0.0325, 0.01), (0.0325, 0.135), (0.016, 0.17), (0.0135, 0.19),
                                   (0.015, 0.19), (0.015, 0.205)],
                  density=980.0, rgba="0.55 0.75 0.95 0.85",
                  description="0.5 L PET water bottle with its cap, Ø 65 × 205 mm, full",
                  source="a 0.5 L bottle's shape; 0.52 kg full"),
        _revolved("spray_can", [(0.024, 0.0), (0.0265, 0.006), (0.0265, 0.12), (0.022, 0.128), (0.022, 0.15),
                                (0.018, 0.158)],
                  density=600.0, rgba="0.95 0.85 0.20 1", description="deodorant spray can with its cap, Ø 53 × 158 mm",
                  source="a 150 ml aerosol"),
        _revolved("spice_jar", [(0.022, 0.0), (0.0225, 0.075), (0.024, 0.076), (0.024, 0.095)], density=650.0,
                  rgba="0.75 0.45 0.20 1", description="spice jar with its lid, Ø 48 × 95 mm",
                  source="a 45 mm spice jar"),
        _revolved("jam_jar", [(0.032, 0.0), (0.035, 0.01), (0.035, 0.07), (0.031, 0.078), (0.034, 0.079),
                              (0.034, 0.092)],
                  density=1100.0, rgba="0.60 0.15 0.35 1", description="jam jar with its lid, Ø 70 × 92 mm",
                  source="a 370 g jam jar"),
        _revolved("pill_bottle", [(0.02, 0.0), (0.02, 0.062), (0.0215, 0.063), (0.0215, 0.078)], density=450.0,
                  rgba="0.95 0.60 0.15 1", description="pill bottle with its cap, Ø 43 × 78 mm",
                  source="a 60 ml pharmacy bottle"),
        _revolved("vase", [(0.03, 0.0), (0.045, 0.05), (0.042, 0.08), (0.022, 0.13), (0.028, 0.15)],
                  density=700.0, rgba="0.35 0.55 0.50 1", description="small vase (solid), Ø 90 × 150 mm",
                  source="a bud vase's profile"),
        _revolved("pear", [(0.0001, 0.0), (0.03, 0.008), (0.037, 0.03), (0.033, 0.055), (0.024, 0.075),
                           (0.018, 0.09), (0.006, 0.1)],
                  density=1000.0, rgba="0.70 0.75 0.25 1", family="ball", description="pear, Ø 74 × 100 mm",
                  source="a Conference pear's profile, density of fruit"),
        # vessels (hollow)
        _mug(),
        _vessel("cup", [(0.028, 0.0), (0.040, 0.095)], thickness=0.002, bottom=0.003, density=1050.0,
                rgba="0.95 0.95 0.95 1", description="plastic cup, Ø 56 → 80 × 95 mm, 2 mm wall",
                source="a 250 ml polystyrene cup"),
        _vessel("bowl", [(0.035, 0.0), (0.058, 0.03), (0.07, 0.06)], thickness=0.005, bottom=0.006,
                density=2300.0, rgba="0.85 0.80 0.70 1", description="ceramic bowl, Ø 140 × 60 mm, 5 mm wall",
                source="a small soup bowl"),
        # boxes of several aspect ratios
        _box("cube", 0.05, 0.05, 0.05, density=700.0, rgba="0.85 0.65 0.35 1",
             description="5 cm wooden cube", source="a toy block; beech density"),
        _box("tea_box", 0.07, 0.07, 0.13, density=250.0, rgba="0.20 0.50 0.30 1",
             description="tea box standing, 70 × 70 × 130 mm", source="a box of 25 tea bags"),
        _box("juice_box", 0.06, 0.04, 0.11, density=880.0, rgba="0.95 0.55 0.10 1",
             description="200 ml juice carton, 60 × 40 × 110 mm", source="a 200 ml carton"),
        _box("soap_bar", 0.09, 0.06, 0.03, density=1050.0, rgba="0.85 0.90 0.95 1",
             description="bar of soap lying flat, 90 × 60 × 30 mm", source="a 150 g bar"),
        _box("domino_box", 0.15, 0.05, 0.04, density=600.0, rgba="0.15 0.15 0.20 1",
             description="long box lying, 150 × 50 × 40 mm", source="a box of dominoes"),
        # prisms
        _prism("hex_block", 6, 0.032, 0.08, density=600.0, rgba="0.80 0.70 0.50 1",
               description="hexagonal wooden block, 64 mm across corners, 80 mm tall", source="a pencil holder"),
        _prism("tri_prism", 3, 0.04, 0.10, density=400.0, rgba="0.90 0.75 0.20 1",
               description="triangular prism standing, 69 mm sides, 100 mm tall", source="a chocolate bar's box"),
        # balls
        _ball("tennis_ball", 0.0335, density=0.058 / (4 / 3 * np.pi * 0.0335 ** 3), rgba="0.80 0.90 0.20 1",
              description="tennis ball, Ø 67 mm, 58 g", source="ITF ball dimensions"),
        _ball("orange", 0.038, squash=0.9, density=900.0, rgba="0.95 0.55 0.05 1",
              description="orange, Ø 76 mm, slightly flattened", source="a navel orange"),
        # tools lying on the table
        _tool("hammer", [cylinder_along_x(0.014, 0.11, (-0.02, 0.0, 0.014)),
                         replace(box(0.0125, 0.04, 0.0125, (0.1025, 0.0, 0.0125)), density=STEEL)], 0.014, -0.13, 0.09,
              density=WOOD, rgba="0.55 0.35 0.20 1", description="hammer lying, 245 mm long, steel head",
              source="a 16 oz hammer's proportions; beech handle, steel head"),
        _tool("screwdriver", [cylinder_along_x(0.015, 0.05, (-0.05, 0.0, 0.015)),
                              replace(cylinder_along_x(0.003, 0.05, (0.05, 0.0, 0.015)), density=STEEL)],
              0.015, -0.1, 0.0, density=1200.0, rgba="0.85 0.15 0.15 1", description="screwdriver lying, 200 mm long",
              source="a 6 mm flat screwdriver"),
        # (a 24 g marker pen lying, Ø 18 mm, made MuJoCo diverge when pinched: too light for the fingers' stiffness)
        _tool("torch", [cylinder_along_x(0.016, 0.08, (0.0, 0.0, 0.016))], 0.016, -0.08, 0.08,
              density=900.0, rgba="0.15 0.25 0.80 1", description="torch lying, Ø 32 × 160 mm",
              source="a 2 × AA torch; aluminium tube and batteries"),
        _revolved("battery", [(0.0165, 0.0), (0.017, 0.002), (0.017, 0.059), (0.0165, 0.0605), (0.005, 0.0605),
                              (0.005, 0.0615)], density=2600.0, rgba="0.20 0.20 0.20 1",
                  description="D cell standing, Ø 34 × 61.5 mm, 0.14 kg", source="IEC R20 dimensions"),
    ]
    return {o.name: o for o in objs}


OBJECTS: dict[str, ObjectSpec] = _library()


def _density_text(o: ObjectSpec) -> str:
    """kg/m³ as the tables show it: the object's, then its parts' own (a tool's steel head); — for none."""
    if o.density is None:
        return "—"
    own = sorted({float(p.density) for p in o.parts if p.density is not None})
    return " + ".join(f"{x:.4g}" for x in [float(o.density), *own])


def catalogue() -> list[dict]:
    """One row per object, the provenance table (``wam objects``, this
    package's README): shape, size, parts, material(s), mass, source."""
    rows = []
    for o in OBJECTS.values():
        m, com, inertia = o.mass_properties
        ext = 2000 * o.half_extents
        rows.append({"name": o.name, "family": o.family, "description": o.description,
                     "size_mm": [round(float(x), 1) for x in ext], "parts": len(o.parts),
                     "density_kg_m3": None if o.density is None else round(float(o.density), 1),
                     "part_densities_kg_m3": sorted({round(float(p.density), 1) for p in o.parts
                                                     if p.density is not None}),
                     "density_text": _density_text(o),
                     "mass_g": round(1000 * m, 1), "mass_range_g": [round(1000 * x, 1) for x in o.mass_range],
                     "principal_inertia_kg_cm2": [round(float(x) * 1e4, 3) for x in np.linalg.eigvalsh(inertia)],
                     "markers": len(o.markers), "source": o.source})
    return rows


def catalogue_markdown() -> str:
    """:func:`catalogue` as the Markdown table of this package's README."""
    out = ["| object | family | size (mm) | parts | density (kg/m³) | mass (g) | drawn (g) | what it is | source |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in catalogue():
        size = " × ".join(f"{x:g}" for x in r["size_mm"])
        rho = r["density_text"]
        lo, hi = r["mass_range_g"]
        out.append(f"| `{r['name']}` | {r['family']} | {size} | {r['parts']} | {rho} | {r['mass_g']:g} | "
                   f"{lo:g}–{hi:g} | {r['description']} | {r['source']} |")
    return "\n".join(out) + "\n"


__all__ = ["OBJECTS", "SEGMENTS", "catalogue", "catalogue_markdown"]
