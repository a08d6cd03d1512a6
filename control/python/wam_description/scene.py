"""The test bed's scene as MJCF text (no simulator needed to write it): the WAM + BarrettHand of the robot
description standing on a table, the objects to grasp (thesis §3.1.2 / Fig.
3.2: the arm, the hand, objects on the table, overhead tracking cameras), with
retro-reflective markers on each object for the simulated motion capture.

Frames: the world frame IS the robot's base frame 0 (thesis App. B.1.1), so
every position here is in base coordinates. The table top is the arm's
mounting face (``robot.safety["table_z"]``, 0.346 m below the shoulder), so the
controller's table guard (§4.1 "Object Avoidance") and the table agree.

Objects: the library of :mod:`wam_description.objects` (the thesis-era box,
cylinder and sphere and everyday objects), each a body of non-overlapping
convex geoms with markers for the simulated motion capture; a scene holds
those it names. Mass and friction are drawn per episode by the environments
within each object's ranges.

The object bodies come after the robot: the C++ plant reads the arm as the
model's first ``dof`` joints and actuators (``to_mjcf`` now also puts
``worldbody_extra`` after the robot, and ``SimArm`` checks the order).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import Robot
from .mjcf import to_mjcf
from .objects import OBJECTS, ObjectSpec

# rad about the base z axis, 0 = straight ahead (+x): where objects are placed
PLACE_AZIMUTH = (-0.45, 0.45)

@dataclass(frozen=True)
class BoxObstacle:
    """A fixed box in the scene (thesis §4.1 "Object Avoidance"): in the
    simulation a static geom, for the controller an obstacle every link keeps
    its clearance from. Base frame, m; ``yaw`` (rad) about the base z axis."""

    name: str
    center: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0

    def __post_init__(self) -> None:
        c, h = tuple(map(float, self.center)), tuple(map(float, self.half))
        if len(c) != 3 or len(h) != 3 or not all(np.isfinite(c + h)) or min(h) <= 0 or not np.isfinite(self.yaw):
            raise ValueError(f"obstacle {self.name!r}: center needs 3 finite numbers and half 3 positive ones "
                             f"(m), got center={self.center}, half={self.half}")
        if not self.name or not self.name.replace("_", "").isalnum():
            raise ValueError(f"obstacle name must be letters, digits and '_', got {self.name!r}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "half", h)
        object.__setattr__(self, "yaw", float(self.yaw))

    @property
    def rotation(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    @classmethod
    def of(cls, x: "BoxObstacle | dict") -> "BoxObstacle":
        """An obstacle from itself or a mapping with its fields (``gym.make`` kwargs)."""
        if isinstance(x, cls):
            return x
        if not isinstance(x, dict):
            raise ValueError(f"an obstacle is a BoxObstacle or a dict(name, center, half[, yaw]), got {x!r}")
        return cls(**x)


def resting_box(spec: ObjectSpec, position, yaw: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The box (centre, half extents, rotation; base frame) around an object
    resting upright at ``position`` turned by ``yaw``: the grasp target the
    arm keeps clear of while the hand reaches it."""
    c, s = np.cos(yaw), np.sin(yaw)
    return (np.asarray(position, float), spec.half_extents.copy(),
            np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]))


@dataclass(frozen=True)
class SceneConfig:
    """What goes into the scene besides the robot."""

    objects: tuple[str, ...] = ()
    obstacles: tuple[BoxObstacle, ...] = ()          # fixed boxes the arm keeps clear of
    table_half: tuple[float, float] = (0.65, 0.60)   # m, half length (x) and width (y)
    table_center_xy: tuple[float, float] = (0.35, 0.0)
    table_thickness: float = 0.04
    floor_below_table: float = 0.74                  # table top above the floor (m)
    # MuJoCo solver settings for the whole scene (the description leaves them at MuJoCo's defaults)
    solver_iterations: int = 50
    # friction-to-normal impedance ratio of the elliptic cones: 10 makes
    # friction stiff enough that a squeezed object does not creep out of the
    # fingers at 2 ms physics steps (scripted box grasp 87 % -> 97 % at 500 Hz
    # physics, 30 and 100 seeds; MuJoCo recommends impratio > 1 for grasping)
    impratio: float = 10.0
    # MuJoCo's sleeping (mjENBL_SLEEP): trees at rest (the parked objects,
    # the object before the hand touches it) sleep and cost nothing until a
    # contact, a velocity or a force wakes them; the actuated arm never
    # sleeps. About 10-15 % off a grasp-scene step at unchanged scripted
    # success. Code that teleports a body by writing qpos mid-episode must
    # turn this off (the emulated lab does).
    sleep: bool = True
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for o in self.objects:
            if o not in OBJECTS:
                raise ValueError(f"unknown object {o!r}; known objects: {sorted(OBJECTS)}")
        if len(set(self.objects)) != len(self.objects):
            raise ValueError(f"objects listed twice: {self.objects}")
        obstacles = tuple(BoxObstacle.of(o) for o in self.obstacles)
        if len({o.name for o in obstacles}) != len(obstacles):
            raise ValueError(f"obstacle names must differ: {[o.name for o in obstacles]}")
        object.__setattr__(self, "obstacles", obstacles)


