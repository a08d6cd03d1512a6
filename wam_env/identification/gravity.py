"""Gravity parameter estimation (thesis §2.1.2, eq. 2.14, App. B.1.3).

The 4-DOF WAM's gravity torques are linear in six coefficients C1..C6
(eq. 2.13): G(q) = A(q) C with A's rows λ, β, γ of App. B.1.3 for joints 2, 3,
4 (joint 1's axis is vertical: G1 = 0). Holding the arm still at K
configurations and recording the torques that hold it gives 3K equations
A C = b, solved by linear least squares (AᵀA C = Aᵀb).

What the procedure adds to the thesis's description:

- Configurations are chosen, not picked by hand (fn. 8): a Fedorov exchange
  over random candidates inside the joint limits (less a margin) with the tool
  above the table minimises the condition number of the stacked A.
- Static friction (the thesis's own caveat, "this method fails to take into
  account forces due to static friction"): a joint at rest can hold any
  torque within ±f_c of G(q), and which one it holds depends on how it
  arrived. Each configuration is approached twice, from below (every joint
  from q - δ) and from above (q + δ); the friction reaction takes opposite
  signs on the two approaches, so their average holds G(q). Half the
  difference is reported: it is the friction the averaging removed. (On the
  simulated arm it is small, ≤ 0.03 N·m after 1 s of hold and ≤ 0.002 N·m
  after 3 s: MuJoCo's frictionloss is a soft constraint, so a joint held
  against a net torque creeps and the PID's integrator walks the torque back
  towards G(q). A real WAM's stiction keeps up to f_c ≈ 1 N·m.)
- The holding torque is the controller's applied torque (its gravity model
  plus the PID's correction), averaged over a window after settling; the
  standard errors of C come from the residuals, σ²(AᵀA)⁻¹.

The result is written as JSON; :func:`adjusted_robot` turns it into a robot
description whose link centres of mass reproduce the identified C exactly
(minimum change in the links' first moments), and :func:`adjusted_urdf` into
the URDF the C++ controller loads its gravity model from
(``wamctl.ArmModel.from_urdf_xml``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import thesis
from wam_bridge.arm import ArmInterface
from wam_description import Robot
from wam_description.urdf import to_urdf
from .result_file import read_json, save_json
from .errors import IdentificationError, InsufficientDataError, ResultFileError
from .safety import SafetyLimits, guard
from .workspace import Workspace

NAMES = ("C1", "C2", "C3", "C4", "C5", "C6")
FORMAT = "wam-gravity-coefficients"
FORMAT_VERSION = 1


def regressor(q) -> np.ndarray:
    """A(q) of eq. 2.14 (3 × 6): rows λ (joint 2), β (joint 3), γ (joint 4)."""
    lam, beta, gamma = thesis.gravity_regressors(q)
    A = np.zeros((3, 6))
    A[0] = lam
    A[1, :4] = beta
    A[2, :2] = gamma
    return A


def stacked_regressor(configs) -> np.ndarray:
    """The 3K × 6 A of eq. 2.14 over K configurations."""
    configs = np.atleast_2d(np.asarray(configs, dtype=float))
    return np.vstack([regressor(q) for q in configs])


# --------------------------------------------------------------------------
# Choosing the configurations (eq. 2.14 fn. 8: A well conditioned)


def design_configurations(count: int, *, workspace: Workspace | None = None, approach: float = 0.1,
                          candidates: int = 1500, rng: np.random.Generator | int | None = 0,
                          passes: int = 3) -> np.ndarray:
    """``count`` configurations (count ≥ 2) minimising cond(A) of eq. 2.14.

    Candidates are usable configurations (:class:`Workspace`: limits less the
    margin and ``approach``, so both approaches stay inside; table; bodies;
    inertia) with joint 1 at 0 (it does not enter G; keeping it still shortens
    the moves). A greedy D-optimal start is improved by exchange passes that
    swap a chosen configuration for a candidate whenever that lowers the
    condition number.
    """
    if count < 2:
        raise ValueError("eq. 2.14 needs at least two configurations (six unknowns, three equations each)")
    ws = workspace or Workspace()
    if ws.robot.dof != 4:
        raise ValueError(f"eq. 2.14 is the 4-DOF arm's gravity model; {ws.robot.arm} has {ws.robot.dof} joints")
    rng = np.random.default_rng(rng)
    pool = ws.sample(candidates, rng, extra_margin=approach, fixed={0: 0.0})
    pool = np.array([q for q in pool if ws.usable(q - approach) and ws.usable(q + approach)])
    if len(pool) < count:
        raise InsufficientDataError(f"only {len(pool)} usable candidate configurations for {count}")
    blocks = np.array([regressor(q) for q in pool])  # (P, 3, 6)
    info = np.einsum("pki,pkj->pij", blocks, blocks)  # AᵀA per candidate
    chosen: list[int] = []
    M = 1e-6 * np.eye(6)
    for _ in range(count):
        dets = np.linalg.slogdet(M[None] + info)[1]
        dets[chosen] = -np.inf
        best = int(np.argmax(dets))
        chosen.append(best)
        M = M + info[best]

    def cond(idx) -> float:
        return float(np.linalg.cond(blocks[idx].reshape(-1, 6)))

    current = cond(chosen)
    for _ in range(passes):
        improved = False
        for slot in range(count):
            trial_idx = rng.choice(len(pool), size=min(200, len(pool)), replace=False)
            for c in trial_idx:
                if c in chosen:
                    continue
                trial = chosen.copy()
                trial[slot] = int(c)
                v = cond(trial)
                if v < current:
                    chosen, current, improved = trial, v, True
        if not improved:
            break
    configs = pool[chosen]
    return _order_by_travel(configs)


def _order_by_travel(configs: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
    """Nearest-neighbour order (max-norm distance) to shorten the moves."""
    left = list(range(len(configs)))
    here = configs[0] if start is None else start
    order = []
    while left:
        k = min(left, key=lambda i: float(np.max(np.abs(configs[i] - here))))
        order.append(k)
        left.remove(k)
        here = configs[k]
    return configs[order]


# --------------------------------------------------------------------------
# Measuring


@dataclass
class HoldingSamples:
    """Holding torques at K configurations, each approached from below
    (index 0) and above (index 1): mean measured position, mean and standard
    deviation of the applied torque over the recording window."""

    targets: np.ndarray   # (K, n)
    q: np.ndarray         # (K, 2, n)
    tau: np.ndarray       # (K, 2, n)
    tau_std: np.ndarray   # (K, 2, n)
    samples: int          # ticks averaged per window

    def __len__(self) -> int:
        return len(self.targets)


def measure_holding_torques(arm: ArmInterface, configs, *, limits: SafetyLimits | None = None,
                            approach: float = 0.1, settle: float = 2.0, window: float = 1.0,
                            speed: float = 0.3, workspace: Workspace | None = None,
                            progress=None) -> HoldingSamples:
    """Hold the arm at each configuration, approached from below and from
    above, and average the applied torque over ``window`` seconds after
    ``settle`` seconds of PID hold (§2.1.2: "the b matrix is known from the
    applied joint torques").

    Raises :class:`ControllerFaultError` / :class:`SafetyTripError` with the
    samples so far in ``partial``.
    """
    g = guard(arm, limits)
    configs = g.check_targets(configs)
    ws = workspace or Workspace(limits=g.limits)
    n = g.dof
    K = len(configs)
    out = HoldingSamples(configs.copy(), np.full((K, 2, n), np.nan), np.full((K, 2, n), np.nan),
                         np.full((K, 2, n), np.nan), int(round(window / g.dt)))
    v = np.full(n, min(speed, float(np.min(g.speed_limit))))
    a = np.full(n, min(1.0, g.limits.accel_limit))
    try:
        g.check_targets(np.vstack([configs - approach, configs + approach]))
        for k, q in enumerate(configs):
            for side, sign in enumerate((-1.0, 1.0)):
                start = q + sign * approach
                here = g.measure()
                for target in ws.transit(here, start):
                    g.move_and_settle(target, settle=0.1, v=v, a=a)
                g.move_and_settle(q, settle=settle, v=v * 0.5, a=a)  # the approach itself, slowly
                log = g.run(window)
                out.q[k, side] = log.q.mean(axis=0)
                out.tau[k, side] = log.tau.mean(axis=0)
                out.tau_std[k, side] = log.tau.std(axis=0)
            if progress is not None:
                progress(1)
    except IdentificationError as e:
        e.partial = out
        raise
    return out


# --------------------------------------------------------------------------
# Estimating


@dataclass
class GravityEstimate:
    """Identified C1..C6 (N·m) with standard errors, beside the model's."""

    C: np.ndarray
    stderr: np.ndarray
    C_model: np.ndarray
    condition_number: float
    residual_rms: float                 # N·m, of the averaged equations
    configurations: np.ndarray          # (K, 4)
    C_from_below: np.ndarray            # the estimate from one approach only
    C_from_above: np.ndarray
    friction_reaction: np.ndarray       # (4,) N·m, mean |half the below/above difference|
    arm: str = "wam4"
    meta: dict = field(default_factory=dict)

    def gravity(self, q) -> np.ndarray:
        """G(q) from the identified coefficients (eq. 2.13)."""
        return np.concatenate([[0.0], regressor(q) @ self.C])

    def relative_error(self, C_true) -> np.ndarray:
        C_true = np.asarray(C_true, dtype=float)
        return np.abs(self.C - C_true) / np.abs(C_true)

    def to_json(self) -> dict:
        return {
            "format": FORMAT, "version": FORMAT_VERSION, "arm": self.arm,
            "coefficients": {n: float(c) for n, c in zip(NAMES, self.C)},
            "stderr": {n: float(s) for n, s in zip(NAMES, self.stderr)},
            "model": {n: float(c) for n, c in zip(NAMES, self.C_model)},
            "from_below": [float(x) for x in self.C_from_below],
            "from_above": [float(x) for x in self.C_from_above],
            "friction_reaction_nm": [float(x) for x in self.friction_reaction],
            "condition_number": self.condition_number,
            "residual_rms_nm": self.residual_rms,
            "configurations": self.configurations.tolist(),
            "units": "N·m (App. B.1.3: C = g·(mass·length sums))",
            "meta": self.meta,
        }

    def save(self, path: str | Path) -> Path:
        return save_json(self.to_json(), path)

    @classmethod
    def load(cls, path: str | Path) -> "GravityEstimate":
        path = Path(path)
        d = read_json(path, "a gravity result")

        def vec(key, sub=True):
            if key not in d:
                raise ResultFileError(f"{path}: field '{key}' missing")
            v = d[key]
            try:
                arr = np.array([v[n] for n in NAMES] if sub else v, dtype=float)
            except (KeyError, TypeError, ValueError) as e:
                raise ResultFileError(f"{path}: field '{key}' malformed: {e}") from None
            if not np.all(np.isfinite(arr)):
                raise ResultFileError(f"{path}: field '{key}' has non-finite values")
            return arr

        if d.get("format") != FORMAT:
            raise ResultFileError(f"{path}: field 'format' is {d.get('format')!r}, expected {FORMAT!r}")
        if d.get("version") != FORMAT_VERSION:
            raise ResultFileError(f"{path}: field 'version' is {d.get('version')!r}, this reader knows "
                                  f"{FORMAT_VERSION}")
        cfg = np.array(d.get("configurations", []), dtype=float).reshape(-1, 4)
        return cls(C=vec("coefficients"), stderr=vec("stderr"), C_model=vec("model"),
                   condition_number=float(d.get("condition_number", math.nan)),
                   residual_rms=float(d.get("residual_rms_nm", math.nan)), configurations=cfg,
                   C_from_below=vec("from_below", False), C_from_above=vec("from_above", False),
                   friction_reaction=vec("friction_reaction_nm", False), arm=d.get("arm", "wam4"),
                   meta=d.get("meta", {}))


def _lstsq(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    C, *_ = np.linalg.lstsq(A, b, rcond=None)
    r = b - A @ C
    dof = len(b) - A.shape[1]
    s2 = float(r @ r) / dof if dof > 0 else math.nan
    cov = s2 * np.linalg.inv(A.T @ A)
    return C, np.sqrt(np.diag(cov)), float(np.sqrt(np.mean(r * r)))


def estimate(samples: HoldingSamples, robot: Robot) -> GravityEstimate:
    """Solve eq. 2.14 for C1..C6 from both-side holding torques."""
    ok = np.all(np.isfinite(samples.tau), axis=(1, 2))
    if ok.sum() < 3:
        raise InsufficientDataError(f"gravity needs holds at >= 3 configurations for a residual; got {ok.sum()}",
                                    partial=samples)
    q = samples.q[ok]
    tau = samples.tau[ok]
    q_mean = q.mean(axis=1)
    # average the two approaches' equations: the friction reaction cancels
    A = np.vstack([0.5 * (regressor(a) + regressor(b)) for a, b in zip(q[:, 0], q[:, 1])])
    b = tau.mean(axis=1)[:, 1:4].reshape(-1)
    cond = float(np.linalg.cond(A))
    if cond > 1e4:
        raise InsufficientDataError(f"the configurations give an ill-conditioned eq. 2.14 (cond {cond:.3g})",
                                    partial=samples)
    C, se, rms = _lstsq(A, b)
    below, *_ = np.linalg.lstsq(stacked_regressor(q[:, 0]), tau[:, 0, 1:4].reshape(-1), rcond=None)
    above, *_ = np.linalg.lstsq(stacked_regressor(q[:, 1]), tau[:, 1, 1:4].reshape(-1), rcond=None)
    reaction = np.mean(np.abs(0.5 * (tau[:, 1] - tau[:, 0])), axis=0)
    return GravityEstimate(C=C, stderr=se, C_model=thesis.gravity_coefficients(robot), condition_number=cond,
                           residual_rms=rms, configurations=q_mean, C_from_below=below, C_from_above=above,
                           friction_reaction=reaction, arm=robot.arm,
                           meta={"samples_per_window": samples.samples, "configurations_used": int(ok.sum())})


def identify(arm: ArmInterface, robot: Robot, *, count: int = 12, limits: SafetyLimits | None = None,
             settle: float = 2.0, window: float = 1.0, approach: float = 0.1, rng=0,
             progress=None) -> GravityEstimate:
    """The whole §2.1.2 procedure: design, hold both ways, solve."""
    ws = Workspace(robot, limits=limits)
    configs = design_configurations(count, workspace=ws, approach=approach, rng=rng)
    samples = measure_holding_torques(arm, configs, limits=limits, settle=settle, window=window,
                                      approach=approach, workspace=ws, progress=progress)
    return estimate(samples, robot)


# --------------------------------------------------------------------------
# Into the controller


def _coefficient_jacobian(robot: Robot) -> np.ndarray:
    """∂C/∂(m_j c_j) for links 2..4 (6 × 9): C is linear in the first
    moments, so the central difference is exact."""
    J = np.zeros((6, 9))
    h = 1e-3
    for j, li in enumerate((1, 2, 3)):
        for ax in range(3):
            cols = []
            for s in (-1, 1):
                links = list(robot.links)
                com = np.array(links[li].com, dtype=float)
                com[ax] += s * h / links[li].mass
                links[li] = dataclasses.replace(links[li], com=com)
                cols.append(thesis.gravity_coefficients(dataclasses.replace(robot, links=tuple(links))))
            J[:, 3 * j + ax] = (cols[1] - cols[0]) / (2 * h)
    return J


def adjusted_robot(robot: Robot, C) -> Robot:
    """A description whose gravity is exactly C1..C6: the centres of mass of
    links 2, 3 and 4 moved by the smallest change of their first moments
    (m·c, kg·m) that gives C. Masses, inertias about the COM and the hand are
    kept: gravity determines only the six combinations C, so this is a
    gravity model, not an inertial one (use ``identification.dynamics``)."""
    if robot.dof != 4:
        raise ValueError("the closed-form coefficients C1..C6 are for the 4-DOF arm")
    C = np.asarray(C, dtype=float)
    if C.shape != (6,) or not np.all(np.isfinite(C)):
        raise ValueError(f"C must be six finite coefficients, got {C!r}")
    J = _coefficient_jacobian(robot)
    dphi = np.linalg.pinv(J) @ (C - thesis.gravity_coefficients(robot))
    links = list(robot.links)
    for j, li in enumerate((1, 2, 3)):
        com = np.array(links[li].com, dtype=float) + dphi[3 * j:3 * j + 3] / links[li].mass
        links[li] = dataclasses.replace(links[li], com=com)
    return dataclasses.replace(robot, links=tuple(links))


def adjusted_urdf(robot: Robot, estimate_or_C) -> str:
    """The URDF of :func:`adjusted_robot`, what ``wamctl.ArmModel.from_urdf_xml``
    (and so the C++ controller's gravity compensation) loads."""
    C = estimate_or_C.C if isinstance(estimate_or_C, GravityEstimate) else estimate_or_C
    return to_urdf(adjusted_robot(robot, C))


def drift_in_gravity_mode(arm: ArmInterface, q, seconds: float = 2.0,
                          limits: SafetyLimits | None = None) -> np.ndarray:
    """How far (rad, per joint) the arm drifts from q in gravity
    compensation mode in ``seconds``: the thesis's qualitative check ("if the
    arm supports itself ... the parameters are correct"), made a number."""
    g = guard(arm, limits)
    g.move_and_settle(q, settle=1.0)
    q0 = g.measure()
    g.gravity_mode()
    try:
        log = g.run(seconds)
    finally:
        g.hold()
    return np.max(np.abs(log.q - q0), axis=0)


__all__ = ["NAMES", "regressor", "stacked_regressor", "design_configurations", "HoldingSamples",
           "measure_holding_torques", "GravityEstimate", "estimate", "identify", "adjusted_robot",
           "adjusted_urdf", "drift_in_gravity_mode"]
