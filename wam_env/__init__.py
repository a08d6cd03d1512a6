"""The simulated WAM + BarrettHand test bed: robot description, kinematics,
simulation under the compiled controller, and Gymnasium environments
(``WAMReach-v0``, ``WAMGrasp-v0``, registered on import)."""

import os as _os

# Offscreen rendering on a headless machine: MuJoCo reads MUJOCO_GL when it is
# first imported; without a display, EGL (Mesa) is the one that works here.
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY") and not _os.environ.get("WAYLAND_DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"

from .registration import register_envs as _register_envs  # noqa: E402

_register_envs()
