"""The UDP client captures every feedback packet (issue 6 item 3; thesis
§3.1.2 kept about 20 %), against a real loopback UDP peer that paces packets
like the controller does. Assertions are on counts only, never on timing."""

from __future__ import annotations

import math
import socket
import threading
import time

import pytest

from wam_bridge.client import ClientConfig, GapCounter, WamUdpClient, parse_address
from wam_bridge.udp_protocol import (ARM_COMMAND_SIZE, ArmCommand, ArmFeedback, RichFeedback, decode_arm_command,
                                     decode_hand_command, encode_arm_feedback, encode_rich_feedback)


def feedback(block: int) -> bytes:
    t = block * 1e-3
    return encode_arm_feedback(ArmFeedback(block=block, qdes=(0, -2, 0, 3.13), qddes=(0,) * 4,
                                           q=(math.sin(t), -2, 0, 3.13), qd=(math.cos(t), 0, 0, 0), tau=(0,) * 4))


class PacedPeer:
    """A stand-in controller: a real UDP socket on loopback sending feedback
    at ``rate_hz`` on absolute deadlines from its own thread."""

    def __init__(self, rate_hz: float, count: int, *, skip: set[int] = frozenset(), extra: list[bytes] = ()):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.rate_hz, self.count, self.skip, self.extra = rate_hz, count, skip, list(extra)
        self.sent = 0
        self.received: list[bytes] = []

    @property
    def address(self):
        return self.sock.getsockname()

    def run(self, dest) -> None:
        period = 1.0 / self.rate_hz
        t0 = time.perf_counter()
        for block in range(1, self.count + 1):
            deadline = t0 + block * period
            delay = deadline - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            if self.extra and block % 50 == 0:
                self.sock.sendto(self.extra.pop(), dest)
            if block in self.skip:
                continue
            self.sock.sendto(feedback(block), dest)
            self.sent += 1

    def collect(self, n: int, timeout: float = 2.0) -> None:
        deadline = time.monotonic() + timeout
        while len(self.received) < n and time.monotonic() < deadline:
            try:
                self.received.append(self.sock.recv(4096))
            except socket.timeout:
                pass


@pytest.mark.parametrize("rate_hz", [500, 1000])
def test_captures_every_feedback_packet(rate_hz):
    """One second of feedback at 500 Hz and at 1 kHz: 100 % captured, no gaps."""
    n = rate_hz  # one second
    peer = PacedPeer(rate_hz, n)
    with WamUdpClient(ClientConfig(controller=peer.address)) as client:
        sender = threading.Thread(target=peer.run, args=(client.local_address,))
        sender.start()
        sender.join(timeout=30)
        assert client.wait_for(n, timeout=5.0)
        stats = client.stats()
        got = client.drain()
    peer.sock.close()
    assert peer.sent == n
    assert stats.thesis.unique == n and stats.thesis.expected == n
    assert stats.thesis.captured_pct == 100.0
    assert stats.thesis.missing == 0 and stats.thesis.gaps == 0
    assert stats.overwritten == 0 and stats.rejected_total == 0
    assert [r.packet.block for r in got] == list(range(1, n + 1))
    assert got[10].packet.q[0] == pytest.approx(math.sin(11e-3))


def test_gaps_in_block_numbers_are_counted():
    skip = {10, 11, 12, 200}
    peer = PacedPeer(2000, 300, skip=skip)
    with WamUdpClient(ClientConfig(controller=peer.address)) as client:
        peer.run(client.local_address)
        assert client.wait_for(300 - len(skip), timeout=5.0)
        s = client.stats()
    peer.sock.close()
    assert s.thesis.expected == 300
    assert s.thesis.missing == 4
    assert s.thesis.gaps == 2  # 10-12 is one burst, 200 another
    assert s.thesis.captured_pct == pytest.approx(100 * 296 / 300)


