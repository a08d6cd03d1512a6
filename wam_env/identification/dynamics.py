"""Full dynamic parameter identification (thesis §3.2.4, the future work the
thesis proposes: "the arm could be moved throughout the joint space at
various velocities and accelerations while recording the applied torques ...
the non-linear least squares estimate could theoretically solve for ... all of
these parameters").

The rigid-body torque is linear in each link's ten inertial parameters
(mass, first moments, inertia about the joint frame): τ = Y(q, q̇, q̈) θ, with
Y Pinocchio's joint-torque regressor (``pinocchio.computeJointTorqueRegressor``),
so the least squares is linear. Friction adds two columns per joint, the
Coulomb sgn(q̇_j) and viscous q̇_j terms of eq. 2.15.

Not every θ is identifiable: some parameters never move a joint (link 1's
mass), some only in fixed combinations. The identifiable base parameters β =
θ_b + K θ_d come from a QR decomposition of Y stacked over random states
(Gautier 1991): a column is independent when it is not a combination of the
columns before it, the rest are linear combinations K of the independent
ones, exactly. The base regressor is Y's independent columns.

Procedure: an optimised Fourier excitation (``excitation.design``) is
streamed to the arm, the encoder positions and applied torques are recorded,
positions and torques are low-passed with the same zero-phase Butterworth
filter, velocities and accelerations are differentiated from the filtered
positions, and β is the weighted least-squares solution. A held-out
trajectory (a second excitation) validates it: torque RMSE of the prediction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.linalg import qr
from scipy.signal import butter, filtfilt

from wam_bridge.arm import ArmInterface, ArmLog
from wam_description import Robot
from ..kinematics import Kinematics
from .result_file import read_json, save_json
from .errors import IdentificationError, InsufficientDataError, ResultFileError
from .excitation import WAM4_EXCITATION_BOX, FourierTrajectory, design
from .safety import SafetyLimits, guard
from .workspace import Workspace

FORMAT = "wam-dynamic-parameters"
FORMAT_VERSION = 1
PARAM_NAMES = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")


class RegressorModel:
    """Pinocchio's joint-torque regressor of the description's model (hand
    lumped on the last link, as the controller's URDF), plus friction
    columns, and the base-parameter reduction."""

    def __init__(self, robot: Robot, *, friction: bool = True, rng: int = 0, samples: int = 300,
                 tol: float = 1e-8):
        self.robot = robot
        self.kin = Kinematics(robot)
        self.model, self.data = self.kin.model, self.kin.data
        self.n = robot.dof
        self.friction = friction
        self.names = [f"{self.model.names[i].replace('j', 'link', 1)}.{p}"
                      for i in range(1, self.model.njoints) for p in PARAM_NAMES]
        if friction:
            self.names += [f"j{j + 1}.fc" for j in range(self.n)] + [f"j{j + 1}.fv" for j in range(self.n)]
        self.p = len(self.names)
        self._select_base(rng, samples, tol)

    # full regressor
    def regressor(self, q, qd, qdd) -> np.ndarray:
        """(n, p): Y(q, q̇, q̈) and the friction columns [sgn(q̇) | q̇]."""
        Y = pin.computeJointTorqueRegressor(self.model, self.data, np.asarray(q, float), np.asarray(qd, float),
                                            np.asarray(qdd, float))
        if not self.friction:
            return Y.copy()
        qd = np.asarray(qd, float)
        return np.hstack([Y, np.diag(np.sign(qd)), np.diag(qd)])

    def stack(self, Q, QD, QDD) -> np.ndarray:
        """(N·n, p), rows sample by sample (joint 1..n of sample 0, then sample 1, ...)."""
        return np.vstack([self.regressor(q, v, a) for q, v, a in zip(Q, QD, QDD)])

    def true_parameters(self) -> np.ndarray:
        """θ of the description: each link's dynamic parameters about its
        joint frame, and the description's joint friction."""
        th = [self.model.inertias[i].toDynamicParameters() for i in range(1, self.model.njoints)]
        th = np.concatenate(th)
        if self.friction:
            th = np.concatenate([th, [l.coulomb for l in self.robot.links], [l.viscous for l in self.robot.links]])
        return th

    # base parameters
    def _select_base(self, rng: int, samples: int, tol: float) -> None:
        r = np.random.default_rng(rng)
        lo, hi = self.robot.lower, self.robot.upper
        Q = r.uniform(lo, hi, (samples, self.n))
        QD = r.uniform(-2, 2, (samples, self.n))
        QDD = r.uniform(-5, 5, (samples, self.n))
        W = self.stack(Q, QD, QDD)
        # Unpivoted QR, so that the choice is the description's order (link 1
        # to n, Pinocchio's parameter order, then friction) on every machine:
        # |R_jj| is column j's distance from the span of the columns before
        # it, ~1e-15 of the largest for a dependent column, ~0.1 or more for
        # an independent one. Column pivoting picks among columns of equal
        # norm by rounding, which differs between BLAS builds and CPUs, and
        # with it the base parameters' names.
        R = qr(W, mode="r")[0]
        d = np.abs(np.diag(R))
        independent = d > tol * d.max()
        rank = int(independent.sum())
        self.base_idx = np.flatnonzero(independent)
        self.dep_idx = np.flatnonzero(~independent)
        # W_dep = W_base K exactly (structural); least squares recovers K
        K, *_ = np.linalg.lstsq(W[:, self.base_idx], W[:, self.dep_idx], rcond=None)
        K[np.abs(K) < 1e-10] = 0.0
        self.K = K
        self.rank = rank
        resid = np.abs(W[:, self.dep_idx] - W[:, self.base_idx] @ K).max() if len(self.dep_idx) else 0.0
        if resid > 1e-6:
            raise RuntimeError(f"base-parameter reduction is not exact (residual {resid:.2e})")

    def base_parameters(self, theta) -> np.ndarray:
        """β = θ_b + K θ_d."""
        theta = np.asarray(theta, float)
        return theta[self.base_idx] + self.K @ theta[self.dep_idx]

    def base_names(self) -> list[str]:
        out = []
        for i, b in enumerate(self.base_idx):
            terms = [self.names[b]]
            for k, d in enumerate(self.dep_idx):
                c = self.K[i, k]
                if abs(c) > 1e-9:
                    terms.append(f"{c:+.4g}·{self.names[d]}")
            out.append(" ".join(terms))
        return out

    def base_regressor(self, q, qd, qdd) -> np.ndarray:
        return self.regressor(q, qd, qdd)[:, self.base_idx]

    def base_stack(self, Q, QD, QDD) -> np.ndarray:
        return self.stack(Q, QD, QDD)[:, self.base_idx]


# --------------------------------------------------------------------------
# Signals


@dataclass
class Prepared:
    """Filtered, differentiated and decimated data of one run."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray


def prepare(log: ArmLog, *, cutoff_hz: float = 6.0, decimate: int = 10, trim: float = 1.0) -> Prepared:
    """Zero-phase 4th-order Butterworth low-pass (``cutoff_hz``) on the
    encoder positions and on the applied torques alike (the same filter on
    both sides keeps τ = Y θ's phase), q̇ and q̈ by central differences of
    the filtered positions, then every ``decimate``-th sample with ``trim``
    seconds dropped at each end (the filter's edges).

    The applied torque of row k acted over the tick ending at t_k; it is
    moved half a tick back onto the sample times by averaging neighbours.
    """
    if len(log) < 50:
        raise InsufficientDataError(f"a run of {len(log)} ticks is too short to identify from")
    dt = float(np.median(np.diff(log.t)))
    b, a = butter(4, cutoff_hz * 2 * dt)
    q = filtfilt(b, a, log.q, axis=0)
    tau_mid = log.tau.copy()
    tau_mid[:-1] = 0.5 * (log.tau[:-1] + log.tau[1:])
    tau = filtfilt(b, a, tau_mid, axis=0)
    qd = np.gradient(q, dt, axis=0)
    qdd = np.gradient(qd, dt, axis=0)
    k = int(round(trim / dt))
    sl = slice(k, len(log) - k, decimate)
    if len(log.t[sl]) < 10:
        raise InsufficientDataError("too few samples left after trimming the filter edges")
    return Prepared(log.t[sl], q[sl], qd[sl], qdd[sl], tau[sl])


# --------------------------------------------------------------------------
# The estimate


@dataclass
class DynamicModel:
    """Identified base parameters (and their regressor structure)."""

    names: list[str]
    beta: np.ndarray
    stderr: np.ndarray
    beta_model: np.ndarray          # the description's base parameters
    base_idx: np.ndarray
    dep_idx: np.ndarray
    K: np.ndarray
    condition_number: float         # of the weighted base regressor of the data
    residual_rms: np.ndarray        # per joint, N·m, on the identification data
    friction: bool = True
    arm: str = "wam4"
    meta: dict = field(default_factory=dict)

    def _regressor(self, reg: RegressorModel, q, qd, qdd) -> np.ndarray:
        return reg.regressor(q, qd, qdd)[:, self.base_idx]

    def torque(self, reg: RegressorModel, Q, QD, QDD) -> np.ndarray:
        """Predicted joint torques (N, n)."""
        return np.array([self._regressor(reg, q, v, a) @ self.beta for q, v, a in zip(Q, QD, QDD)])

    def gravity(self, reg: RegressorModel, q) -> np.ndarray:
        z = np.zeros(reg.n)
        return self._regressor(reg, q, z, z) @ self.beta

    def mass_matrix(self, reg: RegressorModel, q) -> np.ndarray:
        """M(q) from the identified parameters: column k = τ(q, 0, e_k) - G(q)."""
        z = np.zeros(reg.n)
        g = self.gravity(reg, q)
        M = np.zeros((reg.n, reg.n))
        for k in range(reg.n):
            e = z.copy()
            e[k] = 1.0
            M[:, k] = self._regressor(reg, q, z, e) @ self.beta - g
        return 0.5 * (M + M.T)

    def friction_coefficients(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(fc, fv) per joint when the friction columns are base parameters of their own."""
        if not self.friction:
            return None
        fc, fv = np.full(len(self.residual_rms), np.nan), np.full(len(self.residual_rms), np.nan)
        for name, b in zip(self.names, self.beta):
            if name.endswith(".fc") and name.startswith("j") and " " not in name:
                fc[int(name[1:].split(".")[0]) - 1] = b
            if name.endswith(".fv") and name.startswith("j") and " " not in name:
                fv[int(name[1:].split(".")[0]) - 1] = b
        return fc, fv

    def to_json(self) -> dict:
        return {"format": FORMAT, "version": FORMAT_VERSION, "arm": self.arm, "friction": self.friction,
                "base_parameters": [{"name": n, "value": float(b), "stderr": float(s), "model": float(m)}
                                    for n, b, s, m in zip(self.names, self.beta, self.stderr, self.beta_model)],
                "base_idx": self.base_idx.tolist(), "dep_idx": self.dep_idx.tolist(), "K": self.K.tolist(),
                "condition_number": self.condition_number, "residual_rms_nm": self.residual_rms.tolist(),
                "units": "SI: kg, kg·m, kg·m², N·m, N·m·s/rad; inertias about each joint frame",
                "meta": self.meta}

    def save(self, path: str | Path) -> Path:
        return save_json(self.to_json(), path)

    @classmethod
    def load(cls, path: str | Path) -> "DynamicModel":
        path = Path(path)
        d = read_json(path, "dynamic parameters", format=FORMAT, version=FORMAT_VERSION)
        try:
            bp = d["base_parameters"]
            return cls(names=[p["name"] for p in bp], beta=np.array([p["value"] for p in bp], float),
                       stderr=np.array([p["stderr"] for p in bp], float),
                       beta_model=np.array([p["model"] for p in bp], float),
                       base_idx=np.array(d["base_idx"], int), dep_idx=np.array(d["dep_idx"], int),
                       K=np.array(d["K"], float).reshape(len(bp), -1),
                       condition_number=float(d["condition_number"]),
                       residual_rms=np.array(d["residual_rms_nm"], float), friction=bool(d["friction"]),
                       arm=d.get("arm", "wam4"), meta=d.get("meta", {}))
        except (KeyError, TypeError, ValueError) as e:
            raise ResultFileError(f"{path}: field missing or malformed: {e}") from None


def estimate(reg: RegressorModel, data: list[Prepared], *, min_speed: float = 0.15) -> DynamicModel:
    """Weighted least squares for β over one or more prepared runs.

    A joint's row is left out where |q̇_j| < ``min_speed``: there the
    friction is not eq. 2.15's sgn (stiction on a real arm; in MuJoCo the
    soft frictionloss constraint, under which joint 3 creeps at 0.12 rad/s
    per N·m up to 0.14 rad/s before it slides). Measured on the simulated
    arm: with 0.05 rad/s the held-out RMSE is ~0.015 N·m lower but joint 3's
    f_c, f_v come out 0.85 and 1.1 (the creep slope folded in); with 0.15
    they are 1.20 and 0.50, the plant's sliding friction. Rows are weighted by each joint's
    residual standard deviation of a first ordinary fit (two-step WLS), and
    the standard errors are those of the weighted fit.
    """
    W_rows, y_rows, joint_of = [], [], []
    for d in data:
        for q, v, a, tau in zip(d.q, d.qd, d.qdd, d.tau):
            Yb = reg.base_regressor(q, v, a)
            keep = np.abs(v) >= min_speed if reg.friction else np.ones(reg.n, bool)
            W_rows.append(Yb[keep])
            y_rows.append(tau[keep])
            joint_of.append(np.arange(reg.n)[keep])
    W = np.vstack(W_rows)
    y = np.concatenate(y_rows)
    jo = np.concatenate(joint_of)
    if len(y) < 3 * W.shape[1]:
        raise InsufficientDataError(f"{len(y)} equations for {W.shape[1]} base parameters")
    beta, *_ = np.linalg.lstsq(W, y, rcond=None)
    r = y - W @ beta
    sigma = np.array([np.std(r[jo == j]) if np.any(jo == j) else 1.0 for j in range(reg.n)])
    sigma = np.maximum(sigma, 1e-6)
    w = 1.0 / sigma[jo]
    Ww, yw = W * w[:, None], y * w
    cond = float(np.linalg.cond(Ww))
    if not np.isfinite(cond) or cond > 1e8:
        raise InsufficientDataError(f"the excitation does not determine the base parameters (cond {cond:.3g})")
    beta, *_ = np.linalg.lstsq(Ww, yw, rcond=None)
    rw = yw - Ww @ beta
    s2 = float(rw @ rw) / max(len(yw) - len(beta), 1)
    cov = s2 * np.linalg.inv(Ww.T @ Ww)
    r = y - W @ beta
    rms = np.array([math.sqrt(np.mean(r[jo == j] ** 2)) if np.any(jo == j) else math.nan for j in range(reg.n)])
    return DynamicModel(names=reg.base_names(), beta=beta, stderr=np.sqrt(np.diag(cov)),
                        beta_model=reg.base_parameters(reg.true_parameters()), base_idx=reg.base_idx,
                        dep_idx=reg.dep_idx, K=reg.K, condition_number=cond, residual_rms=rms,
                        friction=reg.friction, arm=reg.robot.arm,
                        meta={"equations": int(len(y)), "min_speed": min_speed})


@dataclass
class Validation:
    """Torque prediction on held-out data."""

    rmse: float                 # N·m, all joints and samples
    rmse_per_joint: np.ndarray
    rmse_model: float           # the description's parameters on the same data (the floor of this pipeline)
    rmse_model_per_joint: np.ndarray
    samples: int
    max_abs_torque: np.ndarray  # per joint, for scale


def validate(model: DynamicModel, reg: RegressorModel, data: Prepared) -> Validation:
    """RMSE of the identified model's torque against the measured torque of
    a held-out run (every sample, slow ones included)."""
    pred = model.torque(reg, data.q, data.qd, data.qdd)
    beta_true = reg.base_parameters(reg.true_parameters())
    nominal = np.array([reg.base_regressor(q, v, a) @ beta_true for q, v, a in zip(data.q, data.qd, data.qdd)])
    e, e0 = pred - data.tau, nominal - data.tau
    return Validation(rmse=float(np.sqrt(np.mean(e ** 2))), rmse_per_joint=np.sqrt(np.mean(e ** 2, axis=0)),
                      rmse_model=float(np.sqrt(np.mean(e0 ** 2))), rmse_model_per_joint=np.sqrt(np.mean(e0 ** 2, axis=0)),
                      samples=len(data.t), max_abs_torque=np.max(np.abs(data.tau), axis=0))


# --------------------------------------------------------------------------
# Running it on the arm


@dataclass(frozen=True)
class ExcitationSettings:
    harmonics: int = 5
    period: float = 10.0          # s
    periods: float = 2.0          # identification run length, in periods
    validation_periods: float = 1.0
    speed_fraction: float = 0.8   # of the guard's speed limit
    accel_limit: float = 3.0      # rad/s²
    point_speed_limit: float = 1.2  # m/s, elbow and tool (VL1 = 1.5)
    maxiter: int = 40
    cutoff_hz: float = 6.0          # Hz, the low-pass of positions and torques


def excite(arm: ArmInterface, traj: FourierTrajectory, periods: float, *, limits: SafetyLimits | None = None,
           workspace: Workspace | None = None) -> ArmLog:
    """Move to the trajectory's start, stream ``periods`` periods of it,
    hold. Raises on a fault or trip with the log so far in ``partial``."""
    g = guard(arm, limits)
    ws = workspace or Workspace(limits=g.limits)
    for target in ws.transit(g.measure(), traj.start):
        g.move_and_settle(target, settle=0.5)
    _, q, qd, qdd = traj.reference(g.dt, periods)
    return g.follow(q, qd, qdd)


def identify(arm: ArmInterface, robot: Robot, *, limits: SafetyLimits | None = None,
             settings: ExcitationSettings | None = None, box=None, rng: int = 0, progress=None
             ) -> tuple[DynamicModel, Validation, dict]:
    """Design two excitations (identification, validation), run both,
    estimate the base parameters from the first, validate on the second."""
    s = settings or ExcitationSettings()
    g = guard(arm, limits)
    ws = Workspace(robot, limits=g.limits)
    reg = RegressorModel(robot)
    if box is None:
        if robot.dof != 4:
            raise ValueError("pass an excitation box for arms other than the 4-DOF WAM")
        box = WAM4_EXCITATION_BOX
    speed = s.speed_fraction * g.speed_limit

    def objective(Q, QD, QDD):
        # the base regressor, friction columns included; the Coulomb column's
        # sign is smoothed (tanh) so that the objective is differentiable
        rows = []
        for q, v, a in zip(Q, QD, QDD):
            Y = reg.regressor(q, v, a)
            if reg.friction:
                Y[:, -2 * reg.n:-reg.n] = np.diag(np.tanh(v / 0.05))
            rows.append(Y[:, reg.base_idx])
        return np.vstack(rows)

    trajs = []
    for k in range(2):
        trajs.append(design(objective, ws, box=box, speed_limit=speed, accel_limit=s.accel_limit,
                            point_speed_limit=s.point_speed_limit, harmonics=s.harmonics, period=s.period,
                            maxiter=s.maxiter, rng=rng + k, progress=progress))
    logs = []
    try:
        for traj, periods in zip(trajs, (s.periods, s.validation_periods)):
            logs.append(excite(g, traj, periods, workspace=ws))
    except IdentificationError as e:
        e.partial = {"completed_runs": logs, "failed_run": e.partial}
        raise
    train = prepare(logs[0], cutoff_hz=s.cutoff_hz)
    test = prepare(logs[1], cutoff_hz=s.cutoff_hz)
    model = estimate(reg, [train])
    val = validate(model, reg, test)
    model.meta.update({"excitation": [t.to_json() for t in trajs], "periods": [s.periods, s.validation_periods]})
    return model, val, {"trajectories": trajs, "logs": logs, "regressor": reg}


__all__ = ["RegressorModel", "Prepared", "prepare", "DynamicModel", "estimate", "Validation", "validate",
           "ExcitationSettings", "excite", "identify"]
