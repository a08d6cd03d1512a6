"""The real backend: a task on the real test bed (or the emulated lab,
:mod:`wam_lab`), through the real protocols (thesis Fig. 3.1): the arm behind
``wamd``, the BarrettHand's driver, NatNet. ``WAMGraspReal-v0`` is the grasp
task over it (:class:`wam_env.envs.grasp.WAMGraspRealEnv`).

Why a separate id and not ``backend=`` on ``WAMGrasp-v0``: the two differ in
what a Gymnasium user relies on — this one runs in wall-clock time, needs a
lab (addresses, a saved calibration), has no ``ground_truth`` in ``info`` and
cannot be vectorised or re-simulated — so it has its own registration, and
``WAMGrasp-v0``'s behaviour is untouched. The spaces, the reward, the
observation layout and the ``info`` records are the same: the task is the
same class (:class:`~wam_env.envs.grasp.GraspTask`) over another backend, and
no MuJoCo model is built here (the task's constants, the objects' marker
layouts, the hand's ranges, the ready pose, come from the description).

What one step does
==================
1. The arm: the same action-to-joint-trapezoid mapping as the simulation
   (DLS IK, App. A.2 limits), checked first by a local copy of the controller
   core (the same C++ checks ``wamd`` runs: joint limits, table plane,
   velocity limits; of the step's own line: wamd checks the path it runs),
   then sent to ``wamd`` as the thesis's joint-move packet
   (B.4.1) through the one arm contract (:class:`wam_bridge.arm.WamdArm`,
   which owns wamd's session and confirms each command from the feedback);
   ``wamd``'s controller runs the trapezoid at 500 Hz (§3.1), continuing
   the last step's move as the simulation's does (``blend_steps``). A command
   refused locally is not sent and wamd is told to hold; one refused by wamd
   is not run: either way the arm stops along its path, as on a refusal in
   simulation, and ``info["command_refused"]`` says why.
2. The step lasts 0.1 s (at 10 Hz) of the arm's time: it returns once wamd
   has run that long under the step's command, by wamd's clock, as a
   simulated step runs its ticks; the host's own time between steps (the
   policy, the observation) is the last move running on. Meanwhile the arm's
   receive thread captures every tick's feedback (wamd's rich feedback);
   they become ``info["controller_ticks"]`` with the
   sim's keys (``t`` is wamd's clock from the episode's start;
   ``mode`` is wamd's mode of each tick as ``wamctl.Mode``), and
   ``info["faults"]`` is the step's fault bits (the controller's as in the
   simulation, wamd's and the safety module's from bit 8).
3. The hand: the grasp and spread entries become moves of the fingers and
   of the spread (§2.6; recorded as the supervisory ``GM``, ``SM``) sent by a
   worker thread through the hand's driver, any ``HandDriver``: the BH8-262
   on its serial line (``hand_port``) or the BH8-280 on CAN (``hand_bus``).
   A move blocks until the fingers reach the target or stall on the object
   (the firmware's stall stop), so the observed hand joints are those last
   read back. ``info["hand"]`` has the step's samples.
4. The object: every NatNet frame of the step, converted to the robot base
   frame with the loaded calibration (eqs. 3.14–3.16) and checked against the
   model's markers (eqs. 3.17–3.18) by
   :class:`wam_bridge.tracking.observation.TrackingPipeline`, gives
   ``info["tracking"]``, the record the simulation gives and the database
   stores (:mod:`wam_gad.records`). A step without a new frame repeats the
   last one with ``frame_updated`` False (§3.4.2).

5. The contacts: nothing measures them here, so ``info["contacts"]`` is
   their estimate (:mod:`wam_gad.analysis.contact_estimate`) at the step's
   end, from the arm's last tick, the hand's last positions and strain
   gauges (read with the positions) and the object's last tracked pose,
   with each contact's uncertainty (``position_sd``, ``normal_sd``,
   ``force_sd``); the same record the simulation's MuJoCo contacts fill.

No ground truth: ``info`` has no ``ground_truth`` key; the task judges the
step from the tracked pose (:meth:`WAMRealEnv._object_pose`).

The local check knows the object too: once it is tracked at reset, its resting
box is an obstacle for every link but the hand (as in the simulation), so a
move that would drive the arm into it is refused before it is sent.

Episode start (``reset``): open the hand, move the arm to the ready pose
(± ``start_noise``), ask the operator to put the task's object on the table
(``operator(name, rng)``; the emulated lab's :meth:`EmulatedLab.operator
<wam_lab.EmulatedLab.operator>` does, a real lab passes a function that
prompts the experimenter; None: it is assumed in place), then wait until it
is tracked.

>>> env = gym.make("WAMGraspReal-v0", objects="box", calibration="calib.json",       # doctest: +SKIP
...                backend=RealBackend(wamd="127.0.0.1:5000", hand_port="/dev/ttyUSB0",
...                                    natnet="192.168.1.10:1510", natnet_multicast=True))
"""

