"""A BarrettHand BH8-262 on a pseudo-terminal, for testing the real drivers
over a real serial device path.

:class:`HandEmulator` opens a pty pair, puts the emulated firmware
(:class:`~wam_lab.hand.firmware.HandFirmware`, over a
:class:`~wam_lab.hand.model.HandModel`) behind the master side and serves it
from a thread; a driver opens :attr:`HandEmulator.port` (``/dev/pts/N``) with
pyserial like any serial port. The line layer behaves like a UART link:

* bytes go out at the hand's baud rate (10 bits a byte, 8N1) and come in at
  the host's, so a 9600-baud real-time loop runs at the rate the thesis saw
  (about 30-33 Hz, §2.6) — with ``rt_cycle_overhead_s`` for the hand's CPU;
* if the host's port is set to another rate than the hand's (the pty carries
  the host's termios settings), what crosses the line is garbage both ways;
* faults for tests: :meth:`unplug` (closes the line: the driver gets EOF/EIO),
  :meth:`set_mute` (a hand that never answers), :meth:`inject_garbage`,
  :meth:`garble_next_reply` / :meth:`garble_next_echo`, :meth:`inject_error`,
  :meth:`set_temperature`.

Simulated time runs at ``time_scale`` × wall time (tests speed moves up);
the line's byte timing is always wall time.

Standalone: ``wam hand-emulator`` prints the port path and serves until Ctrl-C.
"""

from __future__ import annotations

import os
import random
import select
import termios
import threading
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path

from wam_bridge.hand.protocol import BAUD_RATES, BITS_PER_BYTE, PROMPT

from ..errors import EmulatorError
from .firmware import FirmwareConfig, HandFirmware, OutputChunk
from .model import HandModel, KinematicHandConfig, KinematicHandModel

_SPEED_TO_BAUD = {getattr(termios, f"B{b}"): b for b in BAUD_RATES + (57600, 115200, 230400) if hasattr(termios, f"B{b}")}


@dataclass(frozen=True)
class EmulatorConfig:
    """How the emulated line and clock behave."""

    time_scale: float = 1.0             # simulated seconds per wall second (moves only; the line is wall time)
    pace: bool = True                   # transmit at the baud rate
    check_host_baud: bool = True        # a host at another rate sees (and sends) garbage
    rt_cycle_overhead_s: float = 0.008  # hand CPU time per real-time block (chosen: 9600 baud → ≈ 31 Hz, thesis 30–33 Hz)
    command_overhead_s: float = 0.001   # hand CPU time before a supervisory reply
    tick_s: float = 0.005               # model stepping period while something moves (wall)
    link: str | None = None             # also make this symlink to the pty
    seed: int = 0                       # garbage bytes are reproducible
    firmware: FirmwareConfig = field(default_factory=FirmwareConfig)
    model: KinematicHandConfig = field(default_factory=KinematicHandConfig.from_description)

    def __post_init__(self) -> None:
        if not self.time_scale > 0:
            raise EmulatorError("EmulatorConfig.time_scale must be positive")
        if not self.tick_s > 0:
            raise EmulatorError("EmulatorConfig.tick_s must be positive")


