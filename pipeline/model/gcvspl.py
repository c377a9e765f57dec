"""Woltring's GCVSPL (1986) as OpenSim's GCVSpline uses it, in numpy.

OpenSim 4.x ``GCVSpline::createSimTKFunction`` fits its knots with
``SimTK::SplineFitter::fitFromErrorVariance(degree, x, y, error_variance)`` (GCVSPL
mode 3) or, for a negative error variance, ``fitFromGCV`` (mode 2), always with unit
weights, and evaluates with ``SPLDER``.  This module follows Simbody's f2c
translation of the Fortran (``SimTKmath/Geometry/src/gcvspl.cpp``) routine by routine
(BASIS, PREP, SPLC, BANDET, BANSOL, TRINV, SPLDER, SEARCH) with the same 1-based
band storage, so the fitted coefficients are OpenSim's to rounding.

Reference: H. J. Woltring, "A FORTRAN package for generalized, cross-validatory spline
smoothing and differentiation", Advances in Engineering Software 8(2):104-113, 1986.

:func:`fit` returns the coefficient vector ``c (n,)`` of the natural spline of degree
``2m - 1``; :func:`splder` evaluates it or a derivative at one point; :func:`pieces`
converts the spline into polynomial pieces for the batched evaluator in
:mod:`.functions` (one piece per knot interval plus the two extrapolation pieces,
each as Taylor coefficients about a point of the piece).
"""

from __future__ import annotations

import math
from bisect import bisect_right

import numpy as np

__all__ = ["fit", "splder", "pieces"]

_EPS = 1e-15  # SPLC's relative p bounds (c_b6 in the f2c source)
_GOLD = 1.618033983


class _Band:
    """A 1-based band matrix ``A(lo:hi, 1:n)`` (Fortran layout, column = knot)."""

    def __init__(self, lo: int, hi: int, n: int) -> None:
        self.lo = lo
        self.a = np.zeros((hi - lo + 1, n + 1))

    def __getitem__(self, ij):
        return self.a[ij[0] - self.lo, ij[1]]

    def __setitem__(self, ij, v) -> None:
        self.a[ij[0] - self.lo, ij[1]] = v


def _basis(m: int, n: int, x) -> tuple[_Band, float]:
    b = _Band(1 - m, m - 1, n)
    if m == 1:
        for i in range(1, n + 1):
            b[0, i] = 1.0
        return b, 1.0
    mm1, mp1, m2 = m - 1, m + 1, 2 * m
    q = {j: 0.0 for j in range(-mm1, m + 1)}
    for l in range(1, n + 1):
        for j in range(-mm1, m + 1):
            q[j] = 0.0
        q[mm1] = 1.0
        if l != 1 and l != n:
            q[mm1] = 1.0 / (x[l + 1] - x[l - 1])
        arg = x[l]
        for i in range(3, m2 + 1):
            ir = mp1 - i
            v = q[ir]
            if l < i:
                for j in range(l + 1, i + 1):
                    u = v
                    v = q[ir + 1]
                    q[ir] = u + (x[j] - arg) * v
                    ir += 1
            j1 = max(l - i + 1, 1)
            j2 = min(l - 1, n - i)
            if j1 <= j2:
                if i < m2:
                    for j in range(j1, j2 + 1):
                        y = x[i + j]
                        u = v
                        v = q[ir + 1]
                        q[ir] = u + (v - u) * (y - arg) / (y - x[j])
                        ir += 1
                else:
                    for j in range(j1, j2 + 1):
                        u = v
                        v = q[ir + 1]
                        q[ir] = (arg - x[j]) * u + (x[i + j] - arg) * v
                        ir += 1
            nmip1 = n - i + 1
            if nmip1 < l:
                for j in range(nmip1, l):
                    u = v
                    v = q[ir + 1]
                    q[ir] = (arg - x[j]) * u + v
                    ir += 1
        for j in range(-mm1, mm1 + 1):
            b[j, l] = q[j]
    for i in range(1, mm1 + 1):
        for k in range(i, mm1 + 1):
            b[-k, i] = 0.0
            b[k, n + 1 - i] = 0.0
    bl = 0.0
    for i in range(1, n + 1):  # summed in Fortran order: the search below is sensitive to rounding
        for k in range(-mm1, mm1 + 1):
            bl += abs(b[k, i])
    bl /= n
    return b, bl