from __future__ import annotations

import atexit
import collections
import threading
import time
import warnings
import weakref
from dataclasses import dataclass, fields, replace
from typing import Any, Callable

import gymnasium as gym
import numpy as np

import wamctl
from wam_bridge.arm import ArmLog, Arrival, WamdArm, WamdArmConfig
from wam_bridge.client import parse_address
from wam_bridge.can_transport import open_bus
from wam_bridge.errors import ArmFaultError, ArrivalError, BridgeError, CommandRefusedError, PuckError, TransportError
from wam_bridge.hand.base import HandDriver
from wam_bridge.hand.can_driver import CanBarrettHand, CanHandConfig
from wam_bridge.hand.errors import HandError
from wam_bridge.hand.supervisory import BarrettHand, SerialHandConfig
from wam_bridge.tracking.errors import TrackingError as NatNetError
from wam_bridge.tracking.natnet import NatNetClient, NatNetClientConfig
from wam_bridge.tracking.observation import TrackingPipeline
from wam_bridge.udp_protocol import describe_faults

from wam_description.objects import OBJECTS
from wam_description.scene import resting_box
from wam_gad.analysis import ContactEstimator, EstimateConfig, StrainModel, tracked_pose
from wam_gad.records import ControllerTicks, GraspContacts, HandSamples, TrackableTrack, TrackingFrames

from ..errors import EnvConfigError, ResetNeeded, MotionCaptureError, WamEnvError
from ..rotations import matrix_from_quat, wxyz_to_xyzw
from .base import WAMEnv, gains_record


UNTRACKED_DRIFT = 0.02   # m/s: how fast an untracked object's pose is taken to grow uncertain (the contact estimate)


class RealBackendError(WamEnvError, RuntimeError):
    """A device of the real test bed (wamd, the hand, NatNet) is not reachable
    or stopped answering; the message names which and where."""


@dataclass(frozen=True)
class RealBackend:
    """Where the real test bed's devices are. Times in seconds."""

    wamd: str = "127.0.0.1:5000"          # wamd's UDP command address (``wamd --listen``)
    hand_port: str = "/dev/ttyUSB0"       # the BH8-262's serial device (thesis §2.6)
    # a BH8-280 on CAN instead: its bus as INTERFACE:CHANNEL (socketcan:can0,
    # cannelloni:HOST:PORT, ...; wam_bridge.can_transport.open_bus); "" = the serial hand
    hand_bus: str = ""
    natnet: str = "127.0.0.1:1510"        # the NatNet server's command address (Motive: port 1510)
    natnet_multicast: bool = True         # Motive's default; False: unicast
    natnet_local: str = "127.0.0.1"       # local interface for NatNet
    connect_timeout_s: float = 5.0
    move_timeout_s: float = 30.0          # the reset's move to the ready pose: no progress this long fails it
    ready_speed: float = 0.6              # rad/s, max joint speed of the reset move
    ready_accel: float = 1.0              # rad/s²
    settle_s: float = 0.5                 # after the operator placed the object
    track_timeout_s: float = 5.0          # waiting for the object to be tracked at reset
    hand_timeout_s: float = 20.0          # waiting for a reset's hand move
    hand_initialize: bool = True          # HI at connection if the hand says it is not initialised

    @classmethod
    def parse(cls, value: "RealBackend | dict | None") -> "RealBackend":
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, dict):
            names = {f.name for f in fields(cls)}
            unknown = sorted(set(value) - names)
            if unknown:
                raise EnvConfigError(f"backend: unknown field(s) {unknown}; valid: {sorted(names)}")
            return cls(**value)
        raise EnvConfigError(f"backend must be a RealBackend or a dict, got {type(value).__name__}")


