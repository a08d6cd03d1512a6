"""The cannelloni SocketCAN-over-UDP transport: the wire format byte by byte
(cannelloni doc/udp_format.md, version 2) and the python-can interface over
real loopback sockets."""

from __future__ import annotations

import socket
import time

import can
import pytest

from wam_bridge.cannelloni import CannelloniBus, TunnelFrame, decode_packet, encode_packet, open_pair
from wam_bridge.can_transport import parse_can_spec
from wam_bridge.errors import CannelloniError, PacketSizeError, TransportError


def test_thesis_mt_frame_on_the_wire():
    """MT = 4000 to all motors (id 1024, B.2.2) in one cannelloni datagram."""
    data = encode_packet([TunnelFrame(0x400, bytes([171, 0, 160, 15]))], seq=7)
    assert data == bytes([2, 0, 7, 0, 1, 0x00, 0x00, 0x04, 0x00, 4, 171, 0, 160, 15])
    assert decode_packet(data) == (7, [TunnelFrame(0x400, bytes([171, 0, 160, 15]))])


def test_flags_rtr_and_fd_layout():
    frames = [
        TunnelFrame(0x1ABCDE, b"\x01", extended=True),  # EFF flag in bit 31
        TunnelFrame(0x123, remote=True, dlc=3),  # RTR: len is the DLC, no data bytes
        TunnelFrame(0x7FF, bytes(range(12)), fd=True, brs=True),  # FD: len | 0x80, then flags
        TunnelFrame(0x0, b"", error=True),
    ]
    data = encode_packet(frames, seq=255)
    assert data[:5] == bytes([2, 0, 255, 0, 4])
    assert data[5:9] == (0x80000000 | 0x1ABCDE).to_bytes(4, "big") and data[9] == 1
    assert data[11:15] == (0x40000000 | 0x123).to_bytes(4, "big") and data[15] == 3
    assert data[16:20] == bytes([0, 0, 7, 0xFF]) and data[20] == 0x80 | 12 and data[21] == 0x01
    assert data[34:38] == (0x20000000).to_bytes(4, "big") and data[38] == 0
    assert decode_packet(data) == (255, frames)


@pytest.mark.parametrize("data, err", [
    (bytes([2, 0, 0, 0]), PacketSizeError),  # short header
    (bytes([1, 0, 0, 0, 0]), CannelloniError),  # version 1
    (bytes([2, 1, 0, 0, 0]), CannelloniError),  # ACK op code
    (bytes([2, 0, 0, 0, 1, 0, 0, 4]), PacketSizeError),  # frame header cut
    (bytes([2, 0, 0, 0, 1, 0, 0, 4, 0, 4, 171, 0]), PacketSizeError),  # data cut
    (bytes([2, 0, 0, 0, 1, 0, 0, 8, 0, 0]), CannelloniError),  # standard id 0x800
    (bytes([2, 0, 0, 0, 1, 0, 0, 4, 0, 9] + [0] * 9), CannelloniError),  # classic len 9
    (bytes([2, 0, 0, 0, 1, 0, 0, 4, 0, 0x80 | 9, 0] + [0] * 9), CannelloniError),  # FD len 9
    (bytes([2, 0, 0, 0, 1, 0, 0, 4, 0, 0x80 | 8, 0x10] + [0] * 8), CannelloniError),  # FD flags
    (bytes([2, 0, 0, 0, 1, 0x40, 0, 4, 0, 0x81, 0]), CannelloniError),  # FD remote
    (bytes([2, 0, 0, 0, 0, 9]), PacketSizeError),  # trailing byte
])
def test_malformed_datagrams_are_refused(data, err):
    with pytest.raises(err):
        decode_packet(data)


def test_empty_packet_is_valid():
    assert decode_packet(bytes([2, 0, 3, 0, 0])) == (3, [])


def test_encoder_refuses_what_cannot_be_sent():
    with pytest.raises(CannelloniError):
        encode_packet([TunnelFrame(0x800, b"")], 0)
    with pytest.raises(CannelloniError):
        encode_packet([TunnelFrame(0x1, bytes(9))], 0)
    with pytest.raises(CannelloniError):
        encode_packet([TunnelFrame(0x1, bytes(10), fd=True)], 0)


