"""The emulated lab: the whole real test bed without hardware (thesis Fig. 3.1).

ONE MuJoCo scene — the simulated environments' own (arm + BarrettHand +
table + objects, :func:`wam_description.scene.build_mjcf`) — steps in real time,
driven by the puck emulator's CAN thread (the compiled one's, a C++ thread of
this process, :class:`~wam_lab.compiled_emulator.SceneCompiledEmulator`; or the
Python one's through :class:`~.physics.ScenePhysics`, ``compiled_pucks=False``);
everyone else reads and writes it under its lock, and each device of the test bed answers
for its part of it over its real protocol and transport:

============  ==========================================  =====================================
device        emulator                                    transport (what a client opens)
============  ==========================================  =====================================
WAM pucks     :class:`~wam_lab.compiled_emulator.SceneCompiledEmulator`  cannelloni CAN-over-UDP (``wamd --can``)
              on the scene's arm joints and motors
BarrettHand   :class:`~wam_lab.hand.emulator.HandEmulator`  a pseudo-terminal (pyserial)
              over :class:`~.hand_model.MujocoHandModel`
OptiTrack     :class:`~wam_lab.natnet_emulator.NatNetEmulator`  NatNet over UDP
              streaming the object in play as a rigid
              body, and the calibration markers on links
              1 and 3 (§3.2.3) as loose markers
============  ==========================================  =====================================

The cameras look from a TRUE camera pose (``LabConfig.camera_origin`` /
``camera_rotvec``: T_base^camera, right-handed) that nothing but the lab
knows; a calibration (``wam calibrate --wamd ...``) has to recover it.

The lab's "operator" puts objects on the table and takes them away
(:meth:`EmulatedLab.place_object`, :meth:`EmulatedLab.operator`), which on the
real test bed a person does: the real-robot environment asks for it through
its ``operator`` hook (:mod:`wam_env.envs.real`).

Deviation from the simulated environments' scene: contacts between the arm's
links and the rest of the robot are excluded here, because the description's
collision envelopes overlap at home (link 3 in link 1, the hand on link 2),
where the real arm rests on its rubber stops and where ``wamd`` insists it
starts (the puck emulator alone turns contacts off for the same reason).
Arm–table, arm–object, hand–object and finger–finger contacts stay.

>>> with EmulatedLab(LabConfig(objects=("box",), with_wamd=True)) as lab:   # doctest: +SKIP
...     print(lab.addresses())
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from wam_bridge.can_transport import open_bus
from wam_bridge.hand.units import HandUnits
from wam_bridge.tracking.frames import invert_transform
from wam_bridge.wamd import Wamd, WamdConfig, free_udp_port
from wam_description import load
from wam_description.markers import THESIS_MARKER_LINKS, default_marker_offsets
from wam_description.objects import OBJECTS
from wam_description.scene import SceneConfig, build_mjcf, parking_position, sample_placement, table_z

from .errors import LabError
from .hand.emulator import EmulatorConfig as HandEmulatorConfig
from .hand.emulator import HandEmulator
from .hand.firmware import FirmwareConfig
from .hand.mujoco_model import MujocoHandModel
from .natnet_emulator import EmulatorConfig as NatNetConfig
from .natnet_emulator import NatNetEmulator, Scene, SceneRigidBody
from .compiled_emulator import SceneCompiledEmulator
from .physics import ScenePhysics
from .puck_emulator import HOST_PACE_PERIODS, EmulatorConfig as PuckConfig
from .puck_emulator import PuckEmulator
from .scene_index import SceneIndex

DEFAULT_CAMERA_ORIGIN = (0.5, 1.2, 1.4)          # as the simulated motion capture (wam_env.tracking.TrackerConfig)
DEFAULT_CAMERA_ROTVEC = (1.2091995761561452,) * 3  # camera y up (Motive's Y-up), x along the table's -y


@dataclass
class LabConfig:
    """Everything the emulated lab is. Addresses are loopback; port 0 =
    ephemeral (tests); times in seconds."""

    arm: str = "wam4"
    objects: tuple[str, ...] = ("box",)
    physics_hz: float = 1000.0
    # the true camera pose T_base^camera (right-handed), the calibration's unknown
    camera_origin: tuple[float, float, float] = DEFAULT_CAMERA_ORIGIN
    camera_rotvec: tuple[float, float, float] = DEFAULT_CAMERA_ROTVEC
    # NatNet
    natnet_version: str = "4.1"
    natnet_port: int = 0                     # command port (Motive: 1510)
    natnet_multicast: bool = False           # unicast by default: no multicast routing needed on loopback
    natnet_data_port: int = 1511
    convention: str = "y_up"                 # Motive's default (right-handed, Y up)
    mocap_hz: float = 100.0
    marker_noise_m: float = 0.0003           # σ per axis (the simulated envs' default)
    marker_dropout: float = 0.0
    frame_drop: float = 0.0
    arm_markers: bool = True                 # the calibration markers on links 1 and 3 (§3.2.3)
    arm_marker_offsets: np.ndarray | None = None  # (M, 3) in the links' D-H frames; default: the calibration's
    # CAN (cannelloni) ports of the emulator side and the wamd side; 0 = pick free ones
    can_port: int = 0
    wamd_can_port: int = 0
    heartbeat_timeout_s: float = 0.5         # the safety module's position-traffic watch (a loaded 2-core box)
    # position requests not answered this late (EmulatorConfig.reply_deadline_s):
    # 0.8 of wamd's period at its default 500 Hz (a wamd the lab starts: 0.8 of its own)
    reply_deadline_s: float | None = 0.0016
    # the arm's physics waits for a host that misses ticks (EmulatorConfig.host_paced_s:
    # 1.5 periods); False: wall-clock physics, which a stalled host's stale torques shake
    host_paced: bool = True
    # the pucks: the compiled emulator, a thread of this process that steps the scene without the
    # interpreter (wam_lab.compiled_emulator), or the Python one (wam_lab.puck_emulator)
    compiled_pucks: bool = True
    # the hand
    hand_initialized: bool = True            # as if HI had run (HI takes seconds per motor)
    hand_link: str | None = None             # also make this symlink to the pty
    # wamd on the lab's CAN bus (the CLI's --wamd); its options
    with_wamd: bool = False
    wamd_listen: str = "127.0.0.1:0"
    wamd_options: dict[str, Any] = field(default_factory=dict)
    seed: int | None = None

    def __post_init__(self) -> None:
        self.objects = (self.objects,) if isinstance(self.objects, str) else tuple(self.objects)
        for o in self.objects:
            if o not in OBJECTS:
                raise LabError(f"unknown object {o!r}; known objects: {sorted(OBJECTS)}")
        if not self.physics_hz > 0 or not self.mocap_hz > 0:
            raise LabError("physics_hz and mocap_hz must be positive")

    def true_base_to_camera(self) -> np.ndarray:
        """T_base^camera (4x4, right-handed camera frame): the truth."""
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(np.asarray(self.camera_rotvec, float)).as_matrix()
        T[:3, 3] = self.camera_origin
        return T


def _exclude_arm_self_contacts(xml: str) -> str:
    """Add <contact><exclude> for every arm link against every other robot body
    (see the module docstring)."""
    m = mujoco.MjModel.from_xml_string(xml)
    base = m.body("base").id
    robot = [b for b in range(m.nbody) if b == base or _has_ancestor(m, b, base)]
    arm = {m.body(n).id for n in ["base"] + [f"link{i}" for i in range(1, 8)]
           if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) >= 0}
    pairs = sorted({tuple(sorted((a, b))) for a in arm for b in robot if a != b})
    rows = [f'<exclude body1="{m.body(a).name}" body2="{m.body(b).name}"/>' for a, b in pairs]
    return xml.replace("</mujoco>", "<contact>\n" + "\n".join(rows) + "\n</contact>\n</mujoco>", 1)


def _has_ancestor(m, b: int, anc: int) -> bool:
    while b > 0:
        b = int(m.body_parentid[b])
        if b == anc:
            return True
    return False


class EmulatedLab:
    """The emulated test bed (module docstring). A context manager; or
    :meth:`start` / :meth:`stop`."""

    def __init__(self, config: LabConfig | None = None):
        self.config = cfg = config or LabConfig()
        self.robot = load(cfg.arm)
        self.dof = self.robot.dof
        # no sleeping: the operator teleports objects (place_object), which a sleeping tree would ignore
        self.scene_config = SceneConfig(objects=cfg.objects, sleep=False)
        xml = _exclude_arm_self_contacts(build_mjcf(self.robot, self.scene_config, timestep=1.0 / cfg.physics_hz))
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self.index = SceneIndex.build(self.model, self.robot, cfg.objects)
        self._parking = {o: np.array(parking_position(self.robot, self.scene_config, i))
                         for i, o in enumerate(cfg.objects)}
        self.data.qpos[:self.dof] = self.robot.home          # wamd starts only at home
        for o in cfg.objects:
            self._set_active(o, False)
        mujoco.mj_forward(self.model, self.data)
        self.T_base_camera = cfg.true_base_to_camera()
        self.marker_links = THESIS_MARKER_LINKS
        self.marker_offsets = (default_marker_offsets(self.marker_links) if cfg.arm_marker_offsets is None
                               else np.asarray(cfg.arm_marker_offsets, float).reshape(-1, 3))
        if len(self.marker_offsets) != len(self.marker_links):
            raise LabError(f"arm_marker_offsets: {len(self.marker_offsets)} rows for markers on links "
                           f"{self.marker_links}")
        self._frame_sites = {k: self.model.site(f"frame{k}").id for k in set(self.marker_links)}
        self._active: set[str] = set()
        self._rng = np.random.default_rng(cfg.seed)
        self.arm_markers_visible = cfg.arm_markers
        self.physics = None
        self.pucks = None
        self.hand = None
        self.natnet = None
        self.wamd = None
        self._bus = None
        self._started = False
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ lifecycle
    def _reply_deadline(self) -> float | None:
        """The puck emulator's reply deadline: 0.8 of the period of the wamd the
        lab starts itself, else the configured one (a wamd started apart)."""
        rate = self.config.wamd_options.get("rate_hz") if self.config.with_wamd else None
        return 0.8 / float(rate) if rate else self.config.reply_deadline_s

    def _host_pace(self) -> float | None:
        """How far the physics may run past the host's last answered tick
        (``EmulatorConfig.host_paced_s``): ``HOST_PACE_PERIODS`` of the
        host's period, which the reply deadline is 0.8 of; None leaves it
        wall-clock (also with no deadline: the host's period is then unknown)."""
        deadline = self._reply_deadline()
        return HOST_PACE_PERIODS * deadline / 0.8 if self.config.host_paced and deadline else None

    def start(self) -> "EmulatedLab":
        if self._started:
            return self
        cfg = self.config
        try:
            p_emu = cfg.can_port or free_udp_port()
            p_wamd = cfg.wamd_can_port or free_udp_port()
            self.wamd_can = f"cannelloni:127.0.0.1:{p_wamd}:127.0.0.1:{p_emu}"
            pucks = PuckConfig(arm=cfg.arm, auto_activate=True, held_until_active=True,
                               heartbeat_timeout_s=cfg.heartbeat_timeout_s, reply_deadline_s=self._reply_deadline(),
                               host_paced_s=self._host_pace(), timestep=float(self.model.opt.timestep))
            if cfg.compiled_pucks:
                # the compiled emulator steps the scene and holds its lock: it is the scene's physics too
                self.pucks = SceneCompiledEmulator(self.model, self.data,
                                                   f"cannelloni:127.0.0.1:{p_emu}:127.0.0.1:{p_wamd}", pucks)
                self.physics = self.pucks
            else:
                self.physics = ScenePhysics(self.model, self.data, self.dof)
                self._bus = open_bus(f"cannelloni:127.0.0.1:{p_emu}:127.0.0.1:{p_wamd}")
                self.pucks = PuckEmulator(self._bus, pucks, physics=self.physics)
            units = HandUnits.from_description(self.robot)
            self.hand_model = MujocoHandModel(self.physics, units)
            self.hand = HandEmulator(HandEmulatorConfig(firmware=FirmwareConfig(initialized=cfg.hand_initialized),
                                                        link=cfg.hand_link), model=self.hand_model)
            self.natnet = NatNetEmulator(self._scene, NatNetConfig(
                version=cfg.natnet_version, rate_hz=cfg.mocap_hz, command_port=cfg.natnet_port,
                data_port=cfg.natnet_data_port, multicast=cfg.natnet_multicast,
                T_camera_base=invert_transform(self.T_base_camera), convention=cfg.convention,
                marker_noise_m=cfg.marker_noise_m, marker_dropout=cfg.marker_dropout, frame_drop=cfg.frame_drop,
                seed=cfg.seed, application_name="wam-emulated-lab"))
            self.pucks.start()          # its CAN thread is the one that steps the scene
            self.hand.start()
            self.natnet.start()
            if cfg.with_wamd:
                # wamd's defaults (backward-Euler velocity, no friction compensation), with the
                # Rig's allowances for an emulator on a loaded machine (tests/wamd/test_wamd.py).
                # The Python emulator's physics, starved, runs slower than the wall clock: the arm
                # then lags its reference further than a real one, so its tracking tolerance is
                # wider; the compiled one keeps the description's
                opts = dict(wait_active_s=10.0, can_timeout_ticks=250, command_timeout_s=0.5)
                opts.update(cfg.wamd_options)
                if not cfg.compiled_pucks:
                    opts["extra"] = {"tracking-tolerance": "0.5", **opts.get("extra", {})}
                self.wamd = Wamd(WamdConfig(arm=cfg.arm, can=self.wamd_can, listen=cfg.wamd_listen, **opts)).start()
                self.wamd.wait_running(40)
        except BaseException:
            self.stop()
            raise
        self._started = True
        return self

    def stop(self) -> None:
        for part in ("wamd", "natnet", "hand", "pucks", "physics"):
            obj = getattr(self, part)
            if obj is not None:
                try:
                    obj.stop()
                except Exception:  # stop everything even if one part fails to
                    pass
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None
        self._started = False

    def __enter__(self) -> "EmulatedLab":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def check(self) -> None:
        """Raise if a part of the lab has failed (the physics diverged, the hand line died)."""
        if self.physics is not None and self.physics.error is not None:
            raise LabError(f"the lab's physics stopped: {self.physics.error}") from self.physics.error
        if self.hand is not None and self.hand.error is not None:
            raise LabError(f"the hand emulator stopped: {self.hand.error}") from self.hand.error

    # ------------------------------------------------------------------ what a client needs
    @property
    def natnet_address(self) -> tuple[str, int]:
        return self.natnet.command_address

    @property
    def hand_port(self) -> str:
        return self.hand.port

    def addresses(self) -> dict[str, Any]:
        """Where each device answers: the CAN spec for ``wamd --can``, the hand's
        serial device, the NatNet server, and wamd's command address if the
        lab started it."""
        host, port = self.natnet_address
        out: dict[str, Any] = {"wamd_can": self.wamd_can, "hand_port": self.hand_port,
                               "natnet": f"{host}:{port}",
                               "natnet_mode": "multicast" if self.config.natnet_multicast else "unicast",
                               "natnet_convention": self.config.convention, "objects": list(self.config.objects)}
        if self.wamd is not None:
            out["wamd"] = self.wamd.config.listen
        return out

    # ------------------------------------------------------------------ the operator
    def _set_active(self, name: str, active: bool) -> None:
        b, g = self.index.object_body[name], self.index.object_geoms[name]
        self.model.body_gravcomp[b] = 0.0 if active else 1.0
        self.model.geom_contype[g] = self.model.geom_conaffinity[g] = 1 if active else 0
        if not active:
            a, v = self.index.object_qpos[name], self.index.object_qvel[name]
            self.data.qpos[a:a + 3] = self._parking[name]
            self.data.qpos[a + 3:a + 7] = (1.0, 0.0, 0.0, 0.0)
            self.data.qvel[v:v + 6] = 0.0

    def place_object(self, name: str, position, yaw: float = 0.0, *, mass: float | None = None,
                     friction: float | None = None) -> None:
        """Put ``name`` upright at ``position`` (base frame; z of its body
        origin) turned by ``yaw`` about z; every other object is taken away."""
        if name not in self.index.object_body:
            raise LabError(f"the lab has no {name!r}; its objects: {list(self.config.objects)}")
        p = np.asarray(position, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise LabError(f"place_object: position must be 3 finite numbers, got {position!r}")
        lock = self.physics.lock if self.physics is not None else threading.RLock()
        with lock:
            for o in self.config.objects:
                if o != name:
                    self._set_active(o, False)
            self._active = {name}
            b, g = self.index.object_body[name], self.index.object_geoms[name]
            if mass is not None:
                self.model.body_inertia[b] *= mass / float(self.model.body_mass[b])
                self.model.body_mass[b] = mass
            if friction is not None:
                self.model.geom_friction[g, 0] = friction
            self._set_active(name, True)
            a, v = self.index.object_qpos[name], self.index.object_qvel[name]
            self.data.qpos[a:a + 3] = p
            self.data.qpos[a + 3:a + 7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
            self.data.qvel[v:v + 6] = 0.0
            mujoco.mj_forward(self.model, self.data)

    def clear_table(self) -> None:
        """Take every object away."""
        lock = self.physics.lock if self.physics is not None else threading.RLock()
        with lock:
            for o in self.config.objects:
                self._set_active(o, False)
            self._active = set()
            mujoco.mj_forward(self.model, self.data)

    def operator(self, name: str, rng: np.random.Generator) -> None:
        """What the experimenter does at an episode's start: put ``name`` on
        the table where the simulated grasp task would (radius, azimuth, yaw,
        mass and friction drawn from ``rng`` by the same ranges and in the same
        order, :func:`wam_description.scene.sample_placement`). The real-robot environment's
        ``operator`` hook."""
        spec = OBJECTS[name]
        mass, friction = rng.uniform(*spec.mass_range), rng.uniform(*spec.friction_range)
        position, yaw = sample_placement(spec, rng, table_z(self.robot))
        self.place_object(name, position, yaw, mass=mass, friction=friction)

    # ------------------------------------------------------------------ truth (tests, never the env)
    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(position, rotation matrix) of ``name`` in the base frame."""
        with self.physics.lock:
            b = self.index.object_body[name]
            return self.data.xpos[b].copy(), self.data.xmat[b].reshape(3, 3).copy()

    def arm_q(self) -> np.ndarray:
        with self.physics.lock:
            return self.data.qpos[:self.dof].copy()

    def scene_qpos(self) -> np.ndarray:
        """Every joint of the scene now (MuJoCo's ``qpos``: the arm, the hand,
        the objects' free joints), from which a test recomputes the true
        contacts in a model of the same scene."""
        with self.physics.lock:
            return self.data.qpos.copy()

    def arm_marker_positions(self) -> np.ndarray:
        """The calibration markers in the base frame, now (M, 3)."""
        with self.physics.lock:
            return self._arm_markers()

    def _arm_markers(self) -> np.ndarray:
        d = self.data
        out = np.empty((len(self.marker_links), 3))
        for i, (k, s) in enumerate(zip(self.marker_links, self.marker_offsets)):
            site = self._frame_sites[k]
            out[i] = d.site_xpos[site] + d.site_xmat[site].reshape(3, 3) @ s
        return out

    # ------------------------------------------------------------------ the cameras' view
    def _scene(self, t: float):
        """The NatNet emulator's scene (called on its thread): the object in
        play as a rigid body (its markers are the scene's marker sites) and
        the arm's calibration markers, read under the physics lock."""
        bodies = []
        with self.physics.lock:
            for i, o in enumerate(self.config.objects):
                if o not in self._active:
                    continue
                b = self.index.object_body[o]
                T = np.eye(4)
                T[:3, :3] = self.data.xmat[b].reshape(3, 3)
                T[:3, 3] = self.data.xpos[b]
                bodies.append(SceneRigidBody(i + 1, o, T, self.index.object_markers[o]))
            loose = self._arm_markers() if self.arm_markers_visible else np.zeros((0, 3))
        return Scene(bodies, loose)


__all__ = ["EmulatedLab", "LabConfig", "LabError"]
