"""Which OpenGL MuJoCo renders with, chosen before MuJoCo is first imported
(it reads ``MUJOCO_GL`` once, at import): without a display, EGL (Mesa's,
offscreen), the one that works on a headless machine. A ``MUJOCO_GL`` the
user set is kept. Called by every package that imports MuJoCo."""

from __future__ import annotations

import os


def prefer_offscreen_gl() -> None:
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"
