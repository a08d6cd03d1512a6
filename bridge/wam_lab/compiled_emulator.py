"""The compiled puck emulator, ``wamemu`` (issue 15, item 1): the arm's pucks
and safety module in C++ on the MuJoCo C API (``control/emulator/``), in a
process of its own on a SCHED_FIFO thread where permitted, on the same CAN
transports as wamd.

Its behaviour is :class:`~wam_lab.puck_emulator.PuckEmulator`'s (that module's
docstring is the specification of both); this class is its operator: it
writes the configuration (the MJCF of the arm from the robot description, the
transmission, the firmware's property tables and the pucks' power-on
properties, all from the Python sources of truth), starts the process, and
gives it the same calls as the Python emulator's process proxy: ``snapshot()``,
the pendant, the CAN cable, ``inject`` / ``clear_fault`` (:mod:`wam_lab.faults`),
``torque_frames()`` and ``reply_timing()``. Each call is one line on the
process's stdin answered by one line on its stdout.

:class:`SceneCompiledEmulator` is the same emulator as a thread of this
process (the binding ``wamctl.emulator``) on a scene this process owns: the
emulated lab's, whose hand and objects it steps with the arm; every other
user of the scene takes its :attr:`~SceneCompiledEmulator.lock`.

What neither does (the Python emulator does): call a ``record`` hook, or the
old step-then-answer order (``reply_first=False``).
"""

from __future__ import annotations

import json
import queue
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import numpy as np

from wam_bridge.can_protocol import PuckTransmission, SafetyMode
from wam_bridge.property_table import SYNONYMS, WIDE_PROPERTIES, PuckKind, table_for
from wam_bridge.wamd import installed_executable
from wam_description import load
from wamctl.emulator import SceneEmulator
from wam_description.mjcf import to_mjcf

from .errors import EmulatorProcessError, LabError
from .faults import (CorruptFrames, DelayFrames, DropFrames, EncoderGlitch, Fault, HeartbeatLoss, ResetPuck,
                     StallPuck, StuckBrake)
from .puck_emulator import EmulatorConfig, EmulatorSnapshot, check_config, idle_brake, puck_properties

_DIRECTION = {"replies": 0, "commands": 1, "both": 2}


def _numbers(values) -> str:
    return ",".join(repr(float(v)) for v in np.ravel(values))


def fault_command(fault: Fault) -> str:
    """The ``inject`` line for ``fault`` (its repr goes along for the events)."""
    f = fault
    if isinstance(f, DropFrames):
        args = f"drop rate={f.rate!r} burst={f.burst} direction={_DIRECTION[f.direction]} seed={f.seed}"
    elif isinstance(f, DelayFrames):
        args = f"delay delay_s={f.delay_s!r} rate={f.rate!r} seed={f.seed}"
    elif isinstance(f, CorruptFrames):
        args = f"corrupt rate={f.rate!r} seed={f.seed}"
    elif isinstance(f, StallPuck):
        args = f"stall puck={f.puck}"
    elif isinstance(f, ResetPuck):
        args = f"reset puck={f.puck}"
    elif isinstance(f, EncoderGlitch):
        args = f"glitch puck={f.puck} counts={f.counts} replies={f.replies}"
    elif isinstance(f, StuckBrake):
        args = f"brake puck={f.puck} factor={f.factor!r}"
    elif isinstance(f, HeartbeatLoss):
        args = "heartbeat"
    else:
        raise TypeError(f"not a fault: {fault!r}; one of the classes of wam_lab.faults")
    return f"inject {args} text={f!r}"


