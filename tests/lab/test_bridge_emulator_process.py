"""How the puck emulator answers the tick's position request (one datagram,
encoders sampled at the request), and the emulator in a process of its own
behind a proxy (wam_lab.process_proxy)."""

from __future__ import annotations

import time

import can
import numpy as np
import pytest

from wam_bridge.can_protocol import Group, decode_packed_position, host_to_group
from wam_bridge.cannelloni import open_pair
from wam_lab.emulated_wamd import puck_emulator_process
from wam_lab.process_proxy import EmulatorProcessError
from wam_lab.puck_emulator import EmulatorConfig, PuckEmulator, SafetyMode
from wam_bridge.wamd import free_udp_port

Q = np.array([0.3, -0.5, 0.2, 1.5])


def _position_request(emu: PuckEmulator) -> can.Message:
    return can.Message(arbitration_id=host_to_group(Group.WAM), data=bytes([emu.pucks[1].table.id("P")]),
                       is_extended_id=False)


def test_a_group_position_request_is_answered_by_all_pucks_in_one_datagram_with_the_arms_counts():
    emu_bus, host = open_pair()
    # held until active: an idle arm sinks slowly against its brakes, and these counts are the starting pose's
    emu = PuckEmulator(emu_bus, EmulatorConfig(start_awake=True, zeroed=True, initial_q=Q, heartbeat_timeout_s=5.0,
                                               held_until_active=True))
    try:
        with emu:
            host.send(_position_request(emu))
            got = []
            end = time.monotonic() + 5.0
            while len(got) < 4 and time.monotonic() < end:
                m = host.recv(0.5)
                if m is not None:
                    got.append(m)
        assert host.stats.datagrams_rx == 1 and host.stats.frames_rx == 4
        counts = {(m.arbitration_id >> 5) & 0x1F: decode_packed_position(m.data)[0] for m in got}
        # held still (no power): the encoders read the starting pose, floor(j2pp q)
        assert counts == {i + 1: int(c) for i, c in enumerate(np.floor(emu.tx.joint_to_counts(Q)))}
        t = emu.reply_timing()
        assert t.shape == (1, 5) and t[0, 0] <= t[0, 1] <= t[0, 2] <= t[0, 3]   # arrival, read, replied, stepped
    finally:
        emu_bus.shutdown()
        host.shutdown()


def test_the_emulator_in_its_own_process_is_used_through_its_proxy():
    spec = f"cannelloni:127.0.0.1:{free_udp_port()}:127.0.0.1:{free_udp_port()}"
    proxy = puck_emulator_process(spec, EmulatorConfig(start_awake=True, heartbeat_timeout_s=5.0))
    with proxy:
        assert proxy.pid is not None and proxy.config.arm == "wam4"      # attribute reads: values
        snap = proxy.snapshot()                                          # calls: the child's result
        assert snap.safety_mode == SafetyMode.IDLE and snap.q.shape == (4,)
        proxy.pendant_estop()                                            # calls change the child's state
        assert proxy.snapshot().fault("OTHER")
        with pytest.raises(EmulatorProcessError, match="no_such_method"):
            proxy.no_such_method()
        with pytest.raises(EmulatorProcessError, match="TypeError"):
            proxy.emulator.pendant_idle(1)      # an exception in the child names itself here
    with pytest.raises(EmulatorProcessError, match="not running"):
        proxy.snapshot()