def _prep(m: int, n: int, x, w) -> tuple[_Band, float]:
    m2, mp1 = 2 * m, m + 1
    m2m1, m2p1, nm = m2 - 1, m2 + 1, n - m
    we = np.zeros(m2p1 * n + 1)  # flat 1-based WE(-M:M, N)
    f1 = -1.0
    if m != 1:
        for i in range(2, m + 1):
            f1 = -f1 * i
        for i in range(mp1, m2m1 + 1):
            f1 *= i
    i1, i2, jm = 1, m, mp1
    for j in range(1, n + 1):
        inc = m2p1
        if j > nm:
            f1 = -f1
            f = f1
        elif j < mp1:
            inc = 1
            f = f1
        else:
            f = f1 * (x[j + m] - x[j - m])
        if j > mp1:
            i1 += 1
        if i2 < n:
            i2 += 1
        jj = jm
        ff = f
        y = x[i1]
        i1p1 = i1 + 1
        for i in range(i1p1, i2 + 1):
            ff /= y - x[i]
        we[jj] = ff
        jj += m2
        i2m1 = i2 - 1
        if i1p1 <= i2m1:
            for l in range(i1p1, i2m1 + 1):
                ff = f
                y = x[l]
                for i in range(i1, l):
                    ff /= y - x[i]
                for i in range(l + 1, i2 + 1):
                    ff /= y - x[i]
                we[jj] = ff
                jj += m2
        ff = f
        y = x[i2]
        for i in range(i1, i2m1 + 1):
            ff /= y - x[i]
        we[jj] = ff
        jj += m2
        jm += inc
    kl, n2m = 1, m2p1 * n + 1
    for i in range(1, m + 1):
        ku = kl + m - i
        for k in range(kl, ku + 1):
            we[k] = 0.0
            we[n2m - k] = 0.0
        kl += m2p1
    el = 0.0
    jj = 0
    for i in range(1, n + 1):
        for _ in range(m2p1):
            jj += 1
            we[jj] /= w[i]
            el += abs(we[jj])
    el /= n
    band = _Band(-m, m, n)
    band.a[:, 1:] = we[1:].reshape(n, m2p1).T
    return band, el


def _bandet(e: _Band, m: int, n: int) -> None:
    for i in range(1, n + 1):
        di = e[0, i]
        mi = min(m, i - 1)
        if mi >= 1:
            for k in range(1, mi + 1):
                di -= e[-k, i] * e[k, i - k]
            e[0, i] = di
        lm = min(m, n - i)
        for l in range(1, lm + 1):
            dl = e[-l, i + l]
            km = min(m - l, i - 1)
            if km >= 1:
                du = e[l, i]
                for k in range(1, km + 1):
                    du -= e[-k, i] * e[l + k, i - k]
                    dl -= e[-l - k, l + i] * e[k, i - k]
                e[l, i] = du
            e[-l, i + l] = dl / di


def _bansol(e: _Band, y, m: int, n: int) -> np.ndarray:
    c = np.zeros(n + 1)
    c[1] = y[1]
    for i in range(2, n + 1):
        d = y[i]
        for l in range(1, min(m, i - 1) + 1):
            d -= e[-l, i] * c[i - l]
        c[i] = d
    c[n] /= e[0, n]
    for i in range(n - 1, 0, -1):
        d = c[i]
        for l in range(1, min(m, n - i) + 1):
            d -= e[l, i] * c[i + l]
        c[i] = d / e[0, i]
    return c


def _trinv(b: _Band, e: _Band, m: int, n: int) -> float:
    e[0, n] = 1.0 / e[0, n]
    for i in range(n - 1, 0, -1):
        mi = min(m, n - i)
        dd = 1.0 / e[0, i]
        for k in range(1, mi + 1):
            e[k, n] = e[k, i] * dd
            e[-k, 1] = e[-k, k + i]
        dd += dd
        for j in range(mi, 0, -1):
            du = 0.0
            dl = 0.0
            for k in range(1, mi + 1):
                du -= e[k, n] * e[j - k, i + k]
                dl -= e[-k, 1] * e[k - j, i + j]
            e[j, i] = du
            e[-j, j + i] = dl
            dd -= e[j, n] * dl + e[-j, 1] * du
        e[0, i] = dd * 0.5
    dd = 0.0
    for i in range(1, n + 1):
        for k in range(-min(m, i - 1), min(m, n - i) + 1):
            dd += b[k, i] * e[-k, k + i]
    for k in range(1, m + 1):
        e[k, n] = 0.0
        e[-k, 1] = 0.0
    return dd


