"""The arm as the identification procedures see it: a small protocol
(:class:`ArmInterface`), its in-process implementation on the simulated WAM
(:class:`SimArmInterface`), and the safety layer every procedure drives the
arm through (:class:`GuardedArm`).

The protocol holds only what the thesis's procedures need (§2.1.2 holds,
§2.1.3 constant torques and ramps, §2.4 steps, §3.2.4 excitation): joint
moves, hold, gravity-compensation mode, direct torque, a streamed joint
reference, gains, and the recorded feedback. A bridge to ``wamd`` implements
the same methods over the UDP protocol; nothing in the procedures depends on
the simulator.

Safety (issue 8, item 5): :class:`GuardedArm` refuses any target outside the
joint limits less a margin and any commanded speed above the speed limit,
watches the feedback while the arm runs (measured speed, limit margin,
controller faults), and on any trip or fault puts the arm in hold and raises
with the log recorded so far.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Protocol, runtime_checkable

import numpy as np

import wamctl
import wamctl.sim

from ..sim import SimArm, controller_config
from .errors import ControllerFaultError, SafetyTripError, UnsafeCommandError, describe_faults


# --------------------------------------------------------------------------
# Feedback


AT_REST = 0.05  # rad/s: every joint slower than this, the arm is at rest (a move may start)


@dataclass
class ArmLog:
    """Feedback of a stretch of control ticks, one row per tick.

    ``q`` is what the encoders report (quantised), ``qd`` the controller's
    velocity estimate, ``tau`` the joint torque sent to the motors that tick
    (gravity compensation included). ``truth`` is filled only by a simulator
    (true ``q``, ``qd``); the procedures never read it, the benchmark does.
    """

    t: np.ndarray          # (N,) s
    q: np.ndarray          # (N, n) rad, measured
    qd: np.ndarray         # (N, n) rad/s, estimated
    tau: np.ndarray        # (N, n) N·m, applied
    q_des: np.ndarray      # (N, n) rad
    qd_des: np.ndarray     # (N, n) rad/s
    faults: np.ndarray     # (N,) controller fault bits
    truth: dict[str, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.t)

    @property
    def dof(self) -> int:
        return self.q.shape[1]

    @classmethod
    def empty(cls, n: int) -> "ArmLog":
        z = np.zeros((0, n))
        return cls(np.zeros(0), z, z.copy(), z.copy(), z.copy(), z.copy(), np.zeros(0, dtype=np.uint32))

    @classmethod
    def concat(cls, logs: list["ArmLog"], n: int | None = None) -> "ArmLog":
        logs = [l for l in logs if len(l)]
        if not logs:
            if n is None:
                raise ValueError("concat of no logs needs the dof")
            return cls.empty(n)
        kw = {f.name: np.concatenate([getattr(l, f.name) for l in logs])
              for f in fields(cls) if f.name != "truth"}
        truth = None
        if all(l.truth is not None for l in logs):
            truth = {k: np.concatenate([l.truth[k] for l in logs]) for k in logs[0].truth}
        return cls(**kw, truth=truth)

    def select(self, mask_or_slice) -> "ArmLog":
        kw = {f.name: getattr(self, f.name)[mask_or_slice] for f in fields(self) if f.name != "truth"}
        truth = None if self.truth is None else {k: v[mask_or_slice] for k, v in self.truth.items()}
        return ArmLog(**kw, truth=truth)

    def to_dict(self) -> dict[str, list]:
        """JSON-ready columns (for saving partial data on a fault)."""
        d = {f.name: getattr(self, f.name).tolist() for f in fields(self) if f.name != "truth"}
        if self.truth is not None:
            d["truth"] = {k: v.tolist() for k, v in self.truth.items()}
        return d


# --------------------------------------------------------------------------
# The protocol


@runtime_checkable
class ArmInterface(Protocol):
    """What an identification procedure can do with an arm.

    Commands take effect at the next control tick; :meth:`run` lets the
    control loop run (in simulation: advances it) for a number of seconds and
    returns its feedback. Arrays are per joint, SI units. A refused command
    raises :class:`~.errors.UnsafeCommandError`.
    """

    @property
    def dof(self) -> int: ...
    @property
    def dt(self) -> float: ...              # s, control period
    @property
    def lower(self) -> np.ndarray: ...      # rad, joint limits
    @property
    def upper(self) -> np.ndarray: ...
    @property
    def velocity_limit(self) -> np.ndarray: ...  # rad/s, the controller's per-joint limit
    @property
    def torque_limit(self) -> np.ndarray: ...    # N·m
    @property
    def faults(self) -> int: ...            # latched controller fault bits

    def measure(self) -> np.ndarray: ...     # encoder joint positions (rad)
    def run(self, seconds: float) -> ArmLog: ...
    def move_joints(self, targets, v_max, a_max, blend: bool = True) -> None: ...
    def hold(self) -> None: ...
    def gravity_mode(self) -> None: ...     # gravity (+ friction) compensation only
    def set_torque(self, tau) -> None: ...  # tau + the controller's gravity compensation
    def follow(self, q, qd, qdd) -> ArmLog: ...  # stream a joint reference, one row per tick
    def set_gains(self, kp, ki, kd) -> None: ...  # joint PID gains (eq. 2.24)
    def gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...  # the gains in effect (kp, ki, kd)
    def clear_faults(self) -> None: ...
    def model_gravity(self, q) -> np.ndarray: ...  # the G(q) the controller adds (N·m)


# --------------------------------------------------------------------------
# The simulated arm


class SimArmInterface:
    """:class:`ArmInterface` on :class:`wam_env.sim.SimArm`, in process.

    Everything goes through the compiled controller (``wamctl.Controller``)
    and the disturbance plant, exactly as on the real arm; the simulator's
    true state only reaches :attr:`ArmLog.truth`.

    ``follow`` streams a joint reference in torque mode: each tick the
    torque is the reference's inverse dynamics on the controller's model
    (gravity excluded: the controller adds its own G(q)) plus a PD on the
    encoder position and the controller's velocity estimate. The C++
    controller has no streamed-reference mode; a ``wamd`` bridge would stream
    the same torques over the UDP torque mode.
    """

    def __init__(self, arm=None, *, follow_kp=None, follow_kd=None):
        self.arm = arm if arm is not None else SimArm()
        self._overrides: dict[str, object] = {}
        # Controller::reset() leaves the last tick's measured q in place, so a
        # hold() before the first tick after a reset would hold that stale q
        # (q = 0 for a new controller). A reset already holds where it was
        # reset; until a tick has run, hold() re-resets at the measured q.
        self._fresh = True
        self._model = self.arm.arm_model
        self._data = wamctl.ArmData(self._model)
        # Half of Table B.3: the streamed PD acts on the previous tick's
        # velocity estimate (one tick more lag than the controller's own
        # PID), and at full gain joint 3 went unstable along an excitation.
        g = self.arm.robot.gains
        self.follow_kp = np.asarray(0.5 * g.kp if follow_kp is None else follow_kp, dtype=float)
        self.follow_kd = np.asarray(0.5 * g.kd if follow_kd is None else follow_kd, dtype=float)

    # ---- description
    @property
    def dof(self) -> int:
        return self.arm.dof

    @property
    def dt(self) -> float:
        return self.arm.dt

    @property
    def lower(self) -> np.ndarray:
        return self.arm.robot.lower

    @property
    def upper(self) -> np.ndarray:
        return self.arm.robot.upper

    @property
    def velocity_limit(self) -> np.ndarray:
        return self.arm.robot.velocity_limit

    @property
    def torque_limit(self) -> np.ndarray:
        return np.asarray(self._model.tau_max)

    @property
    def faults(self) -> int:
        return int(self.arm.controller.faults)

    # ---- commands
    def _cmd(self, fn, *args) -> None:
        try:
            fn(*args)
        except wamctl.CommandRefused as e:
            raise UnsafeCommandError(f"the controller refused the command: {e}") from None

    def measure(self) -> np.ndarray:
        return self.arm.plant.measure()

    def move_joints(self, targets, v_max, a_max, blend: bool = True) -> None:
        self._cmd(self.arm.controller.move_joints, targets, v_max, a_max, blend)

    def hold(self) -> None:
        if self._fresh:
            self.arm.controller.reset(self.arm.plant.measure())
        else:
            self._cmd(self.arm.controller.hold)

    def gravity_mode(self) -> None:
        self._cmd(self.arm.controller.gravity_mode)

    def set_torque(self, tau) -> None:
        self._cmd(self.arm.controller.set_torque, tau)

    def clear_faults(self) -> None:
        self.arm.controller.clear_faults()

    def model_gravity(self, q) -> np.ndarray:
        return wamctl.gravity(self._model, self._data, q)

    # ---- reconfiguration (a new controller at the measured position)
    def _rebuild(self) -> None:
        cfg = controller_config(self.arm.robot, self.arm.config, self.arm.resolution)
        for k, v in self._overrides.items():
            setattr(cfg, k, v)
        self.arm.arm_model = self._model
        self.arm.controller = wamctl.Controller(self._model, cfg)
        self.arm.controller.reset(self.arm.plant.measure())
        self._fresh = True

    def set_gains(self, kp, ki, kd) -> None:
        for name, v in (("kp", kp), ("ki", ki), ("kd", kd)):
            v = np.asarray(v, dtype=float)
            if v.shape != (self.dof,) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise UnsafeCommandError(f"gain {name} must be {self.dof} finite non-negative numbers, got {v!r}")
            self._overrides[name] = v
        self._rebuild()

    def gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        g = self.arm.robot.gains
        return tuple(np.asarray(self._overrides.get(k, getattr(g, k)), dtype=float).copy()
                     for k in ("kp", "ki", "kd"))

    def configure(self, **fields_) -> None:
        """Set ControllerConfig fields (e.g. ``fc``, ``fv``,
        ``friction_comp``) and rebuild the controller at the measured
        position, in hold."""
        self._overrides.update(fields_)
        try:
            self._rebuild()
        except (ValueError, TypeError) as e:
            raise UnsafeCommandError(f"bad controller configuration: {e}") from None

    def use_model_urdf(self, urdf_xml: str) -> None:
        """Give the controller a new model (e.g. the identified gravity's
        adjusted URDF, :func:`wam_env.identification.gravity.adjusted_urdf`);
        the plant is unchanged."""
        model = wamctl.ArmModel.from_urdf_xml(urdf_xml)
        if model.dof != self.dof:
            raise UnsafeCommandError(f"the URDF has {model.dof} joints, the arm {self.dof}")
        self._model = model
        self._data = wamctl.ArmData(model)
        self._rebuild()

    # ---- running
    @staticmethod
    def _to_log(d: dict) -> ArmLog:
        return ArmLog(t=d["t"], q=d["q_meas"], qd=d["qd_est"], tau=d["tau"], q_des=d["q_des"],
                      qd_des=d["qd_des"], faults=d["faults"], truth={"q": d["q"], "qd": d["qd"]})

    def run(self, seconds: float) -> ArmLog:
        if not np.isfinite(seconds) or seconds < 0:
            raise UnsafeCommandError(f"run: seconds must be finite and non-negative, got {seconds!r}")
        log = self._to_log(self.arm.run(seconds))
        self._fresh = self._fresh and len(log) == 0
        return log

    def follow(self, q, qd, qdd) -> ArmLog:
        q, qd, qdd = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, qd, qdd))
        if not (q.shape == qd.shape == qdd.shape) or q.shape[1] != self.dof:
            raise UnsafeCommandError(f"follow: q, qd, qdd must all be (ticks, {self.dof}), got "
                                     f"{q.shape}, {qd.shape}, {qdd.shape}")
        c, plant, m, d = self.arm.controller, self.arm.plant, self._model, self._data
        lim = self.torque_limit
        rows = []
        qd_est = np.asarray(c.output["qd"])
        for k in range(len(q)):
            qm = plant.measure()
            ff = wamctl.inverse_dynamics(m, d, q[k], qd[k], qdd[k]) - wamctl.gravity(m, d, q[k])
            tau = ff + self.follow_kp * (q[k] - qm) + self.follow_kd * (qd[k] - qd_est)
            tau = np.clip(tau, -0.95 * lim, 0.95 * lim)
            try:
                c.set_torque(tau)
            except wamctl.CommandRefused:  # a fault is latched: stop streaming
                break
            r = wamctl.sim.run(c, plant, 1)
            self._fresh = False
            rows.append(r)
            qd_est = r["qd_est"][0]
            if r["faults"][0]:
                break
        if not rows:
            return ArmLog.empty(self.dof)
        return self._to_log({k: np.concatenate([r[k] for r in rows]) for k in rows[0]})


# --------------------------------------------------------------------------
# Safety


@dataclass(frozen=True)
class SafetyLimits:
    """Bounds every procedure keeps to (issue 8, item 5).

    speed_limit: commanded joint speed bound (rad/s), scalar or per joint; no
        target, ramp or streamed reference may ask for more.
    accel_limit: joint acceleration of positioning moves (rad/s²).
    joint_margin: targets and references stay this far inside the joint
        limits (rad); feedback inside half the margin, moving outward, trips.
    trip_factor, trip_margin: a measured speed above max(trip_factor ·
        speed_limit, speed_limit + trip_margin) trips (the tracking error of a
        reference at the limit stays well under 25 %; the margin keeps a
        break-away jerk of a very slow move from tripping).
    check_every: how often the feedback is checked (s).
    move_speed, move_accel: positioning moves between experiments (rad/s,
        rad/s²), capped by speed_limit and accel_limit. 0.3 rad/s: with the
        default Kalman velocity estimator, Table B.3's joint-3 gains go into a
        10 Hz limit cycle in 0.6 rad/s moves at some configurations (measured;
        the backward-Euler estimator does not).
    """

    speed_limit: float | tuple[float, ...] = 1.0
    accel_limit: float = 2.0
    joint_margin: float = 0.1
    trip_factor: float = 1.25
    trip_margin: float = 0.1
    check_every: float = 0.05
    move_speed: float = 0.3
    move_accel: float = 1.5

    def __post_init__(self) -> None:
        v = np.atleast_1d(np.asarray(self.speed_limit, dtype=float))
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ValueError(f"speed_limit must be positive, got {self.speed_limit!r}")
        for name in ("accel_limit", "check_every", "move_speed", "move_accel"):
            x = getattr(self, name)
            if not (np.isfinite(x) and x > 0):
                raise ValueError(f"{name} must be positive, got {x!r}")
        if not (np.isfinite(self.joint_margin) and self.joint_margin >= 0):
            raise ValueError(f"joint_margin must be non-negative, got {self.joint_margin!r}")
        if not (np.isfinite(self.trip_margin) and self.trip_margin >= 0):
            raise ValueError(f"trip_margin must be non-negative, got {self.trip_margin!r}")
        if not self.trip_factor >= 1.0:
            raise ValueError(f"trip_factor must be >= 1, got {self.trip_factor!r}")


class GuardedArm:
    """An :class:`ArmInterface` behind :class:`SafetyLimits`.

    Every procedure drives the arm through one of these. Refusals raise
    :class:`UnsafeCommandError` before anything is sent; trips and controller
    faults hold the arm and raise :class:`SafetyTripError` /
    :class:`ControllerFaultError` carrying the log recorded so far.
    """

    def __init__(self, arm: ArmInterface, limits: SafetyLimits | None = None):
        if isinstance(arm, GuardedArm):
            arm = arm.arm
        self.arm = arm
        self.limits = limits or SafetyLimits()
        n = arm.dof
        v = np.broadcast_to(np.asarray(self.limits.speed_limit, dtype=float), (n,)).copy()
        self.speed_limit = np.minimum(v, arm.velocity_limit)
        self.trip_speed = np.maximum(self.limits.trip_factor * self.speed_limit,
                                     self.speed_limit + self.limits.trip_margin)
        m = self.limits.joint_margin
        self.safe_lower = arm.lower + m
        self.safe_upper = arm.upper - m
        if np.any(self.safe_lower >= self.safe_upper):
            raise ValueError(f"joint_margin {m} leaves no room inside the joint limits")

    # passthrough description
    def __getattr__(self, name):
        return getattr(self.arm, name)

    # ---- checks
    def check_targets(self, targets) -> np.ndarray:
        t = np.atleast_2d(np.asarray(targets, dtype=float))
        if t.ndim != 2 or t.shape[1] != self.arm.dof:
            raise UnsafeCommandError(f"targets must be rows of {self.arm.dof} joint angles, got shape {t.shape}")
        if not np.all(np.isfinite(t)):
            raise UnsafeCommandError("a target is NaN or infinite")
        bad = (t < self.safe_lower - 1e-12) | (t > self.safe_upper + 1e-12)
        if np.any(bad):
            k, j = np.argwhere(bad)[0]
            raise UnsafeCommandError(
                f"target {k} joint {j + 1} = {t[k, j]:.4f} rad is outside the joint limits less the "
                f"{self.limits.joint_margin} rad margin [{self.safe_lower[j]:.4f}, {self.safe_upper[j]:.4f}]")
        return t

    def check_speed(self, v, what: str) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        if not np.all(np.isfinite(v)):
            raise UnsafeCommandError(f"{what}: speed is NaN or infinite")
        over = np.abs(v) > self.speed_limit + 1e-12
        if np.any(over):
            j = int(np.argwhere(over.reshape(-1, self.arm.dof))[0][1])
            raise UnsafeCommandError(f"{what}: joint {j + 1} speed {np.max(np.abs(v[..., j])):.3f} rad/s is above "
                                     f"the speed limit {self.speed_limit[j]:.3f} rad/s")
        return v

    # ---- commands
    def move_joints(self, targets, v_max=None, a_max=None, blend: bool = True) -> None:
        t = self.check_targets(targets)
        v = self.speed_limit if v_max is None else np.broadcast_to(np.asarray(v_max, float), (self.arm.dof,))
        a = np.full(self.arm.dof, self.limits.accel_limit) if a_max is None else \
            np.broadcast_to(np.asarray(a_max, float), (self.arm.dof,))
        self.check_speed(v, "joint move")
        if np.any(a > self.limits.accel_limit + 1e-12) or np.any(a <= 0):
            raise UnsafeCommandError(f"joint move: acceleration {a} outside (0, {self.limits.accel_limit}] rad/s²")
        self.arm.move_joints(t, v, a, blend)

    def set_torque(self, tau) -> None:
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.arm.dof,) or not np.all(np.isfinite(tau)):
            raise UnsafeCommandError(f"torque must be {self.arm.dof} finite numbers, got {tau!r}")
        lim = self.arm.torque_limit
        if np.any(np.abs(tau) > lim):
            raise UnsafeCommandError(f"torque {tau} above the joint torque limits {lim}")
        self.arm.set_torque(tau)

    def hold(self) -> None:
        self.arm.hold()

    def gravity_mode(self) -> None:
        self.arm.gravity_mode()

    def set_gains(self, kp, ki, kd) -> None:
        self.arm.set_gains(kp, ki, kd)

    def gains(self):
        return self.arm.gains()

    # ---- running under the monitor
    def _trip(self, log: ArmLog) -> tuple[str, int] | None:
        """(why, fault bits) when the newest feedback must stop the arm."""
        if len(log) == 0:
            return None
        f = int(np.bitwise_or.reduce(log.faults.astype(np.int64)))
        if f:
            return f"controller fault ({describe_faults(f)})", f
        v = log.qd
        over = np.abs(v) > self.trip_speed
        if np.any(over):
            k, j = np.argwhere(over)[0]
            return (f"joint {j + 1} measured speed {v[k, j]:.3f} rad/s above the trip speed {self.trip_speed[j]:.3f} "
                    f"rad/s (speed limit {self.speed_limit[j]:.3f})", 0)
        half = 0.5 * self.limits.joint_margin
        q = log.q[-1]
        out = ((q < self.arm.lower + half) & (v[-1] < -0.05)) | ((q > self.arm.upper - half) & (v[-1] > 0.05))
        if np.any(out):
            j = int(np.argwhere(out)[0][0])
            return f"joint {j + 1} at {q[j]:.4f} rad is moving into its limit margin", 0
        return None

    def _stop(self, why: tuple[str, int], log: ArmLog):
        message, bits = why
        try:
            self.arm.hold()
        except UnsafeCommandError:
            pass  # a latched fault already holds the arm
        if bits:
            raise ControllerFaultError(f"{message}: the arm is holding", bits, partial=log)
        raise SafetyTripError(f"safety trip: {message}; the arm is holding", partial=log)

    def run(self, seconds: float, until: Callable[[ArmLog], bool] | None = None) -> ArmLog:
        """Run for ``seconds`` in chunks of ``check_every``, checking the
        feedback after each; stop early when ``until(log_so_far)`` is true."""
        if not (np.isfinite(seconds) and seconds >= 0):
            raise UnsafeCommandError(f"run: seconds must be finite and non-negative, got {seconds!r}")
        if self.arm.faults:
            raise ControllerFaultError(f"a fault is latched ({describe_faults(self.arm.faults)}): "
                                       "clear it before running a procedure", self.arm.faults)
        ticks = int(round(seconds / self.arm.dt))
        chunk = max(1, int(round(self.limits.check_every / self.arm.dt)))
        logs: list[ArmLog] = []
        done = 0
        while done < ticks:
            k = min(chunk, ticks - done)
            part = self.arm.run(k * self.arm.dt)
            logs.append(part)
            done += k
            why = self._trip(part)
            if why:
                self._stop(why, ArmLog.concat(logs, self.arm.dof))
            if until is not None and until(ArmLog.concat(logs, self.arm.dof)):
                break
        return ArmLog.concat(logs, self.arm.dof)

    def follow(self, q, qd, qdd) -> ArmLog:
        """Stream a sampled reference (rows at the control rate), refusing it
        whole if any row leaves the limits or the speed limit."""
        q = self.check_targets(q)
        qd = self.check_speed(np.atleast_2d(qd), "streamed reference")
        qdd = np.atleast_2d(np.asarray(qdd, dtype=float))
        if not np.all(np.isfinite(qdd)) or qdd.shape != q.shape or qd.shape != q.shape:
            raise UnsafeCommandError("streamed reference: q, qd, qdd must be finite arrays of the same shape")
        if self.arm.faults:
            raise ControllerFaultError("a fault is latched: clear it before streaming", self.arm.faults)
        chunk = max(1, int(round(self.limits.check_every / self.arm.dt)))
        logs: list[ArmLog] = []
        for s in range(0, len(q), chunk):
            part = self.arm.follow(q[s:s + chunk], qd[s:s + chunk], qdd[s:s + chunk])
            logs.append(part)
            why = self._trip(part)
            if why is None and len(part) < len(q[s:s + chunk]):
                why = (f"controller fault ({describe_faults(self.arm.faults)})", self.arm.faults or 1)
            if why:
                self._stop(why, ArmLog.concat(logs, self.arm.dof))
        self.arm.hold()
        # the hold brings the arm to rest along its path; the next move starts
        # at rest (the controller refuses one while a joint still moves)
        self.run(5.0, until=lambda log: len(log) > 0 and float(np.abs(log.qd[-1]).max()) < AT_REST)
        return ArmLog.concat(logs, self.arm.dof)

    def move_and_settle(self, target, settle: float = 0.5, v=None, a=None, timeout: float = 30.0) -> ArmLog:
        """Joint move to ``target`` (within the limits and speed limit), wait
        for the trajectory to end plus ``settle`` seconds of hold. Speed and
        acceleration default to the positioning ones (``move_speed``,
        ``move_accel``)."""
        if v is None:
            v = np.minimum(self.speed_limit, self.limits.move_speed)
        if a is None:
            a = np.full(self.arm.dof, min(self.limits.accel_limit, self.limits.move_accel))
        self.move_joints(target, v, a)
        t = self.check_targets(target)[-1]
        dist = np.abs(t - self.arm.measure())
        vv = self.speed_limit if v is None else np.broadcast_to(np.asarray(v, float), (self.arm.dof,))
        aa = self.limits.accel_limit if a is None else np.broadcast_to(np.asarray(a, float), (self.arm.dof,))
        est = float(np.max(dist / vv + vv / aa)) + settle
        return self.run(min(est, timeout))


def guard(arm: ArmInterface, limits: SafetyLimits | None = None) -> GuardedArm:
    """The arm behind the safety layer (an already guarded arm keeps its
    limits unless new ones are given)."""
    if isinstance(arm, GuardedArm) and limits is None:
        return arm
    return GuardedArm(arm, limits)


__all__ = ["ArmLog", "ArmInterface", "SimArmInterface", "SafetyLimits", "GuardedArm", "guard"]
