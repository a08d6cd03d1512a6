"""Real-time LOOP mode against the emulated hand over a real pty: the block
bytes on the wire, samples consistent with the commanded velocities in the
hand's own clock, recording, clean exit, and faults during the loop."""

from __future__ import annotations

import math
import struct

import pytest

from hand_support import connect, make_emulator, raw_port, read_until
from wam_bridge.hand import (
    HandCommandRefused, HandConnectionError, HandNotInitializedError, HandProtocolError, HandStateError,
    HandTimeoutError, RealtimeConfig,
)
from wam_lab.hand.model import KinematicHandConfig
from wam_bridge.hand.protocol import PROMPT

START = (5000.0, 5000.0, 5000.0, 500.0)


@pytest.fixture
def emulator():
    # Real time (time_scale 1): the loop runs at the rate of the 9600-baud line.
    model = KinematicHandConfig.from_description(initial_counts=START)
    with make_emulator(time_scale=1.0, initialized=True, model=model) as emu:
        yield emu


def test_loop_blocks_on_the_wire(emulator):
    """Set the flags with FSET/PSET, LOOP answers '*', then each header gets
    its block; Ctrl-C at a block boundary brings the prompt back."""
    with raw_port(emulator) as port:
        for cmd in (b"GFSET LCV 1 LCVC 2 LFV 1 LFS 1 LFAP 1\r", b"PSET LFT 1\r"):
            port.write(cmd)
            assert read_until(port, PROMPT) == cmd[:-1] + PROMPT
        port.write(b"GLOOP\r")
        assert port.read(6) == b"GLOOP*"
        size = 1 + 3 * (1 + 1 + 2) + 1                     # '*', (vel, strain, pos) per finger, temperature
        port.write(b"C" + struct.pack(">bbb", 10, 0, -5))
        block = port.read(size)
        star, *vals = struct.unpack(">c" + "bBh" * 3 + "b", block)
        assert star == b"*"
        assert [vals[2], vals[5], vals[8]] == [5000, 5000, 5000]   # LFAP, counts
        assert [vals[1], vals[4], vals[7]] == [20, 20, 20]         # strain, unloaded
        assert vals[9] == 30                                        # °C
        port.write(b"A")                                    # feedback only
        assert len(port.read(size)) == size
        port.write(b"a")                                    # neither: a lone acknowledgement
        assert port.read(1) == b"*"
        port.write(b"c\x00\x00\x00")                        # control only (stop the fingers)
        assert port.read(1) == b"*"
        port.write(b"\x03")
        assert read_until(port, PROMPT) == PROMPT
        port.write(b"GLOOP\r")
        assert port.read(6) == b"GLOOP*"
        port.write(b"Z")                                    # not a header
        assert read_until(port, PROMPT) == b"\n\rERR 2048\n\r=> "
    p = emulator.model.state().counts
    assert p[0] > START[0] and p[1] == START[1] and p[2] < START[2]   # closed, still, opened


def test_samples_follow_the_commanded_velocities(hand, emulator):
    # LFDP is one signed byte per cycle: scale it (LFDPC) so that a slow cycle on a
    # loaded machine does not saturate it at 3000 counts/s.
    cfg = RealtimeConfig(motors="G", feedback_delta_position=True, delta_position_coefficient=4)
    v_cmd = (3000.0, -1000.0, 0.0)
    with hand.realtime(cfg) as rt:
        sent = rt.set_velocity(v_cmd)
        samples = list(rt.iter_samples(25))
    assert hand.units.velocity_to_byte(3000.0)[0] == sent[0]
    moving = [s for s in samples if s.command_bytes == sent][4:]    # settled on the new command
    assert len(moving) >= 10
    log = {cycle: (t, counts) for t, cycle, counts in emulator.firmware.loop_log}
    for s in moving:                                                  # decoded as the hand sent them
        assert s.position == tuple(round(c) for c in log[s.cycle][1][:3])
    first, last = moving[0], moving[-1]
    dt_hand = log[last.cycle][0] - log[first.cycle][0]               # the hand's own clock
    for i, v in enumerate(last.command_velocity):
        assert v == pytest.approx(v_cmd[i], abs=hand.units.rt_command_counts_per_s)
        assert (last.position[i] - first.position[i]) / dt_hand == pytest.approx(v, abs=0.01 * abs(v) + 5)
        assert last.velocity[i] == pytest.approx(v, abs=hand.units.rt_feedback_counts_per_s)
    # The delta positions add up to the position change (each rounded to LFDPC counts).
    assert sum(s.delta_position[0] for s in moving[1:]) == pytest.approx(
        last.position[0] - first.position[0], abs=2 * len(moving))
    assert all(b.t > a.t and b.cycle == a.cycle + 1 for a, b in zip(moving, moving[1:]))
    # Leaving the loop stopped the motors and the hand answers supervisory commands again.
    assert samples[-1].command_bytes == sent                          # (the zero cycle is in the history)
    assert rt.history[-1].command_bytes == (0, 0, 0)
    assert emulator.firmware.mode == "idle"
    p1 = hand.positions("G")
    assert hand.positions("G") == pytest.approx(p1, abs=1)          # no longer moving


