"""The puck firmware both CAN emulators run (wam_lab.puck_firmware), without
a bus: frames in, replies out, on a clock the test turns."""

from __future__ import annotations

import can
import pytest

from wam_bridge.can_protocol import (STATUS_READY, STATUS_RESET, Frame, Group, PuckMode, decode_packed_position,
                                     decode_property, encode_get, encode_packed_torques, encode_set, host_to_group,
                                     host_to_node, reply_id)
from wam_bridge.property_table import PuckKind, table_for
from wam_lab.puck_firmware import Puck, PuckFirmware, PuckPlant

MOTOR = table_for(PuckKind.MOTOR, 175)
MONITOR = table_for(PuckKind.MONITOR, 175)


class Plant:
    """Two motors whose encoders read 1000·node; records what the firmware
    tells it. :meth:`hooks` is its PuckPlant."""

    def __init__(self) -> None:
        self.events: list[str] = []
        self.requests: list[float] = []
        self.commanded: list[list[int]] = []
        self.reset: list[int] = []
        self.sets: list[tuple[int, str, int]] = []

    def position(self, p, now):
        return 1000 * p.node, None

    def live_value(self, p, name, now):
        return 77 if name == "TEMP" else None

    def set_property(self, p, name, value, now):
        self.sets.append((p.node, name, value))
        return name == "CMD"          # the plant takes CMD; everything else is stored

    def position_requested(self, now):
        self.requests.append(now)

    def torques_commanded(self, pucks):
        self.commanded.append([p.node for p in pucks])

    def puck_reset(self, p):
        self.reset.append(p.node)

    def event(self, text):
        self.events.append(text)

    def hooks(self) -> PuckPlant:
        return PuckPlant(position=self.position, live_value=self.live_value, set_property=self.set_property,
                         position_requested=self.position_requested, torques_commanded=self.torques_commanded,
                         puck_reset=self.puck_reset, event=self.event)


def _pucks(stat=STATUS_READY):
    props = {n: {"VERS": 175, "GRPA": 0, "GRPB": 1, "GRPC": 4, "PIDX": n, "MODE": PuckMode.IDLE, "MT": 100}
             for n in (1, 2)}
    return {n: Puck(n, MOTOR, MONITOR, props[n], stat) for n in (1, 2)}


@pytest.fixture
def plant():
    return Plant()


@pytest.fixture
def firmware(plant):
    return PuckFirmware(_pucks(), plant.hooks(), monitor_vers=20, wake_time_s=0.5, position_group=Group.WAM,
                        torque_groups=(Group.TORQUE_LOWER,), read_only=("VERS",), max_torque=8191,
                        stuck_in_reset=())


