"""The lifecycle the emulators and the lab's physics share: their work runs
in one daemon thread, started by :meth:`BackgroundService.start`
(idempotent), stopped by :meth:`BackgroundService.stop` (sets ``_stop``,
then joins), and they are context managers."""

from __future__ import annotations

import threading
from typing import TypeVar

S = TypeVar("S", bound="BackgroundService")


class BackgroundService:
    """Subclasses call :meth:`_init_service` in ``__init__`` and implement
    :meth:`_serve`, which runs until ``self._stop`` is set."""

    _thread_name = "service"
    _join_timeout_s = 5.0

    def _init_service(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _serve(self) -> None:
        raise NotImplementedError

    def start(self: S) -> S:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._serve, name=self._thread_name, daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self._join_timeout_s)
            self._thread = None

    def __enter__(self: S) -> S:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