def sample_placement(spec: ObjectSpec, rng: np.random.Generator, table_top: float) -> tuple[np.ndarray, float]:
    """Where an experimenter puts ``spec`` upright at an episode's start
    (position in the base frame, yaw): radius within ``spec.place_radius``,
    azimuth within :data:`PLACE_AZIMUTH`, yaw uniform. The simulated task and
    the emulated lab's operator draw from this, in this order."""
    r, phi = rng.uniform(*spec.place_radius), rng.uniform(*PLACE_AZIMUTH)
    yaw = float(rng.uniform(-np.pi, np.pi))
    return np.array([r * np.cos(phi), r * np.sin(phi), table_top + spec.half_height]), yaw


def table_z(robot: Robot) -> float:
    """Table top in the base frame: the arm's mounting face (wam.toml safety.table_z)."""
    return float(robot.safety["table_z"])


def _static_world(robot: Robot, cfg: SceneConfig) -> str:
    tz = table_z(robot)
    hx, hy = cfg.table_half
    cx, cy = cfg.table_center_xy
    th = cfg.table_thickness / 2
    floor_z = tz - cfg.floor_below_table
    return f"""
<light name="key" pos="0.6 -0.6 1.6" dir="-0.2 0.3 -1" diffuse="0.7 0.7 0.7" specular="0.2 0.2 0.2" castshadow="false"/>
<light name="fill" pos="-0.5 0.8 1.2" dir="0.4 -0.4 -1" diffuse="0.35 0.35 0.35" castshadow="false"/>
<geom name="floor" type="plane" pos="0 0 {floor_z}" size="3 3 0.05" material="floor_mat" contype="1" conaffinity="1"/>
<geom name="table" type="box" pos="{cx} {cy} {tz - th}" size="{hx} {hy} {th}" material="table_mat" contype="1" conaffinity="1" friction="0.8 0.005 0.0001"/>
{_obstacle_geoms(cfg)}
{"".join(_camera(name, pos, target, fovy) for name, (pos, target, fovy) in CAMERAS.items())}
"""


def _obstacle_geoms(cfg: SceneConfig) -> str:
    rows = []
    for o in cfg.obstacles:
        q = (np.cos(o.yaw / 2), 0.0, 0.0, np.sin(o.yaw / 2))
        rows.append(f'<geom name="obstacle_{o.name}" type="box" pos="{o.center[0]} {o.center[1]} {o.center[2]}" '
                    f'size="{o.half[0]} {o.half[1]} {o.half[2]}" quat="{q[0]} {q[1]} {q[2]} {q[3]}" '
                    f'rgba="0.55 0.55 0.6 1" contype="1" conaffinity="1"/>')
    return "\n".join(rows)


#: the scene's fixed cameras: name -> (position, target, vertical field of view in degrees); base frame, m
CAMERAS = {
    "overview": ((1.45, -1.0, 0.45), (0.42, 0.0, -0.22), 45),
    "front": ((1.5, 0.0, 0.10), (0.45, 0.0, -0.25), 40),
    "side": ((0.5, -1.5, -0.05), (0.5, 0.0, -0.25), 40),
    "closeup": ((0.85, -0.35, -0.10), (0.5, 0.1, -0.20), 50),
    "top": ((0.5, 0.0, 1.3), (0.5, 0.0, -0.35), 50),
}


