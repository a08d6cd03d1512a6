"""The puck firmware both CAN emulators run, without I/O: frames in, frames
out, on the caller's clock (barrett_protocol.md §2-8).

:class:`PuckFirmware` is what every Barrett puck does the same way, whatever
it drives: the addressing (its node and GRPA/GRPB/GRPC, group 0 alone while
in its monitor firmware), power-on in RESET and the wake-up (SET STAT = 2,
silent for ``wake_time_s``, then READY), property GET and SET by the id table
of the firmware it runs (monitor or motor/safety), the reply's width, the
packed 22-bit position replies and the packed 14-bit torque frames. What the
puck drives is its :class:`PuckPlant`: the arm's motors on MuJoCo and the
safety module (:mod:`wam_lab.puck_emulator`), or the hand's four motors
(:mod:`wam_lab.hand.can_emulator`). The plant owns the live properties (P,
and the ones it computes) and decides what a SET of a property it owns does;
everything else is stored here.

The compiled emulator (``control/emulator/``) is the arm's twin of this in
C++; :mod:`wam_lab.compiled_emulator` gives it the same property tables and
power-on properties.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Collection, Iterable

from wam_bridge.can_protocol import (STATUS_READY, STATUS_RESET, Frame, Group, PropertyGet, PuckMode,
                                     decode_packed_torques, decode_property, encode_packed_position, encode_set,
                                     host_frame_targets, position_mod22, reply_id)
from wam_bridge.errors import ProtocolError
from wam_bridge.property_table import PropertyTable

_INT16 = 1 << 15


@dataclass
class Puck:
    """One puck's firmware state."""

    node: int
    awake_table: PropertyTable      # the ids of its motor (or safety) firmware
    monitor_table: PropertyTable    # the ids of its monitor firmware (STAT 0, RESET)
    props: dict[str, int]           # stored properties (EEPROM and RAM)
    stat: int
    wake_at: float | None = None    # when a waking puck answers again
    torque_cmd: int = 0             # last torque command (packed frames or SET TORQ)
    is_safety: bool = False         # the safety module: never in a group, not woken

    @property
    def table(self) -> PropertyTable:
        return self.awake_table if self.stat == STATUS_READY else self.monitor_table

    @property
    def ready(self) -> bool:
        return self.stat == STATUS_READY

    def groups(self) -> set[int]:
        if self.is_safety:
            return set()
        if self.stat != STATUS_READY:
            return {Group.ALL_MOTORS}
        return {self.props.get("GRPA", 0), self.props.get("GRPB", 0), self.props.get("GRPC", 0)}


@dataclass(frozen=True)
class PuckPlant:
    """What a puck drives: the hooks :class:`PuckFirmware` calls, each under
    the emulator's lock (it calls the firmware under it)."""

    position: Callable[[Puck, float], tuple[int, int | None]]
    """(puck, now) -> the encoder counts a GET P answers: the motor's, and the
    joint encoder's where the puck has one (else None)."""
    live_value: Callable[[Puck, str, float], int | None]
    """(puck, name, now) -> an awake puck's property the plant computes (None: the stored value)."""
    set_property: Callable[[Puck, str, int, float], bool]
    """(puck, name, value, now) -> a SET to an awake puck: True when the plant took it (nothing is stored)."""
    position_requested: Callable[[float], None]
    """(now): a puck is answering a GET P to the position group (the tick's request; once per puck)."""
    torques_commanded: Callable[[list[Puck]], None]
    """(pucks): a packed torque frame set these pucks' ``torque_cmd``."""
    puck_reset: Callable[[Puck], None]
    """(puck): it went back to its monitor firmware (unpowered)."""
    event: Callable[[str], None]
    """(text): something a person debugging the emulator wants to read."""


