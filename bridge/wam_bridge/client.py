"""UDP client of the controller (``wamd``, or the thesis's xPC Target model):
sends arm and hand commands (B.4.1, B.4.3) and receives *every* feedback
packet (B.4.2) on its own thread.

The thesis's MATLAB suite read feedback in the experiment loop itself and so
kept only about one packet in five (§3.1.2: "about twenty percent", because
each cycle took close to 10 ms on a single thread). Here a dedicated receive
thread blocks on the socket and decodes each datagram into a bounded ring
buffer; the experiment code drains the ring at its own pace. Losses are
measured, not guessed: the block number counts ticks from 1, so every gap in
it is a packet the network (or the kernel buffer) lost, and a packet that
falls off the full ring is counted separately as overwritten (a consumer too
slow for the ring's capacity).

Security: datagrams from any address but the configured controller are
dropped and counted; malformed datagrams are dropped and counted by the
exception class that refused them.
"""

from __future__ import annotations

import collections
import logging
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

from .auth import Signer
from .errors import ProtocolError, TransportError
from .udp_protocol import (ArmCommand, ArmFeedback, HandCommand, ParamReply, ParamRequest, RichFeedback,
                           block_delta, decode_feedback, encode_arm_command, encode_hand_command,
                           encode_param_request)

log = logging.getLogger(__name__)
_KEEPALIVE = encode_param_request(ParamRequest.keep_alive())

Address = tuple[str, int]


class SessionError(TransportError):
    """wamd did not give this client its session: ``answered`` says whether it replied (and refused)."""

    def __init__(self, message: str, *, answered: bool):
        super().__init__(message)
        self.answered = answered


def parse_address(text: str, *, default_host: str = "127.0.0.1") -> Address:
    """``HOST:PORT``, ``[IPv6]:PORT`` or ``:PORT`` -> (host, port)."""
    text = text.strip()
    if text.startswith("["):
        host, sep, port = text[1:].partition("]:")
        if not sep:
            raise TransportError(f"address {text!r}: expected [IPv6]:PORT")
    else:
        host, sep, port = text.rpartition(":")
        if not sep:
            raise TransportError(f"address {text!r}: expected HOST:PORT")
    host = host or default_host
    try:
        p = int(port)
    except ValueError:
        raise TransportError(f"address {text!r}: port {port!r} is not a number") from None
    if not 0 <= p <= 65535:
        raise TransportError(f"address {text!r}: port {p} outside 0..65535")
    return host, p


@dataclass
class GapCounter:
    """Counts received, missing and out-of-order packets from their block
    numbers (1, 2, ... wrapping 2**32-1 -> 1).

    ``expected`` spans the first to the newest block seen, so captured % =
    100 * unique / expected. A packet older than the newest (reordered) fills
    a gap counted earlier; an exact repeat of the newest is a duplicate.
    """

    first: int | None = None
    newest: int | None = None
    expected: int = 0
    unique: int = 0
    duplicates: int = 0
    late: int = 0
    gaps: int = 0  # number of separate gap events (a burst of losses counts once)

    def add(self, block: int) -> None:
        if self.newest is None:
            self.first = self.newest = block
            self.expected = self.unique = 1
            return
        d = block_delta(block, self.newest)
        if d == 0:
            self.duplicates += 1
        elif d < (1 << 31):  # newer
            if d > 1:
                self.gaps += 1
            self.expected += d
            self.unique += 1
            self.newest = block
        else:  # older than the newest: reordered, fills a hole
            self.late += 1
            self.unique += 1

    @property
    def missing(self) -> int:
        return max(self.expected - self.unique, 0)

    @property
    def captured_pct(self) -> float:
        return 100.0 * self.unique / self.expected if self.expected else 0.0


