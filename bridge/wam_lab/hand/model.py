"""The simulated hand under the emulated firmware: the plant.

:class:`HandModel` is the seam: the firmware (:mod:`.firmware`) turns commands
into per-motor velocity setpoints and torque limits, the model moves the four
motors and reports positions, velocities, stall and strain. A MuJoCo hand can
implement the same interface (map the setpoints to velocity actuators, read
the joint positions back through ``units``, strain from the actuator force).

:class:`KinematicHandModel` is the built-in plant (barrett_geometry.md §1.5):

* each motor follows its velocity setpoint with a first-order lag (the hand
  "uses a proportional gain on the joint velocities", thesis §2.6);
* a finger's inner link is ``units.to_rad(counts)``, its outer link
  ``outer_ratio`` × inner (outer = inner/3) until the TorqueSwitch breaks away;
* contact: an obstacle angle per finger stops the inner link; the motor winds
  the drive up over ``contact_compliance_counts`` to full torque; at
  ``breakaway_torque`` the clutch slips and the outer link keeps closing at
  (1 + ratio) × the motor rate (LB: outer = motor·(1/125 + 1/375) − inner) until
  it meets its own limit or obstacle; the motor stalls where the load torque
  reaches its torque limit (MT);
* strain rises with the load torque on each finger (the spread has no gauge,
  thesis fn. 15). The fingers are not back-drivable, so a stalled or idle
  motor stays where it is.

Everything is a pure function of the motor position and the obstacles (no
hysteresis): reopening a broken-away finger first opens the outer link back
to the coupled ratio, then both links together.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field, replace
from typing import Sequence


from wam_bridge.hand.protocol import SPREAD
from wam_bridge.hand.units import HandUnits

from ..errors import EmulatorError


@dataclass(frozen=True)
class PlantState:
    """A snapshot of the simulated hand (motor order 1, 2, 3, 4)."""

    counts: tuple[float, float, float, float]        # motor positions
    velocity: tuple[float, float, float, float]      # counts/s
    torque: tuple[float, float, float, float]        # load torque, fraction of full motor torque
    stalled: tuple[bool, bool, bool, bool]           # pushing against a limit it cannot pass
    strain: tuple[int, int, int, int]                # raw gauge 0..255
    inner_rad: tuple[float, float, float]
    outer_rad: tuple[float, float, float]            # relative to the inner link
    spread_rad: float
    breakaway_counts: tuple[float | None, float | None, float | None]  # motor position where the clutch slipped


class HandModel(abc.ABC):
    """The plant the emulated firmware drives."""

    units: HandUnits

    @abc.abstractmethod
    def step(self, dt: float, velocity: Sequence[float], torque_limit: Sequence[float],
             time_constant: Sequence[float] | None = None) -> None:
        """Advance ``dt`` simulated seconds with per-motor velocity setpoints
        (counts/s), torque limits (fraction of full torque, 0..1) and velocity
        loop time constants (s; None = the model's own)."""

    @abc.abstractmethod
    def state(self) -> PlantState: ...

    @abc.abstractmethod
    def set_counts(self, counts: Sequence[float]) -> None:
        """Place the motors (no dynamics)."""

    def at_rest(self) -> bool:
        """True if nothing moves (lets the firmware skip stepping while idle)."""
        return all(abs(v) < 1e-9 for v in self.state().velocity)


@dataclass(frozen=True)
class KinematicHandConfig:
    """Parameters of :class:`KinematicHandModel`. Angles in radians."""

    units: HandUnits = field(default_factory=HandUnits)
    outer_limit_rad: float = math.radians(48.0)      # tip range (barrett_geometry.md §1.5: 78000 counts = 48°)
    inner_obstacle_rad: tuple[float | None, float | None, float | None] = (None, None, None)
    outer_obstacle_rad: tuple[float | None, float | None, float | None] = (None, None, None)
    contact_compliance_counts: float = 200.0         # motor counts from touch to full torque (chosen)
    breakaway_torque: float = 0.5                    # clutch slip torque, fraction of full (GI breakAwayTorque 0.5)
    velocity_time_constant_s: float = 0.003          # velocity loop lag (chosen: a small, fast motor)
    strain_offset: float = 20.0                      # raw gauge value with no load (chosen)
    strain_full_scale: float = 200.0                 # raw gauge rise at full motor torque (chosen)
    initial_counts: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    max_step_s: float = 0.002                        # integration sub-step

    def __post_init__(self) -> None:
        if len(self.inner_obstacle_rad) != 3 or len(self.outer_obstacle_rad) != 3:
            raise EmulatorError("obstacles are given per finger: three values (None = no obstacle)")
        for name in ("contact_compliance_counts", "velocity_time_constant_s", "max_step_s", "outer_limit_rad"):
            if not getattr(self, name) > 0:
                raise EmulatorError(f"KinematicHandConfig.{name} must be positive")
        if not 0 < self.breakaway_torque:
            raise EmulatorError("KinematicHandConfig.breakaway_torque must be positive")
        if len(self.initial_counts) != 4:
            raise EmulatorError("initial_counts holds four motor positions")

    @classmethod
    def from_description(cls, robot=None, **overrides) -> "KinematicHandConfig":
        """Units and the outer/inner coupling from ``wam_description.load().hand``."""
        units = overrides.pop("units", None) or HandUnits.from_description(robot)
        return cls(units=units, **overrides)


class KinematicHandModel(HandModel):
    """The built-in plant (see the module docstring)."""

    def __init__(self, config: KinematicHandConfig | None = None) -> None:
        self.config = config or KinematicHandConfig()
        self.units = self.config.units
        self._p = [float(c) for c in self.config.initial_counts]
        self._v = [0.0] * 4
        self._stalled = [False] * 4
        self._torque_limit = [1.0] * 4

    # -- obstacles ------------------------------------------------------------
    def set_obstacle(self, finger: int, inner_rad: float | None, outer_rad: float | None = None) -> None:
        """Place (or with None remove) the obstacle that stops finger ``finger``'s
        inner link at ``inner_rad`` (and optionally its tip at ``outer_rad``)."""
        if finger not in (1, 2, 3):
            raise EmulatorError(f"finger must be 1, 2 or 3, got {finger!r}")
        inner = list(self.config.inner_obstacle_rad)
        outer = list(self.config.outer_obstacle_rad)
        inner[finger - 1] = inner_rad
        outer[finger - 1] = outer_rad
        self.config = replace(self.config, inner_obstacle_rad=tuple(inner), outer_obstacle_rad=tuple(outer))

    # -- finger mechanics (pure functions of the motor position) ---------------
    def _finger_geometry(self, f: int):
        c = self.config
        k = 1.0 / self.units.counts_per_rad(1)               # rad of the inner link per count
        r = self.units.outer_ratio
        ob_in = c.inner_obstacle_rad[f]
        ob_out = c.outer_obstacle_rad[f]
        inner_block = min(self.units.finger_range_rad, ob_in if ob_in is not None else math.inf)
        outer_block = min(c.outer_limit_rad, ob_out if ob_out is not None else math.inf)
        p_ci = inner_block / k                                 # inner link touches
        p_co = outer_block / (r * k)                           # tip touches while still coupled
        kc = 1.0 / c.contact_compliance_counts                 # torque per count of wind-up
        return k, r, inner_block, outer_block, p_ci, p_co, kc

    def finger_links(self, f: int, p: float) -> tuple[float, float, float, float | None]:
        """(inner rad, outer rad, load torque, breakaway counts) of finger index
        ``f`` (0..2) at motor position ``p``."""
        k, r, ib, ob, p_ci, p_co, kc = self._finger_geometry(f)
        tb = self.config.breakaway_torque
        if p <= min(p_ci, p_co):
            return k * p, r * k * p, 0.0, None
        if p_co <= p_ci:                     # the tip meets the obstacle first: no breakaway
            return k * p_co, r * k * p_co, kc * (p - p_co), None
        p_a = p_ci + tb / kc                 # drive wound up to the breakaway torque
        if p <= p_a:
            return ib, r * ib, kc * (p - p_ci), None
        p_b = p_a + max(0.0, ob - r * ib) / ((1.0 + r) * k)   # tip reaches its limit/obstacle
        if p <= p_b:
            return ib, r * ib + (1.0 + r) * k * (p - p_a), tb, p_a
        return ib, max(ob, r * ib), tb + kc * (p - p_b), p_a

    def _finger_stall(self, f: int, tau: float) -> float:
        """Motor position where finger ``f``'s load torque reaches ``tau``."""
        k, r, ib, ob, p_ci, p_co, kc = self._finger_geometry(f)
        tb = self.config.breakaway_torque
        if p_co <= p_ci:
            return p_co + tau / kc
        if tau <= tb:
            return p_ci + tau / kc
        p_a = p_ci + tb / kc
        p_b = p_a + max(0.0, ob - r * ib) / ((1.0 + r) * k)
        return p_b + (tau - tb) / kc

    def _upper(self, m: int) -> float:
        if m == SPREAD - 1:
            return float(self.units.spread_counts)
        return self._finger_stall(m, self._torque_limit[m])

    # -- HandModel --------------------------------------------------------------
    def step(self, dt: float, velocity: Sequence[float], torque_limit: Sequence[float],
             time_constant: Sequence[float] | None = None) -> None:
        if dt <= 0:
            return
        tau_v = time_constant if time_constant is not None else [self.config.velocity_time_constant_s] * 4
        self._torque_limit = [min(1.0, max(0.0, float(t))) for t in torque_limit]
        n = max(1, int(math.ceil(dt / self.config.max_step_s)))
        h = dt / n
        uppers = [self._upper(m) for m in range(4)]
        alphas = [1.0 - math.exp(-h / max(1e-6, tv)) if tv > 0 else 0.0 for tv in tau_v]
        for _ in range(n):
            for m in range(4):
                vs = float(velocity[m])
                v = self._v[m] + (vs - self._v[m]) * alphas[m]
                if vs == 0.0 and abs(v) < 1e-3:
                    v = 0.0          # settled: lets the firmware stop stepping an idle hand
                p = self._p[m]
                p_new = p + v * h
                hi = uppers[m]
                stalled = False
                if v > 0 and p_new > hi:
                    # Blocked: a non-back-drivable finger already past the limit stays put.
                    p_new = max(p, hi) if p > hi else hi
                    v = 0.0
                    stalled = vs > 0
                elif v < 0 and p_new < 0.0:
                    p_new = min(p, 0.0) if p < 0.0 else 0.0
                    v = 0.0
                    stalled = vs < 0
                elif v == 0.0 and ((vs > 0 and p >= hi) or (vs < 0 and p <= 0.0)):
                    stalled = True
                self._p[m], self._v[m], self._stalled[m] = p_new, v, stalled

    def state(self) -> PlantState:
        c = self.config
        inner, outer, torque, brk = [], [], [], []
        for f in range(3):
            i, o, t, b = self.finger_links(f, self._p[f])
            inner.append(i)
            outer.append(o)
            torque.append(min(t, 1.0))
            brk.append(b)
        spread_torque = 1.0 if self._stalled[3] else 0.0
        strain = [int(round(min(255.0, max(0.0, c.strain_offset + c.strain_full_scale * t)))) for t in torque]
        strain.append(int(round(c.strain_offset)))
        return PlantState(
            counts=tuple(self._p), velocity=tuple(self._v), torque=(*torque, spread_torque),
            stalled=tuple(self._stalled), strain=tuple(strain), inner_rad=tuple(inner),
            outer_rad=tuple(outer), spread_rad=self.units.to_rad(SPREAD, self._p[3]),
            breakaway_counts=tuple(brk))

    def set_counts(self, counts: Sequence[float]) -> None:
        if len(counts) != 4:
            raise EmulatorError("set_counts takes four motor positions")
        self._p = [float(c) for c in counts]
        self._v = [0.0] * 4

    def at_rest(self) -> bool:
        return all(v == 0.0 for v in self._v)
