"""Gain selection (thesis §2.4) and step-response measurement.

§2.4.2 / App. A.3 / App. C.2: with gravity, friction and the other dynamic
terms cancelled, each joint is a double integrator M q̈ = τ under PD control;
critical damping at one natural frequency ω_n for every joint gives
Kp = M ω_n² (eq. 2.32) and Kd = √(4 M Kp) (eq. 2.33), with M the largest
inertia the joint meets. App. C.2 finds those configurations "by
inspection"; :func:`max_inertia` searches any configuration set (a grid of
the distal joints, random samples, the thesis's list), with the inertia of
the description (Pinocchio) or of the identified dynamic parameters.

§2.4.1's manual procedure judges gains by their step response; :func:`step_response`
makes that a measurement on the arm: per joint, a step of the joint's target
(as fast as the speed and acceleration limits allow), then rise time (10-90 %),
overshoot, settling time (2 % band) and steady-state error of the encoder
position, for any gain set; :func:`plot_steps` draws them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .. import thesis
from wam_bridge.arm import ArmInterface, ArmLog
from wam_description import Robot
from .result_file import save_figure
from .errors import ControllerFaultError, IdentificationError, SafetyTripError, UnsafeCommandError
from .safety import SafetyLimits, guard
from .workspace import Workspace


# --------------------------------------------------------------------------
# Maximum inertia (eq. 2.36 generalised) and eqs. 2.32-2.33


def configuration_set(robot: Robot, kind: str = "grid", *, count: int = 2000, step: float = 0.2,
                      rng: int | None = 0) -> np.ndarray:
    """Configurations over which to search for the maximum inertia.

    grid:   every joint but the first on a grid of ``step`` rad over its
            limits (joint j's inertia M_jj depends only on joints j+1..n, and
            joint 1 enters none of them);
    random: ``count`` uniform samples within the limits;
    thesis: App. C.2's configurations ``qs`` (4-DOF only).
    """
    lo, hi = robot.lower, robot.upper
    if kind == "grid":
        axes = [np.array([0.0])] + [np.arange(lo[j], hi[j] + 1e-9, step) for j in range(1, robot.dof)]
        if math.prod(len(a) for a in axes) > 2_000_000:
            raise ValueError("grid too fine: use a larger step or kind='random'")
        return np.array(list(itertools.product(*axes)))
    if kind == "random":
        return np.random.default_rng(rng).uniform(lo, hi, (count, robot.dof))
    if kind == "thesis":
        if robot.dof != 4:
            raise ValueError("App. C.2's configurations are for the 4-DOF arm")
        return thesis.THESIS_C2_CONFIGS[:, :4].copy()
    raise ValueError(f"configuration set kind must be 'grid', 'random' or 'thesis', got {kind!r}")


def max_inertia(configs: Iterable, inertia: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(M_max, argmax): the largest M_jj(q) over ``configs`` per joint and the
    configuration (rows) where each is reached. ``inertia(q)`` is M(q),
    e.g. ``Kinematics().mass_matrix`` or an identified model's."""
    best, arg = None, None
    for q in configs:
        q = np.asarray(q, dtype=float)
        d = np.diag(inertia(q))
        if best is None:
            best, arg = d.copy(), np.tile(q, (len(d), 1))
            continue
        better = d > best
        best[better] = d[better]
        arg[better] = q
    if best is None:
        raise ValueError("max_inertia needs at least one configuration")
    return best, arg


def critically_damped_gains(M, *, kp1: float | None = None, wn: float | None = None) -> thesis.InertiaGains:
    """Eqs. 2.32-2.33 with one ω_n for all joints, fixed either by joint 1's
    Kp (§2.4.2, App. C.2 ``getGains``) or given directly."""
    M = np.asarray(M, dtype=float)
    if (kp1 is None) == (wn is None):
        raise ValueError("give exactly one of kp1 and wn")
    if wn is not None:
        if wn <= 0:
            raise ValueError(f"wn must be positive, got {wn}")
        kp1 = float(M[0] * wn * wn)
    return thesis.gains_from_inertia(M, kp1)


# --------------------------------------------------------------------------
# Step response


