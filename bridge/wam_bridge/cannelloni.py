"""A CAN transport over UDP in the cannelloni format, as a python-can
interface (``interface="cannelloni"``).

This machine has no SocketCAN (``AF_CAN`` fails, no ``vcan``), so the bridge
tunnels CAN frames over UDP using an existing, documented wire format:
cannelloni's (github.com/mguentner/cannelloni, ``doc/udp_format.md``,
``parser.cpp``, ``cannelloni.h``; frame format version 2). A real cannelloni
daemon on a machine with a CAN card can sit at either end. On a machine with
SocketCAN, ``can.Bus(interface="socketcan", channel="can0")`` is the
production path; nothing else in ``wam_bridge`` depends on this module.

    >>> import can                                                    # doctest: +SKIP
    >>> bus = can.Bus(interface="cannelloni", channel="127.0.0.1:20000",
    ...               peer="127.0.0.1:20001")                          # doctest: +SKIP

``channel`` is the local UDP address to bind (port 0 = ephemeral; see
``local_address``); ``peer`` the remote tunnel end. Without ``peer`` the bus
learns it from the first valid datagram and from then on accepts datagrams
only from that address (the emulator uses this, so tests can bind port 0).

Wire format (one UDP datagram; every multi-byte field big-endian)
=================================================================

Header, 5 bytes:

====== ====== ========== ====================================================
off    size   field      value
====== ====== ========== ====================================================
0      1      version    2 (CANNELLONI_FRAME_VERSION)
1      1      op code    0 = DATA (1 ACK and 2 NACK belong to cannelloni's
                         reliable transports; refused here)
2      1      seq no     sender's packet counter, mod 256
3      2      count      number of CAN frames that follow, uint16 BE
====== ====== ========== ====================================================

Then ``count`` frames, each:

====== ====== ========== ====================================================
size   field             value
====== ====== ========== ====================================================
4      can_id            uint32 BE, as Linux ``canid_t``: bits 0-28 the id
                         (0-10 for a standard id), bit 29 ERR (0x20000000),
                         bit 30 RTR (0x40000000), bit 31 EFF (0x80000000)
1      len               payload length; bit 7 (0x80) set = CAN FD frame
1      flags             CAN FD only (present iff len bit 7): 0x01 BRS, 0x02 ESI
0-64   data              len & 0x7F bytes (0-8 classic; FD 0-8,12,16,20,24,32,48,64);
                         absent for RTR frames, whose len is the DLC
====== ====== ========== ====================================================

Example: the thesis's MT = 4000 to all motors (id 1024, B.2.2), sequence 7::

    02 00 07 00 01   00 00 04 00   04   AB 00 A0 0F

``send`` puts one CAN frame in a datagram (count = 1) so that a frame leaves as
soon as it is sent (cannelloni itself batches by a timeout); ``send_batch``
puts several in one (the puck emulator's answer to a group request); we accept
any count. Received frames carry the kernel's arrival time (SO_TIMESTAMPNS) as
their ``timestamp``, like SocketCAN's.
Decoding is stricter than cannelloni's: trailing bytes, a classic frame longer
than 8 bytes, a standard id above 0x7FF or an invalid FD length are refused.
A refused datagram is dropped and counted (``stats``); it never ends the bus.
"""

from __future__ import annotations

import logging
import select
import socket
import struct
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import can

from .client import parse_address
from .errors import CannelloniError, PacketSizeError

log = logging.getLogger(__name__)

VERSION = 2
OP_DATA, OP_ACK, OP_NACK = 0, 1, 2
HEADER = struct.Struct(">BBBH")
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
CAN_SFF_MASK = 0x7FF
CANFD_FRAME = 0x80
CANFD_BRS = 0x01
CANFD_ESI = 0x02
FD_LENGTHS = frozenset([*range(9), 12, 16, 20, 24, 32, 48, 64])
MAX_DATAGRAM = 65507
# Kernel receive timestamps (Linux SO_TIMESTAMPNS; Python's socket module does
# not name it): a frame's ``timestamp`` is when the datagram reached the
# socket, not when a Python thread got round to reading it, as SocketCAN's are.
SO_TIMESTAMPNS = 35 if sys.platform.startswith("linux") else None
_TIMESPEC = struct.Struct("@qq")


