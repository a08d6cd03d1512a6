"""The NatNet client over real UDP sockets on loopback: against the
emulator (streaming at 100 Hz, unicast and multicast), and against a
hand-driven server socket where each datagram is sent by the test, so that
flags, counters and malformed packets are checked deterministically.

Every wait is bounded; no assertion depends on timing.
"""

from __future__ import annotations

import socket
import struct
import threading
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wam_bridge.tracking import natnet_encoder as E
from wam_bridge.tracking.errors import NatNetConnectionError, UnknownRigidBodyError
from wam_bridge.tracking.frames import CameraConvention, camera_T_object, invert_transform, make_transform
from wam_bridge.tracking.natnet import NatNetClient, NatNetClientConfig
from wam_lab.natnet_emulator import EmulatorConfig, NatNetEmulator, Scene, SceneRigidBody
from wam_bridge.tracking.natnet_types import NatNetVersion
from wam_bridge.tracking.observation import TrackingPipeline

CUP = np.array([[0.03, 0.0, 0.0], [-0.015, 0.026, 0.0], [-0.015, -0.026, 0.02], [0.0, 0.0, 0.08]])
T_BASE_CUP = make_transform(Rotation.from_euler("zyx", [0.4, -0.2, 0.1]).as_matrix(), [0.6, -0.1, 0.05])
LOOSE = np.array([[0.2, 0.1, 0.4], [0.0, 0.3, 0.2]])


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def static_scene(t: float) -> Scene:
    return Scene([SceneRigidBody(3, "cup", T_BASE_CUP, CUP)], LOOSE)


