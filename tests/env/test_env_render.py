"""Rendering: an image offscreen where OpenGL works (EGL here), a clear
RenderUnavailable (not a crash) where it does not. Both branches run on
every machine: the no-GL case in a subprocess whose MUJOCO_GL names a
backend whose library is missing or disabled."""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import wam_env  # noqa: F401
from wam_env.errors import RenderUnavailable


def test_rgb_array_gives_an_image_of_the_scene_or_says_why_not():
    env = gym.make("WAMGrasp-v0", objects="box", render_mode="rgb_array", width=96, height=64)
    env.reset(seed=0)
    try:
        img = env.render()
    except RenderUnavailable as e:          # a machine without any GL: the message says what to do
        assert "MUJOCO_GL" in str(e) and ("egl" in str(e) or "osmesa" in str(e))
        return
    assert img.shape == (64, 96, 3) and img.dtype == np.uint8
    assert img.std() > 5                     # a scene, not a blank frame
    env.step(env.action_space.sample())
    img2 = env.render()
    assert img2.shape == img.shape
    env.close()


_NO_GL = """
import gymnasium as gym, wam_env
from wam_env.errors import RenderUnavailable
env = gym.make("WAMReach-v0", render_mode="rgb_array", width=32, height=32)
env.reset(seed=0)
env.step(env.action_space.sample())          # stepping works without GL
try:
    env.render()
except RenderUnavailable as e:
    print("UNAVAILABLE:", e)
else:
    print("RENDERED")
"""


@pytest.mark.processes
def test_without_a_working_gl_backend_render_raises_a_clear_error_and_stepping_works():
    probe = subprocess.run([sys.executable, "-c", "import ctypes.util; print(ctypes.util.find_library('OSMesa'))"],
                           capture_output=True, text=True, timeout=60)
    # osmesa where libOSMesa is absent; where it is present, 'disable' turns MuJoCo's GL off
    backend = "osmesa" if probe.stdout.strip() == "None" else "disable"
    env = {**os.environ, "MUJOCO_GL": backend}
    env.pop("DISPLAY", None)
    out = subprocess.run([sys.executable, "-c", _NO_GL], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "UNAVAILABLE:" in out.stdout, out.stdout
    assert "MUJOCO_GL" in out.stdout and "libosmesa6" in out.stdout


def test_human_mode_without_a_display_raises_a_clear_error(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RenderUnavailable, match="needs a display"):
        env = gym.make("WAMReach-v0", render_mode="human")
        env.reset(seed=0)
