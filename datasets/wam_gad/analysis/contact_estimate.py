"""The hand's contacts with the object where nothing measures them: the real
test bed (issue 18, item 1). Estimated from what the test bed does measure —
the arm's joints, the hand's joints and strain gauges, the object's tracked
pose — and the geometry of both (the description's hand links, the object
library's convex parts), with each contact's uncertainty.

The model
=========
* **The palm** is the tool frame of the arm's joints (D-H, eq. 2.2); the
  finger links sit on it as :func:`wam_description.geometry.hand_body_poses`
  places them (the simulator's MJCF is built from the same bodies).
* **The fingers.** The hand reports motor positions; under load the motor
  leads the inner link by the drive's compliance. The strain gauge gives the
  load: ``load = (SG − strain_offset) / strain_full_scale`` of the full motor
  torque (:class:`StrainModel`, the description's ``[hand]`` numbers), so the
  inner link is at ``motor − load · motor_force / motor_kp``; the outer link
  follows at ``outer_ratio`` (the BH8-280's coupling; a TorqueSwitch breakaway
  is not modelled). A pressing finger (its gauge reads a load) is on
  something, and a saturated gauge no longer says by how much its motor
  leads (a stalled motor holds while the object pushes the finger back: in
  the lab 0.24 rad against 0.15 at full scale); where the tracked object is
  in its way, the finger is closed from open until it meets it, pressed
  ``compression`` × load into it (:meth:`ContactEstimator._close_fingers`).
  Without a strain reading (NaN: the simulator's hand reports its joints,
  not its motors) the positions are taken as the links'.
* **Touching.** A link touches the object where the signed distance between
  its collision shape and the object's parts is at most ``tolerance`` (a
  link estimated a little into the object touches it too). The distance is
  exact for boxes, cylinders, spheres and capsules, and for a mesh part the
  largest of its face planes' distances (exact inside and over a face; an
  underestimate off an edge, which errs towards touching). Both directions
  are sampled: points on each link's surface (``LINK_SPACING`` apart)
  against the object, and points along the object's sharp edges
  (``SPACING`` apart) against each link.
* **The contact** of a link is the centroid of its patch (the points within
  ``patch`` of the closest), on the object's surface; its normal, into the
  object, is the object's surface normal there (or the link face's, for an
  object vertex on a link). One contact per link (MuJoCo may report several
  per link, at the corners of a flat patch; their mean is what this
  estimates, and the patch's extent is part of ``position_sd``).
* **The force** (normal only; friction is not observed): each finger's
  motor torque ``load · motor_force`` balances its contacts by virtual work,
  ``τ = Σ F_i n_i · ∂x_i/∂q_inner`` (the outer link turns ``outer_ratio`` as
  fast), shared equally in force among the finger's touching links. The palm
  takes the fingers' squeeze along its normal. The knuckles (the spread
  drive has no gauge), a contact nearer its joint than ``min_lever`` (it
  could take any force) and any finger without a strain reading: force 0,
  ``force_sd`` NaN (not estimated).

The uncertainty
===============
Monte Carlo over the inputs' errors (:class:`EstimateConfig`, ``samples``
draws, seeded: the same inputs give the same estimate): the tracked pose's
(from its markers' residuals, eq. 3.18, plus the camera calibration's), the
arm's and hand's joints', and the strain model's. A link is reported when it
touches in at least ``min_probability`` of the draws; ``position_sd`` (m) is
the RMS distance of its draws' contact points from the reported one, on the
object as tracked, with the patch's RMS radius; ``normal_sd`` (rad) the RMS
angle of their normals; ``force_sd`` (N) the RMS of their forces'
differences. A finger closed onto the object owes nothing to the strain
model's lead, so only its joint error enters its draws there. The points are given
in the base frame through the nominal tracked pose, so that the grasp's
quality (about the object's centre, tracked the same way) sees the contact
where it is on the object.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial import ConvexHull

from wam_description import Robot, load
from wam_description.dh import DHChain
from wam_description.geometry import hand_bodies, quat_xyzw_to_mat
from wam_description.objects import OBJECTS, ObjectSpec
from wam_description.objects.parts import Part, part_mesh
from wam_description.scene import OBJECT_FRICTION

from ..records import GraspContacts, TrackableTrack

CLOSING_AXIS = np.array([0.0, -1.0, 0.0])   #: a finger joint's axis in its link frame (geometry.hand_bodies)
REACH = 0.25                                #: m, beyond the palm's centre no link reaches
PRESSING = 0.05                             #: a finger whose load reads above this presses on something
SPACING = 0.005                             #: m, the most between two surface samples of an object
LINK_SPACING = 0.008                        #: m, of a link (the object's samples fill in between)
CLOSING_STEPS = 10                          #: bisection steps of a pressing finger's angle (0.3 rad / 2¹⁰)


@dataclass(frozen=True)
class StrainModel:
    """The finger strain gauges: raw reading → load on the drive (thesis fn. 15)."""

    offset: float         # raw SG with no load
    full_scale: float     # raw SG rise at full motor torque
    torque: float         # N·m, full motor torque
    stiffness: float      # N·m/rad, the drive: the motor leads the inner link by torque / stiffness

    @classmethod
    def from_description(cls, robot: Robot | None = None, scale: float = 1.0) -> StrainModel:
        """The description's ``[hand]`` numbers; ``scale`` for a gauge of
        another resolution (16 for the BH8-280's 12-bit SG)."""
        h = (robot or load()).hand
        return cls(h.strain_offset * scale, h.strain_full_scale * scale, h.motor_force, h.motor_kp)

    def __post_init__(self) -> None:
        for name in ("full_scale", "torque", "stiffness"):
            if not getattr(self, name) > 0:
                raise ValueError(f"StrainModel.{name} must be positive, got {getattr(self, name)} "
                                 "(wam.toml [hand] strain_full_scale, motor_force, motor_kp)")

    def load(self, strain: np.ndarray) -> np.ndarray:
        """Load fraction 0..1 per finger (NaN where there is no reading)."""
        s = np.asarray(strain, float)
        return np.where(np.isfinite(s), np.clip((s - self.offset) / self.full_scale, 0.0, 1.0), np.nan)

    def lead(self, strain: np.ndarray) -> np.ndarray:
        """rad, the motor ahead of the inner link (0 without a reading)."""
        return np.nan_to_num(self.load(strain)) * self.torque / self.stiffness


@dataclass(frozen=True)
class EstimateConfig:
    """The estimate's model and the inputs' errors (standard deviations). The
    defaults: the emulated lab's and the simulated tracker's (``TrackerConfig``:
    0.3 mm marker noise, a 1 mm / 1 mrad camera calibration seen from about
    1.5 m), the WAM's encoders and the hand's (chosen, a few counts)."""

    samples: int = 16                   # Monte Carlo draws (the sds to about ±20 %)
    tolerance: float = 0.002            # m: a link this close to the object touches it
    compression: float = 0.0025         # m, how far a contact gives under a full load (the emulated lab's
                                        # MuJoCo contacts: 2-3 mm; a real hand's pads: to be measured)
    min_lever: float = 0.01             # m: a contact nearer its finger's joint takes a force not estimated
    patch: float = 0.0025               # m: the contact's patch, points within this of the closest (as deep
                                        # as a contact gives: the compression)
    min_probability: float = 0.5        # a link touching in at least this fraction of the draws is reported
    object_position_sd: float = 0.0018  # m per axis: the camera calibration's (1 mm + 1 mrad at 1.5 m)
    object_rotation_sd: float = 0.001   # rad per axis: the calibration's
    arm_joint_sd: float = 0.0002        # rad per joint
    hand_joint_sd: float = 0.004        # rad per finger: encoder counts and the coupling's play
    spread_sd: float = 0.004            # rad
    strain_error: float = 0.2           # relative, of the strain model's load (lead and force)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.samples < 1:
            raise ValueError(f"EstimateConfig.samples must be at least 1, got {self.samples}")
        if not 0.0 < self.min_probability <= 1.0:
            raise ValueError(f"EstimateConfig.min_probability must be in (0, 1], got {self.min_probability}")
        for name in ("tolerance", "compression", "min_lever", "patch", "object_position_sd", "object_rotation_sd",
                     "arm_joint_sd", "hand_joint_sd", "spread_sd", "strain_error"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"EstimateConfig.{name} must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class TrackedPose:
    """The object's tracked pose (base frame) and how well it is known from
    its markers alone (the calibration's error is the config's)."""

    R: np.ndarray           # (3, 3)
    p: np.ndarray           # (3,) m
    position_sd: float = 0.0   # m per axis
    rotation_sd: float = 0.0   # rad per axis


def tracked_pose(track: TrackableTrack, frame: int = -1) -> TrackedPose | None:
    """The pose at ``frame`` of a track, with its error from the markers'
    residuals (eq. 3.18): with k markers of per-axis noise σ (estimated from
    the k residuals over the 3k − 6 degrees of freedom a pose leaves), the
    centroid is off by σ/√k per axis and the rotation by about σ/(√k r), r
    the markers' RMS distance from their centroid. None if not tracked."""
    if not bool(track.tracked[frame]) or not np.isfinite(track.position[frame]).all():
        return None
    R = quat_xyzw_to_mat(np.asarray(track.quaternion[frame], float)[[1, 2, 3, 0]])   # stored w, x, y, z
    e = np.asarray(track.marker_error[frame], float)
    e = e[np.isfinite(e)]
    k = len(e)
    if k < 3:
        return TrackedPose(R, np.asarray(track.position[frame], float))
    sigma = float(np.sqrt(np.sum(e * e) / max(3 * k - 6, 1)))
    mb = np.asarray(track.marker_base, float)
    r = float(np.sqrt(np.mean(np.sum((mb - mb.mean(axis=0)) ** 2, axis=1)))) or 1.0
    return TrackedPose(R, np.asarray(track.position[frame], float), sigma / np.sqrt(k), sigma / (np.sqrt(k) * r))


# --------------------------------------------------------------------------- signed distances

def _box_sd(Y: np.ndarray, half: np.ndarray, normals: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Signed distance (m) of points Y (..., 3) to a box centred at the origin,
    and (``normals``) the outward normal of its nearest surface point."""
    q = np.abs(Y) - half
    out = np.sqrt(np.sum(np.maximum(q, 0.0) ** 2, axis=-1))
    inside = np.minimum(q.max(axis=-1), 0.0)
    if not normals:
        return out + inside, None
    sign = np.where(Y < 0, -1.0, 1.0)
    n_out = np.maximum(q, 0.0) * sign / np.maximum(out, 1e-12)[..., None]
    n_in = np.eye(3)[q.argmax(axis=-1)] * sign
    return out + inside, np.where((out > 0)[..., None], n_out, n_in)


def _cylinder_sd(Y: np.ndarray, r: float, h: float, normals: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """A cylinder along z (radius r, half length h), as MuJoCo's."""
    rho = np.sqrt(Y[..., 0] ** 2 + Y[..., 1] ** 2)
    q = np.stack([rho - r, np.abs(Y[..., 2]) - h], axis=-1)
    out = np.sqrt(np.sum(np.maximum(q, 0.0) ** 2, axis=-1))
    inside = np.minimum(q.max(axis=-1), 0.0)
    if not normals:
        return out + inside, None
    radial = np.where((rho > 1e-12)[..., None], Y[..., :2] / np.maximum(rho, 1e-12)[..., None], [1.0, 0.0])
    zs = np.where(Y[..., 2] < 0, -1.0, 1.0)
    qo = np.maximum(q, 0.0) / np.maximum(out, 1e-12)[..., None]
    n_out = np.concatenate([radial * qo[..., :1], (qo[..., 1] * zs)[..., None]], axis=-1)
    side = (q[..., 0] >= q[..., 1])[..., None]
    n_in = np.where(side, np.concatenate([radial, np.zeros(Y.shape[:-1] + (1,))], axis=-1),
                    np.stack([np.zeros_like(zs), np.zeros_like(zs), zs], axis=-1))
    return out + inside, np.where((out > 0)[..., None], n_out, n_in)


class _PartDistance:
    """One convex part's signed distance, in the object's frame."""

    def __init__(self, part: Part):
        self.kind = part.kind
        self.R, self.pos = part.rotation, np.asarray(part.pos, float)
        self.size = np.asarray(part.size, float)
        if part.kind in ("mesh", "ellipsoid"):
            V, _ = part_mesh(part, segments=16)     # an ellipsoid's hull: 16 segments, as its samples
            eq = ConvexHull(V).equations        # n·x + d <= 0 inside, n outward (object frame)
            self.planes_n, self.planes_d = eq[:, :3], eq[:, 3]

    def __call__(self, X: np.ndarray, normals: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        if self.kind in ("mesh", "ellipsoid"):
            D = X @ self.planes_n.T + self.planes_d
            if not normals:
                return D.max(axis=-1), None
            i = D.argmax(axis=-1)
            return np.take_along_axis(D, i[..., None], -1)[..., 0], self.planes_n[i]
        Y = (X - self.pos) @ self.R
        if self.kind == "box":
            d, n = _box_sd(Y, self.size, normals)
        elif self.kind == "cylinder":
            d, n = _cylinder_sd(Y, *self.size, normals)
        else:
            if self.kind == "capsule":      # along z: from the nearest point of its segment
                c = np.zeros_like(Y)
                c[..., 2] = np.clip(Y[..., 2], -self.size[1], self.size[1])
                Y = Y - c
            norm = np.sqrt(np.sum(Y * Y, axis=-1))
            d, n = norm - self.size[0], (Y / np.maximum(norm, 1e-12)[..., None] if normals else None)
        return d, (n @ self.R.T if normals else None)


@dataclass(frozen=True)
class _Parts:
    """Some of an object's parts as one signed distance: the union's (the
    smallest over the parts). The mesh parts' face planes are stacked, so
    that all of them take one product and one segmented maximum."""

    meshes: tuple[_PartDistance, ...]
    primitives: tuple[_PartDistance, ...]

    def __post_init__(self) -> None:
        if self.meshes:
            n = np.concatenate([m.planes_n for m in self.meshes])
            d = np.concatenate([m.planes_d for m in self.meshes])
            sizes = [len(m.planes_d) for m in self.meshes]
            object.__setattr__(self, "_planes", (n.T.copy(), d, np.cumsum([0] + sizes[:-1]),
                                                 np.repeat(np.arange(len(sizes)), sizes), n))

    @classmethod
    def of(cls, parts) -> _Parts:
        parts = list(parts)
        return cls(tuple(p for p in parts if p.kind in ("mesh", "ellipsoid")),
                   tuple(p for p in parts if p.kind not in ("mesh", "ellipsoid")))

    def __call__(self, X: np.ndarray, normals: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        best_d, best_n = np.full(X.shape[:-1], np.inf), (np.zeros(X.shape) if normals else None)
        if self.meshes:
            nT, d, starts, owner, n = self._planes
            D = X @ nT + d                                             # (..., F): every face plane
            per_part = np.maximum.reduceat(D, starts, axis=-1)         # (..., P): each part's distance
            best = per_part.argmin(axis=-1)
            best_d = np.take_along_axis(per_part, best[..., None], -1)[..., 0]
            if normals:   # the winning part's own nearest face
                face = np.where(owner == best[..., None], D, -np.inf).argmax(axis=-1)
                best_n = n[face]
        for p in self.primitives:
            d, nn = p(X, normals)
            closer = d < best_d
            best_d = np.where(closer, d, best_d)
            if normals:
                best_n = np.where(closer[..., None], nn, best_n)
        return best_d, best_n


# --------------------------------------------------------------------------- the hand's shapes

@dataclass(frozen=True)
class _LinkShape:
    name: str
    points: np.ndarray                 # (m, 3) on its surface, link frame
    box: tuple[np.ndarray, np.ndarray] | None = None       # centre, half extents
    cylinder: tuple[float, float, float] | None = None     # radius, z0, z1 (the palm)
    pad: np.ndarray | None = None      # (p, 3) a finger link's closing face (+z: closing turns it towards +z)

    def sd(self, Y: np.ndarray, normals: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        if self.box is not None:
            return _box_sd(Y - self.box[0], self.box[1], normals)
        r, z0, z1 = self.cylinder
        c = np.array([0.0, 0.0, (z0 + z1) / 2])
        return _cylinder_sd(Y - c, r, (z1 - z0) / 2, normals)


def _box_points(center: np.ndarray, half: np.ndarray, spacing: float = LINK_SPACING) -> np.ndarray:
    """A grid on the box's six faces, at most ``spacing`` apart."""
    grids = [np.linspace(-h, h, max(2, int(np.ceil(2 * h / spacing)) + 1)) for h in half]
    pts = []
    for axis in range(3):
        a, b = [k for k in range(3) if k != axis]
        u, v = np.meshgrid(grids[a], grids[b])
        for side in (-half[axis], half[axis]):
            P = np.zeros((u.size, 3))
            P[:, axis], P[:, a], P[:, b] = side, u.ravel(), v.ravel()
            pts.append(P)
    return np.unique(np.concatenate(pts).round(12), axis=0) + center


def _surface_samples(V: np.ndarray, F: np.ndarray, spacing: float = SPACING, sharp: float = np.radians(30)
                     ) -> np.ndarray:
    """Points along a mesh's sharp edges (faces meeting at more than
    ``sharp``), at most ``spacing`` apart, with their ends: where an object's
    edge or corner presses into a finger's flat pad, between the pad's own
    samples. A smooth surface (a can's side) needs none: the pad's samples
    find it."""
    tri = V[F]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-15)
    faces_of: dict[tuple[int, int], list[int]] = {}
    for f, (a, b, c) in enumerate(F):
        for e in ((a, b), (b, c), (c, a)):
            faces_of.setdefault((min(e), max(e)), []).append(f)
    pts = []
    for (a, b), fs in faces_of.items():
        if len(fs) == 2 and normal[fs[0]] @ normal[fs[1]] > np.cos(sharp):
            continue                                   # a smooth edge (or a face's diagonal)
        n = max(1, int(np.ceil(np.linalg.norm(V[b] - V[a]) / spacing)))
        w = np.arange(n + 1)[:, None] / n
        pts.append(V[a] + w * (V[b] - V[a]))
    return np.concatenate(pts) if pts else V


def _cylinder_points(r: float, z0: float, z1: float, spacing: float = LINK_SPACING) -> np.ndarray:
    """Rings on the two discs and on the side, at most about ``spacing`` apart."""
    rings = max(1, int(np.ceil(r / spacing)))
    pts = []
    for z in (z0, z1):
        pts.append(np.array([[0.0, 0.0, z]]))
        for k in range(1, rings + 1):
            rk = k / rings * r
            n = max(6, int(np.ceil(2 * np.pi * rk / spacing)))
            ang = 2 * np.pi * np.arange(n) / n
            pts.append(np.column_stack([rk * np.cos(ang), rk * np.sin(ang), np.full(n, z)]))
    n = int(np.ceil(2 * np.pi * r / spacing))
    ang = 2 * np.pi * np.arange(n) / n
    for z in np.linspace(z0, z1, max(2, int(np.ceil((z1 - z0) / spacing)) + 1)):
        pts.append(np.column_stack([r * np.cos(ang), r * np.sin(ang), np.full(n, z)]))
    return np.concatenate(pts)


def _hand_shapes(robot: Robot) -> tuple[_LinkShape, ...]:
    h = robot.hand
    shapes = [_LinkShape("palm", _cylinder_points(h.palm_radius, h.mount_z, 0.0),
                         cylinder=(h.palm_radius, h.mount_z, 0.0))]
    for b in hand_bodies(robot):
        pts = _box_points(b.box_center, b.box_half)
        pad = pts[np.isclose(pts[:, 2], b.box_center[2] + b.box_half[2])]
        shapes.append(_LinkShape(b.name, pts, box=(b.box_center, b.box_half), pad=pad))
    return tuple(shapes)


@dataclass(frozen=True)
class _ObjectShape:
    spec: ObjectSpec
    parts: tuple[_PartDistance, ...]
    part_centre: np.ndarray     # (P, 3) each part's bounding sphere, object frame
    part_radius: np.ndarray     # (P,)
    vertices: np.ndarray        # (N, 3) samples of its surface, object frame
    com: np.ndarray             # (3,) object frame

    def near(self, centre: np.ndarray, radius: float) -> tuple[_Parts, np.ndarray]:
        """The parts and surface samples within ``radius`` of ``centre`` (a
        mug's far wall need not be asked about a finger on its handle)."""
        close = np.linalg.norm(self.part_centre - centre, axis=1) <= self.part_radius + radius
        if not close.any():
            close[np.argmin(np.linalg.norm(self.part_centre - centre, axis=1) - self.part_radius)] = True
        dist = np.linalg.norm(self.vertices - centre, axis=1)
        samples = self.vertices[dist <= radius] if (dist <= radius).any() else self.vertices[[np.argmin(dist)]]
        return _Parts.of(p for p, k in zip(self.parts, close) if k), samples


@lru_cache(maxsize=64)
def _object_shape(name: str) -> _ObjectShape:
    spec = OBJECTS[name]
    meshes = [part_mesh(p, segments=16) for p in spec.parts]
    centre = np.array([(V.min(axis=0) + V.max(axis=0)) / 2 for V, _ in meshes])
    radius = np.array([np.linalg.norm(V - c, axis=1).max() for (V, _), c in zip(meshes, centre)])
    V = np.concatenate([_surface_samples(V, F) for V, F in meshes])
    return _ObjectShape(spec, tuple(_PartDistance(p) for p in spec.parts), centre, radius,
                        np.unique(V.round(9), axis=0), np.asarray(spec.mass_properties[1], float))


# --------------------------------------------------------------------------- the estimate

def _rotations(rotvecs: np.ndarray) -> np.ndarray:
    """Rotation matrices of rotation vectors (..., 3), Rodrigues' formula."""
    v = np.asarray(rotvecs, float)
    th = np.sqrt(np.sum(v * v, axis=-1))[..., None, None]
    k = v / np.maximum(th[..., 0], 1e-300)
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = k[..., 2], -k[..., 1], k[..., 0]
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


class ContactEstimator:
    """Estimates the hand's contacts with one object (module docstring).

    >>> est = ContactEstimator("box")                                        # doctest: +SKIP
    >>> est.estimate(t, q_arm, hand_position, strain, tracked_pose(track))   # doctest: +SKIP
    """

    def __init__(self, obj: str, robot: Robot | None = None, config: EstimateConfig | None = None,
                 strain: StrainModel | None = None):
        if obj not in OBJECTS:
            raise KeyError(f"unknown object {obj!r}; the library has {', '.join(OBJECTS)}")
        self.name = obj
        self.robot = robot or load()
        if not self.robot.with_hand:
            raise ValueError("the contact estimate needs the arm's BarrettHand (a description with_hand)")
        self.config = config or EstimateConfig()
        self.strain = strain or StrainModel.from_description(self.robot)
        self.chain = DHChain.from_robot(self.robot)
        self.links = _hand_shapes(self.robot)
        self._shapes = {s.name: s for s in self.links}
        self._bodies = hand_bodies(self.robot)      # parents before children
        self.obj = _object_shape(obj)
        self._ratio = float(self.robot.hand.outer_ratio)
        self._inner_min = float(self.robot.hand.inner_range[0])

    # -- the hand's links --------------------------------------------------------
    def _link_frames(self, T_palm: np.ndarray, spread: np.ndarray, inner: np.ndarray,
                     finger: int | None = None) -> dict[str, np.ndarray]:
        """Every link's frame in the base per draw, (K, 4, 4): the palm's, and
        the bodies of :func:`~wam_description.geometry.hand_body_poses`
        (there for one pose; here for K at once); ``finger`` (0-2): its links only."""
        K = len(spread)
        angle = {"f1_spread": spread, "f2_spread": spread}
        for i in range(3):
            angle[f"f{i + 1}_inner"] = inner[:, i]
            angle[f"f{i + 1}_outer"] = inner[:, i] * self._ratio
        out = {"palm": T_palm}
        for b in self._bodies:
            if finger is not None and not b.name.startswith(f"f{finger + 1}_"):
                continue
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = b.rot, b.pos
            J = np.broadcast_to(np.eye(4), (K, 4, 4)).copy()
            J[:, :3, :3] = _rotations(angle[b.joint][:, None] * b.axis)
            out[b.name] = out[b.parent] @ T @ J
        return out

    # -- the draws -------------------------------------------------------------
    def _draws(self, q_arm, hand, strain, pose: TrackedPose):
        c, K = self.config, self.config.samples
        rng = np.random.default_rng(c.seed)
        first = np.arange(K) == 0          # draw 0 is the nominal

        def noise(sd, shape):
            return np.where(first.reshape((K,) + (1,) * (len(shape) - 1)), 0.0, rng.normal(0.0, sd, shape)) \
                if sd > 0 else np.zeros(shape)
        load_frac = self.strain.load(strain)
        scale = 1.0 + noise(c.strain_error, (K, 1))
        lead = self.strain.lead(strain) * scale                                                  # (K, 3) rad
        jitter = noise(c.hand_joint_sd, (K, 3))                                                 # (K, 3) rad
        inner = np.asarray(hand[:3], float) - lead + jitter
        spread = float(hand[3]) + noise(c.spread_sd, (K, 1))[:, 0]
        q = np.asarray(q_arm, float) + noise(c.arm_joint_sd, (K, len(q_arm)))
        T_palm = self.chain.tool(q)                                                              # (K, 4, 4)
        pos_sd = float(np.hypot(pose.position_sd, c.object_position_sd))
        rot_sd = float(np.hypot(pose.rotation_sd, c.object_rotation_sd))
        R_obj = pose.R @ _rotations(noise(rot_sd, (K, 3)))
        p_obj = pose.p + noise(pos_sd, (K, 3))
        torque = load_frac * self.strain.torque * scale                      # (K, 3), N·m; NaN: no reading
        return inner, jitter, spread, T_palm, R_obj, p_obj, torque

    @staticmethod
    def _link_in_object(shape: _LinkShape, T: np.ndarray, R_obj: np.ndarray, p_obj: np.ndarray,
                        pad: bool = False) -> np.ndarray:
        """The link's surface points (``pad``: its closing face's) in the
        object's frame, x_o = R_oᵀ (T x_l - p_o), as rows: (K, m, 3)."""
        pts = shape.pad if pad else shape.points
        return (pts @ np.swapaxes(T[:, :3, :3], 1, 2) + T[:, None, :3, 3] - p_obj[:, None]) @ R_obj

    def _local(self, shape: _LinkShape, T: np.ndarray, R_obj: np.ndarray, p_obj: np.ndarray, margin: float):
        """The object's parts and samples near the link in its nominal pose (draw 0)."""
        X0 = self._link_in_object(shape, T[:1], R_obj[:1], p_obj[:1])[0]
        centre = (X0.min(axis=0) + X0.max(axis=0)) / 2
        return self.obj.near(centre, float(np.linalg.norm(X0 - centre, axis=1).max()) + margin)

    def _distances(self, shape: _LinkShape, T: np.ndarray, R_obj: np.ndarray, p_obj: np.ndarray, local, *,
                   pad: bool = False):
        """A link's surface points (``pad``: its closing face's) in the
        object's frame and their signed distances to the object's ``local``
        parts; the local samples in the link's frame and their distances to
        the link; per draw."""
        parts, samples = local
        X = self._link_in_object(shape, T, R_obj, p_obj, pad)
        d1, _ = parts(X, False)
        # the object's samples in the link's frame, x_l = R_lᵀ (R_o x_o + p_o - t_l): (K, N, 3)
        Rl = np.swapaxes(T[:, :3, :3], 1, 2) @ R_obj                             # R_lᵀ R_o
        tl = ((p_obj - T[:, :3, 3])[:, None] @ T[:, :3, :3])[:, 0]
        Y = samples @ np.swapaxes(Rl, 1, 2) + tl[:, None]
        d2, _ = shape.sd(Y, False)
        return X, d1, Y, Rl, d2

    def _close_fingers(self, motor, inner, jitter, spread, T_palm, R_obj, p_obj, load) -> np.ndarray:
        """A pressing finger (its gauge reads a load) is on something: where
        the object is in its way, its inner link is where closing it from
        open first meets the object, pressed ``compression`` × load into it —
        between the motor's angle and two full loads' lead behind it (a
        stalled motor holds its angle while the object pushes the finger
        back, past a saturated gauge's reading). Found by bisection for the
        nominal draw, then by one Newton step from there for each other
        draw (their poses differ by millimetres), each draw's joint error
        added; a finger touching at the motor's angle, but not as deep as
        its load says, stays there; elsewhere the strain model's angle (a
        finger closed onto the object owes nothing to the strain model's
        lead, so the strain error does not enter its draws)."""
        full = self.strain.torque / self.strain.stiffness
        out = inner.copy()
        shapes = self._shapes
        for f in np.flatnonzero(np.nan_to_num(load) > PRESSING):
            names = (f"f{f + 1}_inner", f"f{f + 1}_outer")
            trial = out.copy()
            lo, hi = max(float(motor[f]) - 2.0 * full, self._inner_min), float(motor[f])
            # what the finger may meet over its bracket (its tip sweeps 0.3 rad × 0.12 m); what
            # closing it meets first is under its closing face (the pad) or an object's sample
            trial[:, f] = (lo + hi) / 2
            T = self._link_frames(T_palm, spread, trial)
            local = {n: self._local(shapes[n], T[n], R_obj, p_obj, 0.04) for n in names}

            def gap(theta, k: slice) -> np.ndarray:
                trial[k, f] = theta
                T = self._link_frames(T_palm[k], spread[k], trial[k], finger=f)
                return np.min([np.minimum(d1.min(axis=1), d2.min(axis=1)) for d1, d2 in
                               (self._distances(shapes[n], T[n], R_obj[k], p_obj[k], local[n], pad=True)[1::3]
                                for n in names)], axis=0)
            depth = -self.config.compression * float(load[f])      # the contact gives under the load
            nominal = slice(0, 1)
            g_lo, g_hi = float(gap(lo, nominal)[0]), float(gap(hi, nominal)[0])
            if g_lo <= depth:              # in the object even at the most open: as far open as it can be
                out[:, f] = lo + jitter[:, f]
                continue
            if g_hi > depth:               # not as deep as its load says: on the object if it touches at all
                if g_hi <= self.config.tolerance:
                    out[:, f] = hi + jitter[:, f]
                continue
            for _ in range(CLOSING_STEPS):
                mid = (lo + hi) / 2
                lo, hi = (mid, hi) if gap(mid, nominal)[0] > depth else (lo, mid)
            theta = (lo + hi) / 2
            h = 0.002                      # rad: the gap's slope, by central differences
            slope = float(gap(theta + h, nominal)[0] - gap(theta - h, nominal)[0]) / (2 * h)
            every = slice(None)
            g = gap(theta, every)
            step = (depth - g) / slope if slope < -1e-3 else np.zeros_like(g)
            out[:, f] = np.clip(theta + step, lo, hi) + jitter[:, f]
        return out

    def estimate(self, t: float, q_arm, hand_position, strain, pose: TrackedPose) -> GraspContacts:
        """The contacts at instant ``t`` (s): the arm's joints (rad), the hand's
        four positions (rad: F1–F3 inner or motor, spread), its three strain
        readings (raw; NaN: none) and the object's tracked pose."""
        c = self.config
        # nowhere near: nothing to do (most of an episode)
        T0 = self.chain.tool(np.asarray(q_arm, float))
        if np.linalg.norm(pose.p - T0[:3, 3]) > self.obj.spec.max_radius + REACH:
            return GraspContacts.empty()
        inner, jitter, spread, T_palm, R_obj, p_obj, torque = self._draws(q_arm, hand_position, strain, pose)
        inner = self._close_fingers(np.asarray(hand_position[:3], float), inner, jitter, spread, T_palm, R_obj, p_obj,
                                    self.strain.load(strain))
        T_link = self._link_frames(T_palm, spread, inner)
        found: dict[str, dict[str, np.ndarray]] = {}
        # an object sample touching a link is within LINK_SPACING / √2 of one of the link's
        # points; a link whose points stay farther than that and 5 mm more (the draws'
        # spread is millimetres) in its nominal pose touches in no draw
        reach = c.tolerance + LINK_SPACING + 0.005
        for shape in self.links:
            T = T_link[shape.name]
            local = self._local(shape, T, R_obj, p_obj, reach + 0.005)
            if local[0](self._link_in_object(shape, T[:1], R_obj[:1], p_obj[:1]), False)[0].min() > reach:
                continue
            X, d1, Y, Rl, d2 = self._distances(shape, T, R_obj, p_obj, local)
            parts, samples = local
            dmin = np.minimum(d1.min(axis=1), d2.min(axis=1))                    # (K,)
            touching = dmin <= c.tolerance
            if touching.mean() < c.min_probability:
                continue
            # each touching draw's patch: link points projected onto the object's surface and
            # object samples on the link, within `patch` of the closest; normals into the object
            # (the object's inward one; a link face's outward one, turned into the object's frame),
            # computed for the patch's points alone
            edge = (dmin + c.patch)[:, None]
            k1, i1 = np.nonzero((d1 <= edge) & touching[:, None])
            k2, i2 = np.nonzero((d2 <= edge) & touching[:, None])
            _, n1 = parts(X[k1, i1], True)
            _, n2 = shape.sd(Y[k2, i2], True)
            P = np.concatenate([X[k1, i1] - d1[k1, i1, None] * n1, samples[i2]])
            N = np.concatenate([-n1, np.einsum("nji,nj->ni", Rl[k2], n2)])
            draw = np.concatenate([k1, k2])
            K = len(touching)
            count = np.bincount(draw, minlength=K)[touching][:, None]
            def per_draw(values: np.ndarray) -> np.ndarray:
                return np.stack([np.bincount(draw, values[:, j], minlength=K) for j in range(values.shape[1])],
                                axis=1)[touching]
            centre = per_draw(P) / count
            normal = per_draw(N)
            # a patch whose normals cancel (a link estimated deep in the object, between opposite
            # faces) takes the normal of its deepest point
            d_all = np.concatenate([d1[k1, i1], d2[k2, i2]])
            deepest = np.full(K, -1)
            for k in np.flatnonzero(touching):
                here = np.flatnonzero(draw == k)
                deepest[k] = here[np.argmin(d_all[here])]
            size = np.linalg.norm(normal, axis=1)
            normal = np.where((size < 1e-6)[:, None], N[deepest[touching]], normal / np.maximum(size, 1e-12)[:, None])
            square = per_draw(np.sum(P * P, axis=1, keepdims=True))[:, 0] / count[:, 0]
            extent = np.maximum(square - np.sum(centre * centre, axis=1), 0.0)
            found[shape.name] = {"draws": np.flatnonzero(touching), "p": centre, "n": normal, "extent": extent}
        if not found:
            return GraspContacts.empty()
        forces = self._forces(found, T_link, R_obj, p_obj, torque)
        return self._record(t, found, forces, pose)

    # -- force -------------------------------------------------------------------
    def _forces(self, found, T_link, R_obj, p_obj, torque) -> dict[str, np.ndarray]:
        """Per link, per draw of ``found[link]["draws"]``: the force (base frame) by virtual work."""
        K = self.config.samples
        out = {name: np.full((K, 3), np.nan) for name in found}      # NaN: not estimated
        for finger in range(3):
            prefix = f"f{finger + 1}"
            links = [n for n in (f"{prefix}_inner", f"{prefix}_outer") if n in found]
            if not links:
                continue
            for k in range(K):
                here = [n for n in links if k in found[n]["draws"]]
                if not here or not np.isfinite(torque[k, finger]):
                    continue
                lever, dirs = [], []
                for n in here:
                    j = int(np.flatnonzero(found[n]["draws"] == k)[0])
                    x = R_obj[k] @ found[n]["p"][j] + p_obj[k]
                    nb = R_obj[k] @ found[n]["n"][j]
                    Ti, To = T_link[f"{prefix}_inner"][k], T_link[f"{prefix}_outer"][k]
                    v = np.cross(Ti[:3, :3] @ CLOSING_AXIS, x - Ti[:3, 3])
                    if n.endswith("_outer"):
                        v = v + self._ratio * np.cross(To[:3, :3] @ CLOSING_AXIS, x - To[:3, 3])
                    lever.append(float(nb @ v))
                    dirs.append((n, nb))
                # a contact at the joint (or one the closing does not push) could take any force:
                # the torque balances the others; none left, nothing is estimated
                use = [i for i, lv in enumerate(lever) if lv >= self.config.min_lever]
                if not use:
                    continue
                F = torque[k, finger] / sum(lever[i] for i in use)
                for i in use:
                    n, nb = dirs[i]
                    out[n][k] = F * nb
        if "palm" in found:
            for k in found["palm"]["draws"]:
                j = int(np.flatnonzero(found["palm"]["draws"] == k)[0])
                nb = R_obj[k] @ found["palm"]["n"][j]
                squeeze = [out[n][k] for n in found if n != "palm" and np.isfinite(out[n][k]).all()]
                if squeeze:
                    out["palm"][k] = max(0.0, -float(nb @ np.sum(squeeze, axis=0))) * nb
        return out

    # -- the record ----------------------------------------------------------------
    def _record(self, t, found, forces, pose: TrackedPose) -> GraspContacts:
        names = [s.name for s in self.links if s.name in found]
        R, p = pose.R, pose.p
        pos, nrm, frc, psd, nsd, fsd = [], [], [], [], [], []
        for name in names:
            f = found[name]
            P = f["p"] @ R.T + p                                  # on the object, through the nominal pose
            m = P.mean(axis=0)
            n = f["n"].sum(axis=0)
            n = R @ (n / np.linalg.norm(n) if np.linalg.norm(n) > 1e-6 else f["n"][0])   # draws that cancel: the first
            N = f["n"] @ R.T
            F = forces[name][f["draws"]]
            ok = np.isfinite(F).all(axis=1)
            pos.append(m)
            # the draws' spread, and the patch's own: where on it the contact is, is not known
            psd.append(float(np.sqrt(np.mean(np.sum((P - m) ** 2, axis=1)) + np.mean(f["extent"]))))
            nrm.append(n)
            nsd.append(float(np.sqrt(np.mean(np.arccos(np.clip(N @ n, -1.0, 1.0)) ** 2))))
            if ok.any():
                Fm = F[ok].mean(axis=0)
                frc.append(Fm)
                fsd.append(float(np.sqrt(np.mean(np.sum((F[ok] - Fm) ** 2, axis=1)))))
            else:
                frc.append(np.zeros(3))
                fsd.append(np.nan)
        k = len(names)
        spec = self.obj.spec
        return GraspContacts(t=np.full(k, float(t)), link=tuple(names), position=np.array(pos), normal=np.array(nrm),
                             force=np.array(frc), friction=np.full(k, spec.nominal_friction),
                             torsion=np.full(k, OBJECT_FRICTION[1]),
                             center=np.repeat((R @ self.obj.com + p)[None], k, 0),
                             length=np.full(k, float(spec.max_radius)), position_sd=np.array(psd),
                             normal_sd=np.array(nsd), force_sd=np.array(fsd))
