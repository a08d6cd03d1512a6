"""Thumbnails of the object library (``wam objects --thumbnails DIR``): each
object alone on the test bed's table, rendered offscreen by MuJoCo from the
same MJCF the environments simulate (so a picture shows the collision
geometry itself), and one contact sheet of them all with their names."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from wam_description import load
from wam_description.objects import OBJECTS
from wam_description.scene import SceneConfig, build_mjcf, table_z

from .envs.simulated import _offscreen_renderer

# where the object stands for its picture: the table's far corner, the arm out of the frame
_SPOT = (0.85, 0.40)


def render_object(name: str, size: int = 240) -> np.ndarray:
    """One object resting on the table, seen from 35° above: (size, size, 3) uint8."""
    robot = load()
    spec = OBJECTS[name]
    model = mujoco.MjModel.from_xml_string(build_mjcf(robot, SceneConfig(objects=(name,)), timestep=0.001))
    data = mujoco.MjData(model)
    a = model.jnt_qposadr[model.joint(f"{name}_free").id]
    z = table_z(robot) + spec.half_height
    data.qpos[a:a + 7] = (*_SPOT, z, np.cos(1.1), 0.0, 0.0, np.sin(1.1))    # a mug's handle in view
    mujoco.mj_forward(model, data)
    cam = mujoco.MjvCamera()
    cam.lookat[:] = (*_SPOT, z)
    cam.distance = 3.2 * max(spec.half_extents) + 0.08
    cam.azimuth, cam.elevation = 35.0, -30.0        # from the table's far side, away from the arm
    with _offscreen_renderer(model, size, size) as renderer:
        renderer.update_scene(data, cam)
        return renderer.render().copy()


def write_thumbnails(out: Path, names=None, size: int = 240) -> list[Path]:
    """``out/NAME.png`` for each object and ``out/objects.png``, the contact sheet; the paths written."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(names or OBJECTS)
    out.mkdir(parents=True, exist_ok=True)
    images, paths = {}, []
    for name in names:
        images[name] = render_object(name, size)
        paths.append(out / f"{name}.png")
        plt.imsave(paths[-1], images[name])
    cols = min(7, len(names))
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(1.6 * cols, 1.75 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, name in zip(axes.ravel(), names):
        ax.imshow(images[name])
        ax.set_title(name, fontsize=8)
    fig.tight_layout(pad=0.3)
    paths.append(out / "objects.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


__all__ = ["render_object", "write_thumbnails"]
