"""How well the arm followed its reference over an episode: the joint error's
RMS and its content in frequency bands.

Issue 15, item 7 names two bands: 5 Hz, where a policy whose action flips
sign every 10 Hz step shakes the arm, and 10 Hz, the step rate, where steps
that each start and end at rest make the reference stop ten times a second.
A band's RMS is its share of the error's (Parseval's theorem on the real FFT
of the error less its mean), so the bands of a signal add up, in squares, to
its variance.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

#: (lo, hi) Hz of the bands reported by default: the 5 Hz chatter and the 10 Hz step rate
BANDS: tuple[tuple[float, float], ...] = ((4.0, 6.0), (9.0, 11.0))


def band_rms(x: np.ndarray, rate_hz: float, band: tuple[float, float]) -> np.ndarray:
    """RMS per column of ``x`` (samples × channels, at ``rate_hz``) of its
    content from ``band[0]`` to ``band[1]`` Hz inclusive, its mean removed."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    n = len(x)
    if n < 2:
        return np.zeros(x.shape[1])
    X = np.fft.rfft(x - x.mean(0), axis=0)
    f = np.fft.rfftfreq(n, 1.0 / rate_hz)
    weight = np.full(len(f), 2.0)          # each bin but DC (and Nyquist) stands for its mirror too
    weight[0] = 1.0
    if n % 2 == 0:
        weight[-1] = 1.0
    m = (f >= band[0]) & (f <= band[1])
    return np.sqrt((weight[m, None] * np.abs(X[m]) ** 2).sum(0)) / n


@dataclass(frozen=True)
class TrackingError:
    """One episode's joint error q − q_des (rad): per joint, its RMS and
    its RMS in each band (``bands[(lo, hi)]``)."""

    rms: np.ndarray
    bands: dict[tuple[float, float], np.ndarray]
    rate_hz: float

    def band(self, lo: float, hi: float) -> np.ndarray:
        return self.bands[(float(lo), float(hi))]


def tracking_error(ticks: Mapping | object, bands: Sequence[tuple[float, float]] = BANDS) -> TrackingError:
    """The joint error of an episode's consecutive controller ticks (a
    ``ControllerTicks``, or anything with ``t``, ``q`` and ``qdes``), at the
    rate of their clock."""
    t, q, qdes = (np.asarray(ticks[k], dtype=np.float64) for k in ("t", "q", "qdes"))
    if len(t) < 2:
        raise ValueError(f"tracking_error needs at least two ticks, got {len(t)}")
    rate = 1.0 / float(np.median(np.diff(t)))
    e = q - qdes
    return TrackingError(rms=np.sqrt((e ** 2).mean(0)),
                         bands={(float(lo), float(hi)): band_rms(e, rate, (lo, hi)) for lo, hi in bands},
                         rate_hz=rate)