@dataclass(frozen=True)
class TunnelFrame:
    """One CAN frame as cannelloni carries it (``canfd_frame``-like)."""

    can_id: int  # bits 0-28 only
    data: bytes = b""
    extended: bool = False
    remote: bool = False
    error: bool = False
    fd: bool = False
    brs: bool = False
    esi: bool = False
    dlc: int | None = None  # remote frames: the requested length

    @classmethod
    def from_message(cls, msg: can.Message) -> "TunnelFrame":
        return cls(msg.arbitration_id, bytes(msg.data) if not msg.is_remote_frame else b"",
                   extended=msg.is_extended_id, remote=msg.is_remote_frame, error=msg.is_error_frame,
                   fd=msg.is_fd, brs=msg.bitrate_switch, esi=msg.error_state_indicator,
                   dlc=msg.dlc if msg.is_remote_frame else None)

    def to_message(self, timestamp: float, channel: str) -> can.Message:
        return can.Message(timestamp=timestamp, arbitration_id=self.can_id, is_extended_id=self.extended,
                           is_remote_frame=self.remote, is_error_frame=self.error, is_fd=self.fd,
                           bitrate_switch=self.brs, error_state_indicator=self.esi,
                           dlc=self.dlc if self.remote else len(self.data),
                           data=None if self.remote else self.data, channel=channel, check=False)


def encode_packet(frames: list[TunnelFrame], seq: int) -> bytes:
    """One cannelloni v2 DATA datagram carrying ``frames``."""
    if len(frames) > 0xFFFF:
        raise CannelloniError(f"cannelloni: {len(frames)} frames in one packet, at most 65535")
    out = bytearray(HEADER.pack(VERSION, OP_DATA, seq & 0xFF, len(frames)))
    for f in frames:
        limit = CAN_EFF_MASK if f.extended else CAN_SFF_MASK
        if not 0 <= f.can_id <= limit:
            raise CannelloniError(f"cannelloni: id 0x{f.can_id:x} outside the "
                                  f"{'29' if f.extended else '11'}-bit range")
        cid = f.can_id | (CAN_EFF_FLAG if f.extended else 0) | (CAN_RTR_FLAG if f.remote else 0) \
            | (CAN_ERR_FLAG if f.error else 0)
        out += cid.to_bytes(4, "big")
        if f.remote:
            dlc = f.dlc or 0
            if not 0 <= dlc <= 8 or f.fd:
                raise CannelloniError(f"cannelloni: remote frame with DLC {dlc}{' and FD' if f.fd else ''}")
            out.append(dlc)
            continue
        n = len(f.data)
        if f.fd:
            if n not in FD_LENGTHS:
                raise CannelloniError(f"cannelloni: CAN FD payload of {n} bytes is not a valid FD length")
            out.append(CANFD_FRAME | n)
            out.append((CANFD_BRS if f.brs else 0) | (CANFD_ESI if f.esi else 0))
        else:
            if n > 8:
                raise CannelloniError(f"cannelloni: classic CAN payload of {n} bytes, at most 8")
            out.append(n)
        out += f.data
    if len(out) > MAX_DATAGRAM:
        raise CannelloniError(f"cannelloni: packet of {len(out)} bytes exceeds a UDP datagram")
    return bytes(out)


