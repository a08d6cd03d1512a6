"""Non-linear least-squares estimate of ``T_base^camera`` and the marker
offsets ``s_i`` (thesis §3.2.3.2, eqs. 3.1-3.9).

Unknowns (eq. 3.8): ``x = [p, Ω, s_1 … s_M]`` with ``p`` the camera origin in
base coordinates, ``Ω = (Ω_z, Ω_y, Ω_x)`` z-y-x Euler angles of the camera
frame relative to the base, and ``s_i`` each marker's position in the D-H
frame of the link it is fixed to. Residual of marker ``i`` in configuration
``j`` (eq. 3.4, with ``H`` of eq. 3.5 the first three rows)::

    r_ij = H T_base^camera [p_ij; 1] - H T_0^k(q^j) [s_i; 1]

where ``k`` is the marker's link (1 for the thesis's markers 1..M-1, 3 for
marker M). ``f(x)`` stacks the ``r_ij`` of every used observation
(eqs. 3.6, 3.7, 3.9) and :func:`scipy.optimize.least_squares` minimises it with
an analytic Jacobian.

Two deliberate departures, both invisible in the result:

* The Euler angles are taken *relative to the initial guess*,
  ``R = R_0 R_z(Ω_z) R_y(Ω_y) R_x(Ω_x)``, so the iteration works near Ω = 0,
  far from the z-y-x singularity at Ω_y = ±90° that an arbitrary camera pose
  can put the absolute angles on. The reported Ω are the absolute z-y-x
  angles of the final rotation.
* The initial guess comes from the data's geometry instead of a user's
  estimate, so the fit converges from any camera pose: the link-1 arcs are
  circles about z0 (their common plane normal is z0 in camera coordinates,
  their centres lie on the axis); the joint-2 arc's plane normal is z1; the
  two axis lines meet at a point the D-H model also locates; the rotation
  aligns the two axis directions, the translation that point, and each
  ``s_i`` is then the mean back-transformed observation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from wam_bridge.tracking.frames import apply_transform, make_transform
from wam_description.dh import DHChain

from .data import LabelledData
from .design import CalibrationDesign
from .errors import DegenerateCalibrationError


@dataclass(frozen=True)
class SolverOptions:
    loss: str = "linear"  # the thesis's plain least squares; "soft_l1"/"huber" resist outliers
    f_scale_m: float = 0.002  # robust-loss scale (used only with a robust loss)
    tol: float = 1e-12  # ftol = xtol = gtol
    max_nfev: int = 200
    min_arc_radius_m: float = 0.005  # arcs tighter than this are ignored by the initial guess
    rank_tol: float = 1e-9  # relative singular value below which a direction counts as unobservable


@dataclass(frozen=True)
class Solution:
    T_base_camera: np.ndarray  # 4x4, maps right-handed camera coordinates to the base frame
    offsets: np.ndarray  # (M, 3) s_i in their link frames, m
    euler_zyx: np.ndarray  # (Ω_z, Ω_y, Ω_x) rad of the rotation part, eq. 3.8
    residual: np.ndarray  # (K, 3) r_ij at the solution, m (observations used)
    distances: np.ndarray  # (K,) |r_ij| (thesis footnote 21), m
    used: np.ndarray  # (K_all,) bool: which labelled observations entered the fit
    initial_T_base_camera: np.ndarray
    std_position_m: float  # 1-σ of p from the fit covariance (norm over x, y, z)
    std_rotation_rad: float  # 1-σ of the rotation (norm over the three axes)
    nfev: int
    cost: float

    @property
    def errmean(self) -> float:
        return float(np.mean(self.distances))

    @property
    def errmax(self) -> float:
        return float(np.max(self.distances))


# --------------------------------------------------------------------------
# Geometry for the initial guess


def _plane_normal(groups: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """Common normal of several planar point groups (each centred on its own
    mean), and the spread (second singular value) that backs it."""
    X = np.concatenate([g - g.mean(axis=0) for g in groups])
    _, sv, Vt = np.linalg.svd(X, full_matrices=False)
    return Vt[2], float(sv[1])


def _circle_center(pts: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares circle (Kåsa fit) through points in the plane normal to ``n``."""
    u = np.cross(n, [1.0, 0.0, 0.0])
    if np.linalg.norm(u) < 0.1:
        u = np.cross(n, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    c0 = pts.mean(axis=0)
    xy = np.stack([(pts - c0) @ u, (pts - c0) @ v], axis=1)
    A = np.column_stack([2 * xy, np.ones(len(xy))])
    b = np.sum(xy ** 2, axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    cx, cy = sol[0], sol[1]
    r = float(np.sqrt(max(sol[2] + cx ** 2 + cy ** 2, 0.0)))
    return c0 + cx * u + cy * v, r


def _closest_point_between_lines(p1: np.ndarray, d1: np.ndarray, p2: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Midpoint of the shortest segment between two lines."""
    w = p1 - p2
    a, b, c = d1 @ d1, d1 @ d2, d2 @ d2
    d, e = d1 @ w, d2 @ w
    den = a * c - b * b
    if den < 1e-12:
        raise DegenerateCalibrationError("the joint-1 and joint-2 axes came out parallel: the arcs do not "
                                         "determine the base origin")
    s = (b * e - c * d) / den
    t = (a * e - b * d) / den
    return 0.5 * ((p1 + s * d1) + (p2 + t * d2))


def _arcs(data: LabelledData, design: CalibrationDesign, used: np.ndarray, joint: int,
          opts: SolverOptions) -> list[tuple[int, list[np.ndarray], np.ndarray, np.ndarray]]:
    """Per sweep of ``joint``: (sweep, [points of each marker], angles, q of the sweep)."""
    out = []
    for si, sw in enumerate(design.sweeps):
        if sw.joint != joint:
            continue
        groups = []
        for m in range(design.n_markers):
            if design.marker_links[m] < joint:
                continue
            sel = used & (data.marker == m) & np.array([data.captures[c].sweep == si for c in data.capture])
            if np.sum(sel) >= 3:
                pts = data.points[sel]
                ang = np.array([data.captures[c].q[joint - 1] for c in data.capture[sel]])
                groups.append((pts, ang))
        if groups:
            out.append((si, groups))
    return out


def _axis_from_arcs(arcs, opts: SolverOptions, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Direction (right-hand rule with increasing joint angle) and a point of
    the rotation axis drawn by the arcs."""
    groups = [pts for _, gs in arcs for pts, _ in gs]
    n, spread = _plane_normal(groups)
    if spread < opts.min_arc_radius_m:
        raise DegenerateCalibrationError(
            f"the {what} arcs are degenerate (spread {spread * 1e3:.2f} mm): the markers lie on the axis, or the "
            f"joint did not move, or all observations are collinear")
    sign, centres = 0.0, []
    for _, gs in arcs:
        for pts, ang in gs:
            c, r = _circle_center(pts, n)
            if r < opts.min_arc_radius_m:
                continue
            # Sense of rotation from consecutive radii: positive joint motion turns
            # the markers counter-clockwise about the axis (right-hand rule). The
            # end points alone do not do: the thesis's arcs span exactly 180°.
            order = np.argsort(ang)
            rad = pts[order] - c
            dang = np.diff(ang[order])
            sign += float(np.sum(np.cross(rad[:-1], rad[1:]) @ n * np.sign(dang)))
            centres.append(c)
    if not centres:
        raise DegenerateCalibrationError(f"every {what} arc has a radius under "
                                         f"{opts.min_arc_radius_m * 1e3:.0f} mm: markers on the axis")
    n = n if sign >= 0 else -n
    return n, np.mean(centres, axis=0)


def initial_guess(data: LabelledData, design: CalibrationDesign, chain: DHChain, used: np.ndarray,
                  opts: SolverOptions = SolverOptions()) -> tuple[np.ndarray, np.ndarray]:
    """``T_base^camera`` and the offsets from the arcs' geometry (see module doc)."""
    arcs1 = _arcs(data, design, used, 1, opts)
    if not arcs1:
        raise DegenerateCalibrationError("too few configurations: no marker was seen in 3 or more configurations "
                                         "of a joint-1 sweep, so the arcs about z0 cannot be fitted "
                                         "(the thesis design has 9)")
    arcs2 = _arcs(data, design, used, 2, opts)
    if not arcs2:
        raise DegenerateCalibrationError(
            "the joint-2 arc is missing: the base origin's height (z) and the yaw about z0 are unobservable "
            "without a marker on link 3 seen in 3 or more configurations while joint 2 sweeps "
            "(thesis §3.2.3.1 captures 9)")
    z0_c, a0_c = _axis_from_arcs(arcs1, opts, "joint-1")
    cam_dirs, base_dirs, points_c, points_b = [z0_c], [np.array([0.0, 0.0, 1.0])], [], []
    for si, gs in arcs2:
        z1_c, a1_c = _axis_from_arcs([(si, gs)], opts, "joint-2")
        q = np.asarray(design.sweeps[si].base_q, float)
        T01 = chain.transform(q, 1)  # joint 2 turns about z1, which does not depend on q2
        z1_b, o1_b = T01[:3, 2], T01[:3, 3]
        cam_dirs.append(z1_c)
        base_dirs.append(z1_b)
        points_c.append(_closest_point_between_lines(a0_c, z0_c, a1_c, z1_c))
        points_b.append(_closest_point_between_lines(np.zeros(3), np.array([0.0, 0.0, 1.0]), o1_b, z1_b))
    rot, _ = Rotation.align_vectors(np.array(base_dirs), np.array(cam_dirs))
    R = rot.as_matrix()
    t = np.mean([pb - R @ pc for pb, pc in zip(points_b, points_c)], axis=0)
    T = make_transform(R, t)
    offsets = _offsets_given_transform(data, design, chain, used, T)
    return T, offsets


def _offsets_given_transform(data, design, chain, used, T) -> np.ndarray:
    """Each s_i as the mean of its observations mapped into its link frame."""
    offsets = np.zeros((design.n_markers, 3))
    pb = apply_transform(T, data.points)
    q = data.q
    for m in range(design.n_markers):
        sel = used & (data.marker == m)
        if not np.any(sel):
            raise DegenerateCalibrationError(f"marker {m + 1} (link {design.marker_links[m]}) was never observed "
                                             f"in a configuration that uses it")
        Tk = chain.transform(q[sel], design.marker_links[m])
        Rk, pk = Tk[:, :3, :3], Tk[:, :3, 3]
        local = np.einsum("nji,nj->ni", Rk, pb[sel] - pk)  # R^T (p - o)
        offsets[m] = local.mean(axis=0)
    return offsets


# --------------------------------------------------------------------------
# Residual (eq. 3.4) and Jacobian


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


_EX = np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0]], float)  # [e_x]x: d/da R_x(a) = R_x(a) [e_x]x
_EY = np.array([[0, 0, 1], [0, 0, 0], [-1, 0, 0]], float)
_EZ = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 0]], float)


