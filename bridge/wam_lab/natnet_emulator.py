"""A NatNet server emulator: streams a scene's markers and rigid bodies over
real UDP, as Motive would (thesis §3.1.2: about 100 Hz).

The scene comes from a callable ``scene(t) -> Scene`` giving, at time ``t``
seconds after start, every rigid body's pose and the loose markers in the
**robot base frame**; the lead hooks it to the MuJoCo simulation. The
emulator then does what the camera system does:

1. moves everything into the camera frame with a ground-truth
   ``T_camera^base`` (the pose the calibration has to recover) and into the
   stream's coordinates (left-handed, Y-up or Z-up; :mod:`.frames`);
2. adds Gaussian marker noise (σ per axis), drops markers (occlusion) with a
   per-marker probability, drops whole frames with another, and swaps two
   markers' labels in a rigid body with a third (``marker_swap``);
3. solves each rigid body's pose from its *noisy visible* markers with the
   same rigid fit the client-side code uses (needs 3 markers, else the body
   is sent with tracking-valid cleared), and reports the mean marker error;
4. stamps each frame on a camera clock of its own (an offset and a drift
   from this host's, ``clock_offset_s`` and ``clock_drift_ppm``), its
   mid-exposure ``exposure_latency_s`` before its transmission, as Motive's
   pipeline does; ``exposures`` keeps when each frame was really exposed
   (this host's clock), the truth a clock mapping is checked against;
5. encodes FRAMEOFDATA with the independent :mod:`.natnet_encoder`
   (NatNet 3.0 to 4.2), multicast to the group or unicast to every client
   that sent CONNECT / KEEPALIVE recently, each after a random extra delay
   up to ``send_jitter_s`` (beyond a period, frames overtake each other), and
   not at all during a dropout (:meth:`NatNetEmulator.drop_for`);
6. answers CONNECT (SERVERINFO), REQUEST_MODELDEF (MODELDEF with each rigid
   body's marker base positions), REQUEST_FRAMEOFDATA, KEEPALIVE,
   DISCONNECT and the ``Bitstream[,M.m]`` command on its command port.

Request parsing here is a few lines of :mod:`struct`, separate from the
client's decoder.

Hooking a simulation (the scene is called from the emulator's thread, so it
should read a snapshot of the simulation state, not step it)::

    def scene(t):
        with sim_lock:
            T = body_pose_in_base(data, "cup")          # 4x4 from MuJoCo xpos/xmat
        return Scene([SceneRigidBody(1, "cup", T, CUP_MARKERS)], robot_marker_positions())

    cfg = EmulatorConfig(command_port=0, multicast=False, T_camera_base=T_cb, marker_noise_m=3e-4)
    with NatNetEmulator(scene, cfg) as emu:
        ...  # NatNetClient(NatNetClientConfig(command_port=emu.command_address[1], multicast=False))
"""

from __future__ import annotations

import logging
import socket
import heapq
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from wam_bridge.tracking import natnet_encoder as enc
from wam_bridge.tracking.errors import FrameConversionError, NatNetConnectionError
from wam_bridge.tracking.frames import (CameraConvention, apply_transform, camera_to_stream_points, check_transform,
                                        convention_matrix, matrix_to_quaternion)
from wam_bridge.tracking.markers import fit_rigid_transform

log = logging.getLogger(__name__)

DEFAULT_MULTICAST_GROUP = "239.255.42.99"


@dataclass(frozen=True)
class SceneRigidBody:
    """A trackable: its pose in the robot base frame and its markers in its
    own (right-handed) frame."""

    id: int
    name: str
    T_base_object: np.ndarray  # 4x4
    marker_offsets: np.ndarray  # (n, 3) m, object frame


@dataclass(frozen=True)
class Scene:
    rigid_bodies: Sequence[SceneRigidBody] = ()
    markers: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (m, 3) loose markers, base frame


SceneFn = Callable[[float], Scene]