def config_text(can_spec: str, cfg: EmulatorConfig, mjcf_path: Path | None, *, realtime: bool, priority: int,
                lock_memory: bool = True) -> str:
    """wamemu's configuration (key = value lines) for the arm of ``cfg``: on its
    own model at ``mjcf_path``, or (None) on a shared scene whose owner placed
    the arm (``shared_scene``: the emulated lab's)."""
    if cfg.record is not None:
        raise ValueError("the compiled emulator has no record hook: read its events from snapshot()")
    if not cfg.reply_first:
        raise ValueError("the compiled emulator always answers a position request first (reply_first=True)")
    robot = load(cfg.arm)
    tx = PuckTransmission.from_description(robot.transmission)
    tables = {"motor": table_for(PuckKind.MOTOR, cfg.motor_vers), "safety": table_for(PuckKind.SAFETY, cfg.safety_vers),
              "monitor": table_for(PuckKind.MONITOR, cfg.monitor_vers)}
    props = puck_properties(cfg, tx)
    names = sorted({n for t in tables.values() for n in t.names.values()} | {n for p in props.values() for n in p})
    shared = mjcf_path is None
    q0 = None if shared and cfg.initial_q is None else \
        np.asarray(cfg.initial_q if cfg.initial_q is not None else robot.home, dtype=float)
    if q0 is not None and q0.shape != (robot.dof,):
        raise ValueError(f"initial_q must have {robot.dof} entries, got {q0.shape}")
    check_config(cfg, robot.dof)
    lines = {
        "can": can_spec, **({"shared_scene": 1} if shared else {"mjcf": str(mjcf_path)}), "dof": robot.dof,
        **({} if q0 is None else {"initial_q": _numbers(q0)}),
        "j2mp": _numbers(tx.j2mp), "cts": _numbers(tx.cts), "ipnm": _numbers(tx.ipnm),
        "names": ",".join(names),
        "wide": ",".join(n for n in names if SYNONYMS.get(n, n) in WIDE_PROPERTIES),
        **{f"{k}_table": ",".join(f"{i}:{n}" for i, n in sorted(t.names.items())) for k, t in tables.items()},
        "monitor_vers": cfg.monitor_vers, "wake_time_s": repr(cfg.wake_time_s),
        "heartbeat_timeout_s": repr(cfg.heartbeat_timeout_s), "zeroed": int(cfg.zeroed),
        "start_awake": int(cfg.start_awake), "auto_activate": int(cfg.auto_activate),
        "held_until_active": int(cfg.held_until_active), "max_catch_up_s": repr(cfg.max_catch_up_s),
        "poll_s": repr(cfg.poll_s), "busy_poll": int(cfg.busy_poll), "host_paced_s": repr(cfg.host_paced_s or 0.0),
        "reply_deadline_s": repr(cfg.reply_deadline_s or 0.0), "idle_brake": _numbers(idle_brake(cfg, robot.dof)),
        # the 4-DOF endpoint beyond frame 4: the hand base 0.35 m (wam4, OWD), the wrist centre d5 (wam7)
        "end_offset": repr(0.35 if robot.dof == 4 else float(robot.links[4].d)),
        "timing_samples": cfg.timing_samples, "torque_log_samples": cfg.torque_log_samples,
        "realtime": "try" if realtime else "off", "priority": priority, "lock_memory": int(lock_memory),
        **{f"props_{node}": ",".join(f"{k}:{int(v)}" for k, v in p.items()) for node, p in props.items()},
    }
    return "".join(f"{k} = {v}\n" for k, v in lines.items())


