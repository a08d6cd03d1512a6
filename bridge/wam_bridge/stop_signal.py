"""SIGTERM and SIGINT as an event a command's foreground loop waits on, so a
long-running command (a monitor, an emulator) stops cleanly and restores the
handlers it replaced."""

from __future__ import annotations

import signal
import threading


class StopSignal:
    """SIGTERM and SIGINT set a flag the foreground loop polls."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self._old = {}

    def __enter__(self) -> threading.Event:
        for sig in (signal.SIGTERM, signal.SIGINT):
            self._old[sig] = signal.signal(sig, lambda *_: self.event.set())
        return self.event

    def __exit__(self, *exc) -> None:
        for sig, h in self._old.items():
            signal.signal(sig, h)
