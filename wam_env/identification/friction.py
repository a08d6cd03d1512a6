"""Friction identification (thesis §2.1.3, eq. 2.15, Figs. 2.1, 2.2).

Per joint, with every other joint in gravity compensation (torque mode with
zero user torque: the controller adds only G(q)):

1. Break-away (the "crude approximation" of f_c): a slow torque ramp in each
   direction from rest until the joint is clearly sliding. The onset is the
   knee of the velocity: before it the joint sits still (or, in MuJoCo, creeps
   at a speed proportional to the torque: its frictionloss is a soft
   constraint), after it the velocity grows quadratically under the ramp
   (M v̇ ≈ r (t - t0)). A piecewise fit v = α + βt + γ·max(t - t0, 0)² over a
   grid of t0 finds the knee; f_c is the ramp torque at t0.
2. Dynamic equilibrium (Fig. 2.1): constant torques in both directions, each
   run from one end of the joint's travel toward the other, until the
   velocity is constant; a data point is (mean torque, velocity) over the
   steady window, the velocity the slope of the encoder positions. Torque
   levels aim at evenly spread speeds up to the speed limit, from the
   break-away torque and the slope found so far.
3. Fit τ = f_c,dyn·sgn(q̇) + f_v·q̇ + b (b absorbs a torque offset, e.g. a
   gravity-model error) by least squares; also each direction's own line
   (Fig. 2.1's two lines).

The result is the controller's friction model (eq. 2.15 shaped as Fig. 2.2:
``fc``, ``fv``, ``friction_dead_zone``, ``friction_blend``), written as JSON
and loadable into ``ControllerConfig``.

The configuration of each joint follows §2.1.3: one joint moving (no Coriolis
term), its own gravity torque zero where the geometry allows (joint 1's axis
is vertical; joint 3's is vertical with the shoulder at 0; joint 4's is
vertical with the upper arm horizontal and turned by π/2), the elbow bent so
the inertias stay moderate. Joint 2 always carries gravity; the controller's
compensation cancels it (on a real arm, load the identified gravity first).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.signal import savgol_filter

from wam_bridge.arm import ArmInterface, ArmLog
from wam_description import Robot
from .result_file import read_json, save_figure, save_json
from .errors import IdentificationError, InsufficientDataError, ResultFileError
from .safety import GuardedArm, SafetyLimits, guard
from .workspace import Workspace

FORMAT = "wam-friction-model"
FORMAT_VERSION = 1

#: §2.1.3's configurations for the 4-DOF arm (the moving joint's entry is
#: replaced by its travel): gravity-free joints 1, 3, 4; elbow bent.
WAM4_FRICTION_CONFIGS = np.array([
    [0.0, 0.0, 0.0, 1.2],                 # J1: vertical axis
    [0.0, 0.0, 0.0, 2.6],                 # J2: elbow folded (smaller inertia, tool clear of the table)
    [0.0, 0.0, 0.0, 1.2],                 # J3: its axis vertical with the shoulder upright
    [0.0, math.pi / 2, math.pi / 2, 0.0],  # J4: its axis vertical
])


@dataclass(frozen=True)
class FrictionSettings:
    """How the experiment runs (defaults: the benchmark's; tests shorten them)."""

    ramp_rate: float = 0.2           # N·m/s, break-away ramp
    ramp_stop_speed: float = 0.15    # rad/s: the ramp ends once the joint slides this fast (or at half the speed limit)
    speeds: tuple[float, ...] = (0.15, 0.3, 0.45, 0.6, 0.75, 0.9)  # fractions of the speed limit
    steady_window: float = 0.5       # s of constant velocity per data point
    steady_tol: float = 0.01         # relative velocity change allowed across the window
    run_timeout: float = 12.0        # s per constant-torque run
    brake_accel: float = 4.0         # rad/s²: stopping distance kept before the travel's end
    settle: float = 0.5              # s of hold between runs


@dataclass
class JointFrictionData:
    """Everything measured on one joint."""

    joint: int
    config: np.ndarray
    travel: tuple[float, float]
    breakaway: dict[str, float] = field(default_factory=dict)   # "+"/"-" -> N·m
    points: list[tuple[float, float]] = field(default_factory=list)   # (velocity rad/s, torque N·m)
    rejected: list[str] = field(default_factory=list)           # runs not used, and why
    other_joint_drift: float = 0.0                              # rad, max over the runs


@dataclass
class JointFriction:
    """The fit of one joint (Fig. 2.1)."""

    joint: int           # index from 0
    fc: float            # break-away torque (mean of both directions), N·m
    fv: float            # viscous coefficient, N·m·s/rad
    fc_dynamic: float    # the Coulomb intercept of the equilibrium fit, N·m
    offset: float        # the fit's torque offset b, N·m
    fv_stderr: float
    fc_dynamic_stderr: float
    breakaway_pos: float
    breakaway_neg: float
    slope_pos: float     # each direction's own line
    slope_neg: float
    intercept_pos: float
    intercept_neg: float
    points: int


@dataclass
class FrictionModel:
    """Eq. 2.15 per joint with Fig. 2.2's dead zone and linear blend, as the
    controller takes it (``ControllerConfig.fc/fv/friction_dead_zone/
    friction_blend``)."""

    fc: np.ndarray
    fv: np.ndarray
    dead_zone: float
    blend: float
    joints: list[JointFriction] = field(default_factory=list)
    arm: str = "wam4"
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.fc = np.asarray(self.fc, dtype=float)
        self.fv = np.asarray(self.fv, dtype=float)
        if self.fc.shape != self.fv.shape or self.fc.ndim != 1:
            raise ValueError("fc and fv must be vectors of the same length")
        if np.any(self.fc < 0) or np.any(self.fv < 0) or not (0 <= self.dead_zone < self.blend):
            raise ValueError("friction model needs fc, fv >= 0 and 0 <= dead_zone < blend")

    def config_fields(self) -> dict:
        """The ControllerConfig fields (``SimulatedArm.configure(**...)``)."""
        return {"fc": self.fc.copy(), "fv": self.fv.copy(), "friction_dead_zone": float(self.dead_zone),
                "friction_blend": float(self.blend)}

    def apply(self, config) -> None:
        """Write into a ``wamctl.ControllerConfig``."""
        for k, v in self.config_fields().items():
            setattr(config, k, v)

    def torque(self, v) -> np.ndarray:
        """B(q̇) as the controller shapes it (Fig. 2.2: zero in the dead zone,
        linear blend to ``blend``, then eq. 2.15)."""
        v = np.asarray(v, dtype=float)
        s = np.abs(v)
        full = self.fc + self.fv * np.maximum(s, self.blend)
        mag = np.where(s >= self.blend, self.fc + self.fv * s,
                       np.where(s > self.dead_zone, full * (s - self.dead_zone) / (self.blend - self.dead_zone), 0.0))
        return np.sign(v) * mag

    def to_json(self) -> dict:
        return {"format": FORMAT, "version": FORMAT_VERSION, "arm": self.arm,
                "fc": self.fc.tolist(), "fv": self.fv.tolist(),
                "friction_dead_zone": self.dead_zone, "friction_blend": self.blend,
                "units": {"fc": "N·m", "fv": "N·m·s/rad", "dead_zone": "rad/s", "blend": "rad/s"},
                "joints": [j.__dict__ for j in self.joints], "meta": self.meta}

    def save(self, path: str | Path) -> Path:
        return save_json(self.to_json(), path)

    @classmethod
    def load(cls, path: str | Path) -> "FrictionModel":
        path = Path(path)
        d = read_json(path, "a friction model", format=FORMAT, version=FORMAT_VERSION)
        for key in ("fc", "fv", "friction_dead_zone", "friction_blend"):
            if key not in d:
                raise ResultFileError(f"{path}: field '{key}' missing")
        try:
            joints = [JointFriction(**j) for j in d.get("joints", [])]
            return cls(fc=np.array(d["fc"], dtype=float), fv=np.array(d["fv"], dtype=float),
                       dead_zone=float(d["friction_dead_zone"]), blend=float(d["friction_blend"]),
                       joints=joints, arm=d.get("arm", "wam4"), meta=d.get("meta", {}))
        except (TypeError, ValueError) as e:
            raise ResultFileError(f"{path}: malformed friction model: {e}") from None


# --------------------------------------------------------------------------
# Signal helpers


def velocity_of(log: ArmLog, joint: int, window_s: float = 0.1) -> np.ndarray:
    """Velocity of one joint from its encoder positions: Savitzky-Golay
    derivative (quadratic, ``window_s`` wide) — what the encoders say, not the
    controller's estimate."""
    n = len(log)
    w = int(round(window_s / np.median(np.diff(log.t)))) | 1
    if n < 5:
        return np.zeros(n)
    w = min(w, n if n % 2 else n - 1)
    if w < 5:
        return np.gradient(log.q[:, joint], log.t)
    return savgol_filter(log.q[:, joint], w, 2, deriv=1, delta=float(np.median(np.diff(log.t))))


def slope(t: np.ndarray, x: np.ndarray) -> float:
    """Least-squares slope of x(t)."""
    tc = t - t.mean()
    return float(tc @ (x - x.mean()) / (tc @ tc))


def breakaway_from_ramp(t: np.ndarray, tau: np.ndarray, v: np.ndarray, *, grid: int = 200) -> tuple[float, float]:
    """(t0, τ(t0)): the knee of a ramp's velocity, by the piecewise fit
    v = α + βt + γ·max(t - t0, 0)² (least squares for α, β, γ at each t0 of a
    grid; the t0 with the smallest residual). ``v`` is signed along the ramp."""
    if len(t) < 20:
        raise InsufficientDataError("a break-away ramp needs at least 20 samples")
    best = (math.inf, t[0])
    for t0 in np.linspace(t[0], t[-1], grid)[1:-1]:
        X = np.column_stack([np.ones_like(t), t - t[0], np.maximum(t - t0, 0.0) ** 2])
        coef, *_ = np.linalg.lstsq(X, v, rcond=None)
        if coef[2] <= 0:
            continue
        r = v - X @ coef
        sse = float(r @ r)
        if sse < best[0]:
            best = (sse, float(t0))
    t0 = best[1]
    return t0, float(np.interp(t0, t, tau))


# --------------------------------------------------------------------------
# The experiment


def joint_travel(ws: Workspace, config: np.ndarray, joint: int, steps: int = 80) -> tuple[float, float]:
    """The longest interval of the joint's angle (others at ``config``) in
    which every configuration is usable."""
    xs = np.linspace(ws.lower[joint], ws.upper[joint], steps)
    ok = []
    for x in xs:
        q = config.copy()
        q[joint] = x
        ok.append(ws.usable(q))
    best, start = (0, 0), None
    for i, good in enumerate(ok + [False]):
        if good and start is None:
            start = i
        if not good and start is not None:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    if best[1] - best[0] < 2:
        raise InsufficientDataError(f"joint {joint + 1}: no usable travel around {np.round(config, 3)}")
    return float(xs[best[0]]), float(xs[best[1] - 1])


class _Experiment:
    def __init__(self, g: GuardedArm, ws: Workspace, joint: int, config: np.ndarray, s: FrictionSettings):
        self.g, self.ws, self.j, self.s = g, ws, joint, s
        self.config = config.copy()
        lo, hi = joint_travel(ws, self.config, joint)
        self.data = JointFrictionData(joint, self.config.copy(), (lo, hi))
        self.lo, self.hi = lo, hi
        self.vmax = float(g.speed_limit[joint])
        self.tau_lim = 0.9 * float(g.torque_limit[joint])

    # positioning
    def go(self, x: float) -> None:
        q = self.config.copy()
        q[self.j] = x
        here = self.g.measure()
        for target in self.ws.transit(here, q):
            self.g.move_and_settle(target, settle=self.s.settle)

    def user_torque(self, log: ArmLog) -> np.ndarray:
        """Applied torque less the controller's gravity compensation: the
        torque that acts against friction (and inertia)."""
        G = np.array([self.g.model_gravity(q) for q in log.q])
        return log.tau[:, self.j] - G[:, self.j]

    def _torque_vec(self, tau: float) -> np.ndarray:
        u = np.zeros(self.g.dof)
        u[self.j] = tau
        return u

    def _drift(self, log: ArmLog) -> None:
        others = [k for k in range(self.g.dof) if k != self.j]
        d = float(np.max(np.abs(log.q[:, others] - log.q[0, others]))) if len(log) else 0.0
        self.data.other_joint_drift = max(self.data.other_joint_drift, d)

    def _room(self, x: float, v: float, sign: float) -> float:
        end = self.hi if sign > 0 else self.lo
        return sign * (end - x) - v * v / (2 * self.s.brake_accel) - 0.02

    # 1. break-away
    def ramp(self, sign: float) -> float:
        self.go(self.lo if sign > 0 else self.hi)
        dt = self.g.dt
        chunk = max(1, int(round(self.g.limits.check_every / dt)))
        logs: list[ArmLog] = []
        tau = 0.0
        t_max = self.tau_lim / self.s.ramp_rate
        fast = 0
        while True:
            # the ramp is stepped at the monitor's rate: 50 ms steps of
            # ramp_rate·50 ms, 0.01 N·m at the default, finer than one puck
            # torque unit at joint 1 (42 / 2472 = 0.017 N·m)
            self.g.set_torque(self._torque_vec(sign * tau))
            part = self.g.run(chunk * dt)
            logs.append(part)
            tau = min(tau + self.s.ramp_rate * chunk * dt, self.tau_lim)
            log = ArmLog.concat(logs, self.g.dof)
            v = sign * velocity_of(log, self.j)
            fast = fast + 1 if v[-1] > min(self.s.ramp_stop_speed, 0.5 * self.vmax) else 0
            if fast >= 2 or self._room(log.q[-1, self.j], abs(v[-1]), sign) < 0:
                break
            if log.t[-1] - log.t[0] > t_max + 2.0:
                self.g.hold()
                raise InsufficientDataError(f"joint {self.j + 1}: no break-away below {self.tau_lim:.2f} N·m")
        self.g.hold()
        self.g.run(self.s.settle)
        self._drift(log)
        u = sign * self.user_torque(log)
        _, fc = breakaway_from_ramp(log.t, u, v)
        self.data.breakaway["+" if sign > 0 else "-"] = fc
        return fc

    # 2. one constant-torque run
    def run_at(self, tau: float, sign: float) -> tuple[float, float] | None:
        start = self.lo if sign > 0 else self.hi
        if abs(self.g.measure()[self.j] - start) > 0.05:
            self.go(start)
        s = self.s
        win = int(round(s.steady_window / self.g.dt))
        result: dict[str, object] = {}

        def until(log: ArmLog) -> bool:
            x = log.q[-1, self.j]
            v = sign * velocity_of(log.select(slice(-min(len(log), 60), None)), self.j)[-1] \
                if len(log) > 10 else 0.0
            if v > self.vmax:
                result["why"] = f"speed {v:.3f} rad/s above the speed limit"
                return True
            if self._room(x, max(v, 0.0), sign) < 0:
                result["why"] = "reached the end of the travel before equilibrium"
                return True
            if len(log) >= 2 * win:
                a, b = log.select(slice(-2 * win, -win)), log.select(slice(-win, None))
                va, vb = slope(a.t, a.q[:, self.j]), slope(b.t, b.q[:, self.j])
                if abs(vb) > 0.02 and abs(vb - va) <= s.steady_tol * abs(vb):
                    result["steady"] = b
                    return True
            return False

        self.g.set_torque(self._torque_vec(sign * tau))
        log = self.g.run(s.run_timeout, until=until)
        self.g.hold()
        self.g.run(s.settle)
        self._drift(log)
        if "steady" not in result:
            why = result.get("why", "no equilibrium within the run time")
            self.data.rejected.append(f"{sign * tau:+.3f} N·m: {why}")
            return None
        b: ArmLog = result["steady"]  # type: ignore[assignment]
        point = (slope(b.t, b.q[:, self.j]), float(np.mean(self.user_torque(b))))
        self.data.points.append(point)
        return point

    def sweep(self) -> None:
        """Equilibrium runs at torques aimed at ``speeds`` · speed limit, in
        both directions. With no slope yet the first torque exceeds the
        break-away torque by 10 %; a run that overshoots the speed limit or
        runs out of travel is retried with 60 % of the excess (three tries)."""
        fc = {"+": self.data.breakaway["+"], "-": self.data.breakaway["-"]}
        fv_guess = None
        for frac in self.s.speeds:
            target = frac * self.vmax
            for sign, key in ((1.0, "+"), (-1.0, "-")):
                excess = 0.1 * fc[key] + 0.02 if fv_guess is None else fv_guess * target
                for _ in range(3):
                    if self.run_at(min(fc[key] + excess, self.tau_lim), sign) is not None:
                        break
                    excess *= 0.6
                fv_guess = self._slope_so_far() or fv_guess

    def _slope_so_far(self) -> float | None:
        pts = np.array(self.data.points)
        if len(pts) < 2:
            if len(pts) == 1:
                v, tau = pts[0]
                key = "+" if v > 0 else "-"
                return max((abs(tau) - self.data.breakaway[key]) / abs(v), 1e-3)
            return None
        X = np.column_stack([np.sign(pts[:, 0]), pts[:, 0]])
        coef, *_ = np.linalg.lstsq(X, pts[:, 1], rcond=None)
        return float(coef[1]) if coef[1] > 0 else None


def fit_joint(data: JointFrictionData) -> JointFriction:
    """Fig. 2.1's fit of one joint's equilibrium points."""
    pts = np.array(data.points, dtype=float)
    pos, neg = pts[pts[:, 0] > 0], pts[pts[:, 0] < 0]
    if len(pos) < 2 or len(neg) < 2:
        raise InsufficientDataError(f"joint {data.joint + 1}: need >= 2 equilibrium points each way, have "
                                    f"{len(pos)} + {len(neg)} ({'; '.join(data.rejected) or 'no rejects'})",
                                    partial=data)
    X = np.column_stack([np.sign(pts[:, 0]), pts[:, 0], np.ones(len(pts))])
    coef, *_ = np.linalg.lstsq(X, pts[:, 1], rcond=None)
    r = pts[:, 1] - X @ coef
    dof = len(pts) - 3
    s2 = float(r @ r) / dof if dof > 0 else math.nan
    cov = s2 * np.linalg.inv(X.T @ X) if dof > 0 else np.full((3, 3), math.nan)
    lp = np.polyfit(pos[:, 0], pos[:, 1], 1)
    ln = np.polyfit(neg[:, 0], neg[:, 1], 1)
    bp, bn = data.breakaway.get("+", math.nan), data.breakaway.get("-", math.nan)
    return JointFriction(joint=data.joint, fc=float(0.5 * (bp + bn)), fv=float(coef[1]), fc_dynamic=float(coef[0]),
                         offset=float(coef[2]), fv_stderr=float(math.sqrt(cov[1, 1])),
                         fc_dynamic_stderr=float(math.sqrt(cov[0, 0])), breakaway_pos=float(bp),
                         breakaway_neg=float(bn), slope_pos=float(lp[0]), slope_neg=float(ln[0]),
                         intercept_pos=float(lp[1]), intercept_neg=float(ln[1]), points=len(pts))


def measure_joint(arm: ArmInterface, joint: int, *, robot: Robot, config=None, limits: SafetyLimits | None = None,
                  settings: FrictionSettings | None = None, workspace: Workspace | None = None
                  ) -> JointFrictionData:
    """Break-away ramps and the equilibrium sweep of one joint."""
    g = guard(arm, limits)
    ws = workspace or Workspace(robot, limits=g.limits)
    s = settings or FrictionSettings()
    if not 0 <= joint < g.dof:
        raise ValueError(f"joint index {joint} out of range for a {g.dof}-joint arm")
    if config is None:
        if robot.dof != 4:
            raise ValueError("default friction configurations are the 4-DOF arm's; pass config= for another arm")
        config = WAM4_FRICTION_CONFIGS[joint]
    config = np.asarray(config, dtype=float)
    exp = _Experiment(g, ws, joint, config, s)
    try:
        exp.ramp(+1.0)
        exp.ramp(-1.0)
        exp.sweep()
    except IdentificationError as e:
        e.partial = exp.data
        raise
    finally:
        try:
            g.hold()
        except IdentificationError:
            pass
    return exp.data


def identify(arm: ArmInterface, robot: Robot, *, joints=None, limits: SafetyLimits | None = None,
             settings: FrictionSettings | None = None, dead_zone: float | None = None,
             blend: float | None = None, progress=None) -> tuple[FrictionModel, list[JointFrictionData]]:
    """§2.1.3 on every joint (or ``joints``): returns the friction model
    (joints not measured keep the description's values) and the raw data.
    Dead zone and blend default to the description's (thesis: 0.1, 0.5 rad/s)."""
    g = guard(arm, limits)
    ws = Workspace(robot, limits=g.limits)
    joints = list(range(robot.dof)) if joints is None else list(joints)
    fc = np.array([l.coulomb for l in robot.links])
    fv = np.array([l.viscous for l in robot.links])
    fits, datas = [], []
    for j in joints:
        data = measure_joint(g, j, robot=robot, limits=limits, settings=settings, workspace=ws)
        fit = fit_joint(data)
        fc[j], fv[j] = fit.fc, fit.fv
        fits.append(fit)
        datas.append(data)
        if progress is not None:
            progress(1)
    model = FrictionModel(fc=fc, fv=fv, dead_zone=robot.friction_dead_zone if dead_zone is None else dead_zone,
                          blend=robot.friction_blend if blend is None else blend, joints=fits, arm=robot.arm,
                          meta={"joints_measured": [j + 1 for j in joints],
                                "other_joint_drift_rad": [d.other_joint_drift for d in datas],
                                "rejected_runs": {str(d.joint + 1): d.rejected for d in datas}})
    return model, datas


def plot(datas: list[JointFrictionData], model: FrictionModel, path: str | Path) -> Path:
    """Fig. 2.1 per joint: equilibrium points, the fit, the break-away torques."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(datas), figsize=(4.2 * len(datas), 3.6), squeeze=False)
    fits = {f.joint: f for f in model.joints}
    for ax, d in zip(axes[0], datas):
        pts = np.array(d.points).reshape(-1, 2)
        j = d.joint
        if len(pts):
            ax.plot(pts[:, 0], pts[:, 1], "o", label="equilibrium points")
        vmax = float(np.max(np.abs(pts[:, 0]))) if len(pts) else 1.0
        for sgn in (-1.0, 1.0):
            v = sgn * np.linspace(0.0, vmax, 50)[1:]
            f = fits.get(j)
            if f is not None:
                ax.plot(v, sgn * f.fc_dynamic + f.fv * v + f.offset, "-", c="C1",
                        label=f"fit: fv={f.fv:.3f}, fc,dyn={f.fc_dynamic:.3f}" if sgn > 0 else None)
        vv = np.linspace(-vmax, vmax, 401)
        ax.plot(vv, model.torque(np.tile(vv[:, None], (1, len(model.fc))))[:, j], "--", c="C2",
                label="controller model (Fig. 2.2)")
        for key, val in d.breakaway.items():
            ax.axhline(val if key == "+" else -val, ls=":", c="gray")
        ax.set_xlabel("velocity (rad/s)")
        ax.set_ylabel("torque (N·m)")
        ax.set_title(f"joint {j + 1}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


__all__ = ["WAM4_FRICTION_CONFIGS", "FrictionSettings", "JointFrictionData", "JointFriction", "FrictionModel",
           "velocity_of", "breakaway_from_ramp", "joint_travel", "fit_joint", "measure_joint", "identify", "plot"]
