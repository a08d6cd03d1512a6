"""The BH8-262 supervisory driver against the emulated hand over a real pty:
every command round trip, the ERR codes, timeouts, resynchronisation after
garbage, unplugging, baud changes, RESET and the thesis's B.4.3 packets."""

from __future__ import annotations

import dataclasses
import math
import threading

import pytest

from hand_support import FAST, connect, make_emulator, raw_port, read_until
from wam_bridge.hand import (
    BarrettHand, HandAbortedError, HandCommandError, HandCommandRefused, HandConnectionError, HandErrorFlag,
    HandNotInitializedError, HandOverTemperatureError, HandPacketError, HandPositionError, HandProtocolError,
    HandTimeoutError, SerialHandConfig, encode_hand_command_packet,
)
from wam_lab.hand.model import KinematicHandConfig
from wam_bridge.hand.protocol import PROMPT


@pytest.fixture
def emulator():
    with make_emulator() as emu:
        yield emu


@pytest.fixture
def ready(hand):
    hand.initialize()
    return hand


def history(emu) -> list[str]:
    with emu.lock:
        return list(emu.firmware.history)


def state(emu):
    with emu.lock:
        return emu.model.state()


# ------------------------------------------------------------------ framing

def test_reply_framing_on_the_wire_is_echo_lines_and_prompt(emulator):
    with raw_port(emulator) as port:
        port.write(b"1FGET DP\r")
        assert read_until(port, PROMPT) == b"1FGET DP\n\r8750\n\r=> "
        port.write(b"GFGET CT\r")
        assert read_until(port, PROMPT) == b"GFGET CT\n\r17500 17500 17500\n\r=> "
        port.write(b"XYZ\r")
        assert read_until(port, PROMPT) == b"XYZ\n\rERR 32\n\r=> "
        port.write(b"\r")                                    # a bare CR: a fresh prompt
        assert read_until(port, PROMPT) == b"\n\r=> "
        port.write(b"1FG\x03")                               # Ctrl-C drops the line
        assert read_until(port, PROMPT) == b"1FG\n\r=> "


def test_ctrl_c_aborts_a_move_with_err_16384():
    with make_emulator(time_scale=1.0, initialized=True) as emu, raw_port(emu) as port:
        port.write(b"GC\r")
        assert port.read(2) == b"GC"                          # echo at once; the move is running
        port.write(b"\x03")
        assert read_until(port, PROMPT) == b"\n\rERR 16384\n\r=> "
        assert 0 < state(emu).counts[0] < 17000               # stopped part way


def test_connect_synchronises_and_reads_the_hand(hand, emulator):
    assert list(hand.positions()) == [0, 0, 0, 0]
    assert not hand.is_initialized()
    assert hand.temperature() == pytest.approx(30.0)


# ------------------------------------------------------------------- motion

def test_motion_before_hi_answers_err_4(hand):
    with pytest.raises(HandNotInitializedError, match="ERR 4 to 'GC'.*send HI first") as e:
        hand.close_hand()
    assert e.value.flags == HandErrorFlag.MOTOR_NOT_INITIALIZED and e.value.code == 4


def test_hi_initialises_every_motor(hand, emulator):
    reply = hand.initialize()
    assert reply.command == "HI" and reply.lines == ()
    assert hand.is_initialized()
    assert list(hand.positions()) == [0, 0, 0, 0]


def test_hi_of_some_motors_initialises_only_those(hand):
    assert hand.initialize("S").command == "SHI"
    assert hand.fget(None, "S") == (4, 4, 4, 0)


def test_move_to_one_position_and_to_one_per_motor(ready, emulator):
    tol = emulator.config.firmware.position_tolerance_counts
    ready.move_to(9000, "G")
    assert history(emulator)[-1] == "GM 9000"
    assert ready.positions("G") == pytest.approx([9000] * 3, abs=tol)
    ready.move_to([1000, 2000, 3000, 1575])
    assert history(emulator)[-5:] == ["1FSET DP 1000", "2FSET DP 2000", "3FSET DP 3000", "SFSET DP 1575", "1234M"]
    assert ready.positions() == pytest.approx([1000, 2000, 3000, 1575], abs=tol)


