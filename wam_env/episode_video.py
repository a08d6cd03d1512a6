"""Camera images of a recorded episode, rendered from its record (issue 14,
item 3): the policy-level LeRobot export's ``observation.images.<camera>``.

The scene is the simulation's (the description's MJCF: the arm, the hand,
the table, the object), posed kinematically at each frame's time from what
was recorded: the arm's measured joints (the tick at or before the time),
the hand's joints (the sample at or before it; the outer links follow the
description's couplings), and the object's tracked pose. So a real-path
episode gets the same cameras as a simulated one: a digital twin of what
was measured, not a re-simulation. Offscreen through MuJoCo's EGL or OSMesa
(:mod:`wam_env` selects EGL without a display); where neither exists the
error says what to install.
"""

from __future__ import annotations

import mujoco
import numpy as np

from wam_description import load
from wam_description.scene import CAMERAS, SceneConfig, build_mjcf
from wam_lab.scene_index import HAND_JOINTS, SceneIndex

from .envs.simulated import _offscreen_renderer

#: the cameras a policy-level export renders by default (the scene's fixed cameras)
DEFAULT_CAMERAS = ("overview", "closeup")


class EpisodeImages:
    """``images(ep, times) -> {camera: (k, H, W, 3) uint8}`` for
    :func:`wam_gad.lerobot.export_lerobot`'s ``images=``."""

    def __init__(self, cameras: tuple[str, ...] = DEFAULT_CAMERAS, height: int = 240, width: int = 320):
        if height % 2 or width % 2:
            raise ValueError(f"video frames need an even size, got {width}x{height}")
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown or not cameras:
            raise ValueError(f"unknown camera(s) {', '.join(unknown) or '(none given)'}; the scene's cameras: "
                             f"{', '.join(CAMERAS)}")
        self.cameras, self.height, self.width = tuple(cameras), int(height), int(width)
        self._scenes: dict[tuple, tuple] = {}

    def _scene(self, robot_name: str, obj: str | None):
        key = (robot_name, obj)
        if key not in self._scenes:
            robot = load(robot_name)
            objects = (obj,) if obj else ()
            model = mujoco.MjModel.from_xml_string(build_mjcf(robot, SceneConfig(objects=objects), timestep=0.001))
            data = mujoco.MjData(model)
            index = SceneIndex.build(model, robot, objects)
            renderer = _offscreen_renderer(model, self.height, self.width)
            self._scenes[key] = (robot, model, data, index, renderer)
        return self._scenes[key]

    def __call__(self, ep, times: np.ndarray) -> dict[str, np.ndarray]:
        info = ep.info
        robot, model, data, index, renderer = self._scene(info.robot, info.object)
        n = robot.dof
        out = {cam: np.empty((len(times), self.height, self.width, 3), np.uint8) for cam in self.cameras}
        tk, hand = ep.ticks, ep.hand
        # the object where the cameras last saw it at each frame (held through lost frames)
        poses = ep.tracking.held_pose(info.object, times) if info.object else None
        for i, t in enumerate(times):
            mujoco.mj_resetData(model, data)
            data.qpos[:n] = tk.q[_at(tk.t, t)]
            if len(hand):
                h = hand.position[_at(hand.t, t)]
                for name, v in zip(HAND_JOINTS, h):
                    if np.isfinite(v):
                        data.qpos[index.hand_qpos[name]] = v
            _apply_couplings(model, data)
            if poses is not None:
                a = index.object_qpos[info.object]
                data.qpos[a:a + 7] = poses[i]                       # position, quaternion wxyz: MuJoCo's free joint
            mujoco.mj_kinematics(model, data)
            for cam in self.cameras:
                renderer.update_scene(data, camera=cam)
                out[cam][i] = renderer.render()
        return out

    def close(self) -> None:
        for *_, renderer in self._scenes.values():
            renderer.close()
        self._scenes.clear()


def _at(t: np.ndarray, time: float) -> int:
    """The last sample at or before ``time`` (the first if none)."""
    return max(0, int(np.searchsorted(t, time + 1e-9, side="right")) - 1)


def _apply_couplings(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """The description's joint couplings (MuJoCo joint equalities: q1 = c0 + c1 q2 + ...)."""
    for e in range(model.neq):
        if model.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT:
            continue
        a = model.jnt_qposadr[model.eq_obj1id[e]]
        b = model.jnt_qposadr[model.eq_obj2id[e]]
        c = model.eq_data[e, :5]
        x = data.qpos[b]
        data.qpos[a] = c[0] + c[1] * x + c[2] * x ** 2 + c[3] * x ** 3 + c[4] * x ** 4
