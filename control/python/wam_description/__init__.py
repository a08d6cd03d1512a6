"""The robot description: one TOML file of the thesis's numbers, loaded into
validated dataclasses, from which the URDF (Pinocchio, the C++ core, Rerun)
and the MJCF (MuJoCo) are generated.

The bottom layer (issue 13): it imports numpy and the standard library only,
no other package of this project and no simulator (MJCF is text), so a lab
PC's drivers, the database and the simulation all read the same numbers.

>>> from wam_description import load
>>> robot = load("wam4")
>>> robot.dof, robot.links[2].d
(4, 0.55)
"""

from __future__ import annotations

import copy
import functools
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

DEFAULT_PATH = Path(__file__).with_name("wam.toml")
SCHEMA_VERSION = 1


class DescriptionError(ValueError):
    """A robot description file is malformed or incomplete; the message names
    the file and the field."""


@dataclass(frozen=True)
class Geom:
    """A primitive collision/visual shape in a URDF link frame."""

    link: str
    type: str  # box | cylinder | capsule | sphere
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    size: tuple[float, ...] = ()
    fromto: tuple[float, ...] = ()
    radius: float = 0.0


@dataclass(frozen=True)
class Link:
    """One arm link: its D-H row (thesis Table B.1, eq. 2.2), its inertial
    numbers (Table B.2, App. C.2) and its joint's limits and friction."""

    name: str
    a: float
    d: float
    alpha: float
    mass: float
    com: np.ndarray  # (3,) m, in the link's own D-H frame
    inertia_com: np.ndarray  # (3,3) kg·m² TENSOR about the COM, in the D-H frame (D2: products negated)
    inertia_com_thesis: np.ndarray  # (3,3) kg·m², as the thesis prints it (products of inertia)
    lower: float
    upper: float
    velocity: float
    effort: float
    coulomb: float
    viscous: float
    armature: float


@dataclass(frozen=True)
class Transmission:
    """Motor <-> joint transmission (LB `j2mp`): motor = j2mp @ joint."""

    j2mp: np.ndarray
    counts_per_rev: np.ndarray
    ipnm: np.ndarray
    puck_torque_max: int

    @property
    def m2jp(self) -> np.ndarray:
        return np.linalg.inv(self.j2mp)

    @property
    def joint_resolution(self) -> np.ndarray:
        """Smallest joint-angle step per joint (rad): one motor count through
        the transmission, taking the finest motor that moves the joint."""
        rad_per_count = 2 * np.pi / self.counts_per_rev
        # a joint step dq moves motor i by j2mp[i, j] dq; the joint is resolved
        # to the count of its most geared motor
        return np.array([
            rad_per_count[np.argmax(np.abs(self.j2mp[:, j]))] / np.max(np.abs(self.j2mp[:, j]))
            for j in range(self.j2mp.shape[1])
        ])


@dataclass(frozen=True)
class Hand:
    """The BarrettHand, in frame 5 coordinates (see wam.toml)."""

    mass: float
    com: np.ndarray
    inertia_diag: float
    params: dict[str, Any]

    def __getattr__(self, key: str) -> Any:  # numbers from the [hand] table
        if key.startswith("__") or "params" not in self.__dict__:
            raise AttributeError(key)  # copy/pickle probe before params exists
        try:
            return self.params[key]
        except KeyError:
            raise AttributeError(key) from None


@dataclass(frozen=True)
class Gains:
    kp: np.ndarray
    ki: np.ndarray
    kd: np.ndarray
    pid_limit: np.ndarray
    integral_limit: np.ndarray


@dataclass(frozen=True)
class Limits:
    """Upper bounds on what a command may ask ([controller.<arm>] acceleration_max,
    jerk_max and [controller.limits]; joint speed and torque are the links' velocity
    and effort). The jerks bound every planned move's profile (no command names one)."""

    acceleration: np.ndarray      # rad/s² per joint
    jerk: np.ndarray              # rad/s³ per joint
    tool_speed: float             # m/s
    tool_acceleration: float      # m/s²
    tool_jerk: float              # m/s³
    rotation_speed: float         # rad/s
    rotation_acceleration: float  # rad/s²
    rotation_jerk: float          # rad/s³
    torque_rate: float            # N·m/s per joint, streaming modes
    gain_factor: float            # run-time gains and joint impedance ≤ this × Table B.3
    speed_governor: float         # s


