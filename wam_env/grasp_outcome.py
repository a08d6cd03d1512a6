"""How a grasp episode ended, read from its steps' ``info`` (issue 17, item 4:
what keeps a learned grasp below the scripted one).

A success is ``info["is_success"]`` at the last step (the object lifted
``LIFT_HEIGHT`` for ``HOLD_TIME``). A failure is the furthest the episode got:

- ``held too briefly``: lifted at the end, for less than ``HOLD_TIME`` (the
  episode ended first);
- ``dropped``: lifted at some step, down again at the end (on the table or
  off it);
- ``knocked off``: never lifted, and off the table at the end (``object_fell``);
- ``touched, not lifted``: the hand touched the object (``info["contacts"]``)
  but never lifted it;
- ``never touched``: no contact at any step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum


class GraspOutcome(str, Enum):
    SUCCESS = "success"
    HELD_TOO_BRIEFLY = "held too briefly"
    DROPPED = "dropped"
    KNOCKED_OFF = "knocked off"
    TOUCHED_NOT_LIFTED = "touched, not lifted"
    NEVER_TOUCHED = "never touched"


@dataclass
class GraspEpisodeTrace:
    """What an episode's steps showed so far: :meth:`observe` each step's info
    (the reset's too), :meth:`outcome` after the last."""

    touched: bool = False
    lifted: bool = False
    closest_m: float = math.inf       # the tool's closest approach to the object

    def observe(self, info: dict) -> None:
        contacts = info.get("contacts")
        self.touched |= contacts is not None and len(contacts.link) > 0
        self.lifted |= bool(info.get("lifted", False))
        if "tool_to_object" in info:
            self.closest_m = min(self.closest_m, float(info["tool_to_object"]))

    def outcome(self, last_info: dict) -> GraspOutcome:
        if last_info.get("is_success", False):
            return GraspOutcome.SUCCESS
        if last_info.get("lifted", False):
            return GraspOutcome.HELD_TOO_BRIEFLY
        if self.lifted:
            return GraspOutcome.DROPPED
        if last_info.get("object_fell", False):
            return GraspOutcome.KNOCKED_OFF
        return GraspOutcome.TOUCHED_NOT_LIFTED if self.touched else GraspOutcome.NEVER_TOUCHED


__all__ = ["GraspEpisodeTrace", "GraspOutcome"]