def test_move_in_radians_uses_the_unit_conversion(ready):
    ready.move_to_rad({1: 1.0, 4: math.pi / 2})
    p = ready.positions()
    assert ready.units.to_rad(1, p[0]) == pytest.approx(1.0, abs=1e-3)
    assert ready.units.to_rad(4, p[3]) == pytest.approx(math.pi / 2, abs=2e-3)


def test_close_and_open_go_to_their_targets(ready, emulator):
    ready.close_hand()
    assert ready.positions("G") == pytest.approx([17500] * 3, abs=10)
    st = state(emulator)
    assert st.outer_rad == pytest.approx([i / 3 for i in st.inner_rad])    # outer = inner/3, nothing in the way
    ready.open_hand()
    assert ready.positions("G") == pytest.approx([0] * 3, abs=5)


def test_close_on_an_object_breaks_away_and_the_fingertip_keeps_closing(ready, emulator):
    emulator.set_obstacle(2, math.radians(60))
    ready.close_hand()
    st = state(emulator)
    assert st.inner_rad[1] == pytest.approx(math.radians(60))
    assert st.breakaway_counts[1] is not None
    assert st.outer_rad[1] > st.inner_rad[1] / 3 + 0.3            # the tip wrapped on past the coupling
    strain = ready.strain()
    assert strain[1] > strain[0] and strain[1] > strain[2]
    assert ready.positions("13") == pytest.approx([17500, 17500], abs=10)


def test_torque_limited_close_stalls_on_the_object_without_breakaway(ready, emulator):
    emulator.set_obstacle(1, math.radians(45))
    ready.torque_close("G", max_torque=300)
    assert ready.fget("G", "MT") == (300, 300, 300)
    st = state(emulator)
    assert st.inner_rad[0] == pytest.approx(math.radians(45))
    assert st.breakaway_counts[0] is None
    assert st.outer_rad[0] == pytest.approx(st.inner_rad[0] / 3)
    assert st.torque[0] == pytest.approx(300 / 1023, abs=0.01)


def test_strain_limit_hsg_stops_a_closing_finger(ready, emulator):
    emulator.set_obstacle(3, math.radians(40))
    ready.fset("3", HSG=100, MCV=20)
    ready.close_hand("3")
    assert 100 <= ready.strain("3")[0] < 120              # 120: the breakaway torque
    assert state(emulator).breakaway_counts[2] is None


def test_step_close_and_open(ready, emulator):
    ready.step_close("1", 1000)
    ready.step_close("1", 1000)
    assert ready.positions("1")[0] == pytest.approx(2000, abs=5)
    ready.step_open("1")                                  # by the default step DS (2500), clipped at 0
    assert ready.positions("1")[0] == pytest.approx(0, abs=5)
    assert history(emulator)[-5:] == ["1IC 1000", "1IC 1000", "1FGET P", "1IO", "1FGET P"]


def test_velocity_moves_set_the_velocity_then_run_to_the_stops(ready, emulator):
    ready.velocity_close("S", 4000.0)
    unit = round(4000.0 / ready.units.rt_command_counts_per_s)
    assert ready.fget("S", "MCV") == (unit,)
    assert ready.positions("S")[0] == pytest.approx(3150, abs=1)
    ready.velocity_open("S", 4000.0)
    assert ready.positions("S")[0] == pytest.approx(0, abs=1)


def test_stop_and_home(ready):
    ready.move_to(5000, "G")
    ready.stop("G")
    assert ready.positions("G") == pytest.approx([5000] * 3, abs=5)   # not back-drivable: stays
    ready.home("G")
    assert ready.positions("G") == pytest.approx([0] * 3, abs=5)