class _Fitter:
    def __init__(self, x, y, m: int, mode: int, val: float) -> None:
        self.n = len(x)
        self.m, self.mode, self.val = m, mode, val
        self.x = np.concatenate([[0.0], np.asarray(x, dtype=np.float64)])
        self.y = np.concatenate([[0.0], np.asarray(y, dtype=np.float64)])
        self.wx = np.ones(self.n + 1)
        self.b, r1 = _basis(m, self.n, self.x)
        self.we, el = _prep(m, self.n, self.x, self.wx)
        self.el = el / r1
        self.stat = [0.0] * 7
        self.c = np.zeros(self.n + 1)

    def splc(self, p: float) -> float:
        m, n, el, stat = self.m, self.n, self.el, self.stat
        dp = p
        stat[4] = p
        pel = p * el
        if pel < _EPS:
            dp = _EPS / el
            stat[4] = 0.0
        if pel * _EPS > 1.0:
            dp = 1.0 / (el * _EPS)
            stat[4] = dp
        bwe = _Band(-m, m, n)
        for i in range(1, n + 1):
            for l in range(-min(m, i - 1), min(m, n - i) + 1):
                if abs(l) == m:
                    bwe[l, i] = dp * self.we[l, i]
                else:
                    bwe[l, i] = self.b[l, i] + dp * self.we[l, i]
        _bandet(bwe, m, n)
        self.c = _bansol(bwe, self.y, m, n)
        stat[3] = _trinv(self.we, bwe, m, n) * dp
        trn = stat[3] / n
        esn = 0.0
        for i in range(1, n + 1):
            dt = -self.y[i]
            for l in range(-min(m - 1, i - 1), min(m - 1, n - i) + 1):
                dt += self.b[l, i] * self.c[i + l]
            esn += dt * dt * self.wx[i]
        esn /= n
        stat[6] = esn / trn
        stat[1] = stat[6] / trn
        stat[2] = esn
        if abs(self.mode) != 3:
            stat[5] = stat[6] - esn
            if abs(self.mode) == 1:
                return 0.0
            if abs(self.mode) == 2:
                return stat[1]
            return abs(stat[3] - self.val)
        stat[5] = esn - self.val * (trn * 2.0 - 1.0)
        return stat[5]

    def run(self) -> np.ndarray:
        """GCVSPL's search for the smoothing parameter (labels as in the source)."""
        splc, stat = self.splc, self.stat
        if abs(self.mode) == 1:
            r1 = self.val
        else:
            r1 = 1.0 / self.el
            r2 = r1 * 2.0
            gf2 = splc(r2)
            done = False
            while True:  # L40
                gf1 = splc(r1)
                if gf1 > gf2:
                    break
                if stat[4] <= 0.0:
                    done = True
                    break
                r2, gf2 = r1, gf1
                r1 /= 2.0
            if not done:
                r3 = r2 * 2.0  # L50
                while True:  # L60
                    gf3 = splc(r3)
                    if gf3 > gf2:
                        break
                    if stat[4] >= 999999999999999.88:
                        done = True
                        break
                    r2, gf2 = r3, gf3
                    r3 *= 2.0
            if not done:
                r2, gf2 = r3, gf3  # L70
                alpha = (r2 - r1) / _GOLD
                r4 = r1 + alpha
                r3 = r2 - alpha
                gf3 = splc(r3)
                gf4 = splc(r4)
                while True:  # L80
                    if gf3 <= gf4:
                        r2, gf2 = r4, gf4
                        err = (r2 - r1) / (r1 + r2)
                        if err * err + 1.0 == 1.0 or err <= 1e-6:
                            break
                        r4, gf4 = r3, gf3
                        alpha /= _GOLD
                        r3 = r2 - alpha
                        gf3 = splc(r3)
                    else:
                        r1, gf1 = r3, gf3
                        err = (r2 - r1) / (r1 + r2)
                        if err * err + 1.0 == 1.0 or err <= 1e-6:
                            break
                        r3, gf3 = r4, gf4
                        alpha /= _GOLD
                        r4 = r1 + alpha
                        gf4 = splc(r4)
                r1 = (r1 + r2) * 0.5  # L90
        splc(r1)  # L100
        return self.c[1:].copy()


