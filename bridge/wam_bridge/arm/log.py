"""The feedback of a stretch of control ticks, as every arm returns it."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


@dataclass
class ArmLog:
    """Feedback of a stretch of control ticks, one row per tick.

    ``q`` is what the encoders report (quantised), ``qd`` the controller's
    velocity estimate, ``tau`` the joint torque sent to the motors that tick
    (gravity compensation included), ``mode`` the controller's mode of the
    tick (``wamctl.Mode``), ``faults`` its fault bits (the controller's bits
    0-4, wamd's and the safety module's from bit 8:
    ``udp_protocol.CONTROLLER_FAULTS``). ``truth`` is filled only by a
    simulator (true ``q``, ``qd``); procedures never read it, benchmarks do.
    """

    t: np.ndarray          # (N,) s, the arm's clock
    q: np.ndarray          # (N, n) rad, measured
    qd: np.ndarray         # (N, n) rad/s, estimated
    tau: np.ndarray        # (N, n) N·m, applied
    q_des: np.ndarray      # (N, n) rad
    qd_des: np.ndarray     # (N, n) rad/s
    faults: np.ndarray     # (N,) fault bits
    block: np.ndarray      # (N,) control-cycle count (B.4.2)
    mode: np.ndarray       # (N,) wamctl.Mode
    truth: dict[str, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.t)

    @property
    def dof(self) -> int:
        return self.q.shape[1]

    @classmethod
    def empty(cls, n: int) -> "ArmLog":
        z = np.zeros((0, n))
        i = np.zeros(0, dtype=np.int64)
        return cls(np.zeros(0), z, z.copy(), z.copy(), z.copy(), z.copy(), np.zeros(0, dtype=np.uint32), i, i.copy())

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
