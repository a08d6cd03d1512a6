"""OptiTrack tracking: NatNet streaming client, server emulator, and the
conversions from the camera frame to the robot base (thesis §3.1.2, §3.3).

* :mod:`.natnet` - the client (receive thread, latest frame / rigid body,
  frame-updated flag); :mod:`.natnet_decoder` - the wire format, pure functions.
* :mod:`.natnet_emulator` - a NatNet server over UDP fed by a scene callable;
  :mod:`.natnet_encoder` - its independent packet builder.
* :mod:`.frames` - stream/camera conventions (eqs. 3.11, 3.14), eqs. 3.12, 3.15,
  3.16; :mod:`.markers` - eqs. 3.17, 3.18 and the rigid fit;
  :mod:`.observation` - both together, frame -> base-frame tracking data.
* :mod:`.cli` - ``add_commands(subparsers)`` for ``wam calibrate``,
  ``wam natnet-emulate``, ``wam natnet-listen``.
"""

from .errors import (FrameConversionError, InvalidCountError, NatNetConnectionError, NatNetDecodeError,
                     PacketSizeError, TrackingError, TruncatedPacketError, UnknownMessageError,
                     UnknownRigidBodyError, UnsupportedVersionError)
from .frames import CameraConvention
from .natnet import NatNetClient, NatNetClientConfig, RigidBodySample, Snapshot
from .natnet_emulator import EmulatorConfig, NatNetEmulator, Scene, SceneRigidBody
from .natnet_types import Frame, ModelDefinitions, NatNetVersion, RigidBody, ServerInfo
from .observation import MarkerObject, TrackedObject, TrackingObservation, TrackingPipeline

__all__ = [name for name in dir() if not name.startswith("_")]