def fit(x, y, degree: int, error_variance: float = 0.0) -> np.ndarray:
    """Coefficients of OpenSim's GCVSpline fit: ``x, y (n,)``, odd ``degree`` -> ``c (n,)``.

    ``error_variance >= 0``: GCVSPL mode 3 (known variance); ``< 0``: mode 2 (GCV).
    """
    m = (degree + 1) // 2
    if degree < 1 or degree % 2 != 1:
        raise ValueError(f"degree must be odd and >= 1, got {degree}")
    if len(x) < 2 * m:
        raise ValueError(f"a degree-{degree} GCVSpline needs >= {2 * m} knots, got {len(x)}")
    if error_variance < 0.0:
        return _Fitter(x, y, m, 2, 0.0).run()
    return _Fitter(x, y, m, 3, float(error_variance)).run()


def splder(ider: int, m: int, x: np.ndarray, c: np.ndarray, t: float) -> float:
    """SPLDER: derivative ``ider`` (0 = value) at ``t`` of the spline ``(x, c)``, half order ``m``.

    ``x``, ``c`` are 0-based arrays of the n knots and coefficients.
    """
    n = len(x)
    xs = np.concatenate([[0.0], x])  # 1-based
    cs = np.concatenate([[0.0], c])
    m2 = 2 * m
    k = m2 - ider
    if k < 1:
        return 0.0
    # SEARCH: l = 0 left of x_1, n from x_n on, else x_l <= t < x_{l+1}
    l = 0 if t < xs[1] else (n if t >= xs[n] else bisect_right(x, t))
    q = np.zeros(m2 + 2)
    tt = t
    mp1, npm, m2m1 = m + 1, n + m, m2 - 1
    k1, nk = k - 1, n - k
    lk1 = l - k + 1
    jl, ju, ii, ml = l + 1, l + m2, n - m2, -l
    for j in range(jl, ju + 1):
        q[j + ml] = cs[j - m] if mp1 <= j <= npm else 0.0
    if ider > 0:
        jl -= m2
        ml += m2
        for i in range(1, ider + 1):
            jl += 1
            ii += 1
            j1, j2 = max(1, jl), min(l, ii)
            mi = m2 - i
            j = j2 + 1
            if j1 <= j2:
                for _ in range(j1, j2 + 1):
                    j -= 1
                    jm = ml + j
                    q[jm] = (q[jm] - q[jm - 1]) / (xs[j + mi] - xs[j])
            if jl >= 1:
                continue
            i1 = i + 1
            j = ml + 1
            if i1 <= ml:
                for _ in range(i1, ml + 1):
                    j -= 1
                    q[j] = -q[j - 1]
        for j in range(1, k + 1):
            q[j] = q[j + ider]
    if k1 >= 1:
        for i in range(1, k1 + 1):
            nki = nk + i
            ir, jj, ki = k, l, k - i
            nki1 = nki + 1
            if l >= nki1:
                for _ in range(nki1, l + 1):
                    q[ir] = q[ir - 1] + (tt - xs[jj]) * q[ir]
                    jj -= 1
                    ir -= 1
            lk1i = lk1 + i
            j1, j2 = max(1, lk1i), min(l, nki)
            if j1 <= j2:
                for _ in range(j1, j2 + 1):
                    xjki = xs[jj + ki]
                    z = q[ir]
                    q[ir] = z + (xjki - tt) * (q[ir - 1] - z) / (xjki - xs[jj])
                    ir -= 1
                    jj -= 1
            if lk1i <= 0:
                jj = ki
                for _ in range(1, 1 - lk1i + 1):
                    q[ir] += (xs[jj] - tt) * q[ir - 1]
                    jj -= 1
                    ir -= 1
    z = q[k]
    if ider > 0:
        for j in range(k, m2m1 + 1):
            z *= j
    return float(z)


def pieces(x, c, degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The spline as polynomial pieces: ``(breaks (n,), origins (n+1,), taylor (n+1, degree+1))``.

    Piece 0 is the left extrapolation (expanded about ``x_0 - (x_{n-1} - x_0)``),
    piece i (1..n-1) the interval ``[x_{i-1}, x_i)`` about ``x_{i-1}``, piece n the right
    extrapolation about ``x_{n-1}``; ``taylor[p, j] = f^(j)(origin_p) / j!`` evaluated
    with SPLDER on that piece, so evaluating the pieces reproduces SPLDER.
    """
    x = np.asarray(x, dtype=np.float64)
    c = np.asarray(c, dtype=np.float64)
    m = (degree + 1) // 2
    n = x.size
    origins = np.concatenate([[x[0] - (x[-1] - x[0])], x])
    taylor = np.array(
        [[splder(j, m, x, c, float(o)) / math.factorial(j) for j in range(degree + 1)] for o in origins]
    )
    return x.copy(), origins, taylor.reshape(n + 1, degree + 1)
