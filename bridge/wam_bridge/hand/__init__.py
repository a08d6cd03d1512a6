"""BarrettHand drivers: the BH8-262 over serial (supervisory and real-time)
and the BH8-280 over CAN (thesis §1.3, §2.6, App. B.4.3, B.5.3). The
emulators the drivers are tested against are :mod:`wam_lab.hand`.

* :class:`BarrettHand` — supervisory mode (HI, open/close, moves, properties,
  ERR codes, timeouts, resynchronisation) and :meth:`BarrettHand.realtime`.
* :class:`RealtimeSession` — the LOOP: velocity commands, position / velocity /
  strain feedback at the hand's rate, samples for the recorder.
* :func:`decode_hand_command_packet` — the thesis's 32-byte hand UDP packet.
* :class:`CanBarrettHand` — the BH8-280 over CAN (pucks 11-14), with
  :class:`CanRealtimeSession`.
"""

from .base import HandDriver
from .bh280 import BH280Transmission, bh280_units
from .can_driver import CanBarrettHand, CanHandConfig
from .can_errors import HandFirmwareError, HandPuckResetError, HandPuckRoleError, HandPuckTimeoutError
from .can_realtime import CanHandSample, CanRealtimeConfig, CanRealtimeSession
from .errors import (
    HandAbortedError, HandCommandError, HandCommandRefused, HandConnectionError, HandError,
    HandNotInitializedError, HandOverTemperatureError, HandPacketError, HandPositionError, HandProtocolError,
    HandStateError, HandTimeoutError,
)
from .packet import decode_hand_command_packet, encode_hand_command_packet
from .protocol import HandErrorFlag, LoopLayout, MotorLoopFlags, describe_error, parse_motors
from .realtime import HandSample, RealtimeConfig, RealtimeSession
from .supervisory import BarrettHand, Reply, SerialHandConfig
from .transport import ByteTransport, SerialTransport
from .units import HandUnits

__all__ = [
    "BH280Transmission", "CanBarrettHand", "CanHandConfig",
    "CanHandSample", "CanRealtimeConfig", "CanRealtimeSession", "HandFirmwareError", "HandPuckResetError",
    "HandPuckRoleError", "HandPuckTimeoutError", "bh280_units",
    "BarrettHand", "ByteTransport", "HandAbortedError",
    "HandCommandError", "HandCommandRefused", "HandConnectionError", "HandDriver", "HandError",
    "HandErrorFlag", "HandNotInitializedError", "HandOverTemperatureError",
    "HandPacketError", "HandPositionError", "HandProtocolError", "HandSample", "HandStateError",
    "HandTimeoutError", "HandUnits", "LoopLayout",
    "MotorLoopFlags", "RealtimeConfig", "RealtimeSession", "Reply", "SerialHandConfig",
    "SerialTransport", "decode_hand_command_packet", "describe_error", "encode_hand_command_packet",
    "parse_motors",
]