def test_python_can_entry_point_opens_the_bus():
    """`can.Bus(interface="cannelloni", ...)` through the can.interface entry point."""
    a = can.Bus(interface="cannelloni", channel="127.0.0.1:0")
    b = can.Bus(interface="cannelloni", channel="127.0.0.1:0", peer=f"127.0.0.1:{a.local_address[1]}")
    try:
        assert isinstance(a, CannelloniBus)
        b.send(can.Message(arbitration_id=0x400, data=[171, 0, 160, 15], is_extended_id=False))
        m = a.recv(timeout=2.0)
        assert m is not None and m.arbitration_id == 0x400 and bytes(m.data) == bytes([171, 0, 160, 15])
        assert not m.is_extended_id
        assert a.peer == b.local_address  # learned from the first datagram
        a.send(can.Message(arbitration_id=0x463, data=[0x80, 0x90, 0x00], is_extended_id=False))
        r = b.recv(timeout=2.0)
        assert r.arbitration_id == 0x463 and bytes(r.data) == b"\x80\x90\x00"
    finally:
        a.shutdown()
        b.shutdown()


def test_ipv6_loopback():
    if not socket.has_ipv6:
        pytest.skip("no IPv6 on this machine")
    try:
        a = CannelloniBus("[::1]:0")
    except can.CanInitializationError:
        pytest.skip("no IPv6 loopback")
    b = CannelloniBus("[::1]:0", peer=f"[::1]:{a.local_address[1]}")
    try:
        b.send(can.Message(arbitration_id=0x5, data=[5], is_extended_id=False))
        assert a.recv(timeout=2.0).arbitration_id == 0x5
    finally:
        a.shutdown()
        b.shutdown()


def test_many_frames_in_order_and_seq_gaps_counted():
    a, b = open_pair()
    try:
        for i in range(300):
            b.send(can.Message(arbitration_id=i & 0x7FF, data=i.to_bytes(2, "big"), is_extended_id=False))
        got = []
        deadline = time.monotonic() + 5
        while len(got) < 300 and time.monotonic() < deadline:
            m = a.recv(timeout=0.5)
            if m is not None:
                got.append(int.from_bytes(m.data, "big"))
        assert got == list(range(300))
        assert a.stats.frames_rx == 300 and a.stats.seq_gaps == 0  # seq wrapped past 255 without a gap
        # a datagram the peer numbered 5 ahead: 4 lost in between
        b._seq_tx = (b._seq_tx + 4) & 0xFF
        b.send(can.Message(arbitration_id=1, data=b"", is_extended_id=False))
        assert a.recv(timeout=2.0) is not None
        assert a.stats.seq_gaps == 4
    finally:
        a.shutdown()
        b.shutdown()


def test_malformed_and_foreign_datagrams_are_dropped_and_counted():
    a, b = open_pair()
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    intruder.bind(("127.0.0.1", 0))
    try:
        # from the peer's own port: malformed
        peer_sock = b._sock
        peer_sock.sendto(b"\x02\x00\x00\x00\x01\xff", a.local_address)
        # from another port: foreign, even though well-formed
        intruder.sendto(encode_packet([TunnelFrame(0x1, b"\x01")], 0), a.local_address)
        b.send(can.Message(arbitration_id=0x2, data=b"\x02", is_extended_id=False))
        m = a.recv(timeout=2.0)
        assert m.arbitration_id == 0x2
        assert a.stats.malformed == 1 and a.stats.foreign == 1 and a.stats.errors == {"PacketSizeError": 1}
    finally:
        intruder.close()
        a.shutdown()
        b.shutdown()


def test_filters_and_timeouts():
    a, b = open_pair(can_filters=None)
    try:
        a.set_filters([{"can_id": 0x463, "can_mask": 0x7FF}])
        b.send(can.Message(arbitration_id=0x443, data=b"\x80\x00\x01", is_extended_id=False))
        b.send(can.Message(arbitration_id=0x463, data=b"\x80\x00\x02", is_extended_id=False))
        m = a.recv(timeout=2.0)
        assert m.arbitration_id == 0x463
        assert a.recv(timeout=0.05) is None
    finally:
        a.shutdown()
        b.shutdown()


def test_send_without_a_peer_is_an_error():
    a = CannelloniBus("127.0.0.1:0")
    try:
        with pytest.raises(can.CanOperationError, match="no peer"):
            a.send(can.Message(arbitration_id=1, data=b"", is_extended_id=False))
    finally:
        a.shutdown()


def test_bus_specs():
    s = parse_can_spec("cannelloni:127.0.0.1:20000:127.0.0.1:20001")
    assert (s.interface, s.channel, s.kwargs) == ("cannelloni", "127.0.0.1:20000", {"peer": "127.0.0.1:20001"})
    assert parse_can_spec("cannelloni:[::1]:5").channel == "[::1]:5"
    s = parse_can_spec("socketcan:can0")
    assert (s.interface, s.channel, s.kwargs) == ("socketcan", "can0", {})
    for bad in ("cannelloni", "cannelloni:host", "cannelloni:1.2.3.4:x", ":can0"):
        with pytest.raises(TransportError):
            parse_can_spec(bad)
