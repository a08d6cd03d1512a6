"""Byte transports under the BH8-262 driver.

The driver talks to a :class:`ByteTransport`; :class:`SerialTransport` is the
one real implementation, over pyserial's ``serial_for_url`` so that a device
path (``/dev/ttyUSB0``, a pty of the emulator) and pyserial's URL handlers
(``socket://host:port`` for a serial-over-TCP server, ``rfc2217://``) work the
same. Every read has a deadline; end-of-file and I/O errors become
:class:`HandConnectionError`, so an unplugged hand is a clear exception rather
than an endless wait.
"""

from __future__ import annotations

import abc
import select
import time

import serial

try:
    import termios
    _IO_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, termios.error)
except ImportError:  # pragma: no cover - not POSIX
    _IO_ERRORS = (serial.SerialException, OSError)

from .errors import HandConnectionError, HandStateError
from .protocol import BAUD_RATES, DEFAULT_BAUD


class ByteTransport(abc.ABC):
    """A full-duplex byte link with timed reads."""

    name: str

    @abc.abstractmethod
    def write(self, data: bytes) -> None: ...

    @abc.abstractmethod
    def read_some(self, max_bytes: int, timeout: float) -> bytes:
        """Up to ``max_bytes`` bytes, waiting at most ``timeout`` s for the first
        one; b"" if none came."""

    @abc.abstractmethod
    def reset_input(self) -> None:
        """Discard anything received and not yet read."""

    @abc.abstractmethod
    def set_baudrate(self, baud: int) -> None: ...

    @property
    @abc.abstractmethod
    def baudrate(self) -> int: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    @property
    @abc.abstractmethod
    def is_open(self) -> bool: ...

    # -- timed helpers, shared by every transport ----------------------------
    def read_exact(self, n: int, timeout: float) -> bytes:
        """Exactly ``n`` bytes, or fewer if ``timeout`` s passed first."""
        deadline = time.monotonic() + timeout
        buf = bytearray()
        while len(buf) < n:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            buf += self.read_some(n - len(buf), remaining)
        return bytes(buf)

    def read_until(self, terminator: bytes, timeout: float, *, max_bytes: int = 65536) -> bytes:
        """Bytes up to and including ``terminator``, or what came before
        ``timeout`` s passed (then not ending in ``terminator``)."""
        deadline = time.monotonic() + timeout
        buf = bytearray()
        while not buf.endswith(terminator) and len(buf) < max_bytes:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            # Read one byte at a time near the terminator so that nothing
            # after it (the next reply) is consumed.
            buf += self.read_some(1, remaining)
        return bytes(buf)

    def drain(self, quiet: float, limit: float) -> bytes:
        """Read until the line has been silent for ``quiet`` s (at most ``limit`` s)."""
        end = time.monotonic() + limit
        buf = bytearray()
        while time.monotonic() < end:
            chunk = self.read_some(4096, min(quiet, max(0.0, end - time.monotonic())))
            if not chunk:
                break
            buf += chunk
        return bytes(buf)


class SerialTransport(ByteTransport):
    """pyserial port (8N1, no flow control)."""

    def __init__(self, port: str, baudrate: int = DEFAULT_BAUD, *, write_timeout: float = 2.0) -> None:
        if baudrate not in BAUD_RATES:
            raise HandConnectionError(f"baud rate {baudrate} is not one the hand accepts {BAUD_RATES}")
        self.name = port
        try:
            self._ser = serial.serial_for_url(
                port, baudrate=baudrate, bytesize=serial.EIGHTBITS, parity=serial.PARITY_NONE,
                stopbits=serial.STOPBITS_ONE, timeout=0.0, write_timeout=write_timeout,
                xonxoff=False, rtscts=False, dsrdtr=False)
        except (serial.SerialException, OSError, ValueError) as e:
            raise HandConnectionError(f"cannot open the hand's serial port {port!r}: {e}") from e
        self._timeout = 0.0
        try:
            self._fd: int | None = self._ser.fileno()
        except (AttributeError, NotImplementedError, serial.SerialException, OSError):
            self._fd = None

    def _port(self) -> serial.SerialBase:
        if not self._ser.is_open:
            raise HandStateError(f"serial port {self.name} is closed")
        return self._ser

    def _lost(self, e: Exception) -> HandConnectionError:
        return HandConnectionError(
            f"serial link to the hand on {self.name} lost (unplugged or powered off?): {e}")

    def write(self, data: bytes) -> None:
        port = self._port()
        try:
            port.write(data)
            port.flush()
        except serial.SerialTimeoutException as e:
            raise self._lost(e) from e
        except _IO_ERRORS as e:
            raise self._lost(e) from e

    def read_some(self, max_bytes: int, timeout: float) -> bytes:
        port = self._port()
        timeout = max(0.0, timeout)
        try:
            if self._fd is not None:
                # Wait with select and keep the port non-blocking: changing
                # pyserial's timeout rewrites the termios settings each time.
                ready, _, _ = select.select([self._fd], [], [], timeout)
                if not ready:
                    return b""
                # Readable but empty is end-of-file: pyserial raises for it.
                return port.read(max(1, min(max_bytes, port.in_waiting or 1)))
            if timeout != self._timeout:       # URL handlers (socket://) have no fd
                port.timeout = timeout
                self._timeout = timeout
            first = port.read(1)
            if not first:
                return b""
            waiting = port.in_waiting
            if waiting and max_bytes > 1:
                return first + port.read(min(waiting, max_bytes - 1))
            return first
        except _IO_ERRORS as e:
            raise self._lost(e) from e

    def reset_input(self) -> None:
        try:
            self._port().reset_input_buffer()
        except _IO_ERRORS as e:
            raise self._lost(e) from e

    def set_baudrate(self, baud: int) -> None:
        if baud not in BAUD_RATES:
            raise HandConnectionError(f"baud rate {baud} is not one the hand accepts {BAUD_RATES}")
        try:
            self._port().baudrate = baud
        except (*_IO_ERRORS, ValueError) as e:
            raise self._lost(e) from e

    @property
    def baudrate(self) -> int:
        return int(self._ser.baudrate)

    def close(self) -> None:
        try:
            self._ser.close()
        except _IO_ERRORS:
            pass  # closing a port whose device vanished

    @property
    def is_open(self) -> bool:
        return bool(self._ser.is_open)
