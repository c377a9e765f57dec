"""Signal helpers of the gait stage (numpy only): gap filling, zero-phase low-pass, extrema, period.

All functions take time along axis 0: ``x (F,)`` or ``(F, N)`` (N channels), NaN
where a sample is missing.  Nothing here knows about markers or events.

* :func:`fill_gaps` -- linear interpolation across runs of at most ``max_gap``
  missing samples with valid samples on both sides; longer gaps stay NaN.
* :func:`lowpass` -- 2nd-order Butterworth (bilinear transform with pre-warping),
  forwards and backwards (zero phase, 4th-order magnitude response, as in Winter
  2009 section 3.4) on each run of valid samples, edges padded by odd reflection
  like SciPy's ``filtfilt``; done as one multiplication by ``|H|^2`` in the
  frequency domain, vectorised over channels.
* :func:`extrema` -- local maxima (or minima) with their topographic prominence
  and a parabolic sub-sample position.
* :func:`dominant_period` -- the stride period from the autocorrelation.

Winter DA (2009) *Biomechanics and Motor Control of Human Movement*, 4th ed., Wiley.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["fill_gaps", "lowpass", "butterworth2", "Extremum", "extrema", "dominant_period", "runs"]


def runs(valid: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` half-open runs where the bool vector ``valid (F,)`` is True."""
    v = np.concatenate([[False], np.asarray(valid, dtype=bool), [False]])
    d = np.diff(v.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def fill_gaps(x: np.ndarray, max_gap: int) -> np.ndarray:
    """``x`` with interior NaN runs of at most ``max_gap`` samples linearly interpolated (per column)."""
    y = np.array(x, dtype=np.float64, copy=True)
    flat = y.reshape(y.shape[0], -1)
    idx = np.arange(flat.shape[0])
    for c in range(flat.shape[1]):
        col = flat[:, c]
        ok = np.isfinite(col)
        if ok.all() or not ok.any():
            continue
        for a, b in runs(~ok):
            if a == 0 or b == len(col) or b - a > max_gap:
                continue
            col[a:b] = np.interp(idx[a:b], [a - 1, b], [col[a - 1], col[b]])
    return y


def butterworth2(cutoff_hz: float, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """``(b, a)`` of a 2nd-order low-pass Butterworth at ``cutoff_hz`` for sampling ``rate`` (Hz)
    (bilinear transform, pre-warped)."""
    if not 0 < cutoff_hz < rate / 2:
        raise ValueError(f"cutoff {cutoff_hz} Hz must lie in (0, {rate / 2}) for {rate} Hz data")
    w = math.tan(math.pi * cutoff_hz / rate)  # pre-warped analogue frequency
    k = 1.0 + math.sqrt(2.0) * w + w * w
    b = np.array([w * w, 2 * w * w, w * w]) / k
    a = np.array([1.0, 2.0 * (w * w - 1.0) / k, (1.0 - math.sqrt(2.0) * w + w * w) / k])
    return b, a


def _gain2(b: np.ndarray, a: np.ndarray, n: int) -> np.ndarray:
    """``|H(e^jw)|^2`` of the filter at the ``n // 2 + 1`` rfft frequencies of length ``n``."""
    z = np.exp(-1j * np.pi * np.arange(n // 2 + 1) / (n / 2))
    h = (b[0] + b[1] * z + b[2] * z * z) / (a[0] + a[1] * z + a[2] * z * z)
    return np.abs(h) ** 2


def _zero_phase(x: np.ndarray, b: np.ndarray, a: np.ndarray, pad: int) -> np.ndarray:
    """Forward-backward filtering of ``x (n, N)`` as one multiplication by ``|H|^2`` in the
    frequency domain, the ends extended by odd reflection (``pad`` samples) as filtfilt does."""
    n = x.shape[0]
    if n < 3:
        return x.copy()
    p = min(pad, n - 1)
    ext = np.concatenate([2 * x[:1] - x[p:0:-1], x, 2 * x[-1:] - x[-2 : -p - 2 : -1]])
    m = ext.shape[0]
    size = 1 << int(math.ceil(math.log2(2 * m)))  # zero-padded: no wrap-around between the ends
    # the line through both ends passes a zero-phase low-pass unchanged; removing it makes the
    # rest start and end at zero, so the zero padding adds no step
    u = np.linspace(0.0, 1.0, m)[:, None]
    line = ext[:1] + u * (ext[-1:] - ext[:1])
    f = np.fft.rfft(ext - line, size, axis=0) * _gain2(b, a, size)[:, None]
    return np.fft.irfft(f, size, axis=0)[p : p + n] + line[p : p + n]


def lowpass(x: np.ndarray, cutoff_hz: float, rate: float) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth of ``x (F,)`` or ``(F, N)`` on each run of valid rows.

    Magnitude ``|H|^2`` (the forward-backward response: -6 dB at the cut-off), no phase
    shift; applied in the frequency domain (``O(F log F)``, vectorised over channels) with
    the ends padded by odd reflection over ``3 / cutoff`` seconds.
    """
    b, a = butterworth2(cutoff_hz, rate)
    pad = int(math.ceil(3.0 * rate / cutoff_hz))
    y = np.array(x, dtype=np.float64, copy=True)
    flat = y.reshape(y.shape[0], -1)
    valid = np.asarray(np.isfinite(flat).all(axis=1))
    for s, e in runs(valid):
        flat[s:e] = _zero_phase(flat[s:e], b, a, pad)
    return y


@dataclass(frozen=True)
class Extremum:
    """A local extremum: sample ``index``, sub-sample ``position`` (index + parabolic offset),
    ``value`` and topographic ``prominence`` (>= 0, in the signal's unit)."""

    index: int
    position: float
    value: float
    prominence: float


def extrema(x: np.ndarray, *, minima: bool = False) -> list[Extremum]:
    """Local maxima (``minima=False``) or minima of ``x (F,)`` away from NaN and the ends.

    A plateau counts once (its middle).  Prominence: height above the higher of the
    two lowest points reached before meeting a higher peak on either side, the usual
    topographic definition; where the data end (a NaN or the end of the signal)
    before a higher peak on one side, that side's base is unknown and the other
    side's is used (an extremum near the start of a trial is not lost).
    """
    s = -np.asarray(x, dtype=np.float64) if minima else np.asarray(x, dtype=np.float64)
    n = s.size
    out: list[Extremum] = []
    if n < 3:
        return out
    with np.errstate(invalid="ignore"):
        rising = np.flatnonzero((s[1:-1] > s[:-2]) & (s[1:-1] >= s[2:])) + 1  # candidates only
    for i in rising.tolist():
        c = s[i]
        j = i + 1
        while j < n and s[j] == c:
            j += 1
        if j >= n or not np.isfinite(s[j]) or not s[j] < c:
            continue
        lo_left, k = c, i - 1
        while k >= 0 and np.isfinite(s[k]) and s[k] <= c:
            lo_left = min(lo_left, s[k])
            k -= 1
        open_left = k < 0 or not np.isfinite(s[k])
        lo_right, k = c, j
        while k < n and np.isfinite(s[k]) and s[k] <= c:
            lo_right = min(lo_right, s[k])
            k += 1
        open_right = k >= n or not np.isfinite(s[k])
        if open_left and not open_right:
            prom = c - lo_right  # the data stop before the left base: judge by the right one
        elif open_right and not open_left:
            prom = c - lo_left
        elif open_left and open_right:
            prom = c - min(lo_left, lo_right)
        else:
            prom = c - max(lo_left, lo_right)
        den = s[i - 1] - 2 * c + s[j]
        off = 0.5 * (s[i - 1] - s[j]) / den if j == i + 1 and den != 0 else (j - 1 - i) / 2
        off = float(np.clip(off, -0.5, 0.5)) if j == i + 1 else off
        out.append(Extremum(i, i + off, float(x[i]), float(prom)))
    return out


def dominant_period(x: np.ndarray, rate: float, lo_s: float, hi_s: float) -> float | None:
    """Period (s) of the strongest repetition of ``x (F,)`` in ``[lo_s, hi_s]``, or None.

    Autocorrelation of the longest run of valid samples (de-meaned); the first
    lag in the range that is a local maximum with correlation >= 0.3 and at least
    0.8 x the best one in the range wins (the fundamental, not a multiple).
    """
    valid = np.isfinite(x)
    rs = runs(valid)
    if not rs:
        return None
    s, e = max(rs, key=lambda r: r[1] - r[0])
    seg = np.asarray(x[s:e], dtype=np.float64)
    seg = seg - seg.mean()
    n = seg.size
    lo, hi = max(1, int(lo_s * rate)), min(n - 2, int(math.ceil(hi_s * rate)))
    if hi <= lo + 1 or not np.any(seg):
        return None
    f = np.fft.rfft(seg, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[:n]
    ac = ac / ac[0]
    # unbiased: each lag averages n - lag products
    ac = ac * n / np.maximum(n - np.arange(n), 1)
    cand = [k for k in range(lo, hi + 1) if ac[k] >= ac[k - 1] and ac[k] >= ac[k + 1] and ac[k] >= 0.3]
    if not cand:
        return None
    best = max(ac[k] for k in cand)
    k = next(k for k in cand if ac[k] >= 0.8 * best)
    den = ac[k - 1] - 2 * ac[k] + ac[k + 1]
    off = 0.5 * (ac[k - 1] - ac[k + 1]) / den if den != 0 else 0.0
    return float((k + np.clip(off, -0.5, 0.5)) / rate)
