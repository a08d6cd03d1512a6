"""What the test bed needs from a BarrettHand, whatever carries the commands.

The BH8-262 speaks ASCII over serial (:class:`~wam_bridge.hand.supervisory.BarrettHand`);
the BH8-280 speaks the arm's CAN puck protocol (pucks 11-14, barrett_protocol.md
§10: CMD=13 HI, MODE=5 + E for trapezoidal moves, MODE=4 + V for velocity).
The two share no byte-level transport, so the seam is here, at the device:
a CAN driver implements this interface with puck property frames, and the
recorder and the environments use only these methods. Positions are motor
counts in motor order 1, 2, 3 (fingers), 4 (spread); radians through ``units``.
"""

from __future__ import annotations

import abc
from typing import Any, Mapping, Sequence

import numpy as np

from .protocol import MotorSpec, parse_motors
from .units import HandUnits


class HandDriver(abc.ABC):
    """A connected BarrettHand. Every method that moves blocks until the motion
    has ended (reached, stalled on an object, or failed with an exception)."""

    units: HandUnits
    strain_max: int = 255     #: the strain gauges' full reading (8-bit SG on the BH8-262)

    @abc.abstractmethod
    def initialize(self, motors: MotorSpec = None) -> Any:
        """Find the limits and zero the encoders (HI; thesis B.5.3: needed after every firmware load)."""

    @abc.abstractmethod
    def is_initialized(self) -> bool:
        """Whether HI has run since power-up (the encoder counts are referenced to the open stops)."""

    @abc.abstractmethod
    def open_hand(self, motors: MotorSpec = "G") -> Any: ...

    @abc.abstractmethod
    def close_hand(self, motors: MotorSpec = "G") -> Any: ...

    @abc.abstractmethod
    def move_to(self, positions: int | Sequence[int] | Mapping[int, int], motors: MotorSpec = None) -> Any:
        """Trapezoidal moves to positions in counts (thesis §2.6, supervisory mode)."""

    @abc.abstractmethod
    def positions(self, motors: MotorSpec = None) -> np.ndarray:
        """Motor positions in counts."""

    @abc.abstractmethod
    def strain(self, motors: MotorSpec = "G") -> np.ndarray:
        """Raw strain-gauge readings of the fingers (thesis fn. 15: three of the four joints)."""

    @abc.abstractmethod
    def stop(self, motors: MotorSpec = None) -> Any: ...

    @abc.abstractmethod
    def realtime(self, config: Any = None, **kwargs: Any) -> Any:
        """Start velocity control with position/strain feedback (thesis §2.6, §4.1)."""

    @abc.abstractmethod
    def disconnect(self) -> None: ...

    def positions_rad(self, motors: MotorSpec = None) -> np.ndarray:
        """Inner-link and spread angles (rad)."""
        ms = parse_motors(motors)
        return self.units.positions_to_rad(self.positions(ms), ms)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.disconnect()