class _Problem:
    """f(x) of eq. 3.9 over the used observations, with its Jacobian."""

    def __init__(self, data: LabelledData, design: CalibrationDesign, chain: DHChain, used: np.ndarray,
                 R0: np.ndarray):
        self.M = design.n_markers
        self.R0 = R0
        self.p = data.points[used]
        self.marker = data.marker[used]
        q = data.q[used]
        self.Rk = np.zeros((len(self.p), 3, 3))
        self.ok = np.zeros((len(self.p), 3))
        for m in range(self.M):
            sel = self.marker == m
            if np.any(sel):
                Tk = chain.transform(q[sel], design.marker_links[m])
                self.Rk[sel], self.ok[sel] = Tk[:, :3, :3], Tk[:, :3, 3]
        self.n_obs = len(self.p)

    def unpack(self, x):
        t, (az, ay, ax), s = x[:3], x[3:6], x[6:].reshape(self.M, 3)
        return t, az, ay, ax, s

    def rotation(self, x) -> np.ndarray:
        _, az, ay, ax, _ = self.unpack(x)
        return self.R0 @ _rz(az) @ _ry(ay) @ _rx(ax)

    def residual(self, x) -> np.ndarray:
        t, az, ay, ax, s = self.unpack(x)
        R = self.R0 @ _rz(az) @ _ry(ay) @ _rx(ax)
        model = np.einsum("nij,nj->ni", self.Rk, s[self.marker]) + self.ok  # H T_0^k(q) [s; 1]
        return (self.p @ R.T + t - model).ravel()  # H T_base^camera [p; 1] - model

    def jacobian(self, x) -> np.ndarray:
        _, az, ay, ax, _ = self.unpack(x)
        Rz, Ry, Rx = _rz(az), _ry(ay), _rx(ax)
        J = np.zeros((self.n_obs, 3, 6 + 3 * self.M))
        J[:, :, 0:3] = np.eye(3)
        for col, D in ((3, self.R0 @ Rz @ _EZ @ Ry @ Rx), (4, self.R0 @ Rz @ Ry @ _EY @ Rx),
                       (5, self.R0 @ Rz @ Ry @ Rx @ _EX)):
            J[:, :, col] = self.p @ D.T
        for m in range(self.M):
            sel = self.marker == m
            J[sel, :, 6 + 3 * m:9 + 3 * m] = -self.Rk[sel]
        return J.reshape(3 * self.n_obs, -1)


