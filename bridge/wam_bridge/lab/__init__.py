"""The emulated lab: one MuJoCo scene behind the real protocols (pucks on CAN,
the BarrettHand on a pty, OptiTrack on NatNet), so the whole real-robot path
(``wamd``, the drivers, the real-robot environment, the calibration) runs
without hardware. See :mod:`.lab`."""

from .errors import LabError
from .hand_model import MujocoHandModel
from .lab import EmulatedLab, LabConfig
from .physics import ScenePhysics
from .process import EmulatedLabProcess

__all__ = ["EmulatedLab", "EmulatedLabProcess", "LabConfig", "LabError", "MujocoHandModel", "ScenePhysics"]