def _camera(name: str, pos, target, fovy: float) -> str:
    """A fixed camera at ``pos`` looking at ``target`` with the image's up
    towards +z (MuJoCo cameras look along their -z axis)."""
    pos, target = np.asarray(pos, float), np.asarray(target, float)
    back = pos - target
    back /= np.linalg.norm(back)
    x = np.cross([0.0, 0.0, 1.0], back)
    if np.linalg.norm(x) < 1e-9:  # looking straight down: image up along base +x
        x = np.array([0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(back, x)
    v = " ".join(f"{c:.6f}" for c in (*x, *y))
    return f'<camera name="{name}" pos="{pos[0]} {pos[1]} {pos[2]}" xyaxes="{v}" fovy="{fovy}"/>'


ASSETS = """
<texture name="grid" type="2d" builtin="checker" rgb1="0.32 0.34 0.36" rgb2="0.28 0.30 0.32" width="256" height="256"/>
<material name="floor_mat" texture="grid" texrepeat="6 6" reflectance="0.05"/>
<material name="table_mat" rgba="0.62 0.52 0.40 1"/>
<material name="marker_mat" rgba="0.95 0.95 0.95 1" emission="0.4"/>
"""


def _floats(xs) -> str:
    return " ".join(f"{float(x):.7g}" for x in xs)


def object_assets(spec: ObjectSpec) -> str:
    """The ``<mesh>`` assets of an object's polyhedral parts, inline (no files):
    convex, so MuJoCo's collision hull and inertia are the part itself."""
    rows = []
    for k, p in enumerate(spec.parts):
        if p.kind == "mesh":
            rows.append(f'<mesh name="{spec.name}_mesh{k}" vertex="{_floats(np.ravel(p.vertices))}" '
                        f'face="{" ".join(str(i) for f in p.faces for i in f)}" inertia="convex"/>')
    return "\n".join(rows)


# every object geom's friction (sliding, torsional m, rolling m; the sliding one is drawn
# per episode from the object's range) and condim 4 (soft fingers); priority 1 makes a
# contact with the object take these, whatever touches it
OBJECT_FRICTION = (0.9, 0.01, 0.0005)
OBJECT_CONDIM = 4


def object_body(spec: ObjectSpec, pos=(0.0, 0.0, 0.0)) -> str:
    """The ``<body>`` of one object with a free joint, one geom per convex
    part (the first named as the object) and its marker sites."""
    # each geom's density is its material's (a thesis-era primitive's: its
    # nominal mass over its volume); the environment draws mass per episode
    # and scales the inertia with it. gravcomp="1": parked objects float
    # (MuJoCo only applies gravity compensation at run time to models
    # compiled with some); the environment sets it to 0 for the object in play.
    rows = [f'<body name="{spec.name}" pos="{pos[0]} {pos[1]} {pos[2]}" gravcomp="1">',
            f'<freejoint name="{spec.name}_free"/>']
    for k, p in enumerate(spec.parts):
        name = spec.name if k == 0 else f"{spec.name}_{k}"
        shape = (f'type="mesh" mesh="{spec.name}_mesh{k}"' if p.kind == "mesh" else
                 f'type="{p.kind}" size="{_floats(p.size)}" pos="{_floats(p.pos)}" quat="{_floats(p.quat)}"')
        rows.append(f'<geom name="{name}" {shape} rgba="{spec.rgba}" density="{spec.part_density(p):.7g}" '
                    f'condim="{OBJECT_CONDIM}" friction="{_floats(OBJECT_FRICTION)}" priority="1" contype="1" '
                    'conaffinity="1"/>')
    for k, m in enumerate(spec.markers):
        rows.append(f'<site name="{spec.name}_marker{k}" pos="{m[0]:.6f} {m[1]:.6f} {m[2]:.6f}" size="0.0063" '
                    f'material="marker_mat" group="1"/>')
    rows.append("</body>")
    return "\n".join(rows)


def build_mjcf(robot: Robot, cfg: SceneConfig, *, timestep: float) -> str:
    """The whole scene's MJCF: the description's robot (``to_mjcf``) on the
    table, then one body per object (parked below the floor until an
    environment places it)."""
    assets = ASSETS + "\n".join(object_assets(OBJECTS[o]) for o in cfg.objects)
    xml = to_mjcf(robot, timestep=timestep, worldbody_extra=_static_world(robot, cfg), asset_extra=assets,
                  name=f"{robot.arm}_testbed")
    bodies = [object_body(OBJECTS[o], parking_position(robot, cfg, i)) for i, o in enumerate(cfg.objects)]
    if xml.count("</worldbody>") != 1:
        raise RuntimeError("to_mjcf produced an unexpected document (expected one </worldbody>)")
    xml = xml.replace("</worldbody>", "\n".join(bodies) + "\n</worldbody>")
    # solver settings and a visual block for offscreen rendering of any size
    xml = xml.replace("<compiler ", '<size memory="4M"/>\n<visual><global offwidth="1280" offheight="1024"/>'
                      '<quality shadowsize="0"/></visual>\n<compiler ', 1)
    # elliptic friction cones: the accurate friction model MuJoCo recommends
    # for grasping; with pyramidal cones, 1 kHz physics occasionally launched
    # an object pinched between the fingertips (about one step in a thousand
    # under random actions)
    xml = xml.replace('integrator="implicitfast"',
                      f'integrator="implicitfast" cone="elliptic" impratio="{cfg.impratio}" iterations="{cfg.solver_iterations}"', 1)
    if cfg.sleep:
        head, sep, tail = xml.partition("<option ")
        option, close, rest = tail.partition("/>")
        if not sep or not close:
            raise RuntimeError("to_mjcf produced no self-closing <option/> to add the sleep flag to")
        xml = head + sep + option + '><flag sleep="enable"/></option>' + rest
    return xml


def parking_position(robot: Robot, cfg: SceneConfig, index: int) -> tuple[float, float, float]:
    """Where an object not in play waits: below the floor, out of sight and
    (with collisions off and gravity compensated) out of the physics."""
    floor_z = table_z(robot) - cfg.floor_below_table
    return (-1.5, -1.0 + 0.5 * index, floor_z - 1.0)