def test_bad_datagrams_are_dropped_and_counted_by_kind():
    bad = [b"\x00" * 227,  # wrong size
           b"\x00" * 228,  # block 0
           encode_arm_feedback(ArmFeedback(block=5, qdes=(0,) * 4, qddes=(0,) * 4, q=(0,) * 4, qd=(0,) * 4,
                                           tau=(0,) * 4))[:-8] + b"\x00\x00\x00\x00\x00\x00\xf0\x7f"]  # tau inf
    peer = PacedPeer(2000, 200, extra=bad)
    with WamUdpClient(ClientConfig(controller=peer.address)) as client:
        peer.run(client.local_address)
        assert client.wait_for(200, timeout=5.0)
        time.sleep(0.05)
        s = client.stats()
    peer.sock.close()
    assert s.thesis.unique == 200 and s.thesis.missing == 0
    assert s.rejected == {"PacketSizeError": 1, "FieldValueError": 1, "NonFiniteValueError": 1}


def test_feedback_from_a_foreign_address_is_dropped():
    peer = PacedPeer(1000, 20)
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    intruder.bind(("127.0.0.2", 0)) if _can_bind("127.0.0.2") else intruder.bind(("127.0.0.1", 0))
    foreign_ip = intruder.getsockname()[0]
    cfg = ClientConfig(controller=peer.address, feedback_source=peer.address)
    with WamUdpClient(cfg) as client:
        for b in range(1, 6):
            intruder.sendto(feedback(b), client.local_address)
        peer.run(client.local_address)
        assert client.wait_for(20, timeout=5.0)
        time.sleep(0.05)
        s = client.stats()
    peer.sock.close()
    intruder.close()
    assert foreign_ip  # bound
    assert s.foreign == 5
    assert s.thesis.unique == 20 and s.thesis.first == 1


def _can_bind(ip: str) -> bool:
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind((ip, 0))
        return True
    except OSError:
        return False


def test_ring_is_bounded_and_counts_overwrites():
    peer = PacedPeer(5000, 100)
    with WamUdpClient(ClientConfig(controller=peer.address, ring_capacity=30)) as client:
        peer.run(client.local_address)
        assert client.wait_for(100, timeout=5.0)
        s = client.stats()
        got = client.drain()
    peer.sock.close()
    assert len(got) == 30 and [r.packet.block for r in got] == list(range(71, 101))
    assert s.overwritten == 70
    assert s.thesis.captured_pct == 100.0  # the network lost nothing; the consumer was slow


def test_rich_feedback_is_counted_apart_from_the_thesis_packet():
    peer = PacedPeer(1000, 1)
    with WamUdpClient(ClientConfig(controller=peer.address)) as client:
        for b in (1, 2, 4):
            peer.sock.sendto(encode_rich_feedback(RichFeedback(
                block=b, dof=7, mode=0, q=(0,) * 7, qd=(0,) * 7, tau=(0,) * 7, qdes=(0,) * 7, qddes=(0,) * 7)),
                client.local_address)
        assert client.wait_for(3, timeout=5.0)
        s = client.stats()
        kinds = {type(r.packet) for r in client.drain()}
    peer.sock.close()
    assert kinds == {RichFeedback}
    assert s.rich.unique == 3 and s.rich.missing == 1 and s.thesis.expected == 0


def test_commands_arrive_byte_exact():
    peer = PacedPeer(1000, 1)
    with WamUdpClient(ClientConfig(controller=peer.address)) as client:
        sent = client.send_arm_command(ArmCommand.cartesian_move("z", 0.4, (0.0, 3.14, 0.0), 0.1, 0.5, 0.2, 1.0))
        client.send_hand_command("GC")
        peer.collect(2)
    peer.sock.close()
    assert len(peer.received[0]) == ARM_COMMAND_SIZE and peer.received[0] == sent
    cmd = decode_arm_command(peer.received[0])
    assert cmd.id == 25 and cmd.pos[0] == 0.4
    assert decode_hand_command(peer.received[1]).text == "GC"


def test_gap_counter_wraps_past_the_largest_block_number():
    g = GapCounter()
    for b in (2**32 - 3, 2**32 - 2, 2**32 - 1, 1, 2, 4):
        g.add(b)
    assert g.expected == 7 and g.unique == 6 and g.missing == 1
    g.add(3)  # late
    assert g.late == 1 and g.missing == 0
    g.add(4)
    assert g.duplicates == 1


def test_parse_address():
    assert parse_address("127.0.0.1:20000") == ("127.0.0.1", 20000)
    assert parse_address("[::1]:5") == ("::1", 5)
    assert parse_address(":7") == ("127.0.0.1", 7)
    with pytest.raises(Exception, match="port"):
        parse_address("127.0.0.1:x")
