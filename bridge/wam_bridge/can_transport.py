"""Opening a CAN bus from one command-line spec.

``INTERFACE:CHANNEL`` is handed to ``can.Bus(interface=INTERFACE,
channel=CHANNEL)``, so any python-can interface works (``socketcan:can0`` on
a lab machine, ``virtual:wam`` in-process). The cannelloni tunnel takes a
local bind address and an optional peer:

- ``cannelloni:127.0.0.1:20000`` bind 127.0.0.1:20000, learn the peer
- ``cannelloni:127.0.0.1:20000:127.0.0.1:20001`` bind, and talk to 20001
- ``cannelloni:[::1]:20000:[::1]:20001`` the same on IPv6 loopback
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import can

from .errors import TransportError

_ADDR = r"(\[[0-9A-Fa-f:.]+\]|[^:\[\]]+):(\d+)"
_CANNELLONI = re.compile(rf"^{_ADDR}(?::{_ADDR})?$")


@dataclass(frozen=True)
class BusSpec:
    interface: str
    channel: str
    kwargs: dict = field(default_factory=dict)

    def open(self) -> can.BusABC:
        try:
            return can.Bus(interface=self.interface, channel=self.channel, **self.kwargs)
        except (can.CanError, NotImplementedError, OSError, ValueError) as e:
            raise TransportError(f"cannot open CAN bus {self.interface}:{self.channel}: {e}") from e


def parse_can_spec(spec: str) -> BusSpec:
    interface, sep, rest = spec.partition(":")
    if not sep or not interface or not rest:
        raise TransportError(f"CAN bus {spec!r}: expected INTERFACE:CHANNEL, e.g. socketcan:can0 or "
                             f"cannelloni:127.0.0.1:20000[:PEER_HOST:PEER_PORT]")
    if interface != "cannelloni":
        return BusSpec(interface, rest)
    m = _CANNELLONI.match(rest)
    if not m:
        raise TransportError(f"CAN bus {spec!r}: cannelloni needs BIND_HOST:BIND_PORT[:PEER_HOST:PEER_PORT]")
    bind = f"{m.group(1)}:{m.group(2)}"
    kwargs = {"peer": f"{m.group(3)}:{m.group(4)}"} if m.group(3) else {}
    return BusSpec("cannelloni", bind, kwargs)


def open_bus(spec: str) -> can.BusABC:
    return parse_can_spec(spec).open()
