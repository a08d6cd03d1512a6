"""Which markers are where and which joint configurations are captured
(thesis §3.2.3.1).

The thesis's design: four markers on link 1 and one on link 3; joint 1 swept
from -π/2 to π/2 every π/8 (nine configurations, all markers recorded), then
joint 2 swept the same way (nine more, only the link-3 marker recorded: the
link-1 markers do not move). The arcs of the link-1 markers lie in planes
perpendicular to z0 and fix the orientation and the x, y of the base origin;
the joint-2 arc of the link-3 marker is the only data fixing its z (and the
yaw about z0).

:func:`extended_design` is the option with more data: three markers on
link 3, steps of π/16, a second joint-1 sweep with the arm horizontal (the
link-3 markers then draw wide horizontal circles, which pin the tilt) and a
second joint-2 arc at q1 = π/2; :func:`dense_design` is the same every π/32.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wam_description.markers import THESIS_MARKER_LINKS


@dataclass(frozen=True)
class Sweep:
    """One joint moved through evenly spaced angles, the others held."""

    joint: int  # 1-based joint number
    start: float  # rad
    stop: float  # rad, inclusive
    step: float  # rad
    base_q: tuple[float, ...]  # the other joints (and the swept one's value is replaced)

    def angles(self) -> np.ndarray:
        if self.step <= 0:
            raise ValueError(f"sweep of joint {self.joint}: step must be > 0")
        n = int(round((self.stop - self.start) / self.step)) + 1
        return self.start + self.step * np.arange(n)

    def configurations(self) -> np.ndarray:
        """(n, dof) joint vectors."""
        q = np.tile(np.asarray(self.base_q, dtype=float), (len(self.angles()), 1))
        q[:, self.joint - 1] = self.angles()
        return q


@dataclass(frozen=True)
class CalibrationDesign:
    """Markers (by the D-H link each is fixed to) and the sweeps."""

    name: str
    marker_links: tuple[int, ...]  # thesis: (1, 1, 1, 1, 3); the last is marker M
    sweeps: tuple[Sweep, ...]

    def __post_init__(self) -> None:
        if not self.marker_links or min(self.marker_links) < 1:
            raise ValueError("design: every marker needs the link (>= 1) it is fixed to")
        higher = {l for l in self.marker_links if l > 1}
        if len(higher) > 1:
            raise ValueError(f"design: markers beyond link 1 must share one link (got links {sorted(higher)}): "
                             f"correspondence tells them from link 1 by their relative motion")

    @property
    def n_markers(self) -> int:
        return len(self.marker_links)

    def configurations(self) -> list[tuple[int, np.ndarray]]:
        """(sweep index, q) of every configuration, in capture order."""
        return [(i, q) for i, s in enumerate(self.sweeps) for q in s.configurations()]

    def uses(self, sweep_index: int, marker: int) -> bool:
        """Whether a marker's observations in a sweep enter the fit: only
        markers that move with the swept joint (link >= joint). The thesis
        records only the link-3 marker while joint 2 sweeps, 'to avoid
        redundant data'."""
        return self.marker_links[marker] >= self.sweeps[sweep_index].joint


def thesis_design(dof: int = 4) -> CalibrationDesign:
    """§3.2.3.1: 4 markers on link 1, 1 on link 3; joint 1 then joint 2 from
    -π/2 to π/2 every π/8 (9 + 9 configurations), other joints at zero."""
    zero = (0.0,) * dof
    return CalibrationDesign(
        "thesis", THESIS_MARKER_LINKS,
        (Sweep(1, -math.pi / 2, math.pi / 2, math.pi / 8, zero),
         Sweep(2, -math.pi / 2, math.pi / 2, math.pi / 8, zero)))


def extended_design(dof: int = 4, step: float = math.pi / 16) -> CalibrationDesign:
    """The option with more data (68 configurations at the default step):
    four markers on link 1 and three on link 3; joint 1 swept with the arm
    up and again with the shoulder at π/2 (the link-3 markers then draw wide
    horizontal circles, which pin the tilt of z0), joint 2 swept at q1 = 0
    and at q1 = π/2 (two vertical arcs for z and yaw)."""
    zero = (0.0,) * dof
    shoulder = tuple(math.pi / 2 if j == 1 else 0.0 for j in range(dof))
    turned = tuple(math.pi / 2 if j == 0 else 0.0 for j in range(dof))
    return CalibrationDesign(
        "extended" if step == math.pi / 16 else f"extended(step={step:.4f})", (1, 1, 1, 1, 3, 3, 3),
        (Sweep(1, -math.pi / 2, math.pi / 2, step, zero),
         Sweep(1, -math.pi / 2, math.pi / 2, step, shoulder),
         Sweep(2, -math.pi / 2, math.pi / 2, step, zero),
         Sweep(2, -math.pi / 2, math.pi / 2, step, turned)))


def dense_design(dof: int = 4) -> CalibrationDesign:
    """:func:`extended_design` every π/32 (132 configurations)."""
    d = extended_design(dof, math.pi / 32)
    return CalibrationDesign("dense", d.marker_links, d.sweeps)


DESIGNS = {"thesis": thesis_design, "extended": extended_design, "dense": dense_design}


def design_by_name(name: str, dof: int = 4) -> CalibrationDesign:
    try:
        return DESIGNS[name](dof)
    except KeyError:
        raise ValueError(f"calibration design {name!r}: expected one of {', '.join(DESIGNS)}") from None
