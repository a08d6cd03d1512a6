"""End to end over a real CAN transport: the Python host (``PuckHost``)
drives the puck emulator (MuJoCo arm) through the cannelloni UDP tunnel on
loopback. Enumeration, wake-up, the thesis's initialisation order (B.2.2),
zeroing, positions, gravity-compensated holding, and the safety module's
faults (heartbeat, velocity, torque) and the MT clamp.

Every loop is bounded in cycles and wall time. Tests other than the
heartbeat test give the emulator a 1 s heartbeat timeout so a stalled test
process on a shared machine cannot fault it spuriously; the heartbeat test
uses the default 100 ms.
"""

from __future__ import annotations

import threading
import time

import can
import numpy as np
import pytest

from wam_bridge.can_protocol import SAFETY_MODULE, Frame, SafetyMode, encode_set, host_to_group
from wam_bridge.cannelloni import open_pair
from wam_bridge.errors import FirmwareError, PuckTimeoutError
from wam_bridge.puck_emulator import FAULT, SAFE, EmulatorConfig, PuckEmulator, pen_field
from wam_bridge.puck_host import GravityModel, HostConfig, PuckHost, gravity_hold
from wam_env.description import load

MID = np.array([0.3, -0.5, 0.2, 1.5])  # away from every joint stop


@pytest.fixture(scope="module")
def gravity():
    return GravityModel("wam4")


@pytest.fixture
def rig():
    """rig(emulator config kwargs, host config kwargs) -> (emulator, host)."""
    made = []

    def make(emu: dict | None = None, host: dict | None = None, bus: str = "cannelloni"):
        if bus == "cannelloni":
            a, b = open_pair()
        else:  # python-can's in-process virtual bus: the emulator is not tied to cannelloni
            name = f"wam-{time.monotonic_ns()}"
            a, b = can.Bus(interface="virtual", channel=name), can.Bus(interface="virtual", channel=name)
        cfg = dict(wake_time_s=0.05, heartbeat_timeout_s=1.0)
        cfg.update(emu or {})
        e = PuckEmulator(a, EmulatorConfig(**cfg)).start()
        # Reply timeouts are waits, not assertions: generous, so a loaded machine cannot fail a test.
        hc = dict(wake_time_s=0.15, arm=cfg.get("arm", "wam4"), reply_timeout_s=0.5, position_timeout_s=0.5,
                  enumerate_timeout_s=0.2)
        hc.update(host or {})
        h = PuckHost(b, HostConfig(**hc))
        made.append((e, a, b))
        return e, h

    yield make
    for e, a, b in made:
        e.stop()
        a.shutdown()
        b.shutdown()


def start_loop(host, gravity, cycles, **kw):
    """The host's control loop on its own thread (as wamd runs before the
    operator presses Shift+Activate)."""
    box = {}

    def run():
        try:
            box["log"] = gravity_hold(host, gravity, cycles=cycles, **kw)
        except Exception as e:  # reported by the test
            box["error"] = e

    t = threading.Thread(target=run)
    t.start()
    return t, box