class _HandWorker:
    """Owns the hand's driver (any :class:`~wam_bridge.hand.base.HandDriver`:
    the BH8-262 on serial, the BH8-280 on CAN) on a thread: its moves block
    until they end (§2.6), so they run here and the environment only posts
    targets (the newest wins) and reads the last positions."""

    def __init__(self, hand: HandDriver, poll_s: float = 0.05):
        self.hand, self.units = hand, hand.units
        self._poll = poll_s
        self._lock = threading.Lock()
        self._target: tuple[int, ...] | None = None
        self._sent: tuple[int, ...] | None = None
        self._positions = np.zeros(4)
        self._strain = np.full(3, np.nan)
        self._samples: list[tuple[float, np.ndarray, np.ndarray, str | None]] = []
        self._idle = threading.Event()
        self._stop = threading.Event()
        self.error: BaseException | None = None
        # the strain gauges (thesis fn. 15) say how hard each finger presses: the contact estimate's
        # load; a hand that does not answer for them has none (NaN), and is not asked again
        try:
            hand.strain()
            self._gauges = True
        except (HandError, PuckError):          # no SG on this firmware (the CAN hand: an unknown property)
            self._gauges = False
        self._strain_failures = 0
        self._read(None)
        self._thread = threading.Thread(target=self._run, name="wam-real-hand", daemon=True)
        self._thread.start()

    def _read(self, command: str | None) -> None:
        counts = self.hand.positions()
        strain = np.full(3, np.nan)
        if self._gauges:
            # a lost gauge reply costs that sample's strain (NaN), not the hand; three in a row: no gauges
            try:
                strain = np.asarray(self.hand.strain(), float)
                self._strain_failures = 0
            except (HandError, PuckError):
                self._strain_failures += 1
                self._gauges = self._strain_failures < 3
        rad = self.units.positions_to_rad(counts)
        with self._lock:
            self._positions, self._strain = rad, strain
            self._samples.append((time.monotonic(), rad, strain, command))

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                with self._lock:
                    target = self._target
                if target is not None and target != self._sent:
                    self._idle.clear()
                    sent = self._sent or (-1, -1, -1, -1)
                    cmds = []
                    if target[:3] != sent[:3]:
                        self.hand.move_to(target[0], motors="G")
                        cmds.append(f"GM {target[0]}")
                    if target[3] != sent[3]:
                        self.hand.move_to(target[3], motors="S")
                        cmds.append(f"SM {target[3]}")
                    self._sent = target
                    self._read("; ".join(cmds))
                    continue
                self._idle.set()
                self._read(None)
                self._stop.wait(self._poll)
        except BaseException as e:  # reported by the environment's next call
            self.error = e
            self._idle.set()

    def set_target(self, fingers_rad: float, spread_rad: float) -> None:
        f = int(np.clip(self.units.to_counts(1, fingers_rad), 0, self.units.max_counts(1)))
        s = int(np.clip(self.units.to_counts(4, spread_rad), 0, self.units.max_counts(4)))
        with self._lock:
            if (f, f, f, s) != self._target:
                self._target = (f, f, f, s)
                self._idle.clear()

    def wait_idle(self, timeout: float) -> bool:
        return self._idle.wait(timeout)

    def positions(self) -> np.ndarray:
        with self._lock:
            return self._positions.copy()

    def reading(self) -> tuple[np.ndarray, np.ndarray]:
        """The last positions (rad) and strain readings (raw; NaN: none) of one read."""
        with self._lock:
            return self._positions.copy(), self._strain.copy()

    def take_samples(self) -> list[tuple[float, np.ndarray, np.ndarray, str | None]]:
        with self._lock:
            out, self._samples = self._samples, []
        return out

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=20.0)