@dataclass
class ClientStats:
    """Receive-thread statistics (a snapshot; see ``WamUdpClient.stats``)."""

    datagrams: int = 0
    thesis: GapCounter = field(default_factory=GapCounter)
    rich: GapCounter = field(default_factory=GapCounter)
    overwritten: int = 0  # dropped off the full ring (consumer too slow)
    foreign: int = 0  # from an address other than the controller
    rejected: dict[str, int] = field(default_factory=dict)  # exception class -> count
    commands_sent: int = 0
    keepalives_sent: int = 0  # packet 5 kind 5, from the receive thread (ClientConfig.keepalive_s)
    param_replies: int = 0  # parameter replies (packet 6), kept apart from the feedback

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def summary(self) -> str:
        g = self.thesis
        lines = [f"datagrams {self.datagrams}",
                 f"thesis feedback: {g.unique} of {g.expected} captured ({g.captured_pct:.2f} %), "
                 f"{g.missing} missing in {g.gaps} gaps, {g.late} late, {g.duplicates} duplicates"]
        if self.rich.expected:
            r = self.rich
            lines.append(f"rich feedback: {r.unique} of {r.expected} captured ({r.captured_pct:.2f} %)")
        lines.append(f"overwritten {self.overwritten}, foreign {self.foreign}, rejected {self.rejected_total} "
                     f"{dict(self.rejected) if self.rejected else ''}".rstrip())
        return "\n".join(lines)


@dataclass(frozen=True)
class Received:
    """One feedback packet and when the receive thread got it."""

    t_ns: int  # time.monotonic_ns() at receipt
    packet: ArmFeedback | RichFeedback


@dataclass
class ClientConfig:
    """Where the client listens and whom it talks to."""

    controller: Address  # the controller's command port; feedback is accepted only from its host
    bind: Address = ("127.0.0.1", 0)  # local address feedback arrives on; port 0 = ephemeral
    ring_capacity: int = 65536  # feedback packets kept; ~65 s at 1 kHz
    rcvbuf_bytes: int = 4 << 20  # kernel receive buffer asked for (the kernel may cap it)
    accept_any_port: bool = True  # feedback may come from another port of the controller's host
    # If set, feedback is accepted only from this exact address (host, port).
    feedback_source: Address | None = None
    # Once this client has sent a packet (it owns wamd's session), the receive
    # thread sends a keep-alive (packet 5, kind 5) this often, so wamd's
    # watchdog on streaming modes (default 0.1 s) sees a live client between
    # its commands, and a dead one within the watchdog. 0 = never.
    keepalive_s: float = 0.04
    # wamd's shared key (wamd --auth-key-file; wam_bridge.auth.read_key): every
    # packet then carries a sequence number and an HMAC-SHA256 tag. None: plain
    # packets (the thesis's, accepted on loopback).
    auth_key: bytes | None = None