@dataclass
class StepMetrics:
    """Response of one joint to a step of its target (times from the command)."""

    joint: int                 # index from 0
    amplitude: float           # rad, signed
    rise_time: float           # s, 10 % to 90 % of the step
    overshoot: float           # fraction of |amplitude| past the target
    settling_time: float       # s until it stays within the band (inf: never)
    steady_state_error: float  # rad, mean (q - target) over the last `tail` s
    peak_time: float           # s, to the largest excursion
    band: float                # the settling band, fraction of |amplitude|
    reference_time: float      # s, duration of the commanded (rate-limited) step
    stable: bool = True        # False: the gains tripped the safety monitor or faulted
    note: str = ""

    def as_dict(self) -> dict:
        return asdict(self)


def step_metrics(t: np.ndarray, y: np.ndarray, y0: float, target: float, *, t0: float = 0.0,
                 band: float = 0.02, tail: float = 0.5, reference_time: float = 0.0, joint: int = 0) -> StepMetrics:
    """Rise time, overshoot, settling time and steady-state error of a step
    from y0 to target starting at t0 (signals sampled at t)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    A = target - y0
    if A == 0 or len(t) < 3:
        raise ValueError("a step needs a non-zero amplitude and a signal")
    x = (y - y0) / A  # normalised: 0 -> 1
    after = t >= t0
    tt, xx = t[after] - t0, x[after]

    def first_cross(level: float) -> float:
        idx = np.nonzero(xx >= level)[0]
        if len(idx) == 0:
            return math.inf
        k = idx[0]
        if k == 0:
            return float(tt[0])
        return float(np.interp(level, [xx[k - 1], xx[k]], [tt[k - 1], tt[k]]))

    rise = first_cross(0.9) - first_cross(0.1)
    peak = int(np.argmax(xx))
    overshoot = max(0.0, float(xx[peak]) - 1.0)
    outside = np.nonzero(np.abs(xx - 1.0) > band)[0]
    if len(outside) == 0:
        settle = 0.0
    elif outside[-1] == len(xx) - 1:
        settle = math.inf
    else:
        settle = float(tt[outside[-1] + 1])
    last = tt >= tt[-1] - tail
    sse = float(np.mean(y[after][last] - target))
    return StepMetrics(joint=joint, amplitude=float(A), rise_time=rise, overshoot=overshoot, settling_time=settle,
                       steady_state_error=sse, peak_time=float(tt[peak]), band=band,
                       reference_time=reference_time)


#: Base configuration of the step tests: shoulder forward, elbow bent (away
#: from the table, bodies clear, every joint well loaded).
WAM4_STEP_BASE = np.array([0.0, 0.6, 0.0, 1.6])


def step_response(arm: ArmInterface, joint: int, *, gains: tuple | None = None, amplitude: float = 0.05,
                  base=None, duration: float = 2.0, accel: float | None = None, speed_fraction: float = 0.8,
                  limits: SafetyLimits | None = None, workspace: Workspace | None = None
                  ) -> tuple[StepMetrics, ArmLog]:
    """Step joint ``joint`` by ``amplitude`` rad from ``base`` and record
    ``duration`` s, under the gain set ``gains`` = (kp, ki, kd) (None: the
    gains in effect).

    The arm is positioned with the gains in effect; the candidate gains are
    switched in at the base, held for 0.5 s, stepped, and the original gains
    are restored afterwards, also when the candidate gains trip the safety
    monitor or fault the controller: that result is returned with
    ``stable=False`` rather than raised, so any gain set can be measured.

    The step is the controller's trapezoid at ``speed_fraction`` of the speed
    limit (the rest is room for the joint's velocity overshoot under the trip
    speed) and ``accel`` (default: the guard's acceleration limit): the
    steepest step the safety limits allow. Its own duration is reported as
    ``reference_time``; rise and settling times include it.
    """
    g = guard(arm, limits)
    ws = workspace or Workspace(limits=g.limits)
    base = np.asarray(WAM4_STEP_BASE if base is None else base, dtype=float)
    target = base.copy()
    target[joint] += amplitude
    for q in (base, target):
        why = ws.why_not(q)
        if why:
            raise UnsafeCommandError(f"step configuration {np.round(q, 3)} is not usable: {why}")
    for wp in ws.transit(g.measure(), base):
        g.move_and_settle(wp, settle=1.0)
    a = g.limits.accel_limit if accel is None else accel
    v = speed_fraction * g.speed_limit
    d, vj = abs(amplitude), v[joint]
    t_ref = 2 * math.sqrt(d / a) if d < vj * vj / a else d / vj + vj / a
    original = g.gains()
    try:
        if gains is not None:
            g.set_gains(*gains)
        g.run(0.5)
        y0 = float(g.measure()[joint])
        g.move_joints(target, v, np.full(g.dof, a))
        log = g.run(duration)
    except (SafetyTripError, ControllerFaultError) as e:
        log = e.partial if isinstance(e.partial, ArmLog) else ArmLog.empty(g.dof)
        nan = math.nan
        m = StepMetrics(joint=joint, amplitude=float(amplitude), rise_time=nan, overshoot=nan, settling_time=nan,
                        steady_state_error=nan, peak_time=nan, band=0.02, reference_time=t_ref, stable=False,
                        note=str(e))
        g.clear_faults()
        g.set_gains(*original)
        g.run(1.0)
        return m, log
    if gains is not None:
        g.set_gains(*original)
    t_cmd = log.t[0] - g.dt
    m = step_metrics(log.t, log.q[:, joint], y0, float(target[joint]), t0=t_cmd, reference_time=t_ref, joint=joint)
    return m, log


def step_report(arm: ArmInterface, gains: tuple | None = None, *, joints=None, amplitude: float = 0.05,
                base=None, duration: float = 2.0, accel: float | None = None, limits: SafetyLimits | None = None,
                progress=None) -> tuple[list[StepMetrics], list[ArmLog]]:
    """Step every joint (or ``joints``) under the gain set ``gains`` = (kp, ki,
    kd) (None: the controller's current gains)."""
    g = guard(arm, limits)
    ws = Workspace(limits=g.limits)
    joints = list(range(g.dof)) if joints is None else list(joints)
    results, logs = [], []
    try:
        for j in joints:
            m, log = step_response(g, j, gains=gains, amplitude=amplitude, base=base, duration=duration,
                                   accel=accel, workspace=ws)
            results.append(m)
            logs.append(log)
            if progress is not None:
                progress(1)
    except IdentificationError as e:
        e.partial = {"metrics": results, "logs": logs, "failed": e.partial}
        raise
    return results, logs


def format_table(results: list[StepMetrics], title: str = "") -> str:
    rows = [title] if title else []
    rows.append(f"{'joint':>5} {'step rad':>9} {'rise s':>8} {'overshoot %':>12} {'settle s':>9} {'ss err rad':>11}")
    for m in results:
        if not m.stable:
            rows.append(f"{m.joint + 1:>5} {m.amplitude:>9.3f}   UNSTABLE: {m.note}")
            continue
        rows.append(f"{m.joint + 1:>5} {m.amplitude:>9.3f} {m.rise_time:>8.3f} {100 * m.overshoot:>12.2f} "
                    f"{m.settling_time:>9.3f} {m.steady_state_error:>11.2e}")
    return "\n".join(rows)


def plot_steps(sets: dict[str, tuple[list[StepMetrics], list[ArmLog]]], path: str | Path) -> Path:
    """One panel per joint; one curve per gain set (normalised position)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    joints = sorted({m.joint for ms, _ in sets.values() for m in ms})
    fig, axes = plt.subplots(1, len(joints), figsize=(4.0 * len(joints), 3.4), squeeze=False)
    for name, (ms, logs) in sets.items():
        for m, log in zip(ms, logs):
            if not len(log):
                continue
            ax = axes[0][joints.index(m.joint)]
            t = log.t - log.t[0]
            y0 = log.q[0, m.joint]
            label = (f"{name}: rise {m.rise_time:.3f} s, OS {100 * m.overshoot:.1f} %, "
                     f"settle {m.settling_time:.2f} s") if m.stable else f"{name}: UNSTABLE (tripped)"
            ax.plot(t, (log.q[:, m.joint] - y0) / m.amplitude, label=label)
    for j, ax in zip(joints, axes[0]):
        ax.axhspan(0.98, 1.02, color="gray", alpha=0.2)
        ax.set_title(f"joint {j + 1}")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("(q - q0) / step")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    return save_figure(fig, path)


__all__ = ["configuration_set", "max_inertia", "critically_damped_gains", "StepMetrics", "step_metrics",
           "WAM4_STEP_BASE", "step_response", "step_report", "format_table", "plot_steps"]