@dataclass(frozen=True)
class Robot:
    """A loaded robot: arm configuration plus (optionally) the hand."""

    arm: str
    source: Path
    links: tuple[Link, ...]
    home: np.ndarray
    tool_d: float  # d of the tool frame row (frame n+1, no rotation)
    with_hand: bool
    hand: Hand
    transmission: Transmission
    geoms: tuple[Geom, ...]
    gains: Gains
    gravity: float
    rate_hz: float
    friction_dead_zone: float
    friction_blend: float
    safety: dict[str, float]
    limits: Limits
    description: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def dof(self) -> int:
        return len(self.links)

    @property
    def lower(self) -> np.ndarray:
        return np.array([l.lower for l in self.links])

    @property
    def upper(self) -> np.ndarray:
        return np.array([l.upper for l in self.links])

    @property
    def velocity_limit(self) -> np.ndarray:
        return np.array([l.velocity for l in self.links])

    @property
    def effort_limit(self) -> np.ndarray:
        return np.array([l.effort for l in self.links])

    @property
    def dh(self) -> np.ndarray:
        """(n+1, 3) rows of (a, d, alpha); the last row is the tool frame."""
        rows = [(l.a, l.d, l.alpha) for l in self.links]
        rows.append((0.0, self.tool_d, 0.0))
        return np.array(rows)

    @property
    def payload_mass(self) -> float:
        return self.hand.mass if self.with_hand else 0.0


# --------------------------------------------------------------------------
# Loading and validation