class PuckFirmware:
    """The pucks on one bus segment, sans I/O: :meth:`receive` takes one frame
    from the bus and returns the replies, :meth:`wake` finishes due wake-ups.

    ``position_group`` is the group whose GET P is the host's per-tick
    request; ``torque_groups`` the groups packed torque frames come to (None:
    any group a puck is in); ``read_only`` the properties a SET leaves alone;
    ``stuck_in_reset`` nodes that never wake (a fault to emulate)."""

    def __init__(self, pucks: dict[int, Puck], plant: PuckPlant, *, monitor_vers: int, wake_time_s: float,
                 position_group: int, torque_groups: Collection[int] | None, read_only: Iterable[str],
                 max_torque: int, stuck_in_reset: Collection[int] = ()) -> None:
        self.pucks = pucks
        self.plant = plant
        self.monitor_vers = monitor_vers
        self.wake_time_s = wake_time_s
        self.position_group = position_group
        self.torque_groups = None if torque_groups is None else frozenset(torque_groups)
        self.read_only = frozenset(read_only)
        self.max_torque = max_torque
        self.stuck_in_reset = frozenset(stuck_in_reset)
        self.frames_rx = 0
        self.malformed = 0
        self.position_requests = 0   # per puck answering a GET P to the position group
        self.unheard = 0             # frames for a puck that ``deaf`` kept from hearing them

    # ------------------------------------------------------------------ bus
    def receive(self, msg, now: float, deaf: Collection[int] = ()) -> list[Frame]:
        """Handle one frame from the bus at ``now``; the pucks' replies, in
        node order. Pucks in ``deaf`` hear nothing (a hung puck)."""
        self.frames_rx += 1
        try:
            frame, targets = host_frame_targets(msg, self.pucks, lambda p: p.wake_at is None, Puck.groups)
        except ProtocolError:
            self.malformed += 1
            return []
        if deaf and targets:
            heard = [p for p in targets if p.node not in deaf]
            self.unheard += len(targets) - len(heard)
            targets = heard
        if not targets:
            return []
        addr = frame.address
        if addr.is_group and len(frame.data) == 8 and (self.torque_groups is None or addr.to in self.torque_groups):
            self._on_packed_torques(frame.data, targets)
            return []
        try:
            op = decode_property(frame.data)
        except ProtocolError:
            self.malformed += 1
            return []
        out: list[Frame] = []
        for p in targets:
            name = p.table.name(op.prop)
            if name is None:
                continue  # this firmware has no such property: no answer
            if isinstance(op, PropertyGet):
                out.append(self._on_get(p, name, addr.is_group and addr.to == self.position_group, now))
            else:
                self._on_set(p, name, op.value, now)
        return out

    def wake(self, now: float) -> list[Puck]:
        """The pucks whose wake-up is over at ``now``: READY, MODE IDLE."""
        woken = []
        for p in self.pucks.values():
            if p.wake_at is not None and now >= p.wake_at:
                p.wake_at = None
                p.stat = STATUS_READY
                p.props["MODE"] = PuckMode.IDLE
                self.plant.event(f"puck {p.node} awake (VERS {p.props['VERS']})")
                woken.append(p)
        return woken

    def reset(self, p: Puck, why: str) -> None:
        """``p`` back in its monitor firmware: silent to position requests,
        unpowered until woken with STAT = 2 (a SET STAT = 0, or a brown-out)."""
        p.stat, p.torque_cmd, p.wake_at = STATUS_RESET, 0, None
        self.plant.event(why)
        self.plant.puck_reset(p)

    def value(self, p: Puck, name: str, now: float) -> int:
        """What a GET of ``name`` answers."""
        if p.stat != STATUS_READY:  # the monitor firmware
            return {"VERS": self.monitor_vers, "STAT": STATUS_RESET}.get(name, p.props.get(name, 0))
        if name == "STAT":
            return p.stat
        live = self.plant.live_value(p, name, now)
        return int(p.props.get(name, 0)) if live is None else int(live)

    @staticmethod
    def position_reply(node: int, counts: int, joint: int | None = None) -> Frame:
        """A puck's packed position reply (group 3): 22-bit counts, and its
        joint encoder's where it has one."""
        return Frame(reply_id(node, Group.POSITION_REPLY),
                     encode_packed_position(position_mod22(counts), None if joint is None else position_mod22(joint)))

    # ------------------------------------------------------------------ handlers
    def _on_get(self, p: Puck, name: str, position_group: bool, now: float) -> Frame:
        if name == "P" and p.ready and not p.is_safety:
            if position_group:
                self.position_requests += 1
                self.plant.position_requested(now)
            return self.position_reply(p.node, *self.plant.position(p, now))
        value = self.value(p, name, now)
        wide = p.table.wide(name) or not -_INT16 <= value < _INT16
        try:
            data = encode_set(p.table.id(name), value, width=32 if wide else 16)
        except ProtocolError:   # beyond 32 signed bits: its low 32 bits, as the firmware's register holds it
            data = encode_set(p.table.id(name), value & 0xFFFFFFFF, width=32)
        return Frame(reply_id(p.node, Group.PROPERTY_REPLY), data)

    def _on_set(self, p: Puck, name: str, value: int, now: float) -> None:
        if name in self.read_only:
            return
        if name == "STAT":
            if p.is_safety:
                return
            if value == STATUS_READY and p.stat == STATUS_RESET and p.node not in self.stuck_in_reset:
                p.wake_at = now + self.wake_time_s  # silent while its firmware starts
                self.plant.event(f"puck {p.node} waking")
            elif value == STATUS_RESET and p.stat == STATUS_READY:
                self.reset(p, f"puck {p.node} reset")
            return
        if p.stat != STATUS_READY:
            p.props[name] = value  # the monitor keeps LOCK/SAVE/LOAD etc.
            return
        if name == "MT" and not p.is_safety:
            value = max(0, min(self.max_torque, value))
        if name == "TORQ" and not p.is_safety:
            p.torque_cmd = value
        if not self.plant.set_property(p, name, value, now):
            p.props[name] = value

    def _on_packed_torques(self, data: bytes, targets: list[Puck]) -> None:
        try:
            prop, slots = decode_packed_torques(data)
        except ProtocolError:
            self.malformed += 1
            return
        commanded = []
        for p in targets:
            pidx = p.props.get("PIDX", 0)
            if p.is_safety or p.stat != STATUS_READY or p.table.name(prop) != "TORQ" or not 1 <= pidx <= 4:
                continue
            p.torque_cmd = p.props["TORQ"] = slots[pidx - 1]
            commanded.append(p)
        if commanded:
            self.plant.torques_commanded(commanded)


__all__ = ["Puck", "PuckFirmware", "PuckPlant"]