class _Operator:
    """The emulator's calls (the Python emulator's names), over whichever line
    reaches it: ``_call(line)`` sends one and returns its answer; ``_dir`` is
    where dumps are written."""

    dof: int
    _dir: Path | None

    def __init__(self) -> None:
        self._faults: dict[int, Fault] = {}
        self._bus_connected = True

    def _call(self, line: str) -> str:
        raise NotImplementedError

    def start(self):
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    def _remove_dir(self) -> None:
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @staticmethod
    def _answer(reply: str) -> str:
        if reply.startswith("ok"):
            return reply[3:]
        kind, _, message = reply.partition(": ")
        if kind == "error KeyError":
            raise KeyError(message)
        raise ValueError(message if kind.startswith("error") else reply)

    def pendant_idle(self) -> None:
        """Shift+Idle: E-STOP -> IDLE, clears latched faults."""
        self._call("pendant idle")

    def pendant_activate(self) -> None:
        """Shift+Activate: IDLE -> ACTIVE, motor power on, awake pucks MODE 2."""
        self._call("pendant activate")

    def pendant_estop(self) -> None:
        self._call("pendant estop")

    def unplug_bus(self) -> None:
        """Pull the CAN cable between the PC and the arm (PuckEmulator.unplug_bus)."""
        self._call("bus unplug")
        self._bus_connected = False

    def plug_bus(self) -> None:
        self._call("bus plug")
        self._bus_connected = True

    @property
    def bus_connected(self) -> bool:
        return self._bus_connected

    def inject(self, fault: Fault) -> int:
        """Start ``fault`` (:mod:`wam_lab.faults`); its id for :meth:`clear_fault`
        (0 for a :class:`ResetPuck`: it happens once)."""
        if getattr(fault, "puck", 1) > self.dof:
            raise ValueError(f"puck {fault.puck}: this arm has motor pucks 1..{self.dof}")
        fid = int(self._call(fault_command(fault)))
        if fid:
            self._faults[fid] = fault
        return fid

    def clear_fault(self, fid: int) -> None:
        """End the injected fault ``fid`` (a latched safety fault stays, as on the arm)."""
        self._call(f"clear {int(fid)}")
        self._faults.pop(fid, None)

    def clear_faults(self) -> None:
        self._call("clear_all")
        self._faults.clear()

    # ------------------------------------------------------------------ state

    def snapshot(self) -> EmulatorSnapshot:
        s = json.loads(self._call("snapshot"))
        arr = lambda k: np.array(s[k], dtype=float)  # noqa: E731
        return EmulatorSnapshot(
            sim_time=s["sim_time"], q=arr("q"), qd=arr("qd"), joint_torque=arr("joint_torque"),
            puck_torque=arr("puck_torque"), commanded_puck_torque=arr("commanded_puck_torque"),
            safety_mode=SafetyMode(s["safety_mode"]), pen=s["pen"],
            puck_stat={int(k): v for k, v in s["puck_stat"].items()},
            puck_mode={int(k): v for k, v in s["puck_mode"].items()},
            elbow_speed=s["elbow_speed"], endpoint_speed=s["endpoint_speed"],
            position_requests=s["position_requests"], late_requests=s["late_requests"],
            frames_rx=s["frames_rx"], frames_tx=s["frames_tx"], malformed=s["malformed"], lag_s=s["lag_s"],
            braked=tuple(s["braked"]), brake_torque=arr("brake_torque"), bus_connected=s["bus_connected"],
            frames_dropped_unplugged=s["frames_dropped_unplugged"], events=tuple(s["events"]),
            faults=tuple(f"{k}: {self._faults[k]}" for k in s["fault_ids"] if k in self._faults),
            fault_counts=dict(s["fault_counts"]), host_pauses=s["host_pauses"])

    def _dump(self, command: str, columns: int) -> np.ndarray:
        assert self._dir is not None
        path = self._dir / f"{command}.bin"
        self._call(f"{command} {path}")
        return np.fromfile(path, dtype=np.float64).reshape(-1, columns)

    def torque_frames(self) -> np.ndarray:
        """(N, 3) per packed torque slot: its arrival at the socket (CLOCK_MONOTONIC, the
        kernel's timestamp), the puck's node, the value (as PuckEmulator.torque_frames)."""
        return self._dump("dump_torques", 3)

    def reply_timing(self) -> np.ndarray:
        """(N, 5) per group position request, CLOCK_MONOTONIC seconds: arrival at the
        socket, read, last reply sent, physics stepped, and when the loop last went back to
        waiting on the bus (as PuckEmulator.reply_timing). Latency = replied - arrival."""
        return self._dump("dump_timing", 5)



