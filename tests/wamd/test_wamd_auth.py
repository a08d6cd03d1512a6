"""Shared-key authentication of wamd's packets (issue 12 item 5): with
``--auth-key-file`` every packet carries a sequence number and an
HMAC-SHA256 tag; a wrong tag, a stale sequence number and a replay are
dropped unread, and the arm stays where it is. wamd's C++ HMAC is checked
against Python's ``hmac`` by every accepted packet."""

from __future__ import annotations

import secrets
import socket
import time

import numpy as np
import pytest

from wam_bridge import auth
from wam_bridge import udp_protocol as up
from wam_bridge.client import ClientConfig, WamUdpClient

from wamd_support import Rig, wait


@pytest.fixture(scope="module")
def key_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("auth") / "wamd.key"
    path.write_text(secrets.token_hex(32) + "\n")
    return path


@pytest.fixture(scope="module")
def rig(key_file):
    """wamd requiring authentication from loopback too (a lab wamd's setting, tested here on loopback)."""
    r = Rig(auth_key_file=str(key_file), auth_loopback=True)
    r.wamd.wait_running(40)
    yield r
    r.close()


def signed_client(rig, key: bytes) -> WamUdpClient:
    return WamUdpClient(ClientConfig(controller=rig.wamd.config.listen_address, auth_key=key)).start()


def dropped_lines(rig) -> list[str]:
    return [line for line in rig.wamd.stderr_lines if "dropped" in line]


def test_the_key_file_reads_as_wamd_reads_it(tmp_path, key_file):
    assert auth.read_key(key_file) == bytes.fromhex(key_file.read_text().strip())
    raw = tmp_path / "raw.key"
    raw.write_bytes(b"a passphrase of some length\n")
    assert auth.read_key(raw) == b"a passphrase of some length"
    short = tmp_path / "short.key"
    short.write_text("abcd")
    with pytest.raises(auth.AuthKeyError, match="2 bytes, at least 16"):
        auth.read_key(short)


def test_a_signed_client_commands_the_arm_and_hears_its_feedback(rig, key_file):
    c = signed_client(rig, auth.read_key(key_file))
    try:
        reply = c.open_session(10.0)
        assert reply.accepted
        c.send_arm_command(up.ArmCommand.hold())
        start = c.received_count()
        assert c.wait_for(start + 100, 10.0)                  # its feedback flows: wamd verified every tag
    finally:
        c.close()


@pytest.mark.parametrize("who", ["plain", "wrong key"])
def test_an_unsigned_or_wrongly_signed_packet_is_dropped_unread(rig, who):
    key = None if who == "plain" else secrets.token_bytes(32)
    c = WamUdpClient(ClientConfig(controller=rig.wamd.config.listen_address, auth_key=key)).start()
    q0 = np.array(rig.emu.snapshot().q)
    try:
        seq = c.next_seq()
        c.send_param_request(up.ParamRequest.query_gains(seq=seq))
        assert c.wait_param_reply(seq, 1.0) is None            # no reply: dropped before it was read
        c.send_arm_command(up.ArmCommand.torque((20.0, 0.0, 0.0, 0.0)))
        why = "not authenticated" if who == "plain" else "the tag does not match"
        assert wait(lambda: any(why in line for line in dropped_lines(rig)), 5.0), dropped_lines(rig)
    finally:
        c.close()
    assert np.abs(np.array(rig.emu.snapshot().q) - q0).max() < 0.002


def auth_drops(rig) -> int:
    """wamd's count of dropped packets, from its latest statistics line (one a second)."""
    return rig.wamd.stats[-1]["dropped"]["auth"] if rig.wamd.stats else 0


def test_a_replayed_or_stale_packet_is_dropped(rig, key_file):
    key = auth.read_key(key_file)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    to = rig.wamd.config.listen_address
    try:
        packet = auth.sign(up.encode_param_request(up.ParamRequest.query_gains(seq=7)), key, time.time_ns())
        sock.sendto(packet, to)
        assert up.decode_param_reply(sock.recv(4096)).seq == 7   # the first is answered
        assert wait(lambda: rig.wamd.stats, 5.0)
        before = auth_drops(rig)
        sock.sendto(packet, to)                                  # the same packet again
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        other.bind(("127.0.0.1", 0))
        other.sendto(packet, to)                                 # and again from another port
        other.close()
        old = auth.sign(up.encode_param_request(up.ParamRequest.query_gains(seq=8)), key, time.time_ns() - 10**10)
        sock.sendto(old, to)                                     # signed 10 s ago
        assert wait(lambda: auth_drops(rig) >= before + 3, 5.0), (before, auth_drops(rig), dropped_lines(rig))
        assert wait(lambda: any("a replay" in line for line in dropped_lines(rig)), 5.0)
        assert wait(lambda: any("outside the time window" in line for line in dropped_lines(rig)), 5.0)
        with pytest.raises(socket.timeout):
            sock.recv(4096)                                      # neither was answered
    finally:
        sock.close()


def test_plain_packets_still_work_on_loopback_unless_told_otherwise(key_file):
    r = Rig(auth_key_file=str(key_file))                        # auth_loopback off: the thesis's packets
    try:
        c = r.connect()                                          # a plain client: hold, then feedback
        seq = c.next_seq()
        c.send_param_request(up.ParamRequest.query_gains(seq=seq))
        assert c.wait_param_reply(seq, 5.0) is not None
    finally:
        stats = r.close()
    assert stats["dropped"]["auth"] == 0
