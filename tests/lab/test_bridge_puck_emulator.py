"""End to end over a real CAN transport: the Python host (``PuckHost``)
drives the puck emulator (MuJoCo arm) through the cannelloni UDP tunnel on
loopback. Enumeration, wake-up, the thesis's initialisation order (B.2.2),
zeroing, positions, gravity-compensated holding, and the safety module's
faults (heartbeat, velocity, torque) and the MT clamp; the idled motors'
braking and a pulled CAN cable (the last section).

Every loop is bounded in cycles and wall time. Tests other than the
heartbeat tests give the emulator a 1 s heartbeat timeout so a stalled test
process on a shared machine cannot fault it spuriously; the heartbeat test
uses the default 100 ms, the unplugged-bus test 0.5 s. The braking's physics
is tested on simulated time (``SteppingClock``), independent of the load.
"""

from __future__ import annotations

import re
import threading
import time
from typing import Sequence

import can
import numpy as np
import pytest

from wam_bridge.can_protocol import SAFETY_MODULE, Frame, Group, PuckMode, SafetyMode, encode_set, host_to_group
from wam_bridge.can_transport import open_bus
from wam_bridge.cannelloni import open_pair
from wam_lab.compiled_emulator import CompiledPuckEmulator
from wam_lab.emulated_wamd import puck_emulator_process
from wam_bridge.errors import FirmwareError, PuckTimeoutError
from wam_bridge.property_table import PuckKind, table_for
from wam_lab.puck_emulator import FAULT, SAFE, EmulatorConfig, PuckEmulator, pen_field
from wam_bridge.puck_host import GravityModel, HostConfig, PuckHost, gravity_hold
from wam_bridge.wamd import free_udp_port
from wam_description import load

MID = np.array([0.3, -0.5, 0.2, 1.5])  # away from every joint stop


@pytest.fixture(scope="module")
def gravity():
    return GravityModel("wam4")


@pytest.fixture(params=["python", "compiled"])
def rig(request):
    """rig(emulator config kwargs, host config kwargs) -> (emulator, host): each
    test runs on the Python emulator (a thread here) and on the compiled one
    (wamemu, a process), which behave alike; a test on what only one has asks
    for it (``@pytest.mark.parametrize("rig", ["python"], indirect=True)``)."""
    made = []

    def make(emu: dict | None = None, host: dict | None = None, bus: str = "cannelloni"):
        cfg = dict(wake_time_s=0.05, heartbeat_timeout_s=1.0)
        cfg.update(emu or {})
        if request.param == "compiled":
            assert bus == "cannelloni", "the compiled emulator speaks cannelloni (or SocketCAN)"
            p_emu, p_host = free_udp_port(), free_udp_port()
            e = CompiledPuckEmulator(f"cannelloni:127.0.0.1:{p_emu}:127.0.0.1:{p_host}", EmulatorConfig(**cfg))
            a, b = None, open_bus(f"cannelloni:127.0.0.1:{p_host}:127.0.0.1:{p_emu}")
            e.start()
        else:
            if bus == "cannelloni":
                a, b = open_pair()
            else:  # python-can's in-process virtual bus: the emulator is not tied to cannelloni
                name = f"wam-{time.monotonic_ns()}"
                a, b = can.Bus(interface="virtual", channel=name), can.Bus(interface="virtual", channel=name)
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
        for bus in (a, b):
            if bus is not None:
                bus.shutdown()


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


def hold_activated(emu, host, gravity, cycles, **kw):
    """Enumerate and initialise, run the host's hold loop for ``cycles``,
    pressing Shift+Activate as it starts; the loop's result box."""
    host.enumerate()
    host.initialise()
    t, box = start_loop(host, gravity, cycles=cycles, **kw)
    time.sleep(0.05)
    emu.pendant_activate()
    t.join(timeout=20)
    return box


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
    assert (host.get(SAFETY_MODULE, "VL1"), host.get(SAFETY_MODULE, "VL2")) == (6144, 8192)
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
    box = hold_activated(emu, host, gravity, 500)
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
    hold_activated(emu, host, gravity, 150, extra_torque=lambda q: -gravity.torque(q))
    moved = np.max(np.abs(emu.snapshot().q - MID))
    assert moved > 0.05


