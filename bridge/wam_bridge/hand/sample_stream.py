"""What both of the hand's real-time sessions share (the serial LOOP,
:mod:`.realtime`, and the BH8-280's CAN loop, :mod:`.can_realtime`): the
samples the loop thread delivers, kept for :meth:`SampleStream.get` and in a
short history, the cycle rate, the loop's error, and the per-motor argument
rule of their setters."""

from __future__ import annotations

import collections
import queue
import time
from typing import Any, Callable, Iterator, Mapping

import numpy as np

from .errors import HandCommandRefused, HandStateError, HandTimeoutError
from .protocol import parse_motors


class SampleStream:
    """Mixin of a real-time session. The session calls :meth:`_init_stream`
    in its constructor and :meth:`_deliver` from its loop thread for every
    sample; it sets ``_running`` while the loop runs and ``error`` when the
    loop ends on a fault."""

    motors: tuple[int, ...]

    def _init_stream(self, queue_size: int, history: int) -> None:
        self._samples: queue.Queue = queue.Queue(queue_size)
        self.history: collections.deque = collections.deque(maxlen=history)
        self.error: BaseException | None = None
        self.cycles = 0          # samples delivered
        self.dropped = 0         # samples pushed out of a full queue nobody read
        self._first_t: float | None = None
        self._last_t: float | None = None
        self._running = False

    @property
    def running(self) -> bool:
        return self._running

    def _deliver(self, sample: Any, on_sample: Callable[[Any], None] | None) -> None:
        """Count, keep and hand out one sample (in the loop thread)."""
        if self._first_t is None:
            self._first_t = sample.t
        self._last_t = sample.t
        self.cycles += 1
        self.history.append(sample)
        try:
            self._samples.put_nowait(sample)
        except queue.Full:
            # A bounded queue nobody reads: keep the newest, count the loss.
            try:
                self._samples.get_nowait()
            except queue.Empty:
                pass
            self._samples.put_nowait(sample)
            self.dropped += 1
        if on_sample is not None:
            on_sample(sample)

    # ------------------------------------------------------------- samples
    def get(self, timeout: float | None = None) -> Any:
        """The next sample (blocks; ``timeout`` None waits as long as the loop
        runs). Raises the loop's error once it has ended on one and no sample
        is left; :class:`HandStateError` if it stopped."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                return self._samples.get(timeout=0.05)
            except queue.Empty:
                pass
            if self.error is not None and self._samples.empty():
                raise self.error          # at once, while the thread still cleans up
            if not self._running and self._samples.empty():
                raise HandStateError("the real-time session has stopped")
            if deadline is not None and time.monotonic() >= deadline:
                raise HandTimeoutError(f"no real-time sample within {timeout} s", timeout=timeout)

    def iter_samples(self, n: int, timeout: float | None = None) -> Iterator[Any]:
        """Yield the next ``n`` samples (each within ``timeout`` s)."""
        for _ in range(n):
            yield self.get(timeout)

    def drain(self) -> list:
        """Every queued sample, without waiting."""
        out = []
        while True:
            try:
                out.append(self._samples.get_nowait())
            except queue.Empty:
                return out

    @property
    def rate_hz(self) -> float:
        """Mean cycle rate so far."""
        if self.cycles < 2 or self._first_t is None or self._last_t is None or self._last_t <= self._first_t:
            return 0.0
        return (self.cycles - 1) / (self._last_t - self._first_t)

    def _raise_if_failed(self) -> None:
        if self.error is not None:
            raise self.error

    # ------------------------------------------------------------ commands
    def _per_motor(self, value, what: str) -> dict[int, Any]:
        """A setter's argument as {motor: value}: a mapping over some loop
        motors (motor numbers as keys), one number for all,
        or one value per loop motor in order. Values are passed on as given
        (each setter checks its own range and type)."""
        if isinstance(value, Mapping):
            parse_motors(list(value))             # motor numbers only; names a bad key
            bad = [m for m in value if m not in self.motors]
            if bad:
                raise HandCommandRefused(f"{what} for motors {bad}, which are not in this loop {self.motors}")
            return dict(value)
        if np.isscalar(value):
            return {m: value for m in self.motors}
        seq = list(value)
        if len(seq) != len(self.motors):
            raise HandCommandRefused(f"{len(seq)} {what} values for the loop motors {self.motors}")
        return dict(zip(self.motors, seq))
