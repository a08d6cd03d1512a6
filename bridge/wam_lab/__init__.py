"""The emulators and the emulated lab: the test bed's hardware without the
hardware, each device behind its real protocol and transport, so the whole
real-robot path (``wamd``, the drivers, the real-robot environment, the
calibration) runs on this machine.

* :mod:`.puck_firmware` - what every puck does alike (addressing, wake-up,
  properties, packed positions and torques), without I/O: both CAN
  emulators' pucks run it and plug their plant into it.
* :mod:`.puck_emulator` - the WAM's pucks and safety module on CAN, on MuJoCo
  (Python: the emulated lab's, which shares its scene with the hand and the objects);
  :mod:`.compiled_emulator` - the same in C++ (``wamemu``), a process of its own;
  :mod:`.emulated_wamd` - wamd on the compiled emulator (or the Python one).
* :mod:`.faults` - faults injected at the emulated arm (frames dropped, delayed
  or cut short, a stalled or reset puck, an encoder glitch, a stuck brake, a
  lost heartbeat),
  each naming what the safety case expects and the test that checks it.
* :mod:`.hand` - the BarrettHand's firmware on a simulated clock, on a pty
  (BH8-262) or as CAN pucks (BH8-280), over a kinematic or a MuJoCo plant.
* :mod:`.natnet_emulator` - an OptiTrack NatNet server over UDP.
* :mod:`.lab` - all of them on ONE MuJoCo scene (:class:`EmulatedLab`);
  :mod:`.process` - the lab in its own process; :mod:`.cli` - the
  ``wam ...-emulate`` commands.

Layer (issue 13): above the drivers. It imports the description,
:mod:`wam_bridge` (it speaks the drivers' protocols) and MuJoCo; never
:mod:`wam_env` or :mod:`wam_gad`. Installed with the ``[lab]``
extra.
"""

from wam_description.gl import prefer_offscreen_gl

prefer_offscreen_gl()         # before MuJoCo's first import: EGL without a display

from .errors import EmulatorError, EmulatorProcessError, LabError  # noqa: E402
from .hand.mujoco_model import MujocoHandModel
from .lab import EmulatedLab, LabConfig
from .physics import ScenePhysics
from .process import EmulatedLabProcess

__all__ = ["EmulatedLab", "EmulatedLabProcess", "EmulatorError", "EmulatorProcessError", "LabConfig", "LabError",
           "MujocoHandModel", "ScenePhysics"]