def msg(can_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


def get(fw, to_id, name, now=0.0, **kw):
    return fw.receive(msg(to_id, encode_get(MOTOR.id(name))), now, **kw)


def test_a_group_position_request_is_answered_by_every_member_in_node_order(firmware, plant):
    replies = get(firmware, host_to_group(Group.WAM), "P", now=1.5)
    assert [r.can_id for r in replies] == [reply_id(1, Group.POSITION_REPLY), reply_id(2, Group.POSITION_REPLY)]
    assert [decode_packed_position(r.data)[0] for r in replies] == [1000, 2000]
    assert plant.requests == [1.5, 1.5] and firmware.position_requests == 2


def test_a_property_get_is_answered_on_the_property_group_at_its_width(firmware):
    (r,) = get(firmware, host_to_node(2), "MT")
    assert r.can_id == reply_id(2, Group.PROPERTY_REPLY)
    assert len(r.data) == 4 and decode_property(r.data).value == 100    # 16-bit
    (t,) = get(firmware, host_to_node(1), "TEMP")
    assert decode_property(t.data).value == 77                           # the plant's live value


def test_a_value_beyond_16_bits_goes_out_in_32(firmware):
    firmware.receive(msg(host_to_node(1), encode_set(MOTOR.id("MT"), 70000)), 0.0)   # clamped to MT's range
    firmware.pucks[1].props["ADDR"] = 1 << 20
    (r,) = get(firmware, host_to_node(1), "ADDR")
    assert len(r.data) == 6 and decode_property(r.data).value == 1 << 20
    assert firmware.pucks[1].props["MT"] == 8191


def test_a_set_is_stored_unless_the_plant_takes_it_and_read_only_ones_are_left(firmware, plant):
    firmware.receive(msg(host_to_node(1), encode_set(MOTOR.id("CMD"), 18)), 0.0)
    firmware.receive(msg(host_to_node(1), encode_set(MOTOR.id("ACCEL"), 40)), 0.0)
    firmware.receive(msg(host_to_node(1), encode_set(MOTOR.id("VERS"), 1)), 0.0)
    assert "CMD" not in firmware.pucks[1].props and firmware.pucks[1].props["ACCEL"] == 40
    assert firmware.pucks[1].props["VERS"] == 175
    assert plant.sets == [(1, "CMD", 18), (1, "ACCEL", 40)]


def test_a_puck_wakes_silently_then_answers_its_motor_firmware(plant):
    fw = PuckFirmware(_pucks(STATUS_RESET), plant.hooks(), monitor_vers=20, wake_time_s=0.5, position_group=Group.WAM,
                      torque_groups=None, read_only=(), max_torque=8191, stuck_in_reset=(2,))
    (r,) = fw.receive(msg(host_to_node(1), encode_get(MONITOR.id("VERS"))), 0.0)
    assert decode_property(r.data).value == 20                          # the monitor firmware's version
    assert get(fw, host_to_group(Group.WAM), "P") == []                   # monitor pucks are only in group 0
    fw.receive(msg(host_to_group(Group.ALL_MOTORS), encode_set(MONITOR.id("STAT"), STATUS_READY)), 1.0)
    assert fw.receive(msg(host_to_node(1), encode_get(MONITOR.id("STAT"))), 1.2) == []   # silent while waking
    assert [p.node for p in fw.wake(1.4)] == [] and [p.node for p in fw.wake(1.5)] == [1]   # 2 is stuck
    (s,) = get(fw, host_to_node(1), "STAT", now=1.6)
    assert decode_property(s.data).value == STATUS_READY and fw.pucks[1].props["MODE"] == PuckMode.IDLE
    assert fw.pucks[2].stat == STATUS_RESET
    assert plant.events == ["puck 1 waking", "puck 1 awake (VERS 175)"]


def test_set_stat_reset_puts_a_puck_back_in_its_monitor_firmware(firmware, plant):
    firmware.pucks[1].torque_cmd = 300
    firmware.receive(msg(host_to_node(1), encode_set(MOTOR.id("STAT"), STATUS_RESET)), 0.0)
    assert firmware.pucks[1].stat == STATUS_RESET and firmware.pucks[1].torque_cmd == 0
    assert plant.reset == [1] and plant.events == ["puck 1 reset"]


def test_packed_torques_set_each_puck_from_its_slot_on_its_torque_groups_only(firmware, plant):
    data = encode_packed_torques(MOTOR.id("TORQ"), [11, -22, 33, 44])
    firmware.receive(msg(host_to_group(Group.TORQUE_UPPER), data), 0.0)      # not a torque group here
    assert plant.commanded == []
    firmware.receive(msg(host_to_group(Group.TORQUE_LOWER), data), 0.0)
    assert plant.commanded == [[1, 2]]
    assert [firmware.pucks[n].torque_cmd for n in (1, 2)] == [11, -22] == [firmware.pucks[n].props["TORQ"]
                                                                           for n in (1, 2)]


def test_a_deaf_puck_hears_nothing_and_is_counted(firmware):
    replies = get(firmware, host_to_group(Group.WAM), "P", deaf={2})
    assert [r.can_id for r in replies] == [reply_id(1, Group.POSITION_REPLY)] and firmware.unheard == 1


def test_malformed_frames_are_counted_and_unanswered(firmware):
    assert firmware.receive(msg(host_to_node(1), b""), 0.0) == []
    assert firmware.receive(msg(host_to_group(Group.TORQUE_LOWER), bytes(8)), 0.0) == []   # not TORQ|0x80
    assert firmware.malformed == 2 and firmware.frames_rx == 2


def test_other_nodes_traffic_is_for_nobody(firmware):
    reply = Frame(reply_id(1, Group.PROPERTY_REPLY), encode_set(MOTOR.id("MT"), 5, width=16)).to_message()
    assert firmware.receive(reply, 0.0) == [] and firmware.pucks[1].props["MT"] == 100
