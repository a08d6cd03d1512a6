"""Another machine's clock on this host's: when something the lab stamped
happened, on ``time.monotonic()`` (thesis §4.1, camera synchronisation;
issue 15). Two clocks are mapped so: Motive's (the cameras' mid-exposure,
:mod:`wam_bridge.tracking.natnet`) and wamd's (its ticks,
:class:`wam_bridge.arm.WamdArm`); through this host's, a tracked pose is
matched to the tick at which it was seen.

NatNet 3+ frames carry three stamps of Motive's high-resolution clock
(SERVERINFO's ``HighResClockFrequency`` ticks per second): the cameras'
mid-exposure, the data's reception by Motive and its transmission, so
Motive's own latency is known exactly; wamd stamps each tick's feedback on
its CLOCK_MONOTONIC. What is not known is how the remote clock maps to this
host's: an offset, and a rate that differs by the two crystals' drift (tens
of ppm: a millisecond every tens of seconds). Each packet's arrival here is
its stamp plus the network's delay, which is never negative and on a LAN
often close to its minimum, so

    arrival - stamp_s = offset + (rate - 1) · stamp_s + delay,  delay >= 0

and the lower envelope of the left side over the remote time is the line
``offset + (rate - 1) · t``. :class:`ClockMap` keeps a sliding window of
blocks of packets, takes the least of each block (the one that met the least
delay), and fits that line through the blocks' minima by least squares,
twice more through the lower half of them (so whole blocks delayed by a
stalled receiver, far above the envelope, do not pull it up);
``to_host(ticks)`` then maps any stamp (a mid-exposure) to this host's clock.
Its error is the blocks' typical least delay (a fraction of a millisecond on
loopback or a LAN), which no one-way measurement can remove.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass
class ClockMapConfig:
    """How much of the stream the mapping is fitted to."""

    window_s: float = 60.0      # remote seconds of packets kept
    block: int = 10             # packets per block (0.1 s of NatNet at 100 Hz): the least delay of each is taken

    def __post_init__(self) -> None:
        if not self.window_s > 0:
            raise ValueError(f"window_s must be > 0 s, got {self.window_s!r}")
        if not self.block >= 1:
            raise ValueError(f"block must be >= 1 packet, got {self.block!r}")


class ClockMap:
    """Maps a remote clock (``frequency_hz`` ticks per second) to this host's
    ``time.monotonic()``, fitted online to each packet's send stamp and
    arrival (see the module docstring). Not thread-safe."""

    def __init__(self, frequency_hz: float, config: ClockMapConfig | None = None):
        if not frequency_hz > 0:
            raise ValueError(f"frequency_hz must be > 0 ticks/s, got {frequency_hz!r}")
        self.frequency = float(frequency_hz)
        self.config = config or ClockMapConfig()
        self._t0: int | None = None              # ticks: the first stamp (keeps the fit well scaled)
        self._minima: deque[tuple[float, float]] = deque()   # per block: (remote s since t0, least arrival - remote)
        self._block: list[tuple[float, float]] = []
        self._offset = 0.0                       # host s at t0
        self._skew = 0.0                         # rate - 1
        self.packets = 0

    def add(self, sent_ticks: int, arrival_s: float) -> None:
        """One packet: its send stamp (remote ticks) and when it arrived here (monotonic s)."""
        if self._t0 is None:
            self._t0 = int(sent_ticks)
        t = (int(sent_ticks) - self._t0) / self.frequency
        self._block.append((t, float(arrival_s) - t))
        self.packets += 1
        if self.packets == 1:
            self._offset = float(arrival_s)
        if len(self._block) >= self.config.block:
            self._minima.append(min(self._block, key=lambda p: p[1]))
            self._block.clear()
            while self._minima and self._minima[-1][0] - self._minima[0][0] > self.config.window_s:
                self._minima.popleft()
            self._fit()
        elif len(self._minima) < 2:
            # too few blocks for a rate yet: the least offset seen so far, at rate 1
            self._offset = min(d for _, d in (*self._minima, *self._block))

    def _fit(self) -> None:
        pts = np.asarray(self._minima)
        if len(pts) < 2 or np.ptp(pts[:, 0]) <= 0:
            self._offset, self._skew = float(pts[:, 1].min()), 0.0
            return
        for _ in range(3):
            skew, offset = np.polyfit(pts[:, 0], pts[:, 1], 1)
            resid = pts[:, 1] - (offset + skew * pts[:, 0])
            lower = pts[resid <= np.median(resid)]
            if len(lower) < 2 or np.ptp(lower[:, 0]) <= 0:
                break
            pts = lower
        self._offset, self._skew = float(offset), float(skew)

    @property
    def ready(self) -> bool:
        """At least one block is in: the mapping uses a least delay, not a single packet's."""
        return bool(self._minima)

    @property
    def drift_ppm(self) -> float:
        """How much faster this host's clock runs than the remote one, in ppm."""
        return 1e6 * self._skew

    def to_host(self, ticks: int) -> float:
        """A stamp of the remote clock (e.g. a mid-exposure) on this host's
        ``time.monotonic()`` (s). Before the first packet, raises ValueError."""
        if self._t0 is None:
            raise ValueError("no packet yet: the remote clock is not mapped")
        t = (int(ticks) - self._t0) / self.frequency
        return self._offset + (1.0 + self._skew) * t
