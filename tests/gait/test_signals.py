"""pipeline.gait.signals: the filter's response, gap filling, extrema and the period estimate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.gait.signals import butterworth2, dominant_period, extrema, fill_gaps, lowpass, runs


def test_lowpass_response_is_the_forward_backward_butterworth():
    rate, fc = 100.0, 6.0
    t = np.arange(4000) / rate
    for f, gain in (
        (0.5, 1.0),
        (fc, 0.5),
        (20.0, 1.0 / (1.0 + (math.tan(math.pi * 20 / rate) / math.tan(math.pi * fc / rate)) ** 4)),
    ):
        x = np.sin(2 * np.pi * f * t + 0.3)
        y = lowpass(x, fc, rate)
        mid = slice(1000, 3000)  # away from the ends
        amp = np.sqrt(2 * np.mean(y[mid] ** 2))
        assert amp == pytest.approx(gain, rel=0.02, abs=2e-4), f
        # zero phase: the output is the input scaled
        if gain > 0.1:
            np.testing.assert_allclose(y[mid], gain * x[mid], atol=0.02)


def test_lowpass_keeps_a_straight_line_and_filters_channels_alike():
    rate = 100.0
    t = np.arange(300) / rate
    line = np.stack([2.0 + 0.7 * t, -1.0 + 0.0 * t], axis=1)
    np.testing.assert_allclose(lowpass(line, 7.0, rate), line, atol=1e-9)  # odd reflection: no edge bend
    x = np.random.default_rng(0).normal(size=(300, 3))
    both = lowpass(x, 7.0, rate)
    for c in range(3):
        np.testing.assert_allclose(both[:, c], lowpass(x[:, c], 7.0, rate), atol=1e-12)


def test_lowpass_runs_on_each_stretch_of_valid_samples():
    x = np.sin(np.arange(200) / 10.0)
    x[90:110] = np.nan
    y = lowpass(x, 5.0, 100.0)
    assert np.isnan(y[90:110]).all() and np.isfinite(y[:90]).all() and np.isfinite(y[110:]).all()
    with pytest.raises(ValueError, match="cutoff"):
        butterworth2(60.0, 100.0)


def test_fill_gaps_interpolates_only_short_interior_gaps():
    x = np.arange(20, dtype=float)
    x[[0, 1]] = np.nan  # at the start: not interior
    x[5:8] = np.nan  # 3 samples
    x[12:17] = np.nan  # 5 samples
    y = fill_gaps(x, 3)
    np.testing.assert_allclose(y[5:8], [5, 6, 7])
    assert np.isnan(y[[0, 1]]).all() and np.isnan(y[12:17]).all()
    assert runs(np.isfinite(y)) == [(2, 12), (17, 20)]


def test_extrema_prominence_and_sub_sample_position():
    t = np.linspace(0, 4 * np.pi, 400)
    x = np.sin(t) + 0.3 * np.sin(3 * t)
    peaks = extrema(x)
    big = [e for e in peaks if e.prominence > 0.5]
    assert len(big) == 2
    for e in big:  # the parabola refines to the true maximum
        fine = np.linspace(t[e.index - 1], t[e.index + 1], 2001)
        true = fine[np.argmax(np.sin(fine) + 0.3 * np.sin(3 * fine))]
        assert np.interp(e.position, np.arange(400), t) == pytest.approx(true, abs=1e-3)  # 3 % of a sample
    lows = extrema(x, minima=True)
    assert all(x[e.index] <= x[e.index - 1] and x[e.index] <= x[e.index + 1] for e in lows)


def test_an_extremum_next_to_the_end_is_judged_by_its_inner_side():
    x = np.array([0.9, 1.0, 0.2, 0.0, 0.5, 0.1])
    (first, second) = extrema(x)
    assert first.index == 1 and first.prominence == pytest.approx(1.0)  # base on the right: 0.0
    assert second.index == 4 and second.prominence == pytest.approx(0.5)  # the data end on the right


def test_dominant_period_finds_the_stride_not_its_harmonics():
    rate = 100.0
    t = np.arange(1000) / rate
    x = np.sin(2 * np.pi * t / 1.1) + 0.6 * np.sin(4 * np.pi * t / 1.1)
    assert dominant_period(x, rate, 0.4, 3.0) == pytest.approx(1.1, abs=0.01)
    assert dominant_period(np.zeros(500), rate, 0.4, 3.0) is None
    assert dominant_period(np.random.default_rng(1).normal(size=500), rate, 0.4, 3.0) is None
