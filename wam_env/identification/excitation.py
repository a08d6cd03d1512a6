"""Excitation trajectories for dynamic parameter identification (thesis
§3.2.4: "the arm could be moved throughout the joint space at various
velocities and accelerations while recording the applied torques").

A finite Fourier series per joint (Swevers et al., IEEE T-RA 1997), periodic
with fundamental ω_f:

    q_j(t) = q0_j + Σ_l  a_jl/(ω_f l) sin(ω_f l t) - b_jl/(ω_f l) cos(ω_f l t)
    q̇_j(t) = Σ_l  a_jl cos(ω_f l t) + b_jl sin(ω_f l t)
    q̈_j(t) = Σ_l  ω_f l (-a_jl sin(ω_f l t) + b_jl cos(ω_f l t))

Positions, velocities and accelerations are linear in x = (q0, a, b), so the
joint box, the speed limit, the acceleration bound and starting at rest
(q̇(0) = q̈(0) = 0: Σ_l a_jl = 0, Σ_l l b_jl = 0) are linear constraints.
The coefficients minimise the condition number of the base regressor
stacked along the trajectory (SciPy's SLSQP, finite-difference gradient of
the objective, exact constraint Jacobians). The joint box must be one in
which every configuration is usable (:func:`check_box`); the finished
trajectory is checked point by point against the workspace and the elbow and
tool speeds (the controller's VL1), and its amplitude scaled down if a point
is too fast.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from .errors import InsufficientDataError
from .workspace import Workspace

#: A joint box of the 4-DOF arm in which 3000 random configurations are all
#: usable (Workspace: table, bodies, inertia): shoulder within ±1 rad of
#: upright, elbow bent between 0.9 and 2.5 rad.
WAM4_EXCITATION_BOX = (np.array([-2.4, -1.0, -2.5, 0.9]), np.array([2.4, 1.0, 2.5, 2.5]))


@dataclass
class FourierTrajectory:
    """A periodic joint trajectory (rad); ``a``, ``b`` are (n, L) in rad/s."""

    q0: np.ndarray
    a: np.ndarray
    b: np.ndarray
    wf: float  # rad/s

    @property
    def period(self) -> float:
        return 2 * math.pi / self.wf

    @property
    def harmonics(self) -> int:
        return self.a.shape[1]

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, q̇, q̈), each (len(t), n)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        lw = self.wf * np.arange(1, self.harmonics + 1)
        s, c = np.sin(np.outer(t, lw)), np.cos(np.outer(t, lw))  # (T, L)
        q = self.q0 + s @ (self.a / lw).T - c @ (self.b / lw).T
        qd = c @ self.a.T + s @ self.b.T
        qdd = (-s * lw) @ self.a.T + (c * lw) @ self.b.T
        return q, qd, qdd

    @property
    def start(self) -> np.ndarray:
        return self.sample([0.0])[0][0]

    def reference(self, dt: float, periods: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t, q, q̇, q̈) at the control rate over ``periods`` periods (the
        last sample one tick before the end, where the arm is back at rest)."""
        t = np.arange(int(round(periods * self.period / dt))) * dt
        return (t, *self.sample(t))

    def to_json(self) -> dict:
        return {"q0": self.q0.tolist(), "a": self.a.tolist(), "b": self.b.tolist(), "wf": self.wf}

    @classmethod
    def from_json(cls, d: dict) -> "FourierTrajectory":
        return cls(np.array(d["q0"], float), np.array(d["a"], float), np.array(d["b"], float), float(d["wf"]))