def _hold_at_home(emu, host, gravity) -> None:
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


def test_hold_at_home(rig, gravity):
    _hold_at_home(*rig(), gravity)


@pytest.mark.parametrize("rig", ["compiled"], indirect=True)
def test_the_compiled_emulator_polling_for_frames_holds_the_arm_as_asleep(rig, gravity):
    """``busy_poll``: wamemu waits for the next frame in 1 µs polls (a real puck
    answers at once); the arm, its replies and its reply log are the same."""
    emu, host = rig(emu=dict(busy_poll=True))
    assert emu.busy_polling                      # wamemu says how it waits, as it says its scheduling
    _hold_at_home(emu, host, gravity)
    assert len(emu.reply_timing()) > 0


@pytest.mark.parametrize("rig", ["compiled"], indirect=True)
def test_the_compiled_emulator_waits_asleep_by_default(rig):
    emu, _ = rig()
    assert not emu.busy_polling


def test_busy_poll_is_the_compiled_emulators_only():
    a, b = open_pair()
    try:
        with pytest.raises(ValueError, match="busy_poll is the compiled emulator's"):
            PuckEmulator(a, EmulatorConfig(busy_poll=True))
    finally:
        a.shutdown()
        b.shutdown()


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


def test_every_torque_frame_is_logged_with_its_arrival_at_the_wire(rig, gravity):
    """The emulator logs the torque each packed torque frame gives each puck,
    with the kernel's arrival time of the frame on this machine's monotonic
    clock (what bench_latency.py measures a client's command against): after
    the send, before it was handled, with the value sent."""
    emu, host = rig()
    host.enumerate()
    host.initialise()
    host.zero()
    emu.pendant_activate()
    _, q = host.read_positions()
    tau = gravity.torque(q) + np.array([3.0, 0, 0, 0])
    before = len(emu.torque_frames())
    t0 = time.monotonic()
    sent = host.send_joint_torques(tau)
    host.read_positions()                          # answered after the frame before it was handled
    t1 = time.monotonic()
    log = emu.torque_frames()[before:]
    assert sorted(log[:, 1].astype(int).tolist()) == [1, 2, 3, 4]          # one frame per group: every puck's slot
    assert np.all((t0 <= log[:, 0]) & (log[:, 0] <= t1))
    assert log[log[:, 1] == 1][0, 2] == sent[0]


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


def _hold_then_stop_asking(emu, host, gravity):
    """Hold the activated arm for 100 cycles, then ask for nothing more."""
    box = hold_activated(emu, host, gravity, 100)
    assert "error" not in box, box.get("error")
    snap = emu.snapshot()
    assert snap.safety_mode == SafetyMode.ACTIVE
    return snap


def test_the_physics_waits_for_a_host_that_stops_asking(rig, gravity):
    """host_paced_s (the emulated lab's): while the arm is powered its world
    runs at most that far past the last position request answered on time,
    so a host that misses ticks pauses it instead of leaving the arm under
    its last, stale torque. The heartbeat still judges the host on the bus's
    clock, and once the module has stopped the arm its world runs on."""
    emu, host = rig(emu=dict(initial_q=MID, zeroed=True, host_paced_s=0.003, heartbeat_timeout_s=0.3))
    s0 = _hold_then_stop_asking(emu, host, gravity)
    assert wait_until(lambda: emu.snapshot().host_pauses >= 1)
    assert emu.snapshot().sim_time - s0.sim_time <= 0.003 + emu.config.timestep + 1e-9
    assert wait_until(lambda: emu.snapshot().safety_mode == SafetyMode.ESTOP)
    assert pen_field(host.get(SAFETY_MODULE, "PEN"), "HEARTBEAT") == FAULT
    stopped = emu.snapshot().sim_time
    assert wait_until(lambda: emu.snapshot().sim_time > stopped + 0.05)   # braked, on the wall clock


