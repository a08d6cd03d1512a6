"""Shared-key authentication of the packets a client sends wamd (issue 12),
for a wamd bound beyond loopback (``wamd --auth-key-file``).

An authenticated packet is the packet, then an 8-byte sequence number (uint64
LE, the sender's ``CLOCK_REALTIME`` in ns, strictly increasing) and
HMAC-SHA256(key, packet ‖ seq) (RFC 2104). wamd accepts it when the tag
matches, the sequence number is within ``--auth-window`` of its clock and
above the sender's last one (a replay is stale or not above); the format is
specified once, in control/wamd/auth.hpp.
"""

from __future__ import annotations

import hashlib
import hmac
import string
import struct
import threading
import time
from pathlib import Path

from .errors import BridgeError

TRAILER_SIZE = 40  # bytes: sequence number (8) + tag (32)
MIN_KEY_BYTES = 16


class AuthKeyError(BridgeError):
    """An authentication key file is unreadable or too short; the message names it."""


def read_key(path: str | Path) -> bytes:
    """The key in ``path`` as wamd reads it: the file's bytes, or, when they
    are hex digits (trailing white space ignored), the bytes they spell."""
    try:
        raw = Path(path).read_bytes().rstrip(b" \t\r\n")
    except OSError as e:
        raise AuthKeyError(f"auth key file {path}: cannot read it ({e.strerror})") from None
    text = raw.decode("ascii", "replace")
    key = bytes.fromhex(text) if raw and len(raw) % 2 == 0 and all(c in string.hexdigits for c in text) else raw
    if len(key) < MIN_KEY_BYTES:
        raise AuthKeyError(f"auth key file {path}: the key has {len(key)} bytes, at least {MIN_KEY_BYTES} are "
                           "needed (e.g. 64 hex digits: python -c 'import secrets; print(secrets.token_hex(32))')")
    return key


def sign(packet: bytes, key: bytes, seq: int) -> bytes:
    """``packet`` with its trailer: seq (uint64 LE) and HMAC-SHA256(key, packet ‖ seq)."""
    s = struct.pack("<Q", seq)
    return packet + s + hmac.new(key, packet + s, hashlib.sha256).digest()


class Signer:
    """Signs packets with strictly increasing sequence numbers from the wall
    clock (so a restarted client continues above its old numbers). Thread-safe."""

    def __init__(self, key: bytes):
        if len(key) < MIN_KEY_BYTES:
            raise AuthKeyError(f"auth key: {len(key)} bytes, at least {MIN_KEY_BYTES} are needed")
        self._key = bytes(key)
        self._last = 0
        self._lock = threading.Lock()

    def __call__(self, packet: bytes) -> bytes:
        with self._lock:
            self._last = max(time.time_ns(), self._last + 1)
            return sign(packet, self._key, self._last)