@dataclass
class EmulatorConfig:
    """Settings of the emulated camera system."""

    version: str = "4.1"  # NatNet bitstream: 3.0, 3.1, 4.0, 4.1, 4.2
    rate_hz: float = 100.0  # thesis §3.1.2: the cameras refresh at about 100 Hz
    address: str = "127.0.0.1"  # command socket (and unicast source) address
    command_port: int = 1510  # 0: ephemeral (tests)
    data_port: int = 1511  # multicast destination port
    multicast: bool = True  # Motive's default streaming mode
    multicast_group: str = DEFAULT_MULTICAST_GROUP
    multicast_interface: str = "127.0.0.1"
    multicast_ttl: int = 1
    T_camera_base: np.ndarray = field(default_factory=lambda: np.eye(4))  # ground truth, right-handed camera frame
    convention: CameraConvention = CameraConvention.MOTIVE_Y_UP  # coordinates streamed
    marker_noise_m: float = 0.0  # σ per axis of the marker positions
    marker_dropout: float = 0.0  # probability a marker is occluded in a frame
    frame_drop: float = 0.0  # probability a whole frame is not sent
    # probability, per rigid body and frame, that its solver swaps the labels of
    # two visible markers (markers passing close: Motive then solves the body from
    # the mislabelled markers, a wrong pose with a large mean error, and lists the
    # two markers under each other's labels). What the safety case expects: the
    # pipeline rejects the solve (tracking_valid False, the last accepted pose
    # held), test_a_solve_from_swapped_markers_is_rejected_and_the_last_pose_held
    marker_swap: float = 0.0
    shuffle_unlabeled: bool = True  # loose markers carry no identity from frame to frame
    clock_offset_s: float = 0.0  # the camera clock reads 0 at this host's monotonic clock_offset_s
    clock_drift_ppm: float = 0.0  # this host's clock runs this much faster than the camera's
    exposure_latency_s: float = 0.0  # mid-exposure this long before transmission (Motive's pipeline)
    send_jitter_s: float = 0.0  # each frame leaves after a uniform extra delay up to this (the network)
    unicast_timeout_s: float = 5.0  # unicast clients silent this long are dropped
    marker_size_m: float = 0.014
    seed: int | None = None
    application_name: str = "wam-natnet-emulator"
    application_version: tuple[int, int, int, int] = (3, 1, 0, 0)

    def __post_init__(self) -> None:
        self.convention = CameraConvention.parse(self.convention)
        self.T_camera_base = check_transform(self.T_camera_base, "T_camera^base")
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz}")
        if not (0.0 <= self.exposure_latency_s < 1.0 and 0.0 <= self.send_jitter_s < 1.0):
            raise ValueError(f"exposure_latency_s and send_jitter_s must be in [0, 1) s, got "
                             f"{self.exposure_latency_s}, {self.send_jitter_s}")
        if not abs(self.clock_drift_ppm) < 1e5:
            raise ValueError(f"clock_drift_ppm must be within ±1e5, got {self.clock_drift_ppm}")
        for name in ("marker_dropout", "frame_drop", "marker_swap"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} is a probability in [0, 1], got {p}")
        if self.marker_noise_m < 0:
            raise ValueError(f"marker_noise_m must be >= 0, got {self.marker_noise_m}")
        enc._version(self.version)  # raises for unsupported versions