class WAMRealEnv(WAMEnv):
    """A task on the real test bed (module docstring). Arguments: the task's
    (``calibration`` is required: the saved ``wam calibrate`` JSON), plus
    ``backend`` (:class:`RealBackend` or a dict of its fields) and
    ``operator`` (called as ``operator(name, rng)`` at every reset to put the
    object on the table). Only ``arm="wam4"`` (the thesis packets carry four
    joints) and ``action_mode`` "cartesian" or "joint" (both joint moves on
    the 4-DOF arm)."""

    metadata = {"render_modes": [], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, *, backend: RealBackend | dict | None = None,
                 operator: Callable[[str, np.random.Generator], None] | None = None, **kwargs: Any):
        if render_mode is not None:
            raise EnvConfigError("WAMGraspReal-v0 does not render (watch the lab, or record with wam_gad/Rerun)")
        if kwargs.get("arm", "wam4") != "wam4":
            raise EnvConfigError("WAMGraspReal-v0 drives the 4-DOF arm (the thesis's UDP packets carry 4 joints)")
        if not kwargs.get("calibration"):
            raise EnvConfigError("WAMGraspReal-v0 needs calibration=<path of a saved `wam calibrate` JSON>: "
                                 "the object's pose is converted to the base frame with it (eq. 3.16)")
        self.backend = RealBackend.parse(backend)
        self.operator = operator
        self.wamd_arm: WamdArm | None = None
        self._hand = self._hand_worker = self._natnet = self._hand_can_bus = None
        self._step_faults = 0
        self._q_goal: np.ndarray | None = None  # the target of the last joint move wamd accepted
        super().__init__(render_mode=None, **kwargs)
        self._connect()
        # a script that ends without close(): the devices' threads would keep
        # the environment (and its compiled objects) alive through the
        # interpreter's exit; close it first, as close() would
        atexit.register(_close_at_exit, weakref.ref(self))

    def _open_backend(self) -> None:
        """Nothing to build: the devices are connected once the task's
        constants are known (:meth:`_connect`); the encoders' resolution is
        the real arm's, unknown here."""
        return None

    def __getstate__(self) -> dict:
        raise TypeError("WAMGraspReal-v0 holds live connections to the lab and cannot be pickled")

    # ------------------------------------------------------------------ connections
    def _connect(self) -> None:
        b = self.backend
        self.pipeline = TrackingPipeline.from_calibration(self._loaded_calibration)
        # a local copy of the controller core checks every move before it is
        # sent (the same C++ checks wamd runs: joint limits, table, speeds)
        self._guard = wamctl.Controller(self.arm_model, self.ctrl_config)
        try:
            t = b.connect_timeout_s
            try:
                self.wamd_arm = WamdArm(WamdArmConfig(address=parse_address(b.wamd), reply_timeout_s=t,
                                                      tick_timeout_s=t, session_timeout_s=t))
            except CommandRefusedError as e:
                raise RealBackendError(str(e)) from None
            self._connect_hand()
            self._connect_natnet()
        except BridgeError as e:
            self.close()
            raise RealBackendError(f"{type(e).__name__}: {e}") from e
        except BaseException:
            self.close()
            raise

    def _connect_hand(self) -> None:
        b = self.backend
        where = f"CAN bus {b.hand_bus}" if b.hand_bus else b.hand_port
        try:
            if b.hand_bus:
                self._hand_can_bus = open_bus(b.hand_bus)
                self._hand = CanBarrettHand(self._hand_can_bus,
                                            CanHandConfig(reply_timeout_s=min(0.5, b.connect_timeout_s)))
            else:
                self._hand = BarrettHand(b.hand_port, SerialHandConfig(query_timeout_s=b.connect_timeout_s))
            if b.hand_initialize and not self._hand.is_initialized():
                self._hand.initialize()
            self._hand_worker = _HandWorker(self._hand)
        except (HandError, PuckError) as e:
            raise RealBackendError(f"the BarrettHand on {where} does not answer: {type(e).__name__}: {e}") from e
        except (OSError, TransportError) as e:
            raise RealBackendError(f"cannot open the BarrettHand's {where}: {e}") from e

    def _connect_natnet(self) -> None:
        b = self.backend
        host, port = parse_address(b.natnet)
        # (host time, frame, its observation or None, the error observing it raised or None)
        self._frames: collections.deque = collections.deque(maxlen=10000)
        self._frames_lock = threading.Lock()
        self._observing: str | None = None    # the trackable each frame is observed for as it comes
        try:
            self._natnet = NatNetClient(NatNetClientConfig(server_address=host, command_port=port,
                                                           local_address=b.natnet_local, multicast=b.natnet_multicast,
                                                           connect_timeout_s=b.connect_timeout_s),
                                        on_frame=self._on_frame).connect()
        except NatNetError as e:
            raise RealBackendError(f"no NatNet server at {b.natnet} ({'multicast' if b.natnet_multicast else 'unicast'})"
                                   f": {e}") from e

    def _on_frame(self, frame) -> None:
        # stamped when the cameras exposed it (Motive's clock mapped to ours), or else on arrival;
        # frames come on the client's thread from inside connect(), before self._natnet is set,
        # and until close() has stopped it. Observed here, as they come (eqs. 3.14-3.18, ~3 ms a
        # frame), for the object an episode tracks: those that come while a step waits for its
        # ticks cost the host nothing after them
        client = self._natnet
        seen = client.seen_at(frame) if client is not None else None
        with self._frames_lock:
            name, obs, err = self._observing, None, None
            if name is not None and client is not None:
                try:
                    obs = self.pipeline.observe(frame, client.model_definitions, only=[name])
                except Exception as e:       # raised by the step that takes the frame, as if observed there
                    err = e
            self._frames.append((time.monotonic() if seen is None else seen, frame, obs, err))

    def close(self):
        if self.wamd_arm is not None:
            self.wamd_arm.close()                    # holds the arm and gives wamd's session up
            self.wamd_arm = None
        if self._hand_worker is not None:
            self._hand_worker.stop()
            self._hand_worker = None
        if self._hand is not None:
            self._hand.disconnect()
            self._hand = None
        if self._hand_can_bus is not None:
            self._hand_can_bus.shutdown()
            self._hand_can_bus = None
        if self._natnet is not None:
            self._natnet.close()
            self._natnet = None
        super().close()

    def _check_devices(self) -> None:
        if self.wamd_arm is None:
            raise RealBackendError("the environment is closed")
        if self._hand_worker is not None and self._hand_worker.error is not None:
            e = self._hand_worker.error
            raise RealBackendError(f"the BarrettHand stopped answering: {type(e).__name__}: {e}") from e

    # ------------------------------------------------------------------ feedback
    def _read_ticks(self, after_command_s: float | None = None) -> dict[str, np.ndarray]:
        """Every tick since the last read (waiting for one if none came; with
        ``after_command_s``, up to that long after the last command's first
        tick, by wamd's clock) as the sim's controller record; their fault
        bits go to :attr:`_step_faults`."""
        try:
            log = self.wamd_arm.ticks(after_command_s)
        except BridgeError as e:
            raise RealBackendError(f"wamd at {self.backend.wamd} stopped sending feedback: {e}") from e
        return self._ticks(log)

    def _ticks(self, log: ArmLog) -> dict[str, np.ndarray]:
        k = len(log)
        self._step_faults |= int(np.bitwise_or.reduce(log.faults)) if k else 0
        nan4 = np.full((k, 4), np.nan)     # every command of this environment is a joint move (B.4.2: NaN)
        # t by wamd's clock, not block x period: a tick wamd skips (a missing CAN reply) counts no block,
        # and under load block time fell 14 % behind the wall's (86 ms "steps" at 10 Hz)
        return {"t": log.t - self._t_arm0, "block": log.block, "mode": log.mode,
                "q": log.q, "qd": log.qd, "qdes": log.q_des, "qddes": log.qd_des, "wdes": nan4,
                "wddes": nan4.copy(), "tau": log.tau}

    def _absorb(self, ticks: dict) -> None:
        if len(ticks["block"]):
            self._q_meas = ticks["q"][-1].copy()
            self._qd_est = ticks["qd"][-1].copy()
            # the next step adds to the target of the move wamd runs (as the
            # simulation's controller.rest_target): blended steps
            moving = self._q_goal is not None and ticks["mode"][-1] == int(wamctl.Mode.JOINT)
            self._q_ref = (self._step_base(self._q_ref, self._q_goal, ticks["qdes"][-1]) if moving
                          else ticks["qdes"][-1].copy())

    # ------------------------------------------------------------------ tracking
    def _take_frames(self) -> list:
        with self._frames_lock:
            out = list(self._frames)
            self._frames.clear()
        return out

    def _frames_record(self, frames: list) -> TrackingFrames:
        """The step's camera frames as the sim's record (eqs. 3.14–3.18 by the pipeline)."""
        name = self._object
        for _, _, _, err in frames:
            if err is not None:
                raise err
        # (observed on arrival for the object being tracked; one that came before an object was
        # named has no observation, and reset takes those away before it looks)
        obs = [(t, o) for t, _, o, _ in frames if o is not None]
        if not obs:
            if self._last_frames is None:
                raise MotionCaptureError("no camera frame yet")
            last, tr = self._last_frames, self._last_frames.track(name)
            held = TrackableTrack(name=name, marker_base=tr.marker_base, tracked=np.zeros(1, bool),
                                  position=tr.position[-1:], quaternion=tr.quaternion[-1:],
                                  marker_actual=tr.marker_actual[-1:], marker_expected=tr.marker_expected[-1:],
                                  marker_error=tr.marker_error[-1:])
            return TrackingFrames(t=np.array([self._now()]), frame_updated=np.zeros(1, bool),
                                  raw_markers=last.raw_markers[-1:], trackables=(held,))
        F = len(obs)
        k = len(self.marker_base[name])
        pos, quat = np.full((F, 3), np.nan), np.full((F, 4), np.nan)
        tracked = np.zeros(F, bool)
        me, ma, merr = np.full((F, k, 3), np.nan), np.full((F, k, 3), np.nan), np.full((F, k), np.nan)
        mbase = self.marker_base[name]
        for i, (_, o) in enumerate(obs):
            tob = o.trackables.get(name)
            if tob is not None and tob.tracking_valid and len(tob.mbase) == k:
                x, y, z, w = tob.tqtr
                q = np.array([w, x, y, z]) * (1.0 if w >= 0 else -1.0)
                self._held_pose = (tob.tpos.copy(), q)
                tracked[i] = True
                me[i], ma[i], merr[i] = tob.mepos, tob.mapos, tob.merr
                mbase = tob.mbase
            if self._held_pose is not None:          # not fitted: the last pose is held (§3.4.2)
                pos[i], quat[i] = self._held_pose
        t = np.array([t - self._t0 for t, _ in obs])
        rec = TrackingFrames(t=t, frame_updated=np.ones(F, bool),
                             raw_markers=tuple(np.asarray(o.raw_markers, float).reshape(-1, 3) for _, o in obs),
                             trackables=(TrackableTrack(name=name, marker_base=mbase, tracked=tracked, position=pos,
                                                        quaternion=quat, marker_actual=ma, marker_expected=me,
                                                        marker_error=merr),))
        self._last_frames = rec
        return rec

    def _now(self) -> float:
        return time.monotonic() - self._t0

    # ------------------------------------------------------------------ hand
    def _hand_positions(self) -> np.ndarray:
        return self._hand_worker.positions()

    def _hand_record(self) -> HandSamples | None:
        """The step's hand samples: positions and strain (the supervisory mode
        has no rates, §2.6)."""
        s = self._hand_worker.take_samples()
        if not s:
            return None
        h = len(s)
        return HandSamples(t=np.array([x[0] - self._t0 for x in s]), position=np.array([x[1] for x in s]),
                           velocity=np.full((h, 4), np.nan), strain=np.array([x[2] for x in s]),
                           command=tuple(x[3] for x in s))

    # ------------------------------------------------------------------ contacts
    def _contacts(self, t: float, frames: TrackingFrames) -> GraspContacts:
        """The hand's contacts with the object, estimated (nothing measures
        them here): from the arm's last tick, the hand's last positions and
        strain and the object's last tracked pose, with their uncertainty
        (:mod:`wam_gad.analysis.contact_estimate`).

        A step without a tracked frame (the fingers hide the markers at the
        hold) uses the last tracked pose: carried with the palm if the hand
        held the object then, else where it was; its error grows by
        ``UNTRACKED_DRIFT`` for every second since."""
        track = frames.track(self._object)
        seen = np.flatnonzero(track.tracked)
        palm = self._estimator.chain.tool(self._q_meas)
        if len(seen):
            pose = tracked_pose(track, int(seen[-1]))
            self._last_pose = (pose, palm, t)
        elif self._last_pose is not None:
            then, palm_then, t_then = self._last_pose
            if self._gripped:                   # carried by the hand: fixed in the palm's frame
                T = palm @ np.linalg.inv(palm_then)
                then = replace(then, R=T[:3, :3] @ then.R, p=T[:3, :3] @ then.p + T[:3, 3])
            pose = replace(then, position_sd=then.position_sd + UNTRACKED_DRIFT * max(t - t_then, 0.0))
        else:
            return GraspContacts.empty()
        positions, strain = self._hand_worker.reading()
        try:
            contacts = self._estimator.estimate(t, self._q_meas, positions, strain, pose)
        except (ValueError, FloatingPointError) as e:   # an estimate is never worth stopping the arm for
            warnings.warn(f"WAMGraspReal-v0: no contact estimate at t = {t:.2f} s: {e}", RuntimeWarning,
                          stacklevel=3)
            contacts = GraspContacts.empty()
        self._gripped = len(set(contacts.finger)) >= 2
        return contacts

    def _make_estimator(self, name: str) -> ContactEstimator:
        """The estimate for ``name``: the calibration's residual is the camera's
        error where it exceeds the default's; the BH8-280's 12-bit gauges read
        16 times the BH8-262's."""
        cal = self._loaded_calibration
        cfg = EstimateConfig()
        cfg = replace(cfg, object_position_sd=max(cfg.object_position_sd, float(cal.errmean)))
        scale = (self._hand.strain_max + 1) / 256
        return ContactEstimator(name, self.robot, cfg, StrainModel.from_description(self.robot, scale))

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._options = self._check_reset_options(options)
        if "object_pose" in self._options:
            raise EnvConfigError("reset(options=...): object_pose is the simulation's; on the real test bed the "
                                 "experimenter puts the object down and the cameras measure where")
        gym.Env.reset(self, seed=seed)
        self._check_devices()
        with self._frames_lock:
            self._observing = None          # no frame is observed until this episode's object is named
        rng, cfg, b = self.np_random, self.cfg, self.backend
        # the hand opens (the last episode's object is let go)
        self._hand_worker.set_target(0.0, 0.0)
        if not self._hand_worker.wait_idle(b.hand_timeout_s):
            raise RealBackendError(f"the hand did not open within {b.hand_timeout_s:g} s")
        self._check_devices()
        # the arm to the ready pose
        self._t_arm0 = 0.0
        self._q_goal = None
        self._absorb(self._read_ticks())
        faults = self.wamd_arm.faults
        if faults:
            raise RealBackendError(f"a fault is latched on the arm ({describe_faults(faults)}): it holds; clear it "
                                   "once its cause is gone (env.unwrapped.wamd_arm.clear_faults(), or the pendant)")
        q0 = np.clip(self.ready_q + rng.uniform(-cfg.start_noise, cfg.start_noise, self.n), self.ik.lower, self.ik.upper)
        v = np.full(self.n, b.ready_speed)
        a = np.full(self.n, b.ready_accel)
        self._guard_obstacles(self._scene_obstacles)     # where the last episode's object is now is unknown
        try:
            self._check_locally(q0, v, a)
        except wamctl.CommandRefused as e:
            raise RealBackendError(f"the move to the ready pose {np.round(q0, 3).tolist()} is refused: {e}") from e
        # arrival by wamd's clock: wamd advances its plan only on ticks with
        # every position reply, so a host that misses ticks slows the move
        # without failing it; no progress for move_timeout_s fails it
        try:
            self.wamd_arm.move_to(q0, v, a, Arrival(tolerance=0.01, still=0.05, stall_s=b.move_timeout_s,
                                                    max_s=4 * b.move_timeout_s))
        except (CommandRefusedError, ArmFaultError, ArrivalError) as e:
            raise RealBackendError(f"the move to the ready pose: {e}") from e
        except BridgeError as e:
            raise RealBackendError(f"wamd at {b.wamd} stopped during the move to the ready pose: {e}") from e
        # the task's object (the operator puts it on the table), then wait until the cameras track it
        self._reset_task(rng)
        name = self._object
        self._held_pose = None
        self._last_frames = None
        with self._frames_lock:
            self._observing = name
        self._take_frames()
        self._hand_worker.take_samples()
        ticks = self._read_ticks()
        self._absorb(ticks)
        self._t_arm0 += float(ticks["t"][-1])     # the episode's time 0: its last tick before the first step
        # this host's clock at that tick: camera frames (at their exposure) and hand samples are
        # timed from it, so a tracked pose meets the tick at which it was seen (§4.1)
        self._t0 = self.wamd_arm.host_time(self._t_arm0)
        deadline = time.monotonic() + b.track_timeout_s
        frames = None
        while time.monotonic() < deadline:
            time.sleep(0.02)
            got = self._take_frames()
            if got:
                rec = self._frames_record(got)
                if rec.track(name).tracked.any():
                    frames = rec
                    break
        if frames is None:
            raise MotionCaptureError(f"the {name} was not tracked within {b.track_timeout_s:g} s of being put on the table "
                                f"(is its rigid body named {name!r} in Motive, and in view?)")
        self._absorb(self._read_ticks())
        # the object where it rests is an obstacle to every link but the hand (as in the simulation)
        self._rest_box = self._tracked_rest_box(frames)
        self._guard_obstacles(self._scene_obstacles + self._task_obstacles())
        self._time = 0.0
        self._needs_reset = False
        self._cart_axis = None
        self._start_tracking(frames)
        obs = self._observe(frames)
        if getattr(self, "_estimator", None) is None or self._estimator.name != name:
            self._estimator = self._make_estimator(name)
        self._last_pose, self._gripped = None, False
        info = {"is_success": False, "tracking": frames, "contacts": self._contacts(0.0, frames)}
        self._reset_info(info)
        info["experiment"] = self._experiment_info()
        self._last_obs = obs
        return obs, info

    def _put_object(self, name: str | None, rng: np.random.Generator, pose: tuple | None = None, *,
                    mass: float | None = None, friction: float | None = None) -> None:
        """The operator puts ``name`` on the table (``operator(name, rng)``),
        then it settles; where it rests is known once it is tracked."""
        if name is None:
            raise EnvConfigError("the real backend runs tasks with an object (the cameras track it at reset)")
        if mass is not None or friction is not None:
            raise EnvConfigError("reset(options=...): object_mass and object_friction are the simulation's; a real "
                                 "object has its own")
        self._object, self._rest_box = name, None
        if self.operator is not None:
            self.operator(name, rng)
        time.sleep(self.backend.settle_s)

    def _tracked_rest_box(self, frames: TrackingFrames) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The object's resting box from its last tracked pose (yaw about the base z)."""
        tr = frames.track(self._object)
        R, p = matrix_from_quat(wxyz_to_xyzw(tr.quaternion[-1])), tr.position[-1]
        return resting_box(OBJECTS[self._object], p, float(np.arctan2(R[1, 0], R[0, 0])))

    def _object_pose(self, info: dict) -> tuple[np.ndarray, np.ndarray]:
        """The object's TRACKED pose (R, p) at the step's last camera frame:
        there is no ground truth on the real test bed."""
        tr = info["tracking"].track(self._object)
        return matrix_from_quat(wxyz_to_xyzw(tr.quaternion[-1])), tr.position[-1]

    def _experiment_info(self) -> dict[str, Any]:
        """The base's description, as the real test bed ran it: wamd's
        measured rate and the gains wamd reports, and where each device was."""
        info = super()._experiment_info()
        kp, ki, kd = self.wamd_arm.gains()
        b = self.backend
        info.update(source="real", control_rate_hz=float(round(1.0 / self.wamd_arm.dt)), gains=gains_record(kp, ki, kd))
        info["robot_config"]["rates_hz"]["control"] = info["control_rate_hz"]
        info["robot_config"]["devices"] = {"wamd": b.wamd, "hand": b.hand_bus or b.hand_port, "natnet": b.natnet}
        return info

    def _guard_obstacles(self, obstacles: list) -> None:
        """The local check's obstacles (its controller holds at rest where the arm is to take them)."""
        self._guard.reset(self._q_meas)
        self._guard.set_obstacles(obstacles)

    def _check_locally(self, q, v, a) -> None:
        """The local controller core's checks of a joint move from where the
        arm is (the C++ checks wamd runs, of the step's own line: wamd checks
        the path it runs, the last step's move continued into this one);
        raises ``wamctl.CommandRefused``."""
        self._guard.reset(self._q_meas)
        self._guard.move_joints(q, v, a)

    def _command_arm(self, a: np.ndarray) -> str | None:
        """As the simulation maps the action to a joint move, but the move is
        checked by the local controller core and then sent to wamd."""
        if self.cfg.action_mode == "joint":
            q, v, acc = self._joint_action_move(a)
        else:
            q, v, acc = wamctl.plan_position_joint(self.ik.model, self.ik.data, self._position_joint_action,
                                                   self._q_ref, a)
        self._cart_axis = None
        try:
            self._check_locally(q, v, acc)
        except wamctl.CommandRefused as e:
            # not sent; the arm stops, as a refusal does in simulation (the last step's
            # move would otherwise run on into this one's time)
            self._q_goal = None
            try:
                self.wamd_arm.hold()
            except BridgeError as b:
                raise RealBackendError(f"wamd at {self.backend.wamd}: {b}") from b
            return str(e)
        try:
            self.wamd_arm.move_joints(np.asarray(q, float)[None], v, acc)
        except CommandRefusedError as e:
            # wamd stopped the arm, or the move was refused before it was sent (then the last
            # move would run on): hold, which wamd takes at once either way; the next step adds
            # to where it holds
            self._q_goal = None
            try:
                self.wamd_arm.hold()
            except BridgeError as b:
                raise RealBackendError(f"wamd at {self.backend.wamd}: {b}") from b
            return str(e)
        except BridgeError as e:
            raise RealBackendError(f"wamd at {self.backend.wamd}: {e}") from e
        self._q_goal = np.asarray(q, float).copy()
        return None

    # ------------------------------------------------------------------ step
    def step(self, action):
        if self._needs_reset:
            raise ResetNeeded("call reset() before step()")
        self._check_devices()
        a = self._check_action(action)
        cfg = self.cfg
        self._hand_worker.set_target(0.5 * (a[-2] + 1.0) * self._closed, 0.5 * (a[-1] + 1.0) * self._spread_max)
        refused = self._command_arm(a)
        # the step is cfg.dt of the arm's time under its command, as in simulation: the move's
        # reference ends the step where the simulation's does, and the next step's base with it
        # (_step_base; on wall-clock deadlines the host's own time per step, tens of ms, came out
        # of the move's, and the base's bound cut in on nearly every step)
        self._step_faults = 0
        ticks = self._read_ticks(cfg.dt)
        self._absorb(ticks)
        frames = self._frames_record(self._take_frames())
        self._time += cfg.dt
        # faults: wamd's, per tick from its rich feedback (the controller's bits 0-4 as in
        # the simulation, wamd's and the safety module's from bit 8); wamd holds on a fault
        info: dict[str, Any] = {"controller_ticks": ControllerTicks(**ticks), "tracking": frames,
                                "command_refused": refused, "faults": int(self._step_faults), "faults_cleared": 0,
                                "diverged": False}
        hand = self._hand_record()
        if hand is not None:
            info["hand"] = hand
        info["contacts"] = self._contacts(float(ticks["t"][-1]) if len(ticks["t"]) else self._time, frames)
        obs = self._observe(frames)
        reward, terminated = self._evaluate(obs, info)
        self._last_obs = obs
        return obs, reward, terminated, False, info


def _close_at_exit(ref: weakref.ref) -> None:
    env = ref()
    if env is not None:
        env.close()