def camera_pose(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return make_transform(Rotation.random(random_state=rng).as_matrix(), rng.uniform(-1.5, 1.5, 3))


def wait_until(pred, timeout: float = 3.0, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def emulator_factory():
    started = []

    def make(**kw):
        scene = kw.pop("scene", static_scene)
        emu = NatNetEmulator(scene, EmulatorConfig(command_port=0, seed=1, **kw)).start()
        started.append(emu)
        return emu

    yield make
    for e in started:
        e.stop()


def client_for(emu: NatNetEmulator, **kw) -> NatNetClient:
    host, port = emu.command_address
    cfg = NatNetClientConfig(server_address=host, command_port=port, multicast=emu.config.multicast,
                             connect_timeout_s=2.0, **kw)
    return NatNetClient(cfg)


# --------------------------------------------------------------------------
# Against the emulator


@pytest.mark.parametrize("version", ["3.1", "4.1"])
@pytest.mark.parametrize("convention", [CameraConvention.MOTIVE_Y_UP, CameraConvention.LEFT_HANDED])
def test_unicast_end_to_end_recovers_the_scene_in_base_coordinates(emulator_factory, version, convention):
    T_cb = camera_pose(1)
    emu = emulator_factory(version=version, multicast=False, convention=convention, T_camera_base=T_cb)
    with client_for(emu) as client:
        assert client.version == NatNetVersion.parse(version)
        models = client.wait_for_model_definitions()
        f = client.wait_for_frame(timeout=2.0)
        pipe = TrackingPipeline(invert_transform(T_cb), convention)
        obs = pipe.observe(f, models)
    cup = obs.trackables["cup"]
    assert cup.tracking_valid and cup.id == 3
    assert np.allclose(cup.T_base_object, T_BASE_CUP, atol=2e-6)  # float32 on the wire
    assert np.allclose(cup.mbase, CUP, atol=1e-6)
    assert np.nanmax(cup.merr) < 1e-5  # every expected marker found on a measured one
    assert len(obs.raw_markers) == len(CUP) + len(LOOSE)
    for p in LOOSE:
        assert np.min(np.linalg.norm(obs.raw_markers - p, axis=1)) < 1e-5


def test_multicast_on_loopback(emulator_factory):
    port = free_udp_port()
    emu = emulator_factory(version="4.1", multicast=True, data_port=port, multicast_group="239.255.42.99")
    with client_for(emu) as client:
        info = client.server_info
        assert (info.multicast, info.data_port, info.multicast_address) == (True, port, "239.255.42.99")
        assert client.data_socket_address == ("239.255.42.99", port)
        client.wait_for_model_definitions()
        f1 = client.wait_for_frame(timeout=2.0)
        f2 = client.wait_for_frame(after=f1.frame_number, timeout=2.0)
        assert f2.frame_number > f1.frame_number
        assert client.latest_rigid_body("cup").rigid_body.tracking_valid
        assert emu.unicast_clients and client.stats.malformed == 0


def test_multicast_listening_without_serverinfo_when_the_version_is_configured(emulator_factory, caplog):
    """A multicast client told the stream version listens passively even if
    the command port does not answer (a server it cannot reach by unicast)."""
    port = free_udp_port()
    emulator_factory(version="3.1", multicast=True, data_port=port)
    dead = free_udp_port()
    cfg = NatNetClientConfig(server_address="127.0.0.1", command_port=dead, multicast=True, data_port=port,
                             version="3.1", connect_timeout_s=0.3, request_model_definitions=False)
    with NatNetClient(cfg) as client:
        assert client.server_info is None and client.version == NatNetVersion(3, 1)
        assert client.wait_for_frame(timeout=2.0).rigid_body(3) is not None
    assert "listening with configured NatNet 3.1" in caplog.text


def test_noise_occlusion_and_dropped_frames(emulator_factory):
    emu = emulator_factory(version="4.1", multicast=False, marker_noise_m=0.0005, marker_dropout=0.3,
                           frame_drop=0.3)
    numbers, valid, invalid = [], 0, 0
    with client_for(emu) as client:
        client.wait_for_model_definitions()
        last = None
        for _ in range(40):
            f = client.wait_for_frame(after=last, timeout=2.0)
            last = f.frame_number
            numbers.append(f.frame_number)
            rb = f.rigid_body(3)
            visible = [m for m in f.labeled_markers if m.model_id == 3 and not m.occluded]
            occluded = [m for m in f.labeled_markers if m.model_id == 3 and m.occluded]
            assert len(visible) + len(occluded) == len(CUP)
            if rb.tracking_valid:
                valid += 1
                assert len(visible) >= 3 and 0 < rb.mean_error < 0.005
            else:
                invalid += 1
                assert len(visible) < 3
    gaps = np.diff(numbers)
    assert np.all(gaps >= 1) and np.any(gaps > 1)  # dropped frames leave holes in the numbering
    assert emu.frames_dropped > 0 and valid > 0 and invalid > 0


def test_a_solve_from_swapped_markers_is_rejected_and_the_last_pose_held(emulator_factory):
    """Issue 15, item 2: two of the cup's markers swap labels in 30 % of frames, and Motive solves
    the cup from them (tracked, a wrong pose, a large mean error). The pipeline reports such a
    solve untracked at the last accepted pose; taken at its word, the cup's markers jump centimetres."""
    emu = emulator_factory(version="4.1", multicast=False, marker_noise_m=0.0003, marker_swap=0.3)
    y_up = CameraConvention.MOTIVE_Y_UP
    pipe = TrackingPipeline(np.eye(4), y_up)
    true_markers = CUP @ T_BASE_CUP[:3, :3].T + T_BASE_CUP[:3, 3]

    def off(T: np.ndarray) -> float:         # the farthest marker's displacement (a swap keeps the centroid)
        return float(np.linalg.norm(CUP @ T[:3, :3].T + T[:3, 3] - true_markers, axis=1).max())

    worst_held = worst_motive = 0.0
    rejected = 0
    with client_for(emu) as client:
        models = client.wait_for_model_definitions()
        last = None
        for _ in range(60):
            f = client.wait_for_frame(after=last, timeout=2.0)
            last = f.frame_number
            rb, cup = f.rigid_body(3), pipe.observe(f, models).trackables["cup"]
            assert rb.tracking_valid                                # Motive reports it tracked throughout
            rejected += cup.rejected
            assert cup.tracking_valid != cup.rejected               # (every marker is in view)
            worst_held = max(worst_held, off(cup.T_base_object))    # accepted, or the last accepted held
            worst_motive = max(worst_motive, off(camera_T_object(rb.position, rb.orientation, y_up)))
    assert emu.markers_swapped > 0 and rejected > 0 and pipe.rejected["cup"] == rejected
    assert worst_held < 0.002
    assert worst_motive > 0.01


def test_unicast_keepalive_keeps_the_stream_coming(emulator_factory):
    emu = emulator_factory(version="4.1", multicast=False, unicast_timeout_s=0.3)
    with client_for(emu, keepalive_interval_s=0.05) as client:
        f = client.wait_for_frame(timeout=2.0)
        wait_until(lambda: emu.requests.get("keepalive", 0) >= 10, 5.0, "10 keepalives")
        # far past the 0.3 s timeout, frames still arrive
        assert client.wait_for_frame(after=f.frame_number, timeout=2.0).frame_number > f.frame_number
    silent = client_for(emu, keepalive_interval_s=60.0)  # sends one keepalive, then none
    with silent:
        silent.wait_for_frame(timeout=2.0)
        wait_until(lambda: silent.command_socket_address not in [tuple(a) for a in emu.unicast_clients], 3.0,
                   "the emulator to drop the silent client")


def test_bitstream_switch(emulator_factory):
    emu = emulator_factory(version="4.1", multicast=False)
    with client_for(emu) as client:
        client.set_bitstream_version("3.1")
        assert client.version == NatNetVersion(3, 1) and emu.version == "3.1"
        f = client.wait_for_frame(timeout=2.0)
        f = client.wait_for_frame(after=f.frame_number, timeout=2.0)
        assert f.version == NatNetVersion(3, 1) and f.rigid_body(3).tracking_valid


def test_no_server_is_a_clear_error():
    port = free_udp_port()
    client = NatNetClient(NatNetClientConfig(server_address="127.0.0.1", command_port=port, multicast=False,
                                             connect_timeout_s=0.3))
    with pytest.raises(NatNetConnectionError, match=f"no SERVERINFO from NatNet server 127.0.0.1:{port}"):
        client.connect()


# --------------------------------------------------------------------------
# Against a hand-driven server socket


class ScriptedServer:
    """A UDP socket playing the server: the test decides every datagram."""

    def __init__(self, version: str = "4.1"):
        self.version = version
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.client_addr = None

    @property
    def address(self):
        return self.sock.getsockname()

    def recv_id(self) -> int:
        data, addr = self.sock.recvfrom(65536)
        self.client_addr = addr
        return struct.unpack_from("<H", data)[0]

    def expect(self, message_id: int, max_other: int = 50) -> None:
        for _ in range(max_other):
            if self.recv_id() == message_id:
                return
        raise AssertionError(f"message {message_id} never arrived")

    def send(self, pkt: bytes) -> None:
        self.sock.sendto(pkt, self.client_addr)

    def frame(self, n: int, rb_ids=(1,), params: int = 0) -> bytes:
        return E.encode_frame(E.FrameSpec(n, rigid_bodies=[E.EncRigidBody(i, (0.1 * i, 0, 0), (0, 0, 0, 1))
                                                           for i in rb_ids], params=params), self.version)

    def close(self):
        self.sock.close()


@pytest.fixture
def scripted():
    srv = ScriptedServer()
    host, port = srv.address
    client = NatNetClient(NatNetClientConfig(server_address=host, command_port=port, multicast=False,
                                             keepalive_interval_s=0.05, connect_timeout_s=2.0))
    # answer the handshake from a helper thread while connect() blocks
    def serve_connect():
        srv.expect(E.NAT_CONNECT)
        srv.send(E.encode_server_info(E.ServerInfoSpec(natnet_version=(4, 1, 0, 0), multicast=False)))
    t = threading.Thread(target=serve_connect)
    t.start()
    client.connect()
    t.join(timeout=3)
    srv.expect(E.NAT_REQUEST_MODELDEF)
    srv.send(E.encode_model_definitions([E.EncRigidBodyDesc("cup", 1, CUP.tolist())], "4.1"))
    client.wait_for_model_definitions()
    yield srv, client
    client.close()
    srv.close()


def test_frame_updated_flag(scripted):
    srv, client = scripted
    assert client.snapshot().frame is None and not client.snapshot().frame_updated
    srv.send(srv.frame(1))
    client.wait_for_frame(after=0, timeout=2.0)
    s1, s2 = client.snapshot(), client.snapshot()
    assert (s1.frame.frame_number, s1.frame_updated) == (1, True)
    assert (s2.frame.frame_number, s2.frame_updated) == (1, False)  # same data, flagged stale (§3.4.2)
    srv.send(srv.frame(2))
    client.wait_for_frame(after=1, timeout=2.0)
    s3 = client.snapshot()
    assert (s3.frame.frame_number, s3.frame_updated) == (2, True)
    sample = client.latest_rigid_body("cup")
    assert sample.frame_number == 2 and sample.rigid_body.position == pytest.approx((0.1, 0.0, 0.0))


def test_malformed_packets_are_counted_and_the_thread_keeps_decoding(scripted):
    srv, client = scripted
    good = srv.frame(10)
    bad = [good[:20], b"\x07\x00", good[:4] + b"\x00" * 3, E.encode_frame(E.FrameSpec(1), "3.1"),
           struct.pack("<HH", 7, 8) + struct.pack("<ii", 1, 1 << 30), struct.pack("<HH", 99, 0)]
    for pkt in bad:
        fixed = bytearray(pkt)
        if len(fixed) >= 4 and pkt is not bad[2]:
            struct.pack_into("<H", fixed, 2, len(fixed) - 4)
        srv.send(bytes(fixed))
    wait_until(lambda: client.stats.malformed >= len(bad), 3.0, "malformed packets to be counted")
    srv.send(good)
    assert client.wait_for_frame(after=9, timeout=2.0).frame_number == 10
    st = client.stats
    assert st.malformed == len(bad) and st.frames == 1 and st.last_error


def test_unknown_rigid_body_ids_are_reported(scripted):
    srv, client = scripted
    srv.send(srv.frame(5, rb_ids=(1, 99)))
    client.wait_for_frame(after=4, timeout=2.0)
    assert client.stats.unknown_rigid_body_ids == {99}
    with pytest.raises(UnknownRigidBodyError, match=r"rigid body 99 is not in the server's model definitions; "
                                                    r"known: 1 \('cup'\)"):
        client.latest_rigid_body(99)
    with pytest.raises(UnknownRigidBodyError, match="'mug'"):
        client.latest_rigid_body("mug")
    assert client.latest_rigid_body(1).frame_number == 5


def test_models_changed_flag_makes_the_client_ask_again_and_keepalives_flow(scripted):
    srv, client = scripted
    srv.send(srv.frame(7, params=0x02))
    srv.expect(E.NAT_REQUEST_MODELDEF)  # KEEPALIVEs may come first; bounded
    srv.expect(E.NAT_KEEPALIVE)


# --------------------------------------------------------------------------
# The cameras' clock on ours (issue 15 item 6), and a disordered stream


def test_the_cameras_clock_is_mapped_to_ours_within_a_millisecond(emulator_factory):
    """A camera clock 1000 ppm slow (6 ms over the run) and 50 s ahead,
    Motive's 8 ms from mid-exposure to transmission, up to 2 ms of network
    delay, and a 0.5 s dropout midway: every exposure after the first second
    is placed within 1 ms of when the emulator really exposed it. Stamping a
    frame at its arrival instead is 8-10 ms late."""
    emu_holder = {}

    def drop_midway(t: float) -> Scene:
        if 2.5 < t < 2.52 and "emu" in emu_holder and not emu_holder.get("dropped"):
            emu_holder["dropped"] = True
            emu_holder["emu"].drop_for(0.5)
        return static_scene(t)

    emu = emulator_factory(version="4.1", multicast=False, scene=drop_midway, clock_offset_s=-50.0,
                           clock_drift_ppm=1000.0, exposure_latency_s=0.008, send_jitter_s=0.002)
    emu_holder["emu"] = emu
    got: list[tuple[int, float | None, float]] = []
    client = client_for(emu)
    client.on_frame = lambda f: got.append((f.frame_number, client.seen_at(f), time.monotonic()))
    with client:
        wait_until(lambda: len(got) > 500, timeout=30.0, what="500 frames")
    truth = dict(emu.exposures)
    t_first = truth[got[0][0]]
    late = [(n, seen, arrived) for n, seen, arrived in got if truth[n] > t_first + 1.0]
    err = np.array([seen - truth[n] for n, seen, _ in late])
    assert np.abs(err).max() < 1e-3, np.abs(err).max()
    naive = np.array([arrived - truth[n] for n, _, arrived in late])
    assert naive.min() > 0.008                                  # at least Motive's latency late
    assert emu.frames_dropped >= 40                              # the dropout happened (0.5 s at 100 Hz)


def test_a_frame_overtaken_on_the_way_never_replaces_a_newer_one(emulator_factory):
    """Up to 30 ms of delay at 100 Hz: frames arrive out of order. The client
    keeps the newest as its latest and counts the late ones."""
    emu = emulator_factory(version="4.1", multicast=False, send_jitter_s=0.03)
    got: list[int] = []
    client = client_for(emu)
    client.on_frame = lambda f: got.append(f.frame_number)
    with client:
        wait_until(lambda: client.stats.out_of_order >= 10, timeout=30.0, what="10 late frames")
    latest = client.latest_frame().frame_number                 # closed: nothing arrives any more
    assert got == sorted(got) and len(set(got)) == len(got)    # never back in time
    assert latest == got[-1]
