"""OptiTrack tracking: the NatNet streaming client and the conversions from
the camera frame to the robot base (thesis §3.1.2, §3.3). The NatNet server
emulator is :mod:`wam_lab.natnet_emulator`.

* :mod:`.natnet` - the client (receive thread, latest frame / rigid body,
  frame-updated flag); :mod:`.natnet_decoder` - the wire format, pure functions.
* :mod:`.natnet_encoder` - the packet builder (the client's requests, the
  emulator's frames), independent of the decoder.
* :mod:`.frames` - stream/camera conventions (eqs. 3.11, 3.14), eqs. 3.12, 3.15,
  3.16; :mod:`.markers` - eqs. 3.17, 3.18 and the rigid fit;
  :mod:`.observation` - both together, frame -> base-frame tracking data.
* :mod:`.cli` - ``wam natnet-listen``.
"""

from .errors import (FrameConversionError, InvalidCountError, NatNetConnectionError, NatNetDecodeError,
                     NatNetPacketSizeError, TrackingError, TruncatedPacketError, UnknownMessageError,
                     UnknownRigidBodyError, UnsupportedVersionError)
from .frames import CameraConvention
from .natnet import NatNetClient, NatNetClientConfig, RigidBodySample, Snapshot
from .natnet_types import Frame, ModelDefinitions, NatNetVersion, RigidBody, ServerInfo
from .observation import MarkerObject, TrackedObject, TrackingObservation, TrackingPipeline

__all__ = [name for name in dir() if not name.startswith("_")]
