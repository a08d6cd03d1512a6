"""The joint error's RMS and its content per frequency band (issue 15, item 7)."""

from __future__ import annotations

import numpy as np
import pytest

from wam_gad.analysis import band_rms, tracking_error

RATE = 500.0


def _ticks(e: np.ndarray) -> dict:
    t = np.arange(len(e)) / RATE
    return {"t": t, "q": 1.0 + e, "qdes": np.ones_like(e)}


def test_a_sinusoids_band_rms_is_its_amplitude_over_root_two_and_none_elsewhere():
    t = np.arange(1000) / RATE                        # 2 s: whole cycles of 5 and 10 Hz
    e = np.column_stack([0.003 * np.sin(2 * np.pi * 5 * t), 0.001 * np.sin(2 * np.pi * 10 * t + 0.3)])
    err = tracking_error(_ticks(e))
    np.testing.assert_allclose(err.band(4, 6), [0.003 / np.sqrt(2), 0.0], atol=1e-12)
    np.testing.assert_allclose(err.band(9, 11), [0.0, 0.001 / np.sqrt(2)], atol=1e-12)
    np.testing.assert_allclose(err.rms, [0.003, 0.001] / np.sqrt(2), rtol=1e-9)
    assert err.rate_hz == pytest.approx(RATE)


def test_the_bands_of_a_signal_add_up_in_squares_to_its_variance():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(777, 3)) + 0.4               # an odd length, and a mean the bands leave out
    total = sum(band_rms(x, RATE, (lo, lo + 50.0)) ** 2 for lo in np.arange(0.0, 250.0, 50.0))
    # adjacent bands share no bin: the boundaries fall between the bins of 777 samples at 500 Hz
    np.testing.assert_allclose(total, x.var(0), rtol=1e-9)


def test_too_few_ticks_are_refused_with_the_count():
    with pytest.raises(ValueError, match="at least two ticks, got 1"):
        tracking_error(_ticks(np.zeros((1, 4))))