def decode_packet(data: bytes) -> tuple[int, list[TunnelFrame]]:
    """(sequence number, frames) of one cannelloni v2 DATA datagram. Raises
    CannelloniError / PacketSizeError naming the fault."""
    data = bytes(data)
    if len(data) < HEADER.size:
        raise PacketSizeError(f"cannelloni: {len(data)} bytes, shorter than the 5-byte header")
    version, op, seq, count = HEADER.unpack_from(data)
    if version != VERSION:
        raise CannelloniError(f"cannelloni: frame format version {version}, expected {VERSION}")
    if op != OP_DATA:
        raise CannelloniError(f"cannelloni: op code {op}, expected 0 (DATA)")
    pos = HEADER.size
    frames = []
    for k in range(count):
        if pos + 5 > len(data):
            raise PacketSizeError(f"cannelloni: frame {k} of {count}: header cut off at byte {len(data)}")
        cid = int.from_bytes(data[pos:pos + 4], "big")
        ln = data[pos + 4]
        pos += 5
        eff, rtr, err = bool(cid & CAN_EFF_FLAG), bool(cid & CAN_RTR_FLAG), bool(cid & CAN_ERR_FLAG)
        ident = cid & CAN_EFF_MASK
        if not eff and ident > CAN_SFF_MASK:
            raise CannelloniError(f"cannelloni: frame {k}: standard id 0x{ident:x} above 0x7FF")
        fd = bool(ln & CANFD_FRAME)
        n = ln & 0x7F
        flags = 0
        if fd:
            if pos + 1 > len(data):
                raise PacketSizeError(f"cannelloni: frame {k}: CAN FD flags byte cut off")
            flags = data[pos]
            pos += 1
            if flags & ~(CANFD_BRS | CANFD_ESI):
                raise CannelloniError(f"cannelloni: frame {k}: unknown CAN FD flags 0x{flags:02x}")
            if n not in FD_LENGTHS:
                raise CannelloniError(f"cannelloni: frame {k}: CAN FD length {n} is not a valid FD length")
        elif n > 8:
            raise CannelloniError(f"cannelloni: frame {k}: classic CAN length {n}, at most 8")
        if rtr:
            if fd:
                raise CannelloniError(f"cannelloni: frame {k}: remote frames do not exist in CAN FD")
            frames.append(TunnelFrame(ident, b"", extended=eff, remote=True, error=err, dlc=n))
            continue
        if pos + n > len(data):
            raise PacketSizeError(f"cannelloni: frame {k}: {n} data bytes announced, "
                                  f"{len(data) - pos} left in the datagram")
        frames.append(TunnelFrame(ident, data[pos:pos + n], extended=eff, error=err, fd=fd,
                                  brs=bool(flags & CANFD_BRS), esi=bool(flags & CANFD_ESI)))
        pos += n
    if pos != len(data):
        raise PacketSizeError(f"cannelloni: {len(data) - pos} bytes after the last of {count} frames")
    return seq, frames


@dataclass
class TunnelStats:
    datagrams_rx: int = 0
    frames_rx: int = 0
    datagrams_tx: int = 0
    malformed: int = 0
    foreign: int = 0  # datagrams from an address other than the peer
    seq_gaps: int = 0  # datagrams the peer sent that never arrived (from its seq numbers)
    errors: dict[str, int] = field(default_factory=dict)