def test_over_temperature_refuses_motion(ready, emulator):
    emulator.set_temperature(80.0)
    assert ready.temperature() == pytest.approx(80.0)
    with pytest.raises(HandOverTemperatureError, match="ERR 8192"):
        ready.close_hand()


def test_unreachable_position_answers_err_16_when_the_firmware_reports_it():
    with make_emulator(initialized=True, err_on_unreachable=True) as emu:
        emu.set_obstacle(1, math.radians(30))
        with connect(emu) as h:
            with pytest.raises(HandPositionError, match="could not reach position"):
                h.move_to(15000, "1")


# --------------------------------------------------------------- properties

def test_fset_fget_round_trip(hand, emulator):
    hand.fset("123S", {"MT": 700}, TSTOP=250, DS=1000)
    assert history(emulator)[-1] == "1234FSET MT 700 TSTOP 250 DS 1000"
    assert hand.fget(None, "MT") == (700,) * 4
    assert hand.fget("G", "TSTOP") == (250,) * 3
    assert hand.fget(2, "DS") == (1000,)


def test_property_errors_are_decoded(hand):
    with pytest.raises(HandCommandError, match="unknown property") as e:
        hand.fget("G", "XYZ")
    assert e.value.flags == HandErrorFlag.UNKNOWN_PROPERTY
    with pytest.raises(HandCommandError, match="read-only") as e:
        hand.fset("1", P=100)
    assert e.value.code == 256
    with pytest.raises(HandCommandError, match="invalid value"):
        hand.fset("1", MCV=999)
    with pytest.raises(HandCommandError, match="unknown property"):
        hand.fset("1", DP=100, XYZ=5)
    assert hand.fget("1", "DP") == (8750,)               # nothing of a refused FSET was applied


def test_global_properties(hand):
    hand.pset("LFT", 1)
    assert hand.pget("LFT") == 1
    assert hand.pget("TEMP") == 300
    with pytest.raises(HandCommandError, match="read-only"):
        hand.pset("TEMP", 10)
    with pytest.raises(HandCommandError, match="unknown property"):
        hand.pget("NOPE")


def test_fdef_fsave_fload(hand, emulator):
    hand.fset("1", MT=111)
    hand.command("1FSAVE")
    hand.fset("1", MT=222)
    hand.command("1FLOAD")
    assert hand.fget("1", "MT") == (111,)
    hand.command("1FDEF")
    assert hand.fget("1", "MT") == (1023,)


@pytest.mark.parametrize("text, code", [
    ("XYZ", 32), ("5M", 4096), ("1PGET TEMP", 4096), ("M 1 2", 1024), ("GHI 3", 1024),
    ("1M 99999", 128), ("1M abc", 128), ("PSET LFT", 128), ("PGET TEMP BAUD", 1024),
])
def test_malformed_commands_answer_their_err_code(hand, text, code):
    with pytest.raises(HandCommandError) as e:
        hand.command(text)
    assert e.value.code == code and e.value.command == text


@pytest.mark.parametrize("code, cls", [
    (4, HandNotInitializedError), (16, HandPositionError), (8192, HandOverTemperatureError),
    (16384, HandAbortedError), (1, HandCommandError), (2 | 4 | 512, HandNotInitializedError),
])
def test_err_bitmasks_become_exceptions_naming_every_bit(hand, emulator, code, cls):
    emulator.inject_error(code)
    with pytest.raises(cls) as e:
        hand.command("GC")
    assert type(e.value) is cls and e.value.code == code
    if code & 2:
        assert "no motor found" in str(e.value) and "unknown bits 0x200" in str(e.value)


def test_bad_input_is_refused_before_anything_is_sent(ready, emulator):
    before = emulator.bytes_in
    for call in (lambda: ready.move_to(17501, "1"), lambda: ready.move_to(-1, "S"),
                 lambda: ready.move_to([1, 2], "G"), lambda: ready.move_to(100, "7"),
                 lambda: ready.command("GC\rGO"), lambda: ready.command("M\x03"),
                 lambda: ready.command("GM 9000°"), lambda: ready.step_close("G", 0),
                 lambda: ready.fset("G", MT=1.5), lambda: ready.fset("G", **{"M T": 3}),
                 lambda: ready.velocity_close("G", -10), lambda: ready.command("GLOOP")):
        with pytest.raises(HandCommandRefused):
            call()
    assert emulator.bytes_in == before