def test_by_default_the_physics_runs_on_the_wall_clock_as_a_real_arm(rig, gravity):
    emu, host = rig(emu=dict(initial_q=MID, zeroed=True))
    assert emu.config.host_paced_s is None
    s0 = _hold_then_stop_asking(emu, host, gravity)
    assert wait_until(lambda: emu.snapshot().sim_time > s0.sim_time + 0.05)
    snap = emu.snapshot()
    assert snap.safety_mode == SafetyMode.ACTIVE and snap.host_pauses == 0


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

@pytest.mark.parametrize("rig", ["python"], indirect=True)   # reads the pucks' stored properties
def test_unexpected_motor_firmware_is_refused(rig):
    emu, host = rig(emu=dict(motor_vers=40))
    host.enumerate()
    with pytest.raises(FirmwareError, match="puck 1: firmware VERS 40, expected 61..") as e:
        host.initialise()
    assert e.value.got == 40
    # MT was never sent with the wrong firmware's id
    assert all(p.props.get("MT") == emu.config.mt_default for n, p in emu.pucks.items() if n != SAFETY_MODULE)


@pytest.mark.parametrize("rig", ["python"], indirect=True)   # reads the pucks' states
def test_unexpected_safety_firmware_is_refused_before_any_set(rig):
    emu, host = rig(emu=dict(safety_vers=50))
    host.enumerate()
    with pytest.raises(FirmwareError, match="puck 10: firmware VERS 50"):
        host.initialise()
    assert all(emu.pucks[n].stat == 0 for n in range(1, 5))  # nothing was woken


# --- other arms and transports ----------------------------------------------------------

@pytest.mark.parametrize("rig", ["python"], indirect=True)   # python-can's virtual bus: in this process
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


# --- idle braking and a pulled CAN cable --------------------------------------------------
#
# An unpowered puck brakes its motor (EmulatorConfig.idle_brake): the idled
# arm settles into a slow fall. The worst terminal joint speed of the wam4
# with the hand is 0.27 rad/s (J4; J2 0.25 rad/s; figures at
# EmulatorConfig.idle_brake); unbraked it fell at 6 rad/s.

BRAKED_TERMINAL = 0.27          # rad/s
BRAKED_BOUND = 1.5 * BRAKED_TERMINAL
FALL_Q = np.array([0.3, 1.2, 0.2, 0.3])   # J2 forward of vertical: near the worst gravity torque on J2 and J4


class SteppingClock:
    """A clock for ``PuckEmulator.run`` in the foreground: each reading is one
    physics step after the last, so every pass of the emulator's loop steps
    the physics exactly once, and the arm's state is recorded before each.
    Deterministic: the physics does not depend on the machine's load."""

    def __init__(self, dt: float):
        self.dt, self.k, self.emu, self.snaps = dt, 0, None, []

    def __call__(self) -> float:
        if self.emu is not None:
            self.snaps.append(self.emu.snapshot())
        self.k += 1
        return self.k * self.dt * (1 + 1e-9)   # never a hair short of k steps

    def qd(self) -> np.ndarray:
        return np.array([s.qd for s in self.snaps])


@pytest.fixture
def stepped():
    """stepped(timestep, physics=None, **emulator config) -> (emulator, clock):
    an emulator on a bus nobody else uses, run in the foreground with
    ``emu.run(duration_s=...)`` on simulated time."""
    buses = []

    def make(timestep: float, physics=None, **cfg):
        bus = can.Bus(interface="virtual", channel=f"wam-stepped-{time.monotonic_ns()}")
        buses.append(bus)
        clock = SteppingClock(timestep)
        conf = dict(timestep=timestep, poll_s=0.0, heartbeat_timeout_s=1e6)
        conf.update(cfg)
        emu = PuckEmulator(bus, EmulatorConfig(**conf), clock=clock, physics=physics)
        clock.emu = emu
        return emu, clock

    yield make
    for b in buses:
        b.shutdown()


def assert_no_oscillation(qd: np.ndarray, falling: Sequence[int] = (), floor: float = 1e-3) -> None:
    """No joint's velocity (one sample per physics step) flips sign from one
    step to the next above ``floor`` -- a stiff brake integrated explicitly
    rings so -- and the joints in ``falling`` (0-based) move one way only."""
    s = np.where(np.abs(qd) > floor, np.sign(qd), 0.0)
    flips = np.sum(s[1:] * s[:-1] < 0, axis=0)
    assert np.all(flips == 0), f"velocity sign flips per joint: {flips}"
    for j in falling:
        v = qd[np.abs(qd[:, j]) > floor, j]
        assert np.all(v > 0) or np.all(v < 0), f"J{j + 1} reverses"