class HandEmulator:
    """The emulated hand on a pty (see the module docstring). Use as a context
    manager, or :meth:`start` / :meth:`stop`. All access to :attr:`firmware` and
    :attr:`model` from other threads must hold :attr:`lock`."""

    def __init__(self, config: EmulatorConfig | None = None, model: HandModel | None = None) -> None:
        self.config = config or EmulatorConfig()
        self.model = model or KinematicHandModel(self.config.model)
        self.firmware = HandFirmware(self.model, self.config.firmware)
        self.lock = threading.RLock()
        self._master: int | None = None
        self._slave: int | None = None
        self._port: str | None = None
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = -1, -1
        self._stop = False
        self._unplugged = False
        self._muted = False
        self._garble_reply = 0
        self._garble_echo = 0
        self._prefix_garbage = b""
        self._rng = random.Random(self.config.seed)
        self.bytes_in = 0
        self.bytes_out = 0
        self.error: BaseException | None = None

    # ------------------------------------------------------------ lifecycle
    @property
    def port(self) -> str:
        """The device path to open with pyserial."""
        if self._port is None:
            raise EmulatorError("the emulator is not started")
        return self.config.link or self._port

    @property
    def pty_path(self) -> str:
        if self._port is None:
            raise EmulatorError("the emulator is not started")
        return self._port

    def start(self) -> "HandEmulator":
        if self._thread is not None:
            raise EmulatorError("the emulator is already started")
        self._master, self._slave = os.openpty()
        # Raw mode before anyone opens the slave: no echo by the line
        # discipline, no CR/LF translation (the hand's own echo is the only one).
        tty.setraw(self._slave)
        attrs = termios.tcgetattr(self._slave)
        attrs[4] = attrs[5] = termios.B9600
        termios.tcsetattr(self._slave, termios.TCSANOW, attrs)
        self._port = os.ttyname(self._slave)
        if self.config.link:
            link = Path(self.config.link)
            if link.is_symlink() or link.exists():
                link.unlink()
            link.symlink_to(self._port)
        self._wake_r, self._wake_w = os.pipe()
        self._thread = threading.Thread(target=self._serve, name=f"bhand-emulator-{self._port}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close the pty."""
        self._stop = True
        self._wake()
        if self._thread is not None:
            self._thread.join(5.0)
        self._close_fds()
        if self.config.link:
            try:
                if Path(self.config.link).is_symlink():
                    Path(self.config.link).unlink()
            except OSError:
                pass

    def __enter__(self) -> "HandEmulator":
        return self.start() if self._thread is None else self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _wake(self) -> None:
        if self._wake_w >= 0:
            try:
                os.write(self._wake_w, b"x")
            except OSError:
                pass

    def _close_fds(self) -> None:
        for name in ("_master", "_slave"):
            fd = getattr(self, name)
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
                setattr(self, name, None)
        for name in ("_wake_r", "_wake_w"):
            fd = getattr(self, name)
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
                setattr(self, name, -1)

    # --------------------------------------------------------------- faults
    def unplug(self) -> None:
        """Pull the cable: the pty closes and the driver's next read or write
        fails (EOF / EIO). The emulator cannot be plugged back in."""
        self._unplugged = True
        self._wake()
        if self._thread is not None:
            self._thread.join(5.0)
        self._close_fds()

    def set_mute(self, muted: bool = True) -> None:
        """A hand that never answers: input is swallowed, nothing is sent."""
        with self.lock:
            self._muted = bool(muted)

    def inject_garbage(self, data: bytes, *, before_next_reply: bool = True) -> None:
        """Garbage on the line: before the next reply (between the echo and the
        answer), or at once."""
        with self.lock:
            if before_next_reply:
                self._prefix_garbage += bytes(data)
            else:
                self._write(bytes(data))

    def garble_next_reply(self, count: int = 1) -> None:
        """Replace the data of the next ``count`` replies (all but the prompt) with noise."""
        with self.lock:
            self._garble_reply += count

    def garble_next_echo(self, count: int = 1) -> None:
        """Corrupt the echo of the next ``count`` characters."""
        with self.lock:
            self._garble_echo += count

    def inject_error(self, code: int) -> None:
        """The next command answers ``ERR code``."""
        with self.lock:
            self.firmware.inject_error(code)

    def set_temperature(self, celsius: float) -> None:
        with self.lock:
            self.firmware.temperature_c = float(celsius)

    def set_obstacle(self, finger: int, inner_rad: float | None, outer_rad: float | None = None) -> None:
        """Put an object in finger ``finger``'s way (see :class:`KinematicHandModel`)."""
        with self.lock:
            set_ob = getattr(self.model, "set_obstacle", None)
            if set_ob is None:
                raise EmulatorError(f"{type(self.model).__name__} has no obstacles")
            set_ob(finger, inner_rad, outer_rad)

    # --------------------------------------------------------------- serving
    def _host_baud(self) -> int | None:
        try:
            speed = termios.tcgetattr(self._master)[5]
        except (termios.error, OSError, TypeError):
            return None
        return _SPEED_TO_BAUD.get(speed)

    def _noise(self, n: int) -> bytes:
        # High bytes: never a valid character, a CR or a prompt.
        return bytes(self._rng.randrange(0x80, 0x100) for _ in range(n))

    def _byte_time(self, baud: int) -> float:
        return BITS_PER_BYTE / baud if self.config.pace else 0.0

    def _write(self, data: bytes) -> None:
        if self._master is None or not data:
            return
        try:
            os.write(self._master, data)
            self.bytes_out += len(data)
        except OSError:
            pass  # nobody on the other end

    def _send(self, chunk: OutputChunk) -> None:
        data = chunk.data
        if chunk.kind == "echo" and self._garble_echo:
            n = min(self._garble_echo, len(data))
            self._garble_echo -= n
            data = self._noise(n) + data[n:]
        if chunk.kind == "reply":
            if self._prefix_garbage:
                data = self._prefix_garbage + data
                self._prefix_garbage = b""
            if self._garble_reply and data.endswith(PROMPT) and len(data) > len(PROMPT):
                self._garble_reply -= 1
                body = data[: -len(PROMPT)]
                data = self._noise(len(body)) + PROMPT
        if self.config.check_host_baud:
            host = self._host_baud()
            if host is not None and host != chunk.baud:
                data = self._noise(len(data))
        # The hand works, then the bytes take their time on the wire.
        if chunk.kind == "rt":
            delay = self.config.rt_cycle_overhead_s
        elif chunk.kind == "reply":
            delay = self.config.command_overhead_s
        else:
            delay = 0.0
        delay += len(data) * self._byte_time(chunk.baud)
        if delay > 0:
            time.sleep(delay)
        self._write(data)

    def _serve(self) -> None:
        cfg = self.config
        last = time.monotonic()
        try:
            while not self._stop and not self._unplugged:
                with self.lock:
                    busy = self.firmware.busy
                timeout = cfg.tick_s if busy else 0.1
                try:
                    ready, _, _ = select.select([self._master, self._wake_r], [], [], timeout)
                except (OSError, ValueError):
                    break
                if self._stop or self._unplugged:
                    break
                if self._wake_r in ready:
                    os.read(self._wake_r, 4096)
                data = b""
                if self._master in ready:
                    try:
                        data = os.read(self._master, 4096)
                    except OSError:
                        data = b""   # no host has the port open (EIO): nothing to read
                        time.sleep(0.01)
                if data:
                    self.bytes_in += len(data)
                    with self.lock:
                        hand_baud = self.firmware.baud
                        muted = self._muted
                    # The bytes arrive over the wire at the host's rate.
                    host = self._host_baud() or hand_baud
                    if cfg.pace:
                        time.sleep(len(data) * self._byte_time(host))
                    if cfg.check_host_baud and host != hand_baud:
                        data = self._noise(len(data))
                    if muted:
                        data = b""
                now = time.monotonic()
                with self.lock:
                    self.firmware.advance((now - last) * cfg.time_scale)
                    last = now
                    if data:
                        self.firmware.receive(data)
                    out = self.firmware.take_output()
                    if self._muted:
                        out = []
                    for chunk in out:
                        self._send(chunk)
        except BaseException as e:  # keep the cause for the test that hangs on it
            self.error = e
            raise
