"""The camera's clock mapped to this host's (issue 15 item 6, thesis §4.1's
camera synchronisation), on synthetic streams whose truth is known: a
camera clock with its own offset and drift, Motive's latency between
mid-exposure and transmission, and a network delay that is never negative."""

from __future__ import annotations

import numpy as np
import pytest

from wam_bridge.clock_map import ClockMap, ClockMapConfig

FREQ = 10_000_000          # ticks/s (Motive reports its QueryPerformanceFrequency)


def _stream(seconds: float, *, drift_ppm: float, offset_s: float, latency_s: float, delays: np.ndarray,
            rate_hz: float = 100.0):
    """(mid-exposure ticks, transmit ticks, arrival s, true host mid-exposure s) per frame.
    The camera's clock runs (1 + drift) slower than the host's: host = offset + (1 + drift) · camera."""
    n = int(seconds * rate_hz)
    host_mid = 100.0 + np.arange(n) / rate_hz                  # when each exposure really was, host clock
    cam = lambda host: (host - offset_s) / (1.0 + 1e-6 * drift_ppm)   # noqa: E731
    mid = np.round(cam(host_mid) * FREQ).astype(np.int64)
    transmit = np.round(cam(host_mid + latency_s) * FREQ).astype(np.int64)
    arrival = host_mid + latency_s + delays[:n]
    return mid, transmit, arrival, host_mid


def _errors(clock: ClockMap, mid, transmit, arrival, host_mid, settle: int = 200) -> np.ndarray:
    err = []
    for k in range(len(mid)):
        clock.add(int(transmit[k]), float(arrival[k]))
        if k >= settle:
            err.append(clock.to_host(int(mid[k])) - host_mid[k])
    return np.abs(np.asarray(err))


@pytest.mark.parametrize("drift_ppm", [-80.0, 0.0, 150.0])
def test_offset_drift_and_latency_are_recovered_within_a_millisecond(drift_ppm):
    """Over 5 minutes at 100 Hz, 150 ppm is 45 ms: unmodelled, the mapping
    would be that far off by the end. Delays: 0.2 ms plus an exponential of
    mean 0.5 ms, and one frame in twenty 5-15 ms late (a busy host)."""
    rng = np.random.default_rng(0)
    n = 300 * 100
    delays = 0.0002 + rng.exponential(0.0005, n)
    spikes = rng.random(n) < 0.05
    delays[spikes] += rng.uniform(0.005, 0.015, spikes.sum())
    s = _stream(300, drift_ppm=drift_ppm, offset_s=-4321.25, latency_s=0.0083, delays=delays)
    clock = ClockMap(FREQ)
    err = _errors(clock, *s)
    assert err.max() < 1e-3, err.max()
    assert np.median(err) < 0.5e-3
    assert clock.drift_ppm == pytest.approx(drift_ppm, abs=2.0)


def test_before_the_first_block_the_least_offset_seen_is_used():
    clock = ClockMap(FREQ, ClockMapConfig(block=10))
    with pytest.raises(ValueError, match="no packet yet"):
        clock.to_host(0)
    clock.add(5 * FREQ, 12.010)          # 10 ms late
    clock.add(6 * FREQ, 13.001)          # 1 ms late: the better one
    assert not clock.ready
    assert clock.to_host(7 * FREQ) == pytest.approx(14.001)
    assert clock.drift_ppm == 0.0


def test_a_gap_in_the_stream_changes_nothing():
    """A dropout of 20 s (the cameras occluded, Motive paused) leaves the
    mapping what it was: the fit is over camera time, not frame counts."""
    rng = np.random.default_rng(1)
    delays = 0.0002 + rng.exponential(0.0003, 12000)
    mid, transmit, arrival, host_mid = _stream(120, drift_ppm=60.0, offset_s=7.5, latency_s=0.005, delays=delays)
    keep = (host_mid < 130) | (host_mid > 150)
    err = _errors(ClockMap(FREQ), mid[keep], transmit[keep], arrival[keep], host_mid[keep])
    assert err.max() < 1e-3


def test_a_stalled_receiver_does_not_pull_the_mapping_up():
    """The receiving thread stalls for 1 s (the GIL, a collection): a
    hundred frames arrive together at its end, up to 1 s late, filling ten
    whole blocks. They lie far above the envelope, and the mapping stays
    within a millisecond for the frames after."""
    rng = np.random.default_rng(2)
    delays = 0.0002 + rng.exponential(0.0003, 20000)
    mid, transmit, arrival, host_mid = _stream(200, drift_ppm=40.0, offset_s=3.0, latency_s=0.006, delays=delays)
    stall = (host_mid >= 150) & (host_mid < 151)
    arrival = np.where(stall, 151.0 + 0.006, arrival)
    clock = ClockMap(FREQ)
    err = _errors(clock, mid, transmit, arrival, host_mid)
    after = host_mid[200:] > 152
    assert err[after].max() < 1e-3, err[after].max()


def test_bad_settings_are_refused_with_the_accepted_range():
    with pytest.raises(ValueError, match="frequency_hz must be > 0"):
        ClockMap(0)
    with pytest.raises(ValueError, match="block must be >= 1 packet"):
        ClockMapConfig(block=0)