def wait_until(pred, timeout=3.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


# --- start-up -------------------------------------------------------------------

def test_enumerate_wake_and_initialise_in_the_thesis_order(rig):
    emu, host = rig()
    found = host.enumerate()
    assert sorted(found) == [1, 2, 3, 4, SAFETY_MODULE]
    assert all(found[n].stat == 0 and found[n].vers == 6 for n in range(1, 5))  # monitor firmware, asleep
    assert found[SAFETY_MODULE].stat == 2 and found[SAFETY_MODULE].vers == 162 and found[SAFETY_MODULE].role == 2

    host.initialise()
    assert [(f.can_id, list(f.data)) for f in host.initialisation_frames] == [
        (10, [0x80 | 45, 0, 0x00, 0x18]),  # VL1 = 1.5 m/s
        (10, [0x80 | 46, 0, 0x00, 0x20]),  # VL2 = 2.0 m/s
        (1024, [0x80 | 5, 0, 2, 0]),  # STAT = READY, all motors
        (1024, [171, 0, 160, 15]),  # MT = 4000, all motors (B.2.2)
    ]
    assert all(host.pucks[n].stat == 2 and host.pucks[n].vers == 162 for n in range(1, 5))
    s = emu.pucks[SAFETY_MODULE].props
    assert (s["VL1"], s["VL2"]) == (6144, 8192)
    assert [host.get(n, "MT") for n in range(1, 5)] == [4000] * 4
    assert np.allclose(host.transmission.cts, 4096) and np.allclose(host.transmission.ipnm, 2472)


def test_mt_sent_before_the_wake_up_is_lost(rig):
    """Why the order matters (B.2.2): the monitor firmware has no MT, so MT
    sent before STAT leaves the pucks' EEPROM default in place."""
    emu, host = rig()
    host.enumerate()
    host.send(Frame(host_to_group(0), encode_set(43, 4000, width=16)))  # MT first: wrong order
    host.wake()
    assert [host.get(n, "MT") for n in range(1, 5)] == [emu.config.mt_default] * 4


def test_zero_then_positions_read_home(rig):
    emu, host = rig(emu=dict(held_until_active=True))  # resting at home
    host.enumerate()
    host.initialise()
    counts_before, _ = host.read_positions()
    assert np.all(counts_before == 0)  # incremental encoders count from 0 at power-on
    assert host.zero() is True
    counts, q = host.read_positions()
    home = load("wam4").home
    assert np.allclose(q, home, atol=float(np.max(np.abs(host.transmission.p2jp) @ np.ones(4))))  # one count per motor
    assert np.array_equal(counts, np.floor(host.transmission.joint_to_counts(home)))
    assert host.get(SAFETY_MODULE, "ZERO") == 1
    assert host.zero() is False  # already zeroed: LB skips homing


def test_positions_need_awake_pucks(rig):
    emu, host = rig(host=dict(position_timeout_s=0.05))
    host.enumerate()
    host.motor = None
    with pytest.raises(PuckTimeoutError, match=r"pucks \[1, 2, 3, 4\]"):
        host.read_positions()


# --- holding with gravity compensation --------------------------------------------

def test_gravity_compensation_holds_the_arm_still(rig, gravity):
    """Pinocchio's g(q) sent as packed puck torques holds the MuJoCo arm at a
    pose away from the stops; with zero torque the same arm falls."""
    emu, host = rig(emu=dict(initial_q=MID, zeroed=True, held_until_active=True))
    host.enumerate()
    host.initialise()
    t, box = start_loop(host, gravity, cycles=500)
    time.sleep(0.05)
    emu.pendant_activate()
    t.join(timeout=20)
    assert "error" not in box, box.get("error")
    log = box["log"]
    snap = emu.snapshot()
    assert len(log.q) == 500
    assert snap.safety_mode == SafetyMode.ACTIVE and pen_field(snap.pen, "HEARTBEAT") == SAFE
    assert np.max(np.abs(np.array(log.q) - MID)) < 0.01  # rad, over the whole second
    assert np.max(np.abs(snap.q - MID)) < 0.01
    # what the arm got is g(q) through the transmission, to a puck count
    assert np.allclose(snap.joint_torque, gravity.torque(snap.q), atol=0.05)
    assert np.all(np.abs(log.sent[-1]) < 4000)


def test_without_compensation_the_arm_falls(rig, gravity):
    emu, host = rig(emu=dict(initial_q=MID, zeroed=True, held_until_active=True))
    host.enumerate()
    host.initialise()
    t, box = start_loop(host, gravity, cycles=150, extra_torque=lambda q: -gravity.torque(q))
    time.sleep(0.05)
    emu.pendant_activate()
    t.join(timeout=20)
    moved = np.max(np.abs(emu.snapshot().q - MID))
    assert moved > 0.05


def test_hold_at_home(rig, gravity):
    emu, host = rig()
    host.enumerate()
    host.initialise()
    host.zero()
    t, box = start_loop(host, gravity, cycles=250)
    time.sleep(0.05)
    emu.pendant_activate()
    t.join(timeout=20)
    assert "error" not in box
    home = load("wam4").home
    assert np.max(np.abs(np.array(box["log"].q) - home)) < 0.01


# --- safety module ----------------------------------------------------------------------

def test_lost_position_traffic_is_a_heartbeat_fault(rig, gravity):
    emu, host = rig(emu=dict(heartbeat_timeout_s=0.1))  # 50 cycles at 500 Hz
    host.enumerate()
    host.initialise()
    host.zero()
    t, box = start_loop(host, gravity, cycles=100)
    time.sleep(0.05)
    emu.pendant_activate()
    t.join(timeout=20)
    assert "error" not in box
    assert emu.snapshot().safety_mode == SafetyMode.ACTIVE
    # the host stops polling positions: within the timeout the module faults
    assert wait_until(lambda: emu.snapshot().safety_mode == SafetyMode.ESTOP, timeout=3.0)
    assert host.safety_mode() == SafetyMode.ESTOP
    pen = host.get(SAFETY_MODULE, "PEN")
    assert pen_field(pen, "HEARTBEAT") == FAULT and pen_field(pen, "VELOCITY") == SAFE
    snap = emu.snapshot()
    assert np.all(snap.joint_torque == 0) and all(snap.puck_mode[n] == 0 for n in range(1, 5))
    # torque commands are not applied any more
    host.send_joint_torques(gravity.torque(snap.q))
    time.sleep(0.02)
    assert np.all(emu.snapshot().puck_torque == 0)
    # software cannot clear it; Shift+Idle on the pendant does
    host.set(SAFETY_MODULE, "MODE", int(SafetyMode.IDLE))
    assert host.safety_mode() == SafetyMode.ESTOP
    emu.pendant_idle()
    assert host.safety_mode() == SafetyMode.IDLE
    assert pen_field(host.get(SAFETY_MODULE, "PEN"), "HEARTBEAT") == SAFE


def test_speed_above_vl2_is_a_velocity_fault(rig, gravity):
    emu, host = rig(emu=dict(initial_q=MID, zeroed=True, held_until_active=True))
    host.enumerate()
    host.initialise()
    host.set_velocity_limits(0.05, 0.1)  # m/s at the elbow and endpoint
    push = np.array([6.0, 0, 0, 0])  # N·m on J1, on top of gravity compensation
    t, box = start_loop(host, gravity, cycles=400, extra_torque=lambda q: push)
    time.sleep(0.05)
    emu.pendant_activate()
    assert wait_until(lambda: emu.snapshot().safety_mode == SafetyMode.ESTOP, timeout=5.0)
    t.join(timeout=20)
    snap = emu.snapshot()
    assert snap.fault("VELOCITY") and not snap.fault("HEARTBEAT") and not snap.fault("TORQUE")
    assert any("VELOCITY fault" in e and "above VL2 0.100" in e for e in snap.events)
    assert np.all(snap.joint_torque == 0)
    assert host.safety_mode() == SafetyMode.ESTOP


def test_speed_above_vl1_only_warns(rig, gravity):
    emu, host = rig(emu=dict(initial_q=MID, zeroed=True, held_until_active=True))
    host.enumerate()
    host.initialise()
    host.set_velocity_limits(0.02, 50.0)
    push = np.array([4.0, 0, 0, 0])
    t, box = start_loop(host, gravity, cycles=150, extra_torque=lambda q: push)
    time.sleep(0.05)
    emu.pendant_activate()
    t.join(timeout=20)
    snap = emu.snapshot()
    assert snap.safety_mode == SafetyMode.ACTIVE
    assert snap.warning("VELOCITY") and max(snap.elbow_speed, snap.endpoint_speed) > 0.02


def test_torque_above_mt_is_clamped(rig, gravity):
    emu, host = rig()
    host.enumerate()
    host.initialise()
    host.zero()
    host.set(1, "MT", 300)
    emu.pendant_activate()
    _, q = host.read_positions()
    tau = gravity.torque(q) + np.array([-30.0, 0, 0, 0])
    sent = host.send_joint_torques(tau)
    host.read_positions()  # keeps the heartbeat and lets the frame be handled
    snap = emu.snapshot()
    assert sent[0] > 300  # what the host asked of puck 1 ...
    assert snap.commanded_puck_torque[0] == sent[0]
    assert snap.puck_torque[0] == 300  # ... and what puck 1 applies: clamped to its MT
    assert np.array_equal(snap.puck_torque[1:], sent[1:])
    assert snap.joint_torque[0] == pytest.approx(-42 * 300 / 2472)
    assert snap.safety_mode == SafetyMode.ACTIVE


def test_torque_above_tl2_is_a_torque_fault(rig, gravity):
    emu, host = rig()
    host.enumerate()
    host.initialise()
    host.zero()
    host.set(SAFETY_MODULE, "TL2", 500)
    emu.pendant_activate()
    _, q = host.read_positions()
    host.send_joint_torques(gravity.torque(q) + np.array([-30.0, 0, 0, 0]))  # puck 1 ~1770 units
    assert wait_until(lambda: emu.snapshot().safety_mode == SafetyMode.ESTOP, timeout=2.0)
    assert pen_field(host.get(SAFETY_MODULE, "PEN"), "TORQUE") == FAULT


def test_software_cannot_activate_the_arm(rig):
    emu, host = rig()
    host.enumerate()
    host.initialise()
    host.set(SAFETY_MODULE, "MODE", int(SafetyMode.ACTIVE))
    assert host.safety_mode() == SafetyMode.IDLE
    emu.pendant_activate()
    assert host.safety_mode() == SafetyMode.ACTIVE
    assert host.get(1, "MODE") == 2  # Shift+Activate puts the pucks in torque mode


# --- firmware --------------------------------------------------------------------------------

def test_unexpected_motor_firmware_is_refused(rig):
    emu, host = rig(emu=dict(motor_vers=40))
    host.enumerate()
    with pytest.raises(FirmwareError, match="puck 1: firmware VERS 40, expected 61..") as e:
        host.initialise()
    assert e.value.got == 40
    # MT was never sent with the wrong firmware's id
    assert all(p.props.get("MT") == emu.config.mt_default for n, p in emu.pucks.items() if n != SAFETY_MODULE)


def test_unexpected_safety_firmware_is_refused_before_any_set(rig):
    emu, host = rig(emu=dict(safety_vers=50))
    host.enumerate()
    with pytest.raises(FirmwareError, match="puck 10: firmware VERS 50"):
        host.initialise()
    assert all(emu.pucks[n].stat == 0 for n in range(1, 5))  # nothing was woken


# --- other arms and transports ----------------------------------------------------------

def test_wam7_on_the_virtual_bus(rig):
    """Seven pucks, two torque groups, and a transport that is not cannelloni."""
    emu, host = rig(emu=dict(arm="wam7", zeroed=True, held_until_active=True), bus="virtual")
    found = host.enumerate()
    assert sorted(found) == [1, 2, 3, 4, 5, 6, 7, SAFETY_MODULE]
    host.initialise()
    assert [host.get(n, "PIDX") for n in range(1, 8)] == [1, 2, 3, 4, 1, 2, 3]
    _, q = host.read_positions()
    assert np.allclose(q, load("wam7").home, atol=1e-3)
    emu.pendant_activate()
    sent = host.send_joint_torques(np.zeros(7))
    host.read_positions()
    assert len(sent) == 7 and np.all(emu.snapshot().commanded_puck_torque == 0)
