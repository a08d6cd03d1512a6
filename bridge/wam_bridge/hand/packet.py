"""The thesis's hand command UDP packet (App. B.4.3, Table B.6).

32 bytes: a supervisory command of up to 31 ASCII characters, then the
carriage return (13) that ends a command in supervisory mode. MATLAB filled
the unused part of the 31 bytes; we accept padding by trailing spaces or NUL
bytes and strip it, since the firmware ends the command at the CR anyway.
The packet is refused (:class:`HandPacketError`) if it is not exactly 32
bytes, its last byte is not CR, or the command holds a non-ASCII byte or a
control character (a CR, LF or Ctrl-C inside it would split or abort the
command on the hand).
"""

from __future__ import annotations

from .errors import HandPacketError

PACKET_SIZE = 32
COMMAND_SIZE = PACKET_SIZE - 1
TERMINATOR = 13


def decode_hand_command_packet(packet: bytes) -> str:
    """The supervisory command text carried by a B.4.3 packet (without CR).

    An all-padding packet decodes to ``""``: a bare CR, which clears errors."""
    if not isinstance(packet, (bytes, bytearray, memoryview)):
        raise HandPacketError(f"hand command packet must be bytes, got {type(packet).__name__}")
    data = bytes(packet)
    if len(data) != PACKET_SIZE:
        raise HandPacketError(
            f"hand command packet is {len(data)} bytes; thesis Table B.6 requires {PACKET_SIZE} "
            f"({COMMAND_SIZE} ASCII characters and a carriage return)")
    if data[-1] != TERMINATOR:
        raise HandPacketError(
            f"hand command packet must end with a carriage return (13), ends with {data[-1]}")
    body = data[:-1].rstrip(b" \x00")
    for i, b in enumerate(body):
        if b >= 0x80:
            raise HandPacketError(f"hand command packet byte {i} is 0x{b:02x}, not ASCII")
        if b < 0x20 or b == 0x7F:
            raise HandPacketError(
                f"hand command packet byte {i} is the control character 0x{b:02x}; "
                "only printable ASCII may precede the final carriage return")
    return body.decode("ascii")


def encode_hand_command_packet(command: str) -> bytes:
    """A B.4.3 packet for ``command``, padded with spaces to 31 bytes plus CR."""
    try:
        raw = command.encode("ascii")
    except UnicodeEncodeError as e:
        raise HandPacketError(f"hand command {command!r} is not ASCII") from e
    if len(raw) > COMMAND_SIZE:
        raise HandPacketError(f"hand command {command!r} is {len(raw)} characters; at most {COMMAND_SIZE} fit")
    packet = raw.ljust(COMMAND_SIZE, b" ") + bytes([TERMINATOR])
    decode_hand_command_packet(packet)  # the same checks as the receiving side
    return packet