PARAM_NAMES = ("p_x", "p_y", "p_z", "Ω_z", "Ω_y", "Ω_x")


def _param_name(i: int) -> str:
    return PARAM_NAMES[i] if i < 6 else f"s_{(i - 6) // 3 + 1}.{'xyz'[(i - 6) % 3]}"


def solve(data: LabelledData, design: CalibrationDesign, chain: DHChain,
          opts: SolverOptions = SolverOptions()) -> Solution:
    """Fit ``T_base^camera`` and the ``s_i`` to labelled observations."""
    used = np.array([design.uses(data.captures[c].sweep, m) for c, m in zip(data.capture, data.marker)], bool)
    n_params = 6 + 3 * design.n_markers
    if 3 * int(np.sum(used)) < n_params:
        raise DegenerateCalibrationError(f"too few observations: {int(np.sum(used))} marker positions give "
                                         f"{3 * int(np.sum(used))} equations for {n_params} unknowns")
    T0, s0 = initial_guess(data, design, chain, used, opts)
    prob = _Problem(data, design, chain, used, T0[:3, :3])
    x0 = np.concatenate([T0[:3, 3], np.zeros(3), s0.ravel()])
    res = least_squares(prob.residual, x0, jac=prob.jacobian, method="trf" if opts.loss != "linear" else "lm",
                        loss=opts.loss, f_scale=opts.f_scale_m, ftol=opts.tol, xtol=opts.tol, gtol=opts.tol,
                        x_scale="jac", max_nfev=opts.max_nfev)
    J = prob.jacobian(res.x)
    # Observability: a (near) null direction of the column-normalised Jacobian
    # is a combination of unknowns the data cannot fix.
    scale = np.linalg.norm(J, axis=0)
    scale[scale == 0] = 1.0
    _, sv, Vt = np.linalg.svd(J / scale, full_matrices=False)
    if sv[-1] < opts.rank_tol * sv[0]:
        v = Vt[-1] / scale
        v /= np.max(np.abs(v))
        names = [_param_name(i) for i in np.argsort(-np.abs(v))[:4] if abs(v[i]) > 0.1]
        raise DegenerateCalibrationError(
            f"the data leave a combination of unknowns unobservable ({', '.join(names)}; relative singular value "
            f"{sv[-1] / sv[0]:.1e}): add configurations that move those markers differently")
    r = res.fun.reshape(-1, 3)
    dof = max(len(res.fun) - n_params, 1)
    sigma2 = float(res.fun @ res.fun) / dof
    try:
        cov = sigma2 * np.linalg.inv(J.T @ J)
        std_p = float(np.sqrt(np.trace(cov[:3, :3])))
        std_r = float(np.sqrt(np.trace(cov[3:6, 3:6])))
    except np.linalg.LinAlgError:
        std_p = std_r = float("nan")
    R = prob.rotation(res.x)
    T = make_transform(R, res.x[:3])
    euler = Rotation.from_matrix(R).as_euler("ZYX")
    return Solution(T_base_camera=T, offsets=res.x[6:].reshape(-1, 3).copy(), euler_zyx=euler, residual=r,
                    distances=np.linalg.norm(r, axis=1), used=used, initial_T_base_camera=T0,
                    std_position_m=std_p, std_rotation_rad=std_r, nfev=int(res.nfev), cost=float(res.cost))