class PolledHold:
    """The PC's control loop on a thread: read positions, send g(q), at about
    500 Hz, carrying on through unanswered requests (an unplugged bus)."""

    def __init__(self, host, gravity):
        self.host, self.gravity = host, gravity
        self.reads = self.timeouts = 0
        self.error = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run)

    def _run(self):
        try:
            while not self._stop.is_set():
                try:
                    _, q = self.host.read_positions()
                except PuckTimeoutError:
                    self.timeouts += 1
                    continue
                self.reads += 1
                self.host.send_joint_torques(self.gravity.torque(q))
                time.sleep(0.002)   # pacing the loop, not a wait for a result
        except Exception as e:  # reported by the test
            self.error = e

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=10)


@pytest.mark.parametrize("timestep", [0.0005, 0.001])
def test_an_idled_arm_falls_slowly_without_oscillation(stepped, timestep):
    """Safety module IDLE (as after Shift+Idle, or any fault): every motor
    brakes, and the arm let go away from home falls at a bounded speed,
    smoothly, at both physics rates."""
    emu, clock = stepped(timestep, initial_q=FALL_Q)
    emu.run(duration_s=1.0)
    snap = emu.snapshot()
    assert snap.safety_mode == SafetyMode.IDLE and snap.braked == (True,) * 4
    qd = clock.qd()
    assert len(qd) >= 0.99 / timestep                        # one sample per physics step
    assert snap.q[1] - FALL_Q[1] > 0.1                       # it does fall (J2 forward) ...
    assert np.max(np.abs(qd)) <= BRAKED_BOUND                # ... slowly (free: 6 rad/s)
    assert np.max(np.abs(qd[:, 1])) > 0.5 * BRAKED_TERMINAL  # J2 near its terminal speed, not held
    assert_no_oscillation(qd, falling=(1, 3))
    # the braking is the joint damping D = j2mp^T b j2mp on top of the arm's own (friction) damping
    b = np.array(emu.config.idle_brake[:4])
    D = emu.tx.j2mp.T @ np.diag(b) @ emu.tx.j2mp
    assert np.allclose(snap.brake_torque, -D @ snap.qd)


@pytest.mark.parametrize("timestep", [0.0005, 0.001])
def test_one_idled_puck_of_the_differential_brakes_stably(stepped, timestep):
    """Puck 2 idled by the host while 1, 3 and 4 stay powered (zero torque):
    only motor 2 brakes, so J2 and J3 are coupled by the braking (the
    off-diagonal of j2mp^T b j2mp). The arm may fall with motor 2 still (J2
    and J3 together, motor 3 free), but stably: no ringing, and the same fall
    at both timesteps."""
    runs = {}
    for dt in (timestep, 0.00025):   # the reference: a finer step
        emu, clock = stepped(dt, initial_q=FALL_Q, start_awake=True, vl1_mps=100.0, vl2_mps=100.0)  # J4 falls free
        emu.pendant_activate()
        emu.pucks[2].props["MODE"] = PuckMode.IDLE   # as SET MODE=0 to puck 2
        emu.run(duration_s=0.4)
        assert emu.snapshot().braked == (False, True, False, False)
        runs[dt] = clock
    qd = runs[timestep].qd()
    assert np.max(np.abs(qd[:, :3])) < 3.0
    assert_no_oscillation(qd[:, :3], falling=(1, 2))     # J2, J3: the coupled pair
    t, q = (np.array([s.sim_time for s in runs[timestep].snaps]), np.array([s.q for s in runs[timestep].snaps]))
    ref = runs[0.00025].snaps
    t_ref, q_ref = np.array([s.sim_time for s in ref]), np.array([s.q for s in ref])
    for j in (1, 2):   # J2, J3 at the same simulated instants: the same fall
        assert np.max(np.abs(q[:, j] - np.interp(t, t_ref, q_ref[:, j]))) < 0.01