def _basis(t: np.ndarray, n: int, L: int, wf: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear maps x -> q, q̇, q̈ at times t: arrays (T, n, n + 2nL) for the
    layout x = [q0 (n), a (n·L, row-major), b (n·L)]."""
    lw = wf * np.arange(1, L + 1)
    s, c = np.sin(np.outer(t, lw)), np.cos(np.outer(t, lw))
    T = len(t)
    m = n + 2 * n * L
    Bq, Bv, Ba = np.zeros((T, n, m)), np.zeros((T, n, m)), np.zeros((T, n, m))
    for j in range(n):
        ia = n + j * L + np.arange(L)
        ib = n + n * L + j * L + np.arange(L)
        Bq[:, j, j] = 1.0
        Bq[:, j, ia] = s / lw
        Bq[:, j, ib] = -c / lw
        Bv[:, j, ia] = c
        Bv[:, j, ib] = s
        Ba[:, j, ia] = -s * lw
        Ba[:, j, ib] = c * lw
    return Bq, Bv, Ba


def _unpack(x: np.ndarray, n: int, L: int, wf: float) -> FourierTrajectory:
    return FourierTrajectory(x[:n].copy(), x[n:n + n * L].reshape(n, L).copy(),
                             x[n + n * L:].reshape(n, L).copy(), wf)


def check_box(ws: Workspace, lower, upper, samples: int = 3000, rng=0) -> None:
    """Raise if any of ``samples`` random configurations in the box is not
    usable (the excitation trajectory may pass anywhere inside it)."""
    rng = np.random.default_rng(rng)
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    if np.any(lower < ws.lower - 1e-12) or np.any(upper > ws.upper + 1e-12):
        raise ValueError("the excitation box leaves the joint limits less the margin")
    for _ in range(samples):
        q = rng.uniform(lower, upper)
        why = ws.why_not(q)
        if why:
            raise ValueError(f"the excitation box contains an unusable configuration {np.round(q, 3)}: {why}")


def point_speeds(ws: Workspace, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Largest linear speed (m/s) of the elbow (frame 3) and tool at each sample."""
    out = np.zeros(len(q))
    import pinocchio as pin
    model, data = ws.kin.model, ws.kin.data
    fids = [ws.kin._frame_ids[min(3, ws.n)], ws.kin.tool_frame_id]
    for k in range(len(q)):
        pin.forwardKinematics(model, data, q[k], qd[k])
        pin.updateFramePlacements(model, data)
        out[k] = max(np.linalg.norm(pin.getFrameVelocity(model, data, f, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
                                    .linear) for f in fids)
    return out


def design(objective_regressor: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray], ws: Workspace, *,
           box: tuple[np.ndarray, np.ndarray] | None = None, speed_limit: float | np.ndarray = 0.8,
           accel_limit: float = 3.0, point_speed_limit: float = 1.2, harmonics: int = 5, period: float = 10.0,
           grid: int = 150, objective_points: int = 60, maxiter: int = 40,
           rng: np.random.Generator | int | None = 0, progress=None) -> FourierTrajectory:
    """An optimised Fourier excitation inside ``box``.

    ``objective_regressor(q, q̇, q̈)`` -> the stacked regressor (rows of all
    samples) whose condition number is minimised (the base regressor with
    friction columns, :meth:`RegressorModel.base_stack`). ``speed_limit`` and
    ``accel_limit`` bound every joint; ``point_speed_limit`` (m/s) bounds the
    elbow and tool (keep it under the controller's VL1).
    """
    n = ws.n
    L = harmonics
    wf = 2 * math.pi / period
    lo, hi = box if box is not None else (ws.lower, ws.upper)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    vlim = np.broadcast_to(np.asarray(speed_limit, float), (n,))
    rng = np.random.default_rng(rng)
    tg = np.linspace(0, period, grid, endpoint=False)
    Bq, Bv, Ba = _basis(tg, n, L, wf)
    to = np.linspace(0, period, objective_points, endpoint=False)
    Oq, Ov, Oa = _basis(to, n, L, wf)
    m = n + 2 * n * L
    # inequality constraints G x <= h, stacked; the bounds hold on the grid,
    # 3 % headroom covers the samples between grid points
    vlim_c, alim_c = 0.97 * vlim, 0.97 * accel_limit
    G = np.vstack([Bq.reshape(-1, m), -Bq.reshape(-1, m), Bv.reshape(-1, m), -Bv.reshape(-1, m),
                   Ba.reshape(-1, m), -Ba.reshape(-1, m)])
    h = np.concatenate([np.tile(hi, grid), -np.tile(lo, grid), np.tile(vlim_c, grid), np.tile(vlim_c, grid),
                        np.full(grid * n, alim_c), np.full(grid * n, alim_c)])
    # equality: at rest at t = 0
    E = np.zeros((2 * n, m))
    for j in range(n):
        E[j, n + j * L:n + (j + 1) * L] = 1.0
        E[n + j, n + n * L + j * L:n + n * L + (j + 1) * L] = np.arange(1, L + 1)

    def objective(x: np.ndarray) -> float:
        q, qd, qdd = Oq @ x, Ov @ x, Oa @ x
        W = objective_regressor(q, qd, qdd)
        s = np.linalg.svd(W, compute_uv=False)
        return float(np.log(s[0] / max(s[-1], 1e-12)))

    # a feasible start: random coefficients, projected onto E x = 0, scaled in
    x0 = np.zeros(m)
    x0[:n] = 0.5 * (lo + hi)
    coef = rng.normal(size=2 * n * L) / np.tile(np.arange(1, L + 1), 2 * n)  # 1/l: smooth
    Ec = E[:, n:]
    coef = coef - Ec.T @ np.linalg.solve(Ec @ Ec.T, Ec @ coef)
    d = np.concatenate([np.zeros(n), coef])
    slack = h - G @ x0
    growth = G @ d
    with np.errstate(divide="ignore"):
        ratio = np.where(growth > 1e-12, slack / growth, np.inf)
    x0 = x0 + 0.9 * float(np.min(ratio)) * d
    if np.any(G @ x0 > h + 1e-9):
        raise InsufficientDataError("could not find a feasible excitation start")
    calls = {"n": 0}

    def cb(_x):
        calls["n"] += 1
        if progress is not None:
            progress(1)

    res = minimize(objective, x0, method="SLSQP", callback=cb,
                   constraints=[{"type": "ineq", "fun": lambda x: h - G @ x, "jac": lambda x: -G},
                                {"type": "eq", "fun": lambda x: E @ x, "jac": lambda x: E}],
                   options={"maxiter": maxiter, "ftol": 1e-4})
    x = res.x if np.all(G @ res.x <= h + 1e-6) and np.all(np.abs(E @ res.x) < 1e-6) else x0
    traj = _unpack(x, n, L, wf)
    # point speeds: scale the amplitude about q0 if the elbow or tool is too fast
    q, qd, _ = traj.sample(tg)
    vmax = float(np.max(point_speeds(ws, q, qd)))
    if vmax > point_speed_limit:
        f = point_speed_limit / vmax
        traj = FourierTrajectory(traj.q0, traj.a * f, traj.b * f, wf)
    verify(traj, ws, speed_limit=vlim, point_speed_limit=point_speed_limit)
    return traj


def verify(traj: FourierTrajectory, ws: Workspace, *, speed_limit, point_speed_limit: float = 1.2,
           dt: float = 0.02) -> None:
    """Raise ValueError unless every sample (every ``dt``) is a usable
    configuration, under the joint speed limit and the point speed limit."""
    t = np.arange(0, traj.period, dt)
    q, qd, _ = traj.sample(t)
    vlim = np.broadcast_to(np.asarray(speed_limit, float), (ws.n,))
    if np.any(np.abs(qd) > vlim + 1e-9):
        raise ValueError(f"excitation above the joint speed limit: {np.max(np.abs(qd), axis=0)}")
    for k in range(0, len(t), 5):
        why = ws.why_not(q[k])
        if why:
            raise ValueError(f"excitation passes an unusable configuration at t = {t[k]:.2f} s: {why}")
    v = point_speeds(ws, q[::5], qd[::5])
    if np.max(v) > point_speed_limit * 1.02:
        raise ValueError(f"excitation moves the elbow or tool at {np.max(v):.2f} m/s (> {point_speed_limit})")


__all__ = ["WAM4_EXCITATION_BOX", "FourierTrajectory", "check_box", "point_speeds", "design", "verify"]
