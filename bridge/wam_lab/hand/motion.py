"""The hand's motor motions, once for both hand emulators: the BH8-262's
serial firmware (:mod:`.firmware`) and the BH8-280's pucks
(:mod:`.can_emulator`). Counts and seconds; the emulators give their units.

- :class:`TrapezoidProfile`: the hand's own trapezoidal profile (thesis §2.6),
  from a position and a velocity to a target at rest: accelerate at
  ``accel`` to at most ``vmax``, cruise, brake to arrive. A motor already
  moving away first stops; one too fast to stop in time stops past the target
  and comes back.
- :class:`Trapezoid`: a move that follows the profile, its reference velocity
  plus ``gain`` times the position error (a blocked finger stalls, it does not
  wind the reference up beyond the target).
- :class:`Seek`: move at a velocity (ramped at ``accel``) until stalled
  (close/open until stopped, and the search for the stops).
- :func:`outcome`: how a move ends: on strain while closing, stalled for
  ``tstop_s`` (a stall of at least one step), arrived within ``tolerance``
  once the profile is over (and, for the BH8-280, slower than its
  ``still_speed``), or given up ``settle_timeout_s`` after it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class _Segment:
    t0: float    # s from the start of the move
    p0: float    # counts
    v0: float    # counts/s
    a: float     # counts/s²
    dur: float   # s


class TrapezoidProfile:
    """Position and velocity over time from ``p0`` (moving at ``v0``) to
    ``target`` at rest; ``vmax`` > 0 counts/s, ``accel`` > 0 counts/s²."""

    def __init__(self, p0: float, target: float, vmax: float, accel: float, v0: float = 0.0) -> None:
        if not (vmax > 0 and accel > 0):
            raise ValueError(f"a trapezoid needs vmax > 0 and accel > 0, got {vmax!r}, {accel!r}")
        self.p0, self.target, self.v0 = float(p0), float(target), float(v0)
        self.segments: list[_Segment] = []
        self._plan(0.0, self.p0, self.v0, float(vmax), float(accel))
        last = self.segments[-1] if self.segments else None
        self.duration = 0.0 if last is None else last.t0 + last.dur
        self.vpeak = max([abs(self.v0)] + [abs(s.v0 + s.a * s.dur) for s in self.segments])

    def _push(self, t: float, p: float, v: float, a: float, dur: float) -> tuple[float, float, float]:
        if dur > 0:
            self.segments.append(_Segment(t, p, v, a, dur))
        return t + dur, p + v * dur + 0.5 * a * dur * dur, v + a * dur

    def _plan(self, t: float, p: float, v: float, vmax: float, a: float) -> None:
        for _ in range(3):   # at most: stop, then the move from rest
            d = self.target - p
            if d == 0 and v == 0:
                return
            s = math.copysign(1.0, d) if d != 0 else -math.copysign(1.0, v)
            dist, u = abs(d), s * v            # along the way to the target
            if u < 0 or u * u / (2 * a) > dist:
                # moving away, or too fast to stop in time: stop first
                t, p, v = self._push(t, p, v, -math.copysign(a, v), abs(v) / a)
                v = 0.0
                continue
            vc = min(math.sqrt(a * dist + u * u / 2), vmax) if u <= vmax else vmax
            dur1 = abs(vc - u) / a
            cruise = max(0.0, dist - (u + vc) / 2 * dur1 - vc * vc / (2 * a))
            t, p, _ = self._push(t, p, v, s * math.copysign(a, vc - u), dur1)
            t, p, _ = self._push(t, p, s * vc, 0.0, cruise / vc if vc > 0 else 0.0)
            self._push(t, p, s * vc, -s * a, vc / a)
            return

    def ref(self, t: float) -> tuple[float, float]:
        """(position counts, velocity counts/s) at ``t`` s into the move."""
        if t <= 0:
            return self.p0, self.v0
        for seg in self.segments:
            if t < seg.t0 + seg.dur:
                h = t - seg.t0
                return seg.p0 + seg.v0 * h + 0.5 * seg.a * h * h, seg.v0 + seg.a * h
        return self.target, 0.0


class Trapezoid:
    """A trapezoidal position move of one motor, followed with ``gain`` 1/s on
    the reference; the commanded velocity is limited to ``limit`` × the
    profile's peak."""

    kind = "trap"

    def __init__(self, p0: float, target: float, vmax: float, accel: float, *, gain: float, v0: float = 0.0,
                 why: str = "", limit: float = 1.5, closing: bool | None = None) -> None:
        self.profile = TrapezoidProfile(p0, target, vmax, accel, v0)
        self.target = float(target)
        self.gain, self.why = gain, why
        self.closing = target > p0 if closing is None else closing   # what a strain limit stops
        self._vlim = limit * max(self.profile.vpeak, 1.0)
        self.t = 0.0
        self.stall_t = 0.0

    def velocity(self, dt: float, p: float) -> float:
        """The velocity (counts/s) to command for the next ``dt`` s at position ``p``."""
        self.t += dt
        pr, vr = self.profile.ref(self.t)
        return max(-self._vlim, min(self._vlim, vr + self.gain * (pr - p)))


class Seek:
    """Move toward ``direction`` (+1 closing) at up to ``vmax``, ramped at ``accel``, until stalled."""

    kind = "seek"

    def __init__(self, direction: float, vmax: float, accel: float, *, why: str = "") -> None:
        self.direction, self.vmax, self.accel, self.why = direction, vmax, accel, why
        self.closing = direction > 0
        self.v = 0.0
        self.stall_t = 0.0

    def velocity(self, dt: float, p: float) -> float:
        """The velocity (counts/s) for the next ``dt`` s (``p``, the position, does not matter)."""
        self.v = min(self.vmax, self.v + self.accel * dt)
        return self.direction * self.v


def outcome(move: Trapezoid | Seek, *, dt: float, p: float, stalled: bool, strain: float,
            strain_limit: float | None, tstop_s: float, tolerance: float, spread: bool,
            settle_timeout_s: float | None = None, speed: float = 0.0,
            still_speed: float | None = None) -> str | None:
    """How ``move`` ends after a step of ``dt`` s that left its motor at ``p``
    (``stalled``, at ``strain``, moving at ``speed`` counts/s): "strain",
    "stalled", "reached", "timeout", or None while it goes on.
    ``strain_limit`` None: no strain stop; ``still_speed``: "reached" also
    needs the motor slower than this (None: any speed)."""
    move.stall_t = move.stall_t + dt if stalled else 0.0
    if move.closing and not spread and strain_limit is not None and strain >= strain_limit:
        return "strain"
    if stalled and move.stall_t >= max(tstop_s, dt):
        return "stalled"
    if isinstance(move, Trapezoid) and move.t >= move.profile.duration:
        if abs(p - move.target) <= tolerance and (still_speed is None or abs(speed) < still_speed):
            return "reached"
        if settle_timeout_s is not None and move.t >= move.profile.duration + settle_timeout_s:
            return "timeout"
    return None


__all__ = ["Seek", "Trapezoid", "TrapezoidProfile", "outcome"]