# ---------------------------------------------------------------- timeouts

def test_a_hand_that_never_answers_times_out_clearly(emulator):
    hand = connect(emulator, dataclasses.replace(FAST, query_timeout_s=0.3))
    emulator.set_mute(True)
    with pytest.raises(HandTimeoutError, match="gave no echo for '1234FGET P'") as e:
        hand.positions()
    assert e.value.command == "1234FGET P" and e.value.timeout > 0
    with pytest.raises(HandTimeoutError, match="did not return to its prompt after 2 attempts"):
        hand.positions()                                  # first resynchronises: still nothing
    emulator.set_mute(False)
    assert list(hand.positions()) == [0, 0, 0, 0]         # back once the hand answers
    hand.disconnect()


def test_a_move_past_its_timeout_is_aborted_with_ctrl_c():
    with make_emulator(time_scale=1.0, initialized=True) as emu:
        cfg = dataclasses.replace(FAST, move_timeout_s=0.15)
        with connect(emu, cfg) as h:
            with pytest.raises(HandTimeoutError, match="no prompt for 'GC'.*sent Ctrl-C"):
                h.close_hand()
            p = h.positions("G")                          # resynchronised first
            assert all(0 < c < 17000 for c in p)          # the move was stopped part way
            assert emu.firmware.mode == "idle"


def test_host_at_the_wrong_baud_rate_gets_a_clear_error(emulator):
    cfg = dataclasses.replace(FAST, baudrate=38400)
    with pytest.raises(HandTimeoutError, match="did not return to its prompt.*38400 baud"):
        BarrettHand(emulator.port, cfg)


# ----------------------------------------------------------- resynchronise

def test_garbled_query_reply_is_resynchronised_and_asked_again(ready, emulator):
    ready.move_to(4000, "G")
    emulator.garble_next_reply()
    assert ready.positions("G") == pytest.approx([4000] * 3, abs=5)
    assert history(emulator)[-2:] == ["GFGET P", "GFGET P"]


def test_garbage_before_a_motion_reply_raises_after_resynchronising(ready, emulator):
    emulator.inject_garbage(b"\x81\x92garbage\xfe")
    with pytest.raises(HandProtocolError, match="garbled reply.*'GC'.*resynchronised") as e:
        ready.close_hand()
    assert e.value.resynchronized and b"garbage" in e.value.received
    assert history(emulator).count("GC") == 1             # a move is not sent twice
    assert ready.positions("G") == pytest.approx([17500] * 3, abs=10)


def test_garbled_echo_is_detected(hand, emulator):
    emulator.garble_next_echo()
    with pytest.raises(HandProtocolError, match="echo .* differs"):
        hand.fset("G", DP=100)
    assert hand.fget("G", "DP") == (100,) * 3


def test_printable_garbage_in_a_numeric_reply_is_retried(hand, emulator):
    emulator.inject_garbage(b"\n\rnoise")
    assert hand.pget("TEMP") == 300
    assert history(emulator)[-2:] == ["PGET TEMP", "PGET TEMP"]


def test_printable_garbage_without_retries_is_a_protocol_error(emulator):
    with connect(emulator, dataclasses.replace(FAST, query_retries=0)) as h:
        emulator.inject_garbage(b"\n\rnoise")
        with pytest.raises(HandProtocolError, match="expected 1 integer"):
            h.pget("TEMP")
        assert h.pget("TEMP") == 300


# ----------------------------------------------------------------- unplug

def test_unplug_gives_a_connection_error(hand, emulator):
    emulator.unplug()
    with pytest.raises(HandConnectionError, match="lost .*unplugged"):
        hand.positions()