class WamUdpClient:
    """Sends commands to the controller and captures every feedback packet.

    >>> client = WamUdpClient(ClientConfig(controller=("127.0.0.1", 20001)))  # doctest: +SKIP
    >>> with client:                                                         # doctest: +SKIP
    ...     client.send_arm_command(ArmCommand.hold())
    ...     for r in client.drain(): print(r.packet.block)

    Thread-safety: ``send_*`` may be called from any thread; ``drain``/
    ``latest``/``stats`` are safe against the receive thread.
    """

    def __init__(self, config: ClientConfig, *, on_packet: Callable[[Received], None] | None = None):
        if config.ring_capacity < 1:
            raise ValueError(f"ring_capacity must be >= 1, got {config.ring_capacity}")
        self.config = config
        self._on_packet = on_packet
        self._sign = Signer(config.auth_key) if config.auth_key is not None else None
        family = socket.AF_INET6 if ":" in config.bind[0] else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, config.rcvbuf_bytes)
            self._sock.bind(config.bind)
        except OSError as e:
            self._sock.close()
            raise TransportError(f"UDP client: cannot bind {config.bind}: {e}") from e
        # lets the thread notice stop() promptly and send its keep-alives
        self._sock.settimeout(min(0.1, config.keepalive_s) if config.keepalive_s > 0 else 0.1)
        self._last_sent = 0.0  # time.monotonic() of the last packet sent; 0 = none yet
        self._ring: collections.deque[Received] = collections.deque()
        self._lock = threading.Lock()
        self._stats = ClientStats()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._arrived = threading.Condition(self._lock)
        self._controller_ip = self._resolve(config.controller[0])
        self._replies: dict[int, ParamReply] = {}  # seq -> the controller's answer (packet 6)
        self._seq = 0

    @staticmethod
    def _resolve(host: str) -> str:
        try:
            return socket.getaddrinfo(host, None, type=socket.SOCK_DGRAM)[0][4][0]
        except socket.gaierror as e:
            raise TransportError(f"UDP client: cannot resolve controller host {host!r}: {e}") from e

    # lifecycle --------------------------------------------------------------
    @property
    def local_address(self) -> Address:
        return self._sock.getsockname()[:2]

    def start(self) -> "WamUdpClient":
        if self._thread is None:
            self._thread = threading.Thread(target=self._receive_loop, name="wam-udp-rx", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop the receive thread and close the socket; a client that spoke
        gives wamd's session up first (so another may open one at once)."""
        with self._lock:
            spoke = bool(self._last_sent)
        if spoke:
            try:
                self.close_session()
            except TransportError:
                pass
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._sock.close()

    def __enter__(self) -> "WamUdpClient":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # sending ----------------------------------------------------------------
    def send_arm_command(self, cmd: ArmCommand) -> bytes:
        """Send one arm command (104 bytes, Table B.4); returns the bytes sent."""
        return self._send(encode_arm_command(cmd))

    def send_hand_command(self, cmd: HandCommand | str) -> bytes:
        """Send one hand command (32 bytes, Table B.6); returns the bytes sent."""
        return self._send(encode_hand_command(cmd))

    def send_param_request(self, req: ParamRequest) -> bytes:
        """Send one parameter request (184 bytes, packet 5); returns the bytes sent."""
        return self._send(encode_param_request(req))

    def next_seq(self) -> int:
        """A fresh sequence number for a parameter request (1, 2, ...)."""
        with self._lock:
            self._seq = self._seq % 0xFFFFFFFF + 1
            return self._seq

    def wait_param_reply(self, seq: int, timeout: float) -> ParamReply | None:
        """The controller's reply to request ``seq`` (removed from the
        client), or None after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        with self._arrived:
            while seq not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._arrived.wait(left)
            return self._replies.pop(seq)

    def _send(self, payload: bytes) -> bytes:
        try:
            self._sock.sendto(self._sign(payload) if self._sign else payload, self.config.controller)
        except OSError as e:
            raise TransportError(f"UDP client: send to {self.config.controller} failed: {e}") from e
        with self._lock:
            self._stats.commands_sent += 1
            self._last_sent = time.monotonic()
        return payload

    def open_session(self, timeout: float, observer: bool = False) -> ParamReply:
        """Open wamd's session (packet 5, kind 6): own the arm, or observe it.
        Asked again every 0.2 s while another client owns it (it may have died
        without closing: wamd frees its session after its watchdog); after
        ``timeout`` s raises SessionError, with wamd's reason if it answered."""
        deadline = time.monotonic() + timeout
        refused = None
        while True:
            seq = self.next_seq()
            self.send_param_request(ParamRequest.open_session(observer, seq=seq))
            reply = self.wait_param_reply(seq, min(0.2, max(deadline - time.monotonic(), 0.01)))
            if reply is not None and reply.accepted:
                return reply
            refused = reply or refused
            if time.monotonic() >= deadline:
                host, port = self.config.controller
                if refused is None:
                    raise SessionError(f"no reply from wamd at {host}:{port} within {timeout:g} s", answered=False)
                raise SessionError(f"wamd at {host}:{port} refused the session: {refused.reason}", answered=True)

    def close_session(self) -> None:
        """Give wamd's session up (packet 5, kind 7) and stop the keep-alives."""
        self._send(encode_param_request(ParamRequest.close_session()))
        with self._lock:
            self._last_sent = 0.0

    def _keep_alive(self) -> None:
        period = self.config.keepalive_s
        with self._lock:
            due = period > 0 and self._last_sent and time.monotonic() - self._last_sent >= period
        if not due:
            return
        try:
            self._sock.sendto(self._sign(_KEEPALIVE) if self._sign else _KEEPALIVE, self.config.controller)
        except OSError:
            return  # the next command names the problem
        with self._lock:
            self._stats.keepalives_sent += 1
            self._last_sent = time.monotonic()

    # receiving --------------------------------------------------------------
    def _accept_source(self, addr) -> bool:
        if self.config.feedback_source is not None:
            return (addr[0], addr[1]) == tuple(self.config.feedback_source)
        if addr[0] != self._controller_ip:
            return False
        return self.config.accept_any_port or addr[1] == self.config.controller[1]

    def _receive_loop(self) -> None:
        buf = bytearray(2048)
        view = memoryview(buf)
        sock = self._sock
        while not self._stop.is_set():
            self._keep_alive()
            try:
                n, addr = sock.recvfrom_into(buf)
            except socket.timeout:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                raise
            t_ns = time.monotonic_ns()
            if not self._accept_source(addr):
                with self._lock:
                    self._stats.datagrams += 1
                    self._stats.foreign += 1
                continue
            try:
                pkt = decode_feedback(bytes(view[:n]))
            except ProtocolError as e:
                with self._lock:
                    self._stats.datagrams += 1
                    name = type(e).__name__
                    self._stats.rejected[name] = self._stats.rejected.get(name, 0) + 1
                log.debug("dropped feedback datagram from %s: %s", addr, e)
                continue
            if isinstance(pkt, ParamReply):
                with self._lock:
                    self._stats.datagrams += 1
                    self._stats.param_replies += 1
                    if len(self._replies) > 1024:  # nobody is collecting: keep the newest
                        self._replies.pop(next(iter(self._replies)))
                    self._replies[pkt.seq] = pkt
                    self._arrived.notify_all()
                continue
            rec = Received(t_ns, pkt)
            with self._lock:
                s = self._stats
                s.datagrams += 1
                (s.thesis if isinstance(pkt, ArmFeedback) else s.rich).add(pkt.block)
                if len(self._ring) >= self.config.ring_capacity:
                    self._ring.popleft()
                    s.overwritten += 1
                self._ring.append(rec)
                self._arrived.notify_all()
            if self._on_packet is not None:
                self._on_packet(rec)

    def drain(self, max_items: int | None = None) -> list[Received]:
        """Remove and return the buffered packets, oldest first."""
        with self._lock:
            if max_items is None or max_items >= len(self._ring):
                out = list(self._ring)
                self._ring.clear()
            else:
                out = [self._ring.popleft() for _ in range(max_items)]
        return out

    def latest(self) -> Received | None:
        """The newest buffered packet, left in the ring."""
        with self._lock:
            return self._ring[-1] if self._ring else None

    def wait_for(self, count: int, timeout: float) -> bool:
        """Block until at least ``count`` packets have been received in total
        (thesis + rich), or ``timeout`` seconds pass. Returns whether reached."""
        deadline = time.monotonic() + timeout
        with self._arrived:
            while self._stats.thesis.unique + self._stats.rich.unique < count:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._arrived.wait(left)
        return True

    def received_count(self) -> int:
        """Feedback packets received so far (thesis + rich), cheaply (for ``wait_for``)."""
        with self._lock:
            return self._stats.thesis.unique + self._stats.rich.unique

    def stats(self) -> ClientStats:
        """A consistent copy of the statistics."""
        import copy
        with self._lock:
            return copy.deepcopy(self._stats)


def iter_packets(records: Iterable[Received]) -> Iterable[ArmFeedback | RichFeedback]:
    for r in records:
        yield r.packet