def test_idle_braking_on_the_shared_physics(stepped):
    """With the lab's scene (1 kHz, hand actuators that are not the
    emulator's), the brakes are the arm's joint damping of the shared model."""
    from wam_lab.lab import EmulatedLab, LabConfig
    from wam_lab.physics import ScenePhysics
    lab = EmulatedLab(LabConfig())        # not started: only its scene
    physics = ScenePhysics(lab.model, lab.data, lab.dof)
    base = lab.model.dof_damping[:4].copy()
    q0 = np.array([0.3, -1.2, 0.2, 0.3])  # J2 backward, away from the table
    lab.data.ctrl[4:] = 0.3               # the hand emulator's commands
    emu, clock = stepped(float(lab.model.opt.timestep), physics=physics, initial_q=q0, start_awake=True)
    emu.run(duration_s=1.0)
    qd = clock.qd()
    assert q0[1] - emu.snapshot().q[1] > 0.1
    assert np.max(np.abs(qd)) <= BRAKED_BOUND
    assert_no_oscillation(qd, falling=(1,))
    assert np.all(lab.data.ctrl[4:] == 0.3)
    assert np.all(lab.model.dof_damping[:4] > base + 10)   # braked
    emu.pendant_activate()                                 # powered: the arm's own damping again
    assert np.allclose(lab.model.dof_damping[:4], base)


def test_a_powered_arm_is_not_braked(rig, gravity):
    """Motor power on: no braking, the torques pass as before. With zero net
    torque the arm falls as fast as gravity takes it, past the braked speed."""
    emu, host = rig(emu=dict(initial_q=FALL_Q, zeroed=True, held_until_active=True))
    host.enumerate()
    host.initialise()
    assert emu.snapshot().braked == (True,) * 4
    t, box = start_loop(host, gravity, cycles=150, extra_torque=lambda q: -gravity.torque(q))
    seen = {}

    def falling_fast():
        s = emu.snapshot()
        if s.safety_mode == SafetyMode.ACTIVE and np.max(np.abs(s.qd)) > 2 * BRAKED_BOUND:
            seen["snap"] = s
        return "snap" in seen

    assert wait_until(lambda: emu.snapshot().position_requests > 0, timeout=10.0)
    emu.pendant_activate()
    assert wait_until(falling_fast, timeout=10.0)
    t.join(timeout=20)
    s = seen["snap"]
    assert s.braked == (False,) * 4 and np.all(s.brake_torque == 0)
    assert np.allclose(s.joint_torque, emu.tx.puck_to_joint_torque(s.puck_torque))


def test_an_unplugged_bus_idles_the_arm_and_the_pendant_brings_it_back(rig, gravity):
    """Pull the CAN cable while the PC holds the arm against gravity: the
    pucks hear nothing and say nothing, the safety module (in the arm) faults
    on heartbeat and idles it, and the brakes let it down slowly. Plugged back
    in, Shift+Idle then Shift+Activate bring it back and the PC's requests
    are answered again."""
    emu, host = rig(emu=dict(initial_q=FALL_Q, zeroed=True, held_until_active=True, heartbeat_timeout_s=0.5))
    host.enumerate()
    host.initialise()
    with PolledHold(host, gravity) as pc:
        emu.pendant_activate()
        assert wait_until(lambda: pc.reads > 50 and emu.snapshot().safety_mode == SafetyMode.ACTIVE, timeout=10.0)
        assert emu.snapshot().braked == (False,) * 4

        emu.unplug_bus()
        sent_before = emu.snapshot().frames_tx
        assert wait_until(lambda: emu.snapshot().safety_mode == SafetyMode.ESTOP, timeout=10.0)
        snap = emu.snapshot()
        assert snap.fault("HEARTBEAT") and not snap.fault("VELOCITY") and not snap.fault("OTHER")
        assert any("HEARTBEAT fault: no position request" in e for e in snap.events)
        assert snap.braked == (True,) * 4 and np.all(snap.joint_torque == 0)
        assert not snap.bus_connected
        # the PC kept asking: its frames were dropped, none answered
        assert wait_until(lambda: emu.snapshot().frames_dropped_unplugged > 0 and pc.timeouts > 0, timeout=10.0)
        # the brakes let the arm down slowly: sampled over half a second of its fall
        t_fault, speeds = snap.sim_time, []

        def fallen_for_a_while():
            s = emu.snapshot()
            speeds.append(np.max(np.abs(s.qd)))
            return s.sim_time > t_fault + 0.5

        assert wait_until(fallen_for_a_while, timeout=10.0)
        assert max(speeds) <= BRAKED_BOUND
        assert emu.snapshot().frames_tx == sent_before        # nothing was sent while unplugged

        emu.plug_bus()
        reads = pc.reads
        assert wait_until(lambda: pc.reads > reads + 20, timeout=10.0)   # answered again
        emu.pendant_activate()                                           # not from E-STOP: Shift+Idle first
        assert emu.snapshot().safety_mode == SafetyMode.ESTOP
        emu.pendant_idle()
        emu.pendant_activate()
        reads = pc.reads
        assert wait_until(lambda: pc.reads > reads + 50, timeout=10.0)
        snap = emu.snapshot()
        assert snap.safety_mode == SafetyMode.ACTIVE and snap.bus_connected and not snap.fault("HEARTBEAT")
        assert snap.braked == (False,) * 4 and np.any(snap.joint_torque != 0)   # holding against gravity again
    assert pc.error is None, pc.error