class CompiledPuckEmulator(_Operator):
    """``wamemu`` serving ``can_spec`` (a context manager; see the module docstring).

    ``realtime``: ask for SCHED_FIFO at ``priority`` (below wamd's 50, as the
    Python emulator's process); ``realtime_granted`` says whether it took,
    ``busy_polling`` whether it waits for frames polling (``EmulatorConfig.busy_poll``).
    """

    def __init__(self, can_spec: str, config: EmulatorConfig | None = None, *, realtime: bool = True,
                 priority: int = 40, start_timeout_s: float = 20.0, call_timeout_s: float = 10.0,
                 events_to_stderr: bool = False):
        super().__init__()
        self.can_spec = can_spec
        self.config = config or EmulatorConfig()
        self.robot = load(self.config.arm)
        self.dof = self.robot.dof
        self.tx = PuckTransmission.from_description(self.robot.transmission)
        self._realtime, self._priority = realtime, priority
        self._events_to_stderr = events_to_stderr   # its log lines ("wamemu: ...") on ours, not in a file
        self._start_timeout_s, self._call_timeout_s = start_timeout_s, call_timeout_s
        self._dir: Path | None = None
        self._proc: subprocess.Popen | None = None
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._lock = threading.Lock()
        self._out_of_step = False
        self.realtime_granted = self.busy_polling = False

    # ------------------------------------------------------------------ process

    def start(self) -> "CompiledPuckEmulator":
        if self._proc is not None:
            raise EmulatorProcessError("the compiled emulator is already started")
        self._dir = Path(tempfile.mkdtemp(prefix="wamemu-"))
        mjcf = self._dir / "arm.xml"
        mjcf.write_text(to_mjcf(self.robot, timestep=self.config.timestep))
        cfg = self._dir / "wamemu.conf"
        cfg.write_text(config_text(self.can_spec, self.config, mjcf, realtime=self._realtime, priority=self._priority))
        self._log = None if self._events_to_stderr else open(self._dir / "wamemu.log", "w+")
        self._proc = subprocess.Popen([str(installed_executable("wamemu")), "--config", str(cfg)],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._log, text=True,
                                      bufsize=1)
        self._reader = threading.Thread(target=self._read, name="wamemu-stdout", daemon=True)
        self._reader.start()
        try:
            ready = self._line(self._start_timeout_s, "start")
        except BaseException:
            self.stop()
            raise
        if not ready.startswith("ready "):
            self.stop()
            raise EmulatorProcessError(f"wamemu did not start: {ready!r}")
        said = json.loads(ready[6:])
        self.realtime_granted, self.busy_polling = bool(said["realtime"]), bool(said["busy_poll"])
        return self

    def _read(self) -> None:
        proc = self._proc
        assert proc is not None and proc.stdout is not None
        for line in proc.stdout:
            self._lines.put(line.rstrip("\n"))
        self._lines.put(None)   # the process closed its output: it exited

    def _line(self, timeout: float, what: str) -> str:
        try:
            line = self._lines.get(timeout=timeout)
        except queue.Empty:
            raise EmulatorProcessError(f"wamemu gave no answer to {what} within {timeout:g} s") from None
        if line is None:
            raise EmulatorProcessError(f"wamemu exited ({what}): {self._stderr_tail()}")
        return line

    def _stderr_tail(self) -> str:
        if self._log is None:
            return "its message is on stderr above"
        try:
            self._log.flush()
            text = (self._dir / "wamemu.log").read_text().strip().splitlines()
        except (OSError, AttributeError):
            return "(no log)"
        return text[-1] if text else f"exit status {self._proc.poll() if self._proc else None}"

    def _call(self, line: str) -> str:
        with self._lock:
            proc = self._proc
            if self._out_of_step:
                raise EmulatorProcessError("wamemu missed an answer earlier; its replies are out of step: restart it")
            if proc is None or proc.poll() is not None:
                raise EmulatorProcessError(f"wamemu is not running ({line.split()[0]}): {self._stderr_tail()}")
            assert proc.stdin is not None
            try:
                proc.stdin.write(line + "\n")
                proc.stdin.flush()
            except BrokenPipeError:
                raise EmulatorProcessError(f"wamemu exited: {self._stderr_tail()}") from None
            try:
                reply = self._line(self._call_timeout_s, line.split()[0])
            except EmulatorProcessError:
                self._out_of_step = True   # a late answer would be taken for the next call's
                raise
        return self._answer(reply)

    def stop(self) -> None:
        proc, self._proc = self._proc, None
        if proc is not None:
            try:
                if proc.poll() is None and proc.stdin is not None:
                    proc.stdin.write("stop\n")
                    proc.stdin.flush()
                    proc.stdin.close()
            except (BrokenPipeError, ValueError, OSError):
                pass
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            self._reader.join(timeout=5.0)   # it ends at the output's end (its owner closes it after)
            if proc.stdout is not None:
                proc.stdout.close()
        if getattr(self, "_log", None) is not None:
            self._log.close()
            self._log = None
        self._remove_dir()


    @property
    def pid(self) -> int:
        """The process id (a test stops and continues it to stall the arm's hardware)."""
        if self._proc is None:
            raise EmulatorProcessError("the compiled emulator is not running")
        return self._proc.pid