class CannelloniBus(can.BusABC):
    """python-can bus over a cannelloni UDP tunnel (see the module docstring).

    :param channel: local address to bind, ``HOST:PORT`` or ``[IPv6]:PORT``.
    :param peer: remote tunnel end ``HOST:PORT``; learned from the first valid
        datagram if omitted.
    :param rcvbuf: kernel receive buffer to ask for, bytes.
    :param receive_own_messages: also deliver frames this bus sends (as a CAN
        controller with loop-back would).
    """

    def __init__(self, channel: str = "127.0.0.1:0", can_filters=None, *, peer: str | None = None,
                 rcvbuf: int = 1 << 20, receive_own_messages: bool = False, **kwargs: object):
        bind = parse_address(str(channel))
        self._peer: tuple[str, int] | None = None
        family = socket.AF_INET6 if ":" in bind[0] else socket.AF_INET
        self._family = family
        if peer is not None:
            host, port = parse_address(str(peer))
            self._peer = self._resolve(host, port)
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf))
            self._sock.bind(bind)
        except OSError as e:
            self._sock.close()
            raise can.CanInitializationError(f"cannelloni: cannot bind {bind}: {e}") from e
        self._sock.setblocking(False)
        self._kernel_ts = False
        if SO_TIMESTAMPNS is not None:
            try:
                self._sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                self._kernel_ts = True
            except OSError:
                pass
        self._pending: deque[can.Message] = deque()
        self._seq_tx = 0
        self._seq_rx: int | None = None
        self._tx_lock = threading.Lock()
        self._own = bool(receive_own_messages)
        self.stats = TunnelStats()
        self.bitrate = kwargs.get("bitrate")  # a tunnel has none; kept for callers that pass it
        host, port = self.local_address
        self.channel = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"  # the bound address
        self.channel_info = f"cannelloni {self.channel}"
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    def _resolve(self, host: str, port: int) -> tuple[str, int]:
        try:
            info = socket.getaddrinfo(host, port, self._family, socket.SOCK_DGRAM)
        except socket.gaierror as e:
            raise can.CanInitializationError(f"cannelloni: cannot resolve peer {host}:{port}: {e}") from e
        return info[0][4][:2]

    # --------------------------------------------------------------------
    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()[:2]

    @property
    def peer(self) -> tuple[str, int] | None:
        return self._peer

    def fileno(self) -> int:
        return self._sock.fileno()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.send_batch([msg])

    def send_batch(self, msgs: list[can.Message]) -> None:
        """Send ``msgs`` in ONE datagram (cannelloni's format carries a count;
        cannelloni itself batches the frames of a timeout window). The puck
        emulator answers a group position request this way: the pucks' replies
        leave together, as they follow each other within ~0.1 ms on the wire."""
        if not msgs:
            return
        if self._peer is None:
            raise can.CanOperationError("cannelloni: no peer yet (none configured, none heard from)")
        try:
            frames = [TunnelFrame.from_message(m) for m in msgs]
            with self._tx_lock:
                payload = encode_packet(frames, self._seq_tx)
                self._seq_tx = (self._seq_tx + 1) & 0xFF
                self._sock.sendto(payload, self._peer)
                self.stats.datagrams_tx += 1
        except CannelloniError as e:
            raise can.CanOperationError(str(e)) from e
        except OSError as e:
            raise can.CanOperationError(f"cannelloni: send to {self._peer} failed: {e}") from e
        if self._own:
            now = time.time()
            self._pending.extend(f.to_message(now, self.channel) for f in frames)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._pending:
            return self._pending.popleft(), False
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                ready, _, _ = select.select([self._sock], [], [], wait)
            except (OSError, ValueError) as e:  # closed under us
                raise can.CanOperationError(f"cannelloni: receive failed: {e}") from e
            if ready:
                self._read_datagrams()
                if self._pending:
                    return self._pending.popleft(), False
            if deadline is not None and time.monotonic() >= deadline:
                return None, False

    def _read_datagrams(self) -> None:
        while True:
            try:
                if self._kernel_ts:
                    data, anc, _flags, addr = self._sock.recvmsg(MAX_DATAGRAM, socket.CMSG_SPACE(_TIMESPEC.size))
                else:
                    data, addr = self._sock.recvfrom(MAX_DATAGRAM)
                    anc = ()
            except BlockingIOError:
                return
            except OSError as e:
                raise can.CanOperationError(f"cannelloni: receive failed: {e}") from e
            now = None
            for level, kind, blob in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(blob) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(blob)
                    now = sec + nsec * 1e-9
            if now is None:
                now = time.time()
            addr = addr[:2]
            if self._peer is not None and addr != self._peer:
                self.stats.foreign += 1
                continue
            try:
                seq, frames = decode_packet(data)
            except (CannelloniError, PacketSizeError) as e:
                self.stats.malformed += 1
                name = type(e).__name__
                self.stats.errors[name] = self.stats.errors.get(name, 0) + 1
                log.debug("cannelloni: dropped datagram from %s: %s", addr, e)
                continue
            if self._peer is None:
                self._peer = addr
                log.info("cannelloni: peer is %s:%d", *addr)
            if self._seq_rx is not None:
                self.stats.seq_gaps += (seq - self._seq_rx - 1) & 0xFF
            self._seq_rx = seq
            self.stats.datagrams_rx += 1
            self.stats.frames_rx += len(frames)
            for f in frames:
                self._pending.append(f.to_message(now, self.channel))

    def shutdown(self) -> None:
        super().shutdown()
        try:
            self._sock.close()
        except OSError:
            pass

    @staticmethod
    def _detect_available_configs() -> list[dict]:
        return []  # a tunnel has no devices to find


def open_pair(host: str = "127.0.0.1", **kwargs) -> tuple[CannelloniBus, CannelloniBus]:
    """Two ends of a loopback tunnel on ephemeral ports, each the other's
    peer (for tests and demos)."""
    a = CannelloniBus(f"{host}:0", **kwargs)
    b = CannelloniBus(f"{host}:0", peer=f"{host}:{a.local_address[1]}", **kwargs)
    a._peer = b.local_address
    return a, b


__all__ = ["CannelloniBus", "TunnelFrame", "TunnelStats", "encode_packet", "decode_packet", "open_pair"]
