"""The safety layer every identification procedure drives the arm through
(issue 8, item 5): :class:`GuardedArm` refuses any target outside the joint
limits less a margin and any commanded speed above the speed limit, watches
the feedback while the arm runs (measured speed, limit margin, faults), and
on any trip or fault puts the arm in hold and raises with the log recorded
so far. The arm is any :class:`wam_bridge.arm.ArmInterface`: the simulated
WAM in process (:class:`wam_env.simulated_arm.SimulatedArm`) or the WAM
behind ``wamd`` (:class:`wam_bridge.arm.WamdArm`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from wam_bridge.arm import ArmInterface, ArmLog, Arrival, move_to
from wam_bridge.errors import CommandRefusedError
from wam_bridge.udp_protocol import describe_faults

from .errors import ControllerFaultError, SafetyTripError, UnsafeCommandError

AT_REST = 0.05  # rad/s: every joint slower than this, the arm is at rest (a move may start)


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

    def move_to(self, q, v_max=None, a_max=None, arrival: Arrival | None = None) -> ArmLog:
        """A checked joint move, then its feedback (under the monitor) until
        it arrives (:func:`wam_bridge.arm.move_to`)."""
        v = self.speed_limit if v_max is None else v_max
        a = self.limits.accel_limit if a_max is None else a_max
        return move_to(self, q, v, a, arrival)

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
        except CommandRefusedError:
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


__all__ = ["SafetyLimits", "GuardedArm", "guard", "AT_REST"]