def test_the_bus_is_unplugged_through_the_process_proxy():
    """The emulator in its own process (as EmulatedWamd runs it): the cable is
    pulled and plugged through the proxy's method calls."""
    p_emu, p_host = free_udp_port(), free_udp_port()
    proxy = puck_emulator_process(f"cannelloni:127.0.0.1:{p_emu}:127.0.0.1:{p_host}",
                                  EmulatorConfig(start_awake=True, heartbeat_timeout_s=5.0))
    host = open_bus(f"cannelloni:127.0.0.1:{p_host}:127.0.0.1:{p_emu}")
    p_id = table_for(PuckKind.MOTOR, EmulatorConfig().motor_vers).id("P")
    request = can.Message(arbitration_id=host_to_group(Group.WAM), data=bytes([p_id]), is_extended_id=False)

    def answered() -> bool:
        host.send(request)
        return host.recv(0.2) is not None

    try:
        with proxy:
            assert wait_until(answered, timeout=10.0)
            proxy.unplug_bus()
            assert not proxy.snapshot().bus_connected
            while host.recv(0.1) is not None:               # the replies sent before
                pass
            host.send(request)
            assert wait_until(lambda: proxy.snapshot().frames_dropped_unplugged >= 1, timeout=10.0)
            assert host.recv(0.3) is None                    # no answer while unplugged
            proxy.plug_bus()
            assert proxy.snapshot().bus_connected
            assert wait_until(answered, timeout=10.0)
    finally:
        host.shutdown()


def test_the_compiled_emulator_refuses_a_malformed_operator_line_and_names_why():
    """wamemu's stdin takes the operator's calls as text lines; one that names no puck, or a
    value faults.py would refuse, is refused with the reason (it once indexed puck 0), and
    the emulator goes on answering."""
    p_emu, p_host = free_udp_port(), free_udp_port()
    with CompiledPuckEmulator(f"cannelloni:127.0.0.1:{p_emu}:127.0.0.1:{p_host}", EmulatorConfig()) as emu:
        for line, why in (("inject brake factor=2", "puck 0: this arm has motor pucks 1..4"),
                          ("inject glitch puck=9 counts=5", "puck 9: this arm has motor pucks 1..4"),
                          ("inject drop rate=2", "rate must be in [0, 1]"),
                          ("inject delay delay_s=5", "delay_s must be in (0, 1] s"),
                          ("inject sideways", "one of drop, delay, corrupt"),
                          ("hello", "unknown command 'hello'")):
            with pytest.raises(ValueError, match=re.escape(why)):
                emu._call(line)                  # the protocol itself, as another program would write it
        with pytest.raises(KeyError, match="no fault 7 in force"):
            emu.clear_fault(7)
        assert emu.snapshot().faults == () and emu.snapshot().safety_mode == SafetyMode.IDLE