class NatNetEmulator:
    """A NatNet server on UDP. Use as a context manager or call
    :meth:`start` / :meth:`stop`."""

    def __init__(self, scene: SceneFn, config: EmulatorConfig | None = None):
        self.scene = scene
        self.config = config or EmulatorConfig()
        self._version = enc._version(self.config.version)
        self._rng = np.random.default_rng(self.config.seed)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._clients: dict[tuple[str, int], float] = {}
        self._descriptions: list[SceneRigidBody] = []
        self._last_pose: dict[int, tuple[tuple[float, ...], tuple[float, ...]]] = {}
        self._last_frame: bytes | None = None
        self._models_changed = False
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._t0 = 0.0
        self.frame_number = 0
        self.frames_sent = 0
        self.frames_dropped = 0
        self.markers_swapped = 0  # rigid-body solves from two swapped markers (marker_swap)
        self.requests: dict[str, int] = {}
        self.exposures: deque[tuple[int, float]] = deque(maxlen=100_000)   # (frame number, host mid-exposure s)
        self._drop_until = 0.0

    # ------------------------------------------------------------------ API

    @property
    def command_address(self) -> tuple[str, int]:
        if self._cmd is None:
            raise NatNetConnectionError("emulator not started")
        return self._cmd.getsockname()[:2]

    @property
    def version(self) -> str:
        return "%d.%d" % self._version

    @property
    def unicast_clients(self) -> list[tuple[str, int]]:
        with self._lock:
            return list(self._clients)

    def start(self) -> "NatNetEmulator":
        c = self.config
        self._cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._cmd.bind((c.address, c.command_port))
        self._cmd.settimeout(0.05)
        self._data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if c.multicast:
            self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(c.multicast_interface))
            self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, c.multicast_ttl)
            self._data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        self._data.bind((c.multicast_interface if c.multicast else c.address, 0))
        self._descriptions = list(self.scene(0.0).rigid_bodies)
        self._t0 = time.monotonic()
        self._stop.clear()
        self._threads = [threading.Thread(target=self._command_loop, name="natnet-emu-cmd", daemon=True),
                         threading.Thread(target=self._stream_loop, name="natnet-emu-data", daemon=True)]
        for t in self._threads:
            t.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []
        for s in (self._cmd, self._data):
            if s is not None:
                s.close()

    def drop_for(self, seconds: float) -> None:
        """A dropout: no frame is sent for ``seconds`` from now (the cameras
        occluded, the network down); frames are still built and counted as
        dropped."""
        self._drop_until = time.monotonic() + max(0.0, float(seconds))

    def camera_ticks(self, host_s: float) -> int:
        """This host's monotonic ``host_s`` on the camera's clock (ns ticks:
        SERVERINFO's default HighResClockFrequency)."""
        c = self.config
        return max(0, int(round((host_s - c.clock_offset_s) / (1.0 + 1e-6 * c.clock_drift_ppm) * 1e9)))

    def __enter__(self) -> "NatNetEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------ encoding

    def model_definitions_packet(self) -> bytes:
        K = convention_matrix(self.config.convention)
        datasets: list[object] = []
        for rb in self._descriptions:
            offsets_stream = [tuple(m) for m in np.asarray(rb.marker_offsets, float) @ K]  # K^T m per row
            names = [f"{rb.name}_{i + 1}" for i in range(len(offsets_stream))]
            datasets.append(enc.EncMarkerSetDesc(rb.name, names))
            datasets.append(enc.EncRigidBodyDesc(rb.name, rb.id, offsets_stream, marker_names=names))
        datasets.append(enc.EncMarkerSetDesc("all", [f"{rb.name}_{i + 1}" for rb in self._descriptions
                                                     for i in range(len(rb.marker_offsets))]))
        return enc.encode_model_definitions(datasets, self._version)

    def server_info_packet(self) -> bytes:
        c = self.config
        return enc.encode_server_info(enc.ServerInfoSpec(
            application_name=c.application_name, application_version=c.application_version,
            natnet_version=(*self._version, 0, 0), data_port=c.data_port, multicast=c.multicast,
            multicast_address=c.multicast_group))

    def _noisy(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Noise and occlusion of (n, 3) stream-frame markers: (noisy, visible mask)."""
        c = self.config
        noisy = pts + (self._rng.normal(0.0, c.marker_noise_m, pts.shape) if c.marker_noise_m > 0 else 0.0)
        visible = self._rng.random(len(pts)) >= c.marker_dropout if c.marker_dropout > 0 else np.ones(len(pts), bool)
        return noisy, visible

    def build_frame(self, t: float, frame_number: int) -> bytes:
        """Encode the scene at time ``t`` as one FRAMEOFDATA datagram."""
        c = self.config
        scene = self.scene(t)
        ids = [rb.id for rb in scene.rigid_bodies]
        if ids != [rb.id for rb in self._descriptions]:
            with self._lock:
                self._descriptions = list(scene.rigid_bodies)
            self._models_changed = True
        to_stream = lambda p_base: camera_to_stream_points(apply_transform(c.T_camera_base, p_base), c.convention)
        K = convention_matrix(c.convention)
        rigid_bodies, labeled, marker_sets, all_markers = [], [], [], []
        for rb in scene.rigid_bodies:
            offsets = np.asarray(rb.marker_offsets, float).reshape(-1, 3)
            true_pts = to_stream(apply_transform(np.asarray(rb.T_base_object, float), offsets))
            noisy, visible = self._noisy(true_pts)
            shown = np.flatnonzero(visible)
            if c.marker_swap > 0 and len(shown) >= 2 and self._rng.random() < c.marker_swap:
                i, j = self._rng.choice(shown, 2, replace=False)
                noisy[[i, j]] = noisy[[j, i]]
                self.markers_swapped += 1
            model = offsets @ K  # marker base positions in the stream's object frame (K^T m)
            obs = np.where(visible[:, None], noisy, np.nan)
            try:
                fit = fit_rigid_transform(model, obs)
                pos = tuple(fit.T[:3, 3])
                quat = tuple(matrix_to_quaternion(fit.T[:3, :3]))
                self._last_pose[rb.id] = (pos, quat)
                solved = apply_transform(fit.T, model)
                rigid_bodies.append(enc.EncRigidBody(rb.id, pos, quat, fit.mean_error, True))
                residuals = np.linalg.norm(solved - np.nan_to_num(obs), axis=1)
            except FrameConversionError:  # fewer than 3 markers (or collinear): not tracked this frame
                pos, quat = self._last_pose.get(rb.id, ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
                rigid_bodies.append(enc.EncRigidBody(rb.id, pos, quat, 0.0, False))
                solved, residuals = true_pts, np.zeros(len(offsets))
            for i in range(len(offsets)):
                if visible[i]:
                    params, p, res = 0x02 | 0x04 | 0x08, noisy[i], residuals[i]
                else:  # Motive lists an occluded model marker at its solved position
                    params, p, res = 0x01 | 0x04 | 0x08, solved[i], 0.0
                labeled.append(enc.EncMarker(rb.id, i + 1, tuple(p), c.marker_size_m, params, float(res)))
            marker_sets.append(enc.EncMarkerSet(rb.name, [tuple(p) for p in noisy[visible]]))
            all_markers += [tuple(p) for p in noisy[visible]]
        loose = np.asarray(scene.markers, float).reshape(-1, 3)
        unlabeled: list[tuple[float, ...]] = []
        if len(loose):
            noisy, visible = self._noisy(to_stream(loose))
            pts = noisy[visible]
            if c.shuffle_unlabeled:
                pts = pts[self._rng.permutation(len(pts))]
            unlabeled = [tuple(p) for p in pts]
            labeled += [enc.EncMarker(0, i + 1, p, c.marker_size_m, 0x10 | 0x02) for i, p in enumerate(unlabeled)]
        marker_sets.append(enc.EncMarkerSet("all", all_markers))
        now = time.monotonic()
        wall = time.time()
        params = 0x02 if self._models_changed else 0
        self._models_changed = False
        mid = now - c.exposure_latency_s
        self.exposures.append((frame_number, mid))
        spec = enc.FrameSpec(
            frame_number=frame_number, marker_sets=marker_sets, unlabeled_markers=unlabeled,
            rigid_bodies=rigid_bodies, labeled_markers=labeled, timestamp=t,
            timecode=0, timecode_sub=0, stamp_camera_mid_exposure=self.camera_ticks(mid),
            stamp_data_received=self.camera_ticks(now), stamp_transmit=self.camera_ticks(now),
            precision_timestamp_secs=int(wall),
            precision_timestamp_frac=int((wall % 1.0) * 2 ** 31), params=params)
        return enc.encode_frame(spec, self._version)

    # ------------------------------------------------------------- threads

    def _send_stream(self, pkt: bytes) -> None:
        c = self.config
        assert self._data is not None and self._cmd is not None
        if c.multicast:
            self._data.sendto(pkt, (c.multicast_group, c.data_port))
            return
        now = time.monotonic()
        with self._lock:
            for addr, seen in list(self._clients.items()):
                if now - seen > c.unicast_timeout_s:
                    del self._clients[addr]
            targets = list(self._clients)
        for addr in targets:
            try:
                self._cmd.sendto(pkt, addr)  # unicast frames go to the client's command socket
            except OSError as e:
                log.debug("unicast send to %s failed: %s", addr, e)

    def _stream_loop(self) -> None:
        period = 1.0 / self.config.rate_hz
        next_t = time.monotonic()
        pending: list[tuple[float, int, bytes]] = []   # frames delayed by send_jitter_s: (due, number, datagram)
        while not self._stop.is_set():
            now = time.monotonic()
            while pending and pending[0][0] <= now:
                self._send_frame(heapq.heappop(pending)[2])
            wake = min(next_t, pending[0][0]) if pending else next_t
            if now < wake:
                self._stop.wait(wake - now)
                continue
            next_t += period
            if next_t < now:  # fell behind: skip ticks rather than burst
                next_t = now + period
            self.frame_number += 1
            try:
                pkt = self.build_frame(now - self._t0, self.frame_number)
            except Exception:  # a scene error must not kill the server
                log.exception("emulator: building frame %d failed", self.frame_number)
                continue
            self._last_frame = pkt
            if (self.config.frame_drop > 0 and self._rng.random() < self.config.frame_drop) or now < self._drop_until:
                self.frames_dropped += 1
                continue
            jitter = self._rng.uniform(0.0, self.config.send_jitter_s) if self.config.send_jitter_s > 0 else 0.0
            if jitter > 0:
                heapq.heappush(pending, (now + jitter, self.frame_number, pkt))
            else:
                self._send_frame(pkt)

    def _send_frame(self, pkt: bytes) -> None:
        try:
            self._send_stream(pkt)
            self.frames_sent += 1
        except OSError as e:
            log.warning("emulator: send failed: %s", e)

    def _reply(self, pkt: bytes, addr: tuple[str, int]) -> None:
        assert self._cmd is not None
        try:
            self._cmd.sendto(pkt, addr)
        except OSError as e:
            log.debug("reply to %s failed: %s", addr, e)

    def _command_loop(self) -> None:
        assert self._cmd is not None
        while not self._stop.is_set():
            try:
                data, addr = self._cmd.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            self._handle_request(data, addr[:2])

    def _handle_request(self, data: bytes, addr: tuple[str, int]) -> None:
        if len(data) < 4:
            self._count("short")
            self._reply(enc.encode_simple(enc.NAT_UNRECOGNIZED_REQUEST), addr)
            return
        msg_id, size = struct.unpack_from("<HH", data, 0)
        body = data[4:4 + size]
        now = time.monotonic()
        if msg_id == enc.NAT_CONNECT:
            self._count("connect")
            with self._lock:
                self._clients[addr] = now
            self._reply(self.server_info_packet(), addr)
        elif msg_id == enc.NAT_KEEPALIVE:
            self._count("keepalive")
            with self._lock:
                self._clients[addr] = now
        elif msg_id == enc.NAT_REQUEST_MODELDEF:
            self._count("modeldef")
            with self._lock:
                pkt = self.model_definitions_packet()
            self._reply(pkt, addr)
        elif msg_id == enc.NAT_REQUEST_FRAMEOFDATA:
            self._count("frame")
            if self._last_frame is not None:
                self._reply(self._last_frame, addr)
        elif msg_id == enc.NAT_DISCONNECT:
            self._count("disconnect")
            with self._lock:
                self._clients.pop(addr, None)
        elif msg_id == enc.NAT_REQUEST:
            text = body.split(b"\0", 1)[0].decode("utf-8", errors="replace")
            self._count("request")
            self._reply(self._command(text), addr)
        else:
            self._count("unrecognized")
            self._reply(enc.encode_simple(enc.NAT_UNRECOGNIZED_REQUEST), addr)

    def _command(self, text: str) -> bytes:
        """The string commands the emulator understands (Motive has many more)."""
        parts = [p.strip() for p in text.split(",")]
        if parts[0] == "Bitstream":
            if len(parts) == 1:
                return enc.encode_response_text("Bitstream,%d.%d" % self._version)
            try:
                self._version = enc._version(parts[1])
            except ValueError:
                return enc.encode_response_code(-1)
            self._models_changed = True
            return enc.encode_response_code(0)
        return enc.encode_simple(enc.NAT_UNRECOGNIZED_REQUEST)

    def _count(self, what: str) -> None:
        self.requests[what] = self.requests.get(what, 0) + 1