class SceneLock:
    """The shared scene's lock, held by the compiled emulator's thread while it
    handles a frame and steps the scene, and by every Python reader or writer
    of the scene (recursive per thread; it waits without the GIL)."""

    def __init__(self, emulator) -> None:
        self._emu = emulator

    def acquire(self) -> bool:
        self._emu.acquire()
        return True

    def release(self) -> None:
        self._emu.release()

    def __enter__(self) -> "SceneLock":
        self._emu.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self._emu.release()


class SceneCompiledEmulator(_Operator):
    """The compiled emulator on a scene someone else owns (the emulated lab's:
    the arm's joints j1.. and motors m1.. first, the hand and the objects
    after), as a thread of this process: it answers wamd and steps the whole
    scene, the arm held until motor power first comes on if asked; the
    scene's other users take :attr:`lock`. ``priority``: its SCHED_FIFO
    priority where permitted (above the lab's Python threads at 40, below
    wamd's 50)."""

    def __init__(self, model, data, can_spec: str, config: EmulatorConfig | None = None, *,
                 realtime: bool = True, priority: int = 45):
        super().__init__()
        self.model, self.data = model, data
        self.can_spec = can_spec
        self.config = config or EmulatorConfig()
        self.robot = load(self.config.arm)
        self.dof = self.robot.dof
        self.tx = PuckTransmission.from_description(self.robot.transmission)
        names = [model.actuator(a).name for a in range(self.dof)]
        if names != [f"m{i}" for i in range(1, self.dof + 1)]:
            raise ValueError(f"shared scene: the arm's motors m1..m{self.dof} must be the first actuators, got {names}")
        text = config_text(can_spec, self.config, None, realtime=realtime, priority=priority, lock_memory=False)
        self._emu = SceneEmulator(model._address, data._address, text)
        self.lock = SceneLock(self._emu)
        self._dir = None
        self.realtime_granted = False
        self._serving = False

    def start(self) -> "SceneCompiledEmulator":
        if not self._serving:
            self._dir = Path(tempfile.mkdtemp(prefix="wamemu-"))
            self.realtime_granted = bool(self._emu.start())
            self._serving = True
        return self

    def stop(self) -> None:
        if self._serving:
            self._emu.stop()
            self._serving = False
        self._remove_dir()


    def _call(self, line: str) -> str:
        return self._answer(self._emu.call(line))

    @property
    def error(self) -> LabError | None:
        """Why the scene's physics stopped (it diverged), or None (as ScenePhysics.error)."""
        text = json.loads(self._call("snapshot"))["error"]
        return LabError(text) if text else None


__all__ = ["CompiledPuckEmulator", "SceneCompiledEmulator", "SceneLock", "config_text", "fault_command"]