def test_samples_go_to_the_callback_with_the_callers_clock(hand):
    ticks = iter(range(10_000))
    seen = []
    cfg = RealtimeConfig(motors="S", clock=lambda: float(next(ticks)), feedback_strain=False)
    with hand.realtime(cfg, on_sample=seen.append) as rt:
        got = list(rt.iter_samples(5))
    assert got == seen[:5]
    assert [s.t for s in got] == [0.0, 1.0, 2.0, 3.0, 4.0]
    rec = got[0].as_record()
    assert rec["kind"] == "hand_sample" and rec["motors"] == (4,) and rec["strain"] is None
    assert got[0].position_rad(hand.units)[0] == pytest.approx(hand.units.to_rad(4, 500), abs=1e-3)


def test_optional_feedback_fields_and_temperature(hand, emulator):
    emulator.set_obstacle(1, math.radians(30))
    cfg = RealtimeConfig(motors="1", feedback_breakaway=True, feedback_analog=True, feedback_temperature=True,
                         control_gain=True, gain=64)
    with hand.realtime(cfg) as rt:
        rt.set_velocity(15000.0)
        samples = list(rt.iter_samples(40))
    last = samples[-1]
    assert last.temperature_c == 30 and last.analog == (0,)
    assert last.breakaway[0] > 0                                      # the TorqueSwitch slipped on the object
    assert last.strain[0] > samples[0].strain[0]
    assert hand.fget("1", "LCPG") == (1,) and hand.pget("LFT") == 1


def test_supervisory_commands_are_refused_while_the_loop_runs(hand):
    with hand.realtime(RealtimeConfig(motors="G")) as rt:
        rt.get(timeout=2.0)
        with pytest.raises(HandStateError, match="real-time session is running"):
            hand.positions()
        with pytest.raises(HandStateError, match="another real-time session"):
            hand.realtime(RealtimeConfig(motors="S"))
    assert hand.positions().shape == (4,)


def test_loop_at_38400_baud(hand, emulator):
    with hand.realtime(RealtimeConfig(baudrate=38400)) as rt:
        samples = list(rt.iter_samples(10))
    assert emulator.firmware.baud == 38400 and hand.baudrate == 38400
    assert samples[-1].position == (5000, 5000, 5000, 500)


def test_commands_that_do_not_fit_are_refused(hand):
    with hand.realtime(RealtimeConfig(motors="G", max_velocity_counts_per_s=8000.0)) as rt:
        with pytest.raises(HandCommandRefused, match="exceeds the limit"):
            rt.set_velocity(9000.0)
        with pytest.raises(HandCommandRefused, match="2 velocity values for the loop motors"):
            rt.set_velocity([1.0, 2.0])
        with pytest.raises(HandCommandRefused, match="not in this loop"):
            rt.set_velocity({4: 100.0})
        with pytest.raises(HandStateError, match="no gain control"):
            rt.set_gain(10)
    with hand.realtime(RealtimeConfig(motors="1")) as rt:
        with pytest.raises(HandCommandRefused, match="does not fit a velocity byte"):
            rt.set_velocity(50000.0)
    with pytest.raises(HandCommandRefused, match="1..255"):
        RealtimeConfig(velocity_coefficient=0)


def test_loop_before_hi_answers_err_4():
    with make_emulator(initialized=False) as emu:
        with connect(emu) as h:
            with pytest.raises(HandNotInitializedError):
                h.realtime()
            assert h.positions().shape == (4,)


def test_unplug_during_the_loop(hand, emulator):
    errors = []
    rt = hand.realtime(RealtimeConfig(motors="G"), on_error=errors.append)
    rt.get(timeout=2.0)
    emulator.unplug()
    with pytest.raises(HandConnectionError):
        while True:
            rt.get(timeout=2.0)
    assert isinstance(rt.error, HandConnectionError) and errors == [rt.error]
    with pytest.raises(HandConnectionError):
        rt.stop()


def test_a_hand_that_stops_answering_in_the_loop(hand, emulator):
    rt = hand.realtime(RealtimeConfig(motors="G", cycle_timeout_s=0.2))
    rt.get(timeout=2.0)
    emulator.set_mute(True)
    with pytest.raises(HandTimeoutError, match="no real-time feedback"):
        while True:
            rt.get(timeout=2.0)
    emulator.set_mute(False)
    assert hand.positions().shape == (4,)          # resynchronised (Ctrl-C, prompt) before the next command


def test_garbage_in_the_loop_ends_it_and_the_driver_recovers(hand, emulator):
    rt = hand.realtime(RealtimeConfig(motors="G"))
    rt.get(timeout=2.0)
    emulator.inject_garbage(b"\xff\xfe\x81noise", before_next_reply=False)
    with pytest.raises(HandProtocolError):
        while True:
            rt.get(timeout=2.0)
    assert hand.positions().shape == (4,)
    assert emulator.firmware.mode == "idle"


def test_a_failing_callback_ends_the_loop_with_its_error(hand):
    def callback(sample):
        if sample.cycle == 3:
            raise RuntimeError("recorder full")
    rt = hand.realtime(RealtimeConfig(motors="G"), on_sample=callback)
    with pytest.raises(RuntimeError, match="recorder full"):
        while True:
            rt.get(timeout=2.0)
    with pytest.raises(RuntimeError, match="recorder full"):
        rt.stop()
    assert hand.positions().shape == (4,)          # the loop was left cleanly
