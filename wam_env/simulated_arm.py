"""The simulated WAM behind the arm contract
(:class:`wam_bridge.arm.ArmInterface`): the same methods, errors and
feedback as the arm behind ``wamd`` (:class:`wam_bridge.arm.WamdArm`), in
process on :class:`wam_env.sim.SimArm`.
"""

from __future__ import annotations

import numpy as np

import wamctl
import wamctl.sim
from wam_bridge.arm import ArmLog, Arrival, move_to
from wam_bridge.errors import CommandRefusedError

from .sim import SimArm, controller_config


class SimulatedArm:
    """:class:`wam_bridge.arm.ArmInterface` on :class:`wam_env.sim.SimArm`, in process.

    Everything goes through the compiled controller (``wamctl.Controller``)
    and the disturbance plant, exactly as on the real arm; the simulator's
    true state only reaches :attr:`ArmLog.truth`.

    ``follow`` streams a joint reference in torque mode: each tick the
    torque is the reference's inverse dynamics on the controller's model
    (gravity excluded: the controller adds its own G(q)) plus a PD on the
    encoder position and the controller's velocity estimate (the C++
    controller has no streamed-reference mode). :class:`~wam_bridge.arm.WamdArm`
    streams joint-impedance packets instead, whose PD acts inside wamd's loop.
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
            raise CommandRefusedError(f"the controller refused the command: {e}") from None

    def measure(self) -> np.ndarray:
        return self.arm.plant.measure()

    def move_joints(self, targets, v_max, a_max, blend: bool = True) -> None:
        self._cmd(self.arm.controller.move_joints, targets, v_max, a_max, blend)

    def move_to(self, q, v_max, a_max, arrival: Arrival | None = None) -> ArmLog:
        """Joint move to ``q``, returning once the arm is there and still
        (:func:`wam_bridge.arm.move_to`)."""
        return move_to(self, q, v_max, a_max, arrival)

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
        """Joint PID gains (eq. 2.24); refused, the gains in effect kept,
        when one is above the controller's maximum (kp_max, ki_max, kd_max:
        4 × Table B.3 by default, as wamd refuses them)."""
        before = dict(self._overrides)
        for name, v in (("kp", kp), ("ki", ki), ("kd", kd)):
            v = np.asarray(v, dtype=float)
            if v.shape != (self.dof,) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise CommandRefusedError(f"gain {name} must be {self.dof} finite non-negative numbers, got {v!r}")
            self._overrides[name] = v
        try:
            self._rebuild()
        except ValueError as e:
            self._overrides = before
            self._rebuild()
            raise CommandRefusedError(f"the controller refused the gains: {e}") from None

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
            raise CommandRefusedError(f"bad controller configuration: {e}") from None

    def use_model_urdf(self, urdf_xml: str) -> None:
        """Give the controller a new model (e.g. the identified gravity's
        adjusted URDF, :func:`wam_env.identification.gravity.adjusted_urdf`);
        the plant is unchanged."""
        model = wamctl.ArmModel.from_urdf_xml(urdf_xml)
        if model.dof != self.dof:
            raise CommandRefusedError(f"the URDF has {model.dof} joints, the arm {self.dof}")
        self._model = model
        self._data = wamctl.ArmData(model)
        self._rebuild()

    # ---- running
    @staticmethod
    def _to_log(d: dict) -> ArmLog:
        return ArmLog(t=d["t"], q=d["q_meas"], qd=d["qd_est"], tau=d["tau"], q_des=d["q_des"],
                      qd_des=d["qd_des"], faults=d["faults"], block=np.asarray(d["block"], dtype=np.int64),
                      mode=np.asarray(d["mode"], dtype=np.int64), truth={"q": d["q"], "qd": d["qd"]})

    def run(self, seconds: float) -> ArmLog:
        if not np.isfinite(seconds) or seconds < 0:
            raise CommandRefusedError(f"run: seconds must be finite and non-negative, got {seconds!r}")
        log = self._to_log(self.arm.run(seconds))
        self._fresh = self._fresh and len(log) == 0
        return log

    def follow(self, q, qd, qdd) -> ArmLog:
        q, qd, qdd = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, qd, qdd))
        if not (q.shape == qd.shape == qdd.shape) or q.shape[1] != self.dof:
            raise CommandRefusedError(f"follow: q, qd, qdd must all be (ticks, {self.dof}), got "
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


__all__ = ["SimulatedArm"]
