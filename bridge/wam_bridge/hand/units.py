"""Counts ↔ radians for the BarrettHand BH8-262, as a configuration dataclass.

The hand speaks encoder counts. Fingers run from 0 (open) to about 17500
counts, about 140° of the inner link; the spread from 0 to about 3150 counts,
180° (barrett_protocol.md §11, IJS ``bh262.h``; thesis §1.3: spread 0 to 180°).
Before the TorqueSwitch breaks away the outer link follows the inner one at
``outer_ratio`` (outer = inner/3, barrett_geometry.md §1.5).

The velocity units of the real-time loop are not documented in the notes
(barrett_protocol.md §14). The defaults follow the BHD driver: a control
velocity byte counts 1/16 encoder count per HCTL-1100 sample (16·32 clocks of a
1.25 MHz clock = 0.4096 ms), times LCVC; a feedback velocity byte counts one
encoder count per 10 ms firmware tick, times LFVC. Check them on a real hand
(drive at a known byte, time a full close) and set them here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .errors import HandCommandRefused
from .protocol import ALL_MOTORS, SPREAD
from wam_description import load

_HCTL_SAMPLE_S = 16 * 32 / 1.25e6   # BHD constants.h: the HCTL-1100 motion-controller sample time


@dataclass(frozen=True)
class HandUnits:
    """Encoder scales of one hand. Safety: ``finger_counts`` and
    ``spread_counts`` are also the position limits the driver enforces."""

    finger_counts: int = 17500                 # fingers closed (IJS bh262.h)
    finger_range_rad: float = math.radians(140.0)  # inner link at finger_counts (description inner_range)
    spread_counts: int = 3150                  # spread at 180° (IJS bh262.h)
    spread_range_rad: float = math.pi          # thesis §1.3
    outer_ratio: float = 1.0 / 3.0             # outer = inner·ratio before breakaway (description outer_ratio)
    # Real-time velocity scales (uncertain, see module docstring): counts/s per unit.
    rt_command_counts_per_s: float = 1.0 / (16.0 * _HCTL_SAMPLE_S)   # ≈ 152.6 counts/s per LCV unit (×LCVC)
    rt_feedback_counts_per_s: float = 100.0                          # per LFV unit (×LFVC)

    def __post_init__(self) -> None:
        for name in ("finger_counts", "spread_counts"):
            if getattr(self, name) <= 0:
                raise HandCommandRefused(f"HandUnits.{name} must be positive")
        for name in ("finger_range_rad", "spread_range_rad", "rt_command_counts_per_s", "rt_feedback_counts_per_s"):
            if not getattr(self, name) > 0:
                raise HandCommandRefused(f"HandUnits.{name} must be positive")

    @classmethod
    def from_description(cls, robot=None, **overrides) -> "HandUnits":
        """Scales whose radian ranges and outer ratio come from the robot
        description (``wam_description.load().hand``)."""
        if robot is None:
            robot = load()
        hand = robot.hand
        kw = dict(finger_range_rad=float(hand.inner_range[1]) - float(hand.inner_range[0]),
                  spread_range_rad=float(hand.spread_range[1]) - float(hand.spread_range[0]),
                  outer_ratio=float(hand.outer_ratio))
        kw.update(overrides)
        return cls(**kw)

    # -- positions ------------------------------------------------------------
    def counts_per_rad(self, motor: int) -> float:
        if motor == SPREAD:
            return self.spread_counts / self.spread_range_rad
        if motor in (1, 2, 3):
            return self.finger_counts / self.finger_range_rad
        raise HandCommandRefused(f"no motor {motor!r}: motors are 1, 2, 3 (fingers) and 4 (spread)")

    def max_counts(self, motor: int) -> int:
        return self.spread_counts if motor == SPREAD else self.finger_counts

    def to_rad(self, motor: int, counts: float) -> float:
        """Inner-link (or spread) angle of a motor position."""
        return float(counts) / self.counts_per_rad(motor)

    def to_counts(self, motor: int, rad: float) -> int:
        """Nearest motor position for an inner-link (or spread) angle."""
        return int(round(float(rad) * self.counts_per_rad(motor)))

    def outer_rad(self, counts: float) -> float:
        """Outer-link angle (relative to the inner link) of an unbroken finger."""
        return self.outer_ratio * self.to_rad(1, counts)

    def positions_to_rad(self, counts: Sequence[float], motors: Sequence[int] = ALL_MOTORS) -> np.ndarray:
        return np.array([self.to_rad(m, c) for m, c in zip(motors, counts, strict=True)])

    def check_counts(self, motor: int, counts: int) -> int:
        """``counts`` if it is a valid target for ``motor``; else refuse."""
        if isinstance(counts, bool) or not isinstance(counts, (int, np.integer)):
            raise HandCommandRefused(f"position of motor {motor} must be integer counts, got {counts!r}")
        hi = self.max_counts(motor)
        if not 0 <= counts <= hi:
            raise HandCommandRefused(f"position {counts} of motor {motor} outside 0..{hi} counts")
        return int(counts)

    # -- real-time velocities -------------------------------------------------
    def velocity_to_byte(self, counts_per_s: float, coefficient: int = 1) -> tuple[int, bool]:
        """Control velocity byte (int8) for ``counts_per_s`` at LCVC
        ``coefficient``, and whether it saturated at ±127."""
        raw = float(counts_per_s) / (self.rt_command_counts_per_s * coefficient)
        b = int(round(raw))
        if b > 127:
            return 127, True
        if b < -127:
            return -127, True
        return b, False

    def byte_to_velocity(self, b: int, coefficient: int = 1) -> float:
        """Counts/s of a control velocity byte (the emulator's reading)."""
        return float(b) * coefficient * self.rt_command_counts_per_s

    def feedback_velocity(self, b: int, coefficient: int = 1) -> float:
        """Counts/s of a feedback velocity byte at LFVC ``coefficient``."""
        return float(b) * coefficient * self.rt_feedback_counts_per_s

    def feedback_velocity_byte(self, counts_per_s: float, coefficient: int = 1) -> int:
        """Feedback velocity byte for ``counts_per_s`` (the emulator's encoding)."""
        return max(-128, min(127, int(round(counts_per_s / (self.rt_feedback_counts_per_s * coefficient)))))
