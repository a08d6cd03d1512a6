"""BarrettHand BH8-280/282 on the CAN bus: the facts the driver and the
emulator share (barrett_protocol.md §10, after libbarrett ``hand.cpp`` and OWD;
the CMD numbers 14-17 and the property units after BAD ``barrett_properties.h``
and Barrett's BHand API ``BHandBH8_280.cpp``).

The hand is four motor pucks on the arm's bus, speaking the arm's puck
protocol (:mod:`wam_bridge.can_protocol`; thesis App. B.2.2):

====== ======= =========================================================
motor  puck    what
====== ======= =========================================================
1      11      finger F1 (breakaway encoder on the inner link)
2      12      finger F2
3      13      finger F3
4      14      spread
====== ======= =========================================================

All four answer group 5 (``0x405``), their ROLE low bits are BHAND (5), and a
puck's GRPA/GRPB/GRPC are 0/5/5 (OWD). Commands are properties:

* ``CMD`` = 13 HI (find the open stop, zero the encoder), 14 IC / 15 IO (step
  close / open by DS), 16 TC / 17 TO (close / open until stalled), 18 CLOSE
  (to CT), 19 M (to DP), 20 OPEN (to OT);
* trapezoidal move: ``SET E`` (target counts), then ``MODE = 5``;
* velocity: ``SET V`` (counts/ms), then ``MODE = 4``;
* position streaming: ``MODE = 3`` (PID), then ``SET P`` each cycle;
* torque: ``MODE = 2``, then packed ``T`` to group 5 (slots by PIDX 1..4);
* done: a digit is done when MODE is IDLE, or PID with HOLD ≠ 0 (LB).

Feedback: ``GET P`` to group 5 is answered on group 3 with packed 22-bit
counts (§4), 6 bytes (motor, then inner-link encoder) for fingers with a
breakaway encoder; ``GET SG`` to group 5 gets one strain reply per puck (g6).

Transmission (§10): finger motor to inner link 125:1, breakaway (inner-link)
encoder 50:1, outer link 375:1, spread 17.5:1, ``CTS`` = 4096 counts per motor
revolution (read from the pucks). The ranges follow: 140° of inner link is
round(140/360 · 4096 · 125) = 199111 counts (BAD ``MAX_TICKS_FINGER`` 199111,
§10 "about 199000"); 180° of spread is 4096 · 17.5 / 2 = 35840 counts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import HandCommandRefused
from .protocol import SPREAD
from .units import HandUnits

FINGER_PUCKS = (11, 12, 13)
SPREAD_PUCK = 14
HAND_PUCK_IDS = (*FINGER_PUCKS, SPREAD_PUCK)
HAND_GROUP = 5              # 0x405: every hand puck
HAND_GROUPS = (0, 5, 5)     # GRPA, GRPB, GRPC of a hand puck (OWD set_puck_group_id)

# CMD values (LB hand.h for 13/18/19/20; BAD barrett_properties.h for 14-17)
CMD_HI, CMD_IC, CMD_IO, CMD_TC, CMD_TO, CMD_CLOSE, CMD_MOVE, CMD_OPEN = 13, 14, 15, 16, 17, 18, 19, 20
CMD_NAMES = {CMD_HI: "HI", CMD_IC: "IC", CMD_IO: "IO", CMD_TC: "TC", CMD_TO: "TO", CMD_CLOSE: "CLOSE",
             CMD_MOVE: "M", CMD_OPEN: "OPEN"}

STRAIN_MAX = 4095           # SG is 12-bit on the BH8-280 (BHAPI: "values between 0 to 4095")
ACCEL_ONE = 256             # ACCEL is Q8.8 counts/ms/ms (BHAPI): 256 = 1 count/ms²


def puck_of(motor: int) -> int:
    """The puck id of motor 1..4."""
    if motor not in (1, 2, 3, 4):
        raise HandCommandRefused(f"no motor {motor!r}: motors are 1, 2, 3 (fingers) and 4 (spread)")
    return 10 + motor


def motor_of(puck: int) -> int:
    return puck - 10


@dataclass(frozen=True)
class BH280Transmission:
    """The hand's gear ratios and encoder resolution (barrett_protocol.md §10)."""

    cts: int = 4096                  # motor encoder counts per revolution (puck CTS)
    finger_ratio: float = 125.0      # finger motor : inner link
    breakaway_ratio: float = 50.0    # inner-link (breakaway) encoder : inner link
    outer_ratio: float = 375.0       # finger motor : outer link (before breakaway)
    spread_ratio: float = 17.5       # spread motor : spread
    joint_cts: int = 4096            # counts per revolution of the breakaway encoder (chosen: as the motor's)
    finger_range_deg: float = 140.0  # inner-link travel (the description's inner_range)
    spread_range_deg: float = 180.0  # thesis §1.3

    def motor_counts_per_rad(self, motor: int) -> float:
        ratio = self.spread_ratio if motor == SPREAD else self.finger_ratio
        return self.cts * ratio / (2 * math.pi)

    def joint_counts_per_rad(self) -> float:
        """Breakaway-encoder counts per radian of inner link."""
        return self.joint_cts * self.breakaway_ratio / (2 * math.pi)

    @property
    def finger_counts(self) -> int:
        return int(round(math.radians(self.finger_range_deg) * self.motor_counts_per_rad(1)))

    @property
    def spread_counts(self) -> int:
        return int(round(math.radians(self.spread_range_deg) * self.motor_counts_per_rad(SPREAD)))

    def units(self) -> HandUnits:
        """:class:`HandUnits` of the BH8-280: the ranges are the position
        limits the driver enforces, and counts ↔ radians go through the ratios."""
        fc, sc = self.finger_counts, self.spread_counts
        return HandUnits(finger_counts=fc, finger_range_rad=fc / self.motor_counts_per_rad(1),
                         spread_counts=sc, spread_range_rad=sc / self.motor_counts_per_rad(SPREAD),
                         outer_ratio=self.finger_ratio / self.outer_ratio)

    def inner_rad(self, motor_counts: float, joint_counts: float | None = None) -> float:
        """Inner-link angle: the breakaway encoder's reading when there is one
        (it sees the link stop when the clutch slips), else motor / 125 (§10)."""
        if joint_counts is not None:
            return joint_counts / self.joint_counts_per_rad()
        return motor_counts / self.motor_counts_per_rad(1)

    def outer_rad(self, motor_counts: float, joint_counts: float | None = None) -> float:
        """Outer link relative to the inner one: motor × (1/125 + 1/375) − inner
        (§10); before breakaway this is inner × 125/375."""
        motor_rad = motor_counts * 2 * math.pi / self.cts
        return motor_rad * (1 / self.finger_ratio + 1 / self.outer_ratio) - self.inner_rad(motor_counts, joint_counts)


def bh280_units(transmission: BH280Transmission | None = None) -> HandUnits:
    return (transmission or BH280Transmission()).units()
