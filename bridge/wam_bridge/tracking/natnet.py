"""NatNet streaming client: receives OptiTrack frames over UDP on a thread of
its own and keeps the latest frame and the latest sample of every rigid body
(thesis §3.1.2, §3.4.2).

The thesis's MATLAB code was single-threaded and polled the Tracking Tools
API whenever a robot packet arrived, so it recorded with every sample a flag
saying whether camera data was new on that step (§3.4.2). Here a receive
thread decodes every datagram as it arrives; :meth:`NatNetClient.snapshot`
returns the latest frame together with that *frame-updated* flag.

Connection (ecosystem.md §5): the client sends CONNECT to the server's
command port (1510) and reads SERVERINFO for the stream version, data port
and multicast group. Multicast (Motive's default): frames arrive on the data
port (1511) of group 239.255.42.99, which the client joins on
``local_address``. Unicast: frames come back to the client's command socket,
and the client must send KEEPALIVE periodically.

A malformed datagram never stops the receive thread: the decode error is
counted in :attr:`NatNetClient.stats` (with the last message) and the next
datagram is decoded as usual. Rigid-body ids absent from the server's model
definitions are collected in ``stats.unknown_rigid_body_ids`` and logged
once each; asking for one raises :class:`~.errors.UnknownRigidBodyError`.

Example::

    cfg = NatNetClientConfig(server_address="192.168.1.10", local_address="192.168.1.20")
    with NatNetClient(cfg) as client:
        client.wait_for_model_definitions()
        sample = client.latest_rigid_body("cup")
"""

from __future__ import annotations

import copy
import logging
import selectors
import socket
import sys
import threading
import time
from dataclasses import dataclass
from typing import Callable

from ..clock_map import ClockMap
from . import natnet_encoder as enc
from .errors import NatNetConnectionError, NatNetDecodeError, UnknownRigidBodyError, UnsupportedVersionError
from .natnet_decoder import check_version, decode_message
from .natnet_types import (DecodeStats, Frame, MessageString, ModelDefinitions, NatNetVersion, Response,
                           RigidBody, ServerInfo, UnrecognizedRequest)

log = logging.getLogger(__name__)

DEFAULT_MULTICAST_GROUP = "239.255.42.99"


# a frame at most this many numbers older than the latest was overtaken on the way; further back
# it is a stream that restarted or looped (Motive's playback of a take), which is taken
_OVERTAKEN_FRAMES = 10


@dataclass
class NatNetClientConfig:
    """Where the server is and how to listen."""

    server_address: str = "127.0.0.1"
    command_port: int = 1510
    local_address: str = "127.0.0.1"  # interface to bind and to join the multicast group on
    multicast: bool = True  # Motive's default; False for unicast
    multicast_group: str | None = None  # None: from SERVERINFO, else 239.255.42.99
    data_port: int | None = None  # None: from SERVERINFO, else 1511
    version: str | None = None  # force the stream version instead of SERVERINFO's
    connect_timeout_s: float = 2.0  # waiting for SERVERINFO
    connect_retry_s: float = 0.25  # CONNECT is resent this often while waiting
    keepalive_interval_s: float = 1.0  # unicast only
    request_model_definitions: bool = True  # ask for MODELDEF on connect and when models change
    receive_buffer_bytes: int = 1 << 22
    poll_interval_s: float = 0.05  # receive thread wake-up (stop flag, keepalive)


@dataclass(frozen=True)
class RigidBodySample:
    """The latest streamed state of one rigid body."""

    rigid_body: RigidBody
    frame_number: int
    timestamp: float  # server time, s
    received_at: float  # time.monotonic() at reception
    seen_at: float | None = None  # time.monotonic() of the cameras' mid-exposure (None: a server before NatNet 3)


@dataclass(frozen=True)
class Snapshot:
    """The latest frame and whether it arrived since the previous snapshot
    (thesis §3.4.2 'frame updated' flag)."""

    frame: Frame | None
    frame_updated: bool