def test_unplug_during_a_move():
    with make_emulator(time_scale=1.0, initialized=True) as emu:
        with connect(emu) as h:
            errors: list[BaseException] = []

            def close():
                try:
                    h.close_hand()
                except BaseException as e:
                    errors.append(e)
            t = threading.Thread(target=close)
            t.start()
            while emu.firmware.mode != "busy":
                t.join(0.01)
            emu.unplug()
            t.join(5.0)
            assert len(errors) == 1 and isinstance(errors[0], HandConnectionError)


def test_a_port_that_does_not_exist():
    with pytest.raises(HandConnectionError, match="cannot open"):
        BarrettHand("/dev/nonexistent-bhand", FAST)


# ---------------------------------------------------------- baud and reset

def test_baud_change_to_38400_and_reset_back_to_9600(ready, emulator):
    ready.set_baudrate(38400)
    assert ready.baudrate == 38400 and emulator.firmware.baud == 38400
    assert ready.pget("BAUD") == 384
    assert list(ready.positions()) == [0, 0, 0, 0]
    reply = ready.reset()
    assert any("BarrettHand Firmware" in line for line in reply.lines)
    assert ready.baudrate == 9600 and emulator.firmware.baud == 9600
    assert not ready.is_initialized()                      # HI again after a reboot
    assert ready.pget("BAUD") == 96


def test_raw_reset_and_pset_baud_switch_the_host_too(hand, emulator):
    hand.command("PSET BAUD 192")
    assert hand.baudrate == 19200 and emulator.firmware.baud == 19200
    hand.command("RESET")
    assert hand.baudrate == 9600
    assert hand.pget("BAUD") == 96


def test_rejected_baud_rates(hand):
    with pytest.raises(HandCommandRefused, match="baud rate 115200"):
        hand.set_baudrate(115200)
    with pytest.raises(HandCommandRefused):
        SerialHandConfig(baudrate=250000)


# --------------------------------------------------------------- B.4.3

def test_b43_packets_are_forwarded_to_the_hand(ready, emulator):
    reply = ready.send_raw_command(encode_hand_command_packet("GM 6000"))
    assert reply.command == "GM 6000" and history(emulator)[-1] == "GM 6000"
    assert ready.positions("G") == pytest.approx([6000] * 3, abs=5)
    reply = ready.send_raw_command(b"GFGET P" + b"\x00" * 24 + b"\r")
    assert reply.integers() == pytest.approx((6000,) * 3, abs=5)
    with pytest.raises(HandCommandError, match="ERR 32"):
        ready.send_raw_command(encode_hand_command_packet("JUMP"))


def test_malformed_b43_packets_never_reach_the_hand(ready, emulator):
    before = emulator.bytes_in
    for packet in (b"GC\r", b"GC".ljust(31) + b"\n", b"GC".ljust(33) + b"\r", b"G\xc3\xa9".ljust(31) + b"\r",
                   b"GC\rGO".ljust(31) + b"\r"):
        with pytest.raises(HandPacketError):
            ready.send_raw_command(packet)
    with pytest.raises(HandCommandRefused, match="realtime"):
        ready.send_raw_command(encode_hand_command_packet("GLOOP"))
    assert emulator.bytes_in == before


def test_a_b43_baud_packet_switches_host_and_hand(hand, emulator):
    hand.send_raw_command(encode_hand_command_packet("PSET BAUD 384"))
    assert hand.baudrate == 38400 and emulator.firmware.baud == 38400
    assert hand.pget("BAUD") == 384


def test_units_come_from_the_config(emulator):
    from wam_bridge.hand import HandUnits
    cfg = dataclasses.replace(FAST, units=HandUnits(finger_counts=10000))
    with BarrettHand(emulator.port, cfg) as h:
        with pytest.raises(HandCommandRefused, match="outside 0..10000"):
            h.move_to(12000, "1")
    assert isinstance(KinematicHandConfig.from_description().units, HandUnits)