class _Reader:
    """Reads typed fields out of nested TOML tables, naming file and field on error."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, where: str, msg: str) -> DescriptionError:
        return DescriptionError(f"{self.path}: field '{where}': {msg}")

    def table(self, obj: Any, key: str, where: str) -> dict:
        if not isinstance(obj, dict) or key not in obj:
            raise self.fail(f"{where}.{key}" if where else key, "missing")
        val = obj[key]
        if not isinstance(val, dict):
            raise self.fail(f"{where}.{key}" if where else key, f"expected a table, got {type(val).__name__}")
        return val

    def number(self, obj: dict, key: str, where: str, *, positive: bool = False,
               nonneg: bool = False, default: float | None = None) -> float:
        name = f"{where}.{key}"
        if key not in obj:
            if default is not None:
                return default
            raise self.fail(name, "missing")
        val = obj[key]
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise self.fail(name, f"expected a number, got {val!r}")
        val = float(val)
        if not math.isfinite(val):
            raise self.fail(name, f"expected a finite number, got {val!r}")
        if positive and val <= 0:
            raise self.fail(name, f"expected a positive number, got {val!r}")
        if nonneg and val < 0:
            raise self.fail(name, f"expected a non-negative number, got {val!r}")
        return val

    def vector(self, obj: dict, key: str, where: str, n: int | None = None) -> np.ndarray:
        name = f"{where}.{key}"
        if key not in obj:
            raise self.fail(name, "missing")
        val = obj[key]
        try:
            arr = np.asarray(val, dtype=float)
        except (TypeError, ValueError):
            raise self.fail(name, f"expected a list of numbers, got {val!r}") from None
        if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
            raise self.fail(name, f"expected {n if n is not None else 'a list of'} numbers, got {val!r}")
        if not np.all(np.isfinite(arr)):
            raise self.fail(name, "expected finite numbers")
        return arr

    def matrix(self, obj: dict, key: str, where: str, shape: tuple[int, int]) -> np.ndarray:
        name = f"{where}.{key}"
        if key not in obj:
            raise self.fail(name, "missing")
        try:
            arr = np.asarray(obj[key], dtype=float)
        except (TypeError, ValueError):
            raise self.fail(name, "expected a matrix of numbers") from None
        if arr.shape != shape:
            raise self.fail(name, f"expected a {shape[0]}x{shape[1]} matrix, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise self.fail(name, "expected finite numbers")
        return arr

    def string(self, obj: dict, key: str, where: str, default: str | None = None) -> str:
        if key not in obj:
            if default is not None:
                return default
            raise self.fail(f"{where}.{key}", "missing")
        val = obj[key]
        if not isinstance(val, str):
            raise self.fail(f"{where}.{key}", f"expected a string, got {val!r}")
        return val


def thesis_products_to_tensor(m: np.ndarray) -> np.ndarray:
    """Thesis/CAD inertia (off-diagonals = products of inertia +∫xy dm) to the
    inertia tensor URDF and MuJoCo expect (off-diagonals -∫xy dm). Decision D2."""
    t = -np.array(m, dtype=float)
    np.fill_diagonal(t, np.diag(m))
    return t


def _check_inertia(r: _Reader, where: str, tensor: np.ndarray) -> None:
    if not np.allclose(tensor, tensor.T, atol=1e-12):
        raise r.fail(where, "inertia matrix is not symmetric")
    ev = np.linalg.eigvalsh(tensor)
    if ev.min() <= 0:
        raise r.fail(where, f"inertia matrix is not positive definite (eigenvalues {ev})")
    a, b, c = np.sort(ev)
    if a + b < c * (1 - 1e-9):
        raise r.fail(where, f"principal moments {ev} violate the triangle inequality")


@functools.lru_cache(maxsize=8)
def _parse_toml(text: str) -> dict:
    # every simulated arm and environment loads the description: parse each text once
    return tomllib.loads(text)


def load(arm: str = "wam4", *, with_hand: bool = True, path: str | Path | None = None) -> Robot:
    """Load one arm configuration ("wam4", the thesis's arm and the default, or
    "wam7") from the description file.

    Raises DescriptionError naming the file and field for anything malformed.
    """
    path = Path(path) if path is not None else DEFAULT_PATH
    r = _Reader(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise DescriptionError(f"{path}: cannot read robot description: {e}") from e
    try:
        doc = copy.deepcopy(_parse_toml(text))
    except tomllib.TOMLDecodeError as e:
        raise DescriptionError(f"{path}: not valid TOML: {e}") from e

    version = doc.get("schema_version")
    if version != SCHEMA_VERSION:
        raise r.fail("schema_version", f"expected {SCHEMA_VERSION}, got {version!r}")
    gravity = r.number(doc, "gravity", "", positive=True) if "gravity" in doc else None
    if gravity is None:
        raise r.fail("gravity", "missing")

    arms = r.table(doc, "arm", "")
    if arm not in arms:
        raise r.fail(f"arm.{arm}", f"missing (configurations in the file: {', '.join(sorted(arms))})")
    a = arms[arm]
    where = f"arm.{arm}"
    dof = int(r.number(a, "dof", where, positive=True))
    raw_links = a.get("link")
    if not isinstance(raw_links, list) or len(raw_links) != dof:
        raise r.fail(f"{where}.link", f"expected {dof} [[link]] tables, got "
                     f"{len(raw_links) if isinstance(raw_links, list) else raw_links!r}")
    links = []
    for i, L in enumerate(raw_links):
        w = f"{where}.link[{i}]"
        inertia_thesis = r.matrix(L, "inertia_com_kgmm2", w, (3, 3)) * 1e-6
        tensor = thesis_products_to_tensor(inertia_thesis)
        _check_inertia(r, f"{w}.inertia_com_kgmm2", tensor)
        lower = r.number(L, "lower", w)
        upper = r.number(L, "upper", w)
        if lower >= upper:
            raise r.fail(f"{w}.upper", f"upper limit {upper} not above lower limit {lower}")
        links.append(Link(
            name=r.string(L, "name", w),
            a=r.number(L, "a", w), d=r.number(L, "d", w),
            alpha=r.number(L, "alpha_over_pi", w) * math.pi,
            mass=r.number(L, "mass", w, positive=True),
            com=r.vector(L, "com_mm", w, 3) * 1e-3,
            inertia_com=tensor, inertia_com_thesis=inertia_thesis,
            lower=lower, upper=upper,
            velocity=r.number(L, "velocity", w, positive=True),
            effort=r.number(L, "effort", w, positive=True),
            coulomb=r.number(L, "coulomb", w, nonneg=True),
            viscous=r.number(L, "viscous", w, nonneg=True),
            armature=r.number(L, "armature", w, nonneg=True, default=0.0),
        ))
    home = r.vector(a, "home", where, dof)
    lo = np.array([l.lower for l in links]); hi = np.array([l.upper for l in links])
    if np.any(home < lo - 1e-12) or np.any(home > hi + 1e-12):
        raise r.fail(f"{where}.home", f"home {home.tolist()} outside the joint limits")

    t = r.table(a, "transmission", where)
    tw = f"{where}.transmission"
    transmission = Transmission(
        j2mp=r.matrix(t, "j2mp", tw, (dof, dof)),
        counts_per_rev=r.vector(t, "counts_per_rev", tw, dof),
        ipnm=r.vector(t, "ipnm", tw, dof),
        puck_torque_max=int(r.number(t, "puck_torque_max", tw, positive=True)),
    )
    if abs(np.linalg.det(transmission.j2mp)) < 1e-9:
        raise r.fail(f"{tw}.j2mp", "transmission matrix is singular")

    geoms = []
    link_names = {"base", *(l.name for l in links), "tool"}
    for i, g in enumerate(a.get("geom", [])):
        w = f"{where}.geom[{i}]"
        link = r.string(g, "link", w)
        if link not in link_names:
            raise r.fail(f"{w}.link", f"unknown link {link!r} (links: {sorted(link_names)})")
        gtype = r.string(g, "type", w)
        if gtype not in ("box", "cylinder", "capsule", "sphere"):
            raise r.fail(f"{w}.type", f"unknown geom type {gtype!r}")
        geoms.append(Geom(
            link=link, type=gtype,
            pos=tuple(r.vector(g, "pos", w, 3)) if "pos" in g else (0.0, 0.0, 0.0),
            size=tuple(r.vector(g, "size", w)) if "size" in g else (),
            fromto=tuple(r.vector(g, "fromto", w, 6)) if "fromto" in g else (),
            radius=r.number(g, "radius", w, positive=True) if "radius" in g else 0.0,
        ))

    h = r.table(doc, "hand", "")
    hand = Hand(
        mass=r.number(h, "mass", "hand", positive=True),
        com=r.vector(h, "com", "hand", 3),
        inertia_diag=r.number(h, "inertia_diag", "hand", positive=True),
        params={k: v for k, v in h.items() if k not in ("mass", "com", "inertia_diag")},
    )
    for key in ("mount_z", "palm_radius", "palm_bottom_z", "knuckle_z", "finger_axis_z",
                "spread_offset", "knuckle_radius", "thumb_offset", "outer_ratio", "outer_bend",
                "inner_length", "outer_length", "knuckle_mass", "inner_mass", "outer_mass",
                "link_width", "link_thickness", "tip_thickness", "finger_friction",
                "motor_kp", "motor_force", "spread_kp", "spread_force"):
        r.number(h, key, "hand")
    for key in ("spread_range", "inner_range"):
        r.vector(h, key, "hand", 2)

    c = r.table(doc, "controller", "")
    cg = r.table(c, arm, "controller")
    gw = f"controller.{arm}"
    gains = Gains(*(r.vector(cg, k, gw, dof) for k in ("kp", "ki", "kd", "pid_limit", "integral_limit")))
    fr = r.table(c, "friction", "controller")
    sf = r.table(c, "safety", "controller")
    safety = {k: r.number(sf, k, "controller.safety")
              for k in ("vl1", "vl2", "table_z", "table_margin", "obstacle_margin", "tracking_tolerance")}
    if not safety["tracking_tolerance"] >= 0:
        raise r.fail("controller.safety.tracking_tolerance", "must be >= 0 rad (0: off)")
    if safety["vl1"] > safety["vl2"]:
        raise r.fail("controller.safety.vl1", "warning limit above the fault limit vl2")

    lm = r.table(c, "limits", "controller")
    limits = Limits(acceleration=r.vector(cg, "acceleration_max", gw, dof), jerk=r.vector(cg, "jerk_max", gw, dof),
                    **{k: r.number(lm, k, "controller.limits", positive=True)
                       for k in ("tool_speed", "tool_acceleration", "tool_jerk", "rotation_speed",
                                 "rotation_acceleration", "rotation_jerk", "torque_rate", "gain_factor",
                                 "speed_governor")})
    for key, values in (("acceleration_max", limits.acceleration), ("jerk_max", limits.jerk)):
        if np.any(values <= 0):
            raise r.fail(f"{gw}.{key}", "must be positive")

    tool_key = "tool_d_with_hand" if with_hand else "tool_d_without_hand"
    return Robot(
        arm=arm, source=path, links=tuple(links), home=home,
        tool_d=r.number(a, tool_key, where, nonneg=True),
        with_hand=with_hand, hand=hand, transmission=transmission, geoms=tuple(geoms),
        gains=gains, gravity=gravity,
        rate_hz=r.number(c, "rate_hz", "controller", positive=True),
        friction_dead_zone=r.number(fr, "dead_zone", "controller.friction", nonneg=True),
        friction_blend=r.number(fr, "blend", "controller.friction", positive=True),
        safety=safety, limits=limits, description=r.string(a, "description", where, default=""),
    )


__all__ = ["DescriptionError", "Robot", "Link", "Hand", "Geom", "Gains", "Limits", "Transmission",
           "load", "thesis_products_to_tensor", "DEFAULT_PATH"]
