"""The arm half of the calibration procedure (§3.2.3): move the WAM to each
configuration of the design and return once it is there and still, so that
:class:`~.sources.NatNetCalibrationSource` can read the markers. The arm is
any :class:`wam_bridge.arm.ArmInterface` (on the robot: a
:class:`~wam_bridge.arm.WamdArm`, whose moves are the thesis's joint-move
packets, B.4.1); arrival is the arm contract's (:func:`wam_bridge.arm.move_to`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wam_bridge.arm import ArmInterface, Arrival
from wam_bridge.errors import ArmFaultError, ArrivalError, CommandRefusedError

from .errors import CalibrationSourceError


@dataclass(frozen=True)
class ArmMoveConfig:
    """Speeds of the calibration moves and when a configuration counts as reached."""

    speed: float = 1.0          # rad/s, max joint speed
    accel: float = 3.0          # rad/s²
    # the joints move together (a synchronised trapezoid), so a long move of
    # several joints is slowed until Σ|q̇_i| · reach ≤ max_tool_speed: the
    # elbow and the tool stay well below the safety module's VL2 (2 m/s)
    max_tool_speed: float = 1.0  # m/s
    reach: float = 1.0           # m, shoulder to tool of the stretched 4-DOF arm (upper bound)
    # every joint within 3 mrad and slower than 0.02 rad/s; a move fails when
    # neither its plan nor the arm advanced for 20 s of the arm's clock
    arrival: Arrival = field(default_factory=lambda: Arrival(tolerance=0.003, still=0.02, stall_s=20.0,
                                                             max_s=120.0))


class ArmMover:
    """``mover(q)``: move ``arm`` to ``q`` and block until it is there and
    still. :class:`CalibrationSourceError` if the arm refuses the move (the
    reason named), stops on a fault, or does not arrive."""

    def __init__(self, arm: ArmInterface, config: ArmMoveConfig | None = None):
        self.arm = arm
        self.config = config or ArmMoveConfig()

    def __call__(self, q: np.ndarray) -> None:
        c = self.config
        q = np.asarray(q, dtype=float)
        n = len(q)
        speed = c.speed
        dq = np.abs(q - self.arm.measure()[:n])
        if dq.max() > 1e-9:
            speed = min(speed, c.max_tool_speed / (c.reach * dq.sum() / dq.max()))
        try:
            self.arm.move_to(q, [speed] * n, [c.accel] * n, c.arrival)
        except (CommandRefusedError, ArmFaultError, ArrivalError) as e:
            raise CalibrationSourceError(f"calibration move to {np.round(q, 4).tolist()}: {e}") from e