class NatNetClient:
    """A NatNet client with a receive thread. Thread-safe readers."""

    def __init__(self, config: NatNetClientConfig | None = None,
                 on_frame: Callable[[Frame], None] | None = None):
        self.config = config or NatNetClientConfig()
        self.on_frame = on_frame
        self._lock = threading.Lock()
        self._frame_cond = threading.Condition(self._lock)
        self._models_cond = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._version: NatNetVersion | None = (
            NatNetVersion.parse(self.config.version) if self.config.version else None)
        if self._version is not None:
            check_version(self._version)
        self._server_info: ServerInfo | None = None
        self._models: ModelDefinitions | None = None
        self._frame: Frame | None = None
        self._frame_seq = 0
        self._snapshot_seq = 0
        self._latest: dict[int, RigidBodySample] = {}
        self._responses: list[Response | MessageString | UnrecognizedRequest] = []
        self._stats = DecodeStats()
        self._last_keepalive = 0.0
        self._clock: ClockMap | None = None   # Motive's clock on ours (SERVERINFO's clock frequency, NatNet >= 3)

    # -------------------------------------------------------------- set-up

    @property
    def server_address(self) -> tuple[str, int]:
        return (self.config.server_address, self.config.command_port)

    @property
    def version(self) -> NatNetVersion | None:
        return self._version

    @property
    def server_info(self) -> ServerInfo | None:
        return self._server_info

    @property
    def command_socket_address(self) -> tuple[str, int]:
        if self._cmd is None:
            raise NatNetConnectionError("client not connected")
        return self._cmd.getsockname()[:2]

    @property
    def data_socket_address(self) -> tuple[str, int] | None:
        return None if self._data is None else self._data.getsockname()[:2]

    def connect(self) -> "NatNetClient":
        """Open the sockets, exchange CONNECT/SERVERINFO, start receiving."""
        c = self.config
        self._cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._cmd.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, c.receive_buffer_bytes)
        self._cmd.bind((c.local_address, 0))
        try:
            info = self._handshake()
            if info is not None:
                self._take_server_info(info)
                if c.version is None:
                    check_version(info.natnet_version)
                    self._version = info.natnet_version
            if c.multicast:
                self._open_multicast(info)
        except BaseException:
            self._cmd.close()
            self._cmd = None
            raise
        self._stop.clear()
        self._thread = threading.Thread(target=self._receive_loop, name="natnet-rx", daemon=True)
        self._thread.start()
        if c.request_model_definitions:
            self.request_model_definitions()
        return self

    def _handshake(self) -> ServerInfo | None:
        """CONNECT until SERVERINFO arrives (bounded by connect_timeout_s).
        Without an answer a configured version lets a multicast client listen
        passively; otherwise it is an error."""
        c = self.config
        assert self._cmd is not None
        deadline = time.monotonic() + c.connect_timeout_s
        next_send = 0.0
        v = self._version
        requested = (v.major, v.minor, 0, 0) if v is not None else (4, 1, 0, 0)
        while True:
            now = time.monotonic()
            if now >= deadline:
                break
            if now >= next_send:
                self._cmd.sendto(enc.encode_connect(requested), self.server_address)
                next_send = now + c.connect_retry_s
            self._cmd.settimeout(max(1e-3, min(next_send, deadline) - now))
            try:
                data, _ = self._cmd.recvfrom(65536)
            except (socket.timeout, ConnectionRefusedError):
                continue
            try:
                msg = decode_message(data, self._version)
            except (NatNetDecodeError, UnsupportedVersionError) as e:
                self._count_error(e)
                continue
            if isinstance(msg, ServerInfo):
                return msg
        if c.version is not None and c.multicast:
            log.warning("no SERVERINFO from %s:%d within %.1f s; listening with configured NatNet %s",
                        *self.server_address, c.connect_timeout_s, c.version)
            return None
        raise NatNetConnectionError(
            f"no SERVERINFO from NatNet server {c.server_address}:{c.command_port} within "
            f"{c.connect_timeout_s} s (is Motive streaming, and the address/port right?)")

    def _open_multicast(self, info: ServerInfo | None) -> None:
        c = self.config
        group = c.multicast_group or (info.multicast_address if info and info.multicast_address else
                                      DEFAULT_MULTICAST_GROUP)
        port = c.data_port or (info.data_port if info and info.data_port else 1511)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # several clients on one machine
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, c.receive_buffer_bytes)
        try:
            # Linux delivers group traffic to a socket bound to the group address
            # (and only that); Windows cannot bind a group address.
            s.bind((group if sys.platform != "win32" else "", port))
            s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                         socket.inet_aton(group) + socket.inet_aton(c.local_address))
        except OSError as e:
            s.close()
            raise NatNetConnectionError(
                f"cannot join multicast group {group}:{port} on interface {c.local_address}: {e}") from e
        self._data = s

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._cmd is not None:
            try:
                if not self.config.multicast:
                    self._cmd.sendto(enc.encode_simple(enc.NAT_DISCONNECT), self.server_address)
            except OSError:
                pass
            self._cmd.close()
            self._cmd = None
        if self._data is not None:
            self._data.close()
            self._data = None

    def __enter__(self) -> "NatNetClient":
        return self.connect()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------- requests

    def _send(self, pkt: bytes) -> None:
        if self._cmd is None:
            raise NatNetConnectionError("client not connected")
        self._cmd.sendto(pkt, self.server_address)

    def request_model_definitions(self) -> None:
        self._send(enc.encode_simple(enc.NAT_REQUEST_MODELDEF))

    def send_command(self, text: str, timeout: float = 1.0) -> Response | MessageString | UnrecognizedRequest:
        """Send a string REQUEST (e.g. ``"Bitstream"``) and wait for the answer."""
        with self._lock:
            self._responses.clear()
        self._send(enc.encode_request(text))
        deadline = time.monotonic() + timeout
        with self._frame_cond:
            while not self._responses:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise NatNetConnectionError(f"no answer to command {text!r} within {timeout} s")
                self._frame_cond.wait(left)
            return self._responses.pop(0)

    def set_bitstream_version(self, version: str, timeout: float = 1.0) -> None:
        """Ask a 4.x server (unicast) to stream another NatNet version; decode
        with it once the server confirms."""
        v = NatNetVersion.parse(version)
        check_version(v)
        answer = self.send_command(f"Bitstream,{v.major}.{v.minor}", timeout)
        if not (isinstance(answer, Response) and answer.code == 0):
            raise NatNetConnectionError(f"server refused bitstream {v}: {answer}")
        with self._lock:
            self._version = v

    # --------------------------------------------------------------- readers

    @property
    def stats(self) -> DecodeStats:
        with self._lock:
            return copy.deepcopy(self._stats)

    @property
    def model_definitions(self) -> ModelDefinitions | None:
        with self._lock:
            return self._models

    def wait_for_model_definitions(self, timeout: float = 2.0) -> ModelDefinitions:
        deadline = time.monotonic() + timeout
        with self._models_cond:
            while self._models is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise NatNetConnectionError(f"no MODELDEF from the server within {timeout} s")
                self._models_cond.wait(left)
            return self._models

    def latest_frame(self) -> Frame | None:
        with self._lock:
            return self._frame

    def _take_server_info(self, info: ServerInfo) -> None:
        self._server_info = info
        if info.high_res_clock_frequency and self._clock is None:
            self._clock = ClockMap(info.high_res_clock_frequency)

    def seen_at(self, frame: Frame) -> float | None:
        """When the cameras exposed ``frame`` (its mid-exposure stamp), on this
        host's ``time.monotonic()`` (:class:`~wam_bridge.clock_map.ClockMap`:
        Motive's offset and drift estimated from the stream); None from a
        server that sends no clock (before NatNet 3)."""
        with self._lock:
            return self._seen_at(frame)

    def _seen_at(self, frame: Frame) -> float | None:
        s = frame.suffix
        if self._clock is None or not 0 < s.stamp_camera_mid_exposure <= s.stamp_transmit:
            return None   # no clock, or stamps that do not say when it was exposed
        return self._clock.to_host(s.stamp_camera_mid_exposure)

    def snapshot(self) -> Snapshot:
        """Latest frame plus whether it is new since the last snapshot."""
        with self._lock:
            updated = self._frame_seq != self._snapshot_seq
            self._snapshot_seq = self._frame_seq
            return Snapshot(self._frame, updated)

    def wait_for_frame(self, after: int | None = None, timeout: float = 1.0) -> Frame:
        """The first frame with a number greater than ``after`` (any new frame
        when ``after`` is None)."""
        deadline = time.monotonic() + timeout
        with self._frame_cond:
            seq0 = self._frame_seq
            while True:
                f = self._frame
                if f is not None and (f.frame_number > after if after is not None else self._frame_seq != seq0):
                    return f
                left = deadline - time.monotonic()
                if left <= 0:
                    raise NatNetConnectionError(
                        f"no NatNet frame{'' if after is None else f' after #{after}'} within {timeout} s "
                        f"({self._stats.frames} frames, {self._stats.malformed} malformed so far)")
                self._frame_cond.wait(left)

    def _resolve(self, key: int | str) -> int:
        models = self._models
        if models is None:
            if isinstance(key, str):
                raise UnknownRigidBodyError(f"rigid body {key!r}: no model definitions received yet")
            return key
        rb = models.rigid_body(key)
        if rb is None:
            known = ", ".join(f"{d.id} ({d.name!r})" for d in models.rigid_bodies) or "none"
            raise UnknownRigidBodyError(f"rigid body {key!r} is not in the server's model definitions; "
                                        f"known: {known}")
        return rb.id

    def latest_rigid_body(self, key: int | str) -> RigidBodySample | None:
        """Latest sample of a rigid body by id or name; None if defined but not
        streamed yet. Unknown ids/names raise UnknownRigidBodyError."""
        with self._lock:
            return self._latest.get(self._resolve(key))

    # -------------------------------------------------------------- receive

    def _count_error(self, e: Exception) -> None:
        self._stats.malformed += 1
        self._stats.last_error = f"{type(e).__name__}: {e}"
        log.debug("NatNet decode error: %s", e)

    def _receive_loop(self) -> None:
        sel = selectors.DefaultSelector()
        for s in (self._cmd, self._data):
            if s is not None:
                s.setblocking(False)
                sel.register(s, selectors.EVENT_READ)
        try:
            while not self._stop.is_set():
                self._maybe_keepalive()
                for key, _ in sel.select(timeout=self.config.poll_interval_s):
                    sock: socket.socket = key.fileobj  # type: ignore[assignment]
                    for _ in range(256):  # drain, bounded
                        try:
                            data, _addr = sock.recvfrom(65536)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError as e:  # e.g. ICMP port unreachable on unicast
                            log.debug("NatNet receive error: %s", e)
                            break
                        self._handle(data)
        finally:
            sel.close()

    def _maybe_keepalive(self) -> None:
        if self.config.multicast or self._cmd is None:
            return
        now = time.monotonic()
        if now - self._last_keepalive >= self.config.keepalive_interval_s:
            self._last_keepalive = now
            try:
                self._cmd.sendto(enc.encode_simple(enc.NAT_KEEPALIVE), self.server_address)
            except OSError as e:
                log.debug("keepalive failed: %s", e)

    def _handle(self, data: bytes) -> None:
        """Decode one datagram and update the state. Never raises."""
        now = time.monotonic()
        with self._lock:
            self._stats.packets += 1
            version = self._version
        try:
            msg = decode_message(data, version)
        except UnsupportedVersionError as e:
            with self._lock:
                self._stats.frames_before_version += 1
                self._stats.last_error = str(e)
            return
        except NatNetDecodeError as e:
            with self._lock:
                self._count_error(e)
            return
        except Exception as e:  # a decoder bug must not kill the thread either
            with self._lock:
                self._count_error(e)
            log.exception("unexpected error decoding a NatNet datagram")
            return
        name = type(msg).__name__
        request_models = False
        with self._lock:
            self._stats.by_message[name] = self._stats.by_message.get(name, 0) + 1
            late = isinstance(msg, Frame) and self._frame is not None and \
                0 < self._frame.frame_number - msg.frame_number <= _OVERTAKEN_FRAMES
            if late:
                # overtaken on the way (UDP keeps no order): the newer frame stays the latest
                self._stats.out_of_order += 1
            elif isinstance(msg, Frame):
                self._stats.frames += 1
                if self._clock is not None and msg.suffix.stamp_transmit:
                    self._clock.add(msg.suffix.stamp_transmit, now)
                self._frame = msg
                self._frame_seq += 1
                seen = self._seen_at(msg)
                known = {d.id for d in self._models.rigid_bodies} if self._models is not None else None
                for rb in msg.rigid_bodies:
                    self._latest[rb.id] = RigidBodySample(rb, msg.frame_number, msg.suffix.timestamp, now, seen)
                    if known is not None and rb.id not in known and rb.id not in self._stats.unknown_rigid_body_ids:
                        self._stats.unknown_rigid_body_ids.add(rb.id)
                        log.warning("NatNet frame %d carries rigid body id %d, which the model definitions "
                                    "(ids %s) do not contain", msg.frame_number, rb.id, sorted(known))
                request_models = msg.suffix.tracked_models_changed and self.config.request_model_definitions
                self._frame_cond.notify_all()
            elif isinstance(msg, ModelDefinitions):
                self._models = msg
                # ids seen before the definitions arrived are judged now
                self._stats.unknown_rigid_body_ids = {
                    i for i in self._latest if msg.rigid_body(i) is None}
                self._models_cond.notify_all()
            elif isinstance(msg, ServerInfo):
                self._take_server_info(msg)
            elif isinstance(msg, (Response, MessageString, UnrecognizedRequest)):
                self._responses.append(msg)
                self._frame_cond.notify_all()
        if request_models:
            try:
                self.request_model_definitions()
            except (OSError, NatNetConnectionError):
                pass
        if isinstance(msg, Frame) and not late and self.on_frame is not None:
            try:
                self.on_frame(msg)
            except Exception:
                log.exception("NatNet on_frame callback raised")
