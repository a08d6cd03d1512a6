"""A joint move and the wait for its arrival, once for every arm: the
command, then the arm's own feedback until it is within a tolerance of the
target and still, or until neither the trajectory nor the arm has advanced
for a while (a refused command, a holding controller, a latched fault).

Time is the arm's (:meth:`ArmInterface.run`): on ``wamd`` its clock, which
advances the trajectory only on ticks with every position reply, so a host
that misses ticks slows a move without failing it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ArmFaultError, ArrivalError
from ..udp_protocol import describe_faults
from .log import ArmLog

if TYPE_CHECKING:
    from .interface import ArmInterface


@dataclass(frozen=True)
class Arrival:
    """When a joint move has arrived, and how long it may take (arm time, s)."""

    tolerance: float = 0.003   # rad, every joint within this of the target
    still: float = 0.02        # rad/s, and every joint slower than this
    stall_s: float = 20.0      # neither the plan nor the arm advanced this long: not arriving
    max_s: float = 120.0       # a move longer than this fails
    poll_s: float = 0.02       # feedback read in slices this long


def move_to(arm: "ArmInterface", q, v_max, a_max, arrival: Arrival | None = None) -> ArmLog:
    """Joint move of ``arm`` to ``q`` (a synchronised trapezoid, §2.4), then
    its feedback until it arrives (:class:`Arrival`); returns the move's log.
    :class:`~wam_bridge.errors.ArmFaultError` on a latched fault (named),
    :class:`~wam_bridge.errors.ArrivalError` when it stalls or runs too long;
    the message says where the arm and its plan were."""
    c = arrival or Arrival()
    q = np.asarray(q, dtype=float)
    arm.move_joints(q[None], v_max, a_max)
    logs: list[ArmLog] = []
    t = progress_t = 0.0
    mark = None          # (plan point, distance to go) at the last progress
    last = None
    while True:
        log = arm.run(c.poll_s)
        t += c.poll_s
        logs.append(log)
        if len(log):
            last = log
            faults = int(log.faults[-1])
            if faults:
                raise ArmFaultError(f"the move to {np.round(q, 4).tolist()} stopped on a fault "
                                    f"({describe_faults(faults)}) at {np.round(log.q[-1], 4).tolist()}: "
                                    "the arm holds; clear the fault (clear_faults, or the pendant) "
                                    "once its cause is gone", faults)
            to_go = float(np.abs(log.q[-1] - q).max())
            if to_go < c.tolerance and float(np.abs(log.qd[-1]).max()) < c.still:
                return ArmLog.concat(logs, arm.dof)
            plan = log.q_des[-1]
            if (mark is None or np.abs(plan - mark[0]).max() > 1e-6 or to_go < mark[1] - c.tolerance / 10):
                mark, progress_t = (plan.copy(), to_go), t
        if t - progress_t > c.stall_s or t > c.max_s:
            # the trajectory's own point beside the measured one tells a
            # stalled plan (the controller holding) from an arm that does not follow it
            where = ("no feedback" if last is None else
                     f"at {np.round(last.q[-1], 4).tolist()}, desired {np.round(last.q_des[-1], 4).tolist()}")
            why = (f"in {c.max_s:g} s" if t > c.max_s else
                   f"(no progress for {c.stall_s:g} s, {t:.1f} s after the command)")
            raise ArrivalError(f"the arm did not reach {np.round(q, 4).tolist()} {why} ({where})")
