"""Coupling functions, evaluated batched in torch with their derivatives.

Every :mod:`spec` function but Sine and Expression is a **piecewise polynomial**:
breakpoints ``b_1 < ... < b_{P-1}`` cut the real line into P pieces (the first and
last extend to -inf / +inf, so extrapolation is just another piece), and piece i is

    f(x) = c_{i0} + u (c_{i1} + u (c_{i2} + ...)),   u = x - o_i

about its own origin ``o_i``.  The pieces are, per type (OpenSim semantics; docs/osim.md
has the sources):

* ``Constant``, ``Linear``, ``Polynomial`` (OpenSim's coefficients, highest power first,
  SimTK ``Function::Polynomial``): one piece about 0;
* ``Spline`` (SIMM natural cubic, OpenSim SimmSpline / NaturalCubicSpline /
  natCubicSpline): the Forsythe, Malcolm & Moler (1977) cubic of routine SPLINE on each
  knot interval, extended **linearly** with the end slopes through ``(x_0, y_0)`` and
  ``(x_{n-1}, y_{n-1})`` (``SimmSpline::calcValue``).  Interior rows

      h_{i-1} s_{i-1} + 2 (h_{i-1} + h_i) s_i + h_i s_{i+1} = delta_i - delta_{i-1}

  with ``s_i = y''_i / 6``, end rows matching the third derivative of the cubic through
  the first / last four knots (``n >= 4``); three knots give one parabola, two a line;
* ``PiecewiseLinear``: straight segments, end slopes outside;
* ``PiecewiseConstant``: ``y_0`` left of ``x_1``, ``y_i`` on ``[x_i, x_{i+1})``, ``y_{n-1}``
  from ``x_{n-1}`` on (``PiecewiseConstantFunction::calcValue``), derivative 0;
* ``Step``: the constants before / after, the quintic ``10 t^3 - 15 t^4 + 6 t^5`` between
  (SimTK ``Function::Step`` / ``stepUp``);
* ``GCVSpline``: Woltring's GCVSPL fit (:mod:`.gcvspl`), degree ``2m-1`` pieces between the
  knots and its degree ``m-1`` natural continuation outside.

``Sine`` is ``A sin(w x + p) + offset``; ``Expression`` is evaluated from its Lepton
tree (:mod:`.expression`); ``Composed`` evaluates its stages in turn (chain rule for the
derivative).

:class:`FunctionBank` packs the K functions of a model's steps: Linear/Constant as
``slope * x + intercept`` for all K (the common case costs one fused multiply-add),
the others in groups -- one :class:`FunctionTable` of piecewise polynomials up to cubic
(SimmSplines: the hot path), one for higher degrees, a sine group, expressions, and the
composed steps -- whose values replace the linear ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import torch

from . import expression as _expr
from . import gcvspl as _gcvspl
from .spec import (
    Composed,
    Constant,
    Expression,
    Function,
    GCVSpline,
    Linear,
    PiecewiseConstant,
    PiecewiseLinear,
    Polynomial,
    Sine,
    Spline,
    Step,
    scale_function,
)

__all__ = [
    "fmm_coefficients",
    "piecewise_polynomial",
    "degree",
    "evaluate",
    "compose",
    "FunctionTable",
    "FunctionBank",
]

#: OpenSim's TINY_NUMBER: knot spacings below it are clamped (SimmSpline, PiecewiseLinear)
TINY = 1e-7


def fmm_coefficients(x: npt.ArrayLike, y: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(b, c, d)`` per knot for the FMM cubic spline through ``(x, y)``.

    Arrays have length n; entry i describes the piece starting at ``x_i``
    (the last entry holds the right-end derivative data, as in FMM).
    """
    return _fmm(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))


def _fmm(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = x.size
    if n < 2:
        raise ValueError("need >= 2 knots")
    h = np.maximum(np.diff(x), TINY)
    delta = np.diff(y) / h
    if n == 2:
        b = np.full(2, delta[0])
        return b, np.zeros(2), np.zeros(2)
    # Tridiagonal system for sigma = y''/6
    A = np.zeros((n, n))
    r = np.zeros(n)
    for i in range(1, n - 1):
        A[i, i - 1] = h[i - 1]
        A[i, i] = 2.0 * (h[i - 1] + h[i])
        A[i, i + 1] = h[i]
        r[i] = delta[i] - delta[i - 1]
    A[0, 0], A[0, 1] = -h[0], h[0]
    A[-1, -2], A[-1, -1] = h[-1], -h[-1]
    if n > 3:
        d0 = ((delta[2] - delta[1]) / (x[3] - x[1]) - (delta[1] - delta[0]) / (x[2] - x[0])) / (x[3] - x[0])
        dn = ((delta[-1] - delta[-2]) / (x[-1] - x[-3]) - (delta[-2] - delta[-3]) / (x[-2] - x[-4])) / (
            x[-1] - x[-4]
        )
        r[0] = h[0] ** 2 * d0
        r[-1] = -(h[-1] ** 2) * dn
    sigma = np.linalg.solve(A, r)
    b = np.empty(n)
    c = np.empty(n)
    d = np.empty(n)
    b[:-1] = delta - h * (sigma[1:] + 2.0 * sigma[:-1])
    d[:-1] = (sigma[1:] - sigma[:-1]) / h
    c[:-1] = 3.0 * sigma[:-1]
    b[-1] = delta[-1] + h[-1] * (sigma[-2] + 2.0 * sigma[-1])
    c[-1] = 3.0 * sigma[-1]
    d[-1] = d[-2]
    return b, c, d


_PP_TYPES = (Constant, Linear, Polynomial, Spline, PiecewiseLinear, PiecewiseConstant, Step, GCVSpline)


def degree(f: Function) -> int | None:
    """Polynomial degree of the pieces of ``f``; None for Sine, Expression, Composed."""
    if isinstance(f, (Constant, PiecewiseConstant)):
        return 0
    if isinstance(f, (Linear, PiecewiseLinear)):
        return 1
    if isinstance(f, Spline):
        return 1 if len(f.x) == 2 else 3
    if isinstance(f, Polynomial):
        return len(f.coefficients) - 1
    if isinstance(f, Step):
        return 5
    if isinstance(f, GCVSpline):
        return f.degree
    return None


def piecewise_polynomial(f: Function) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(breaks (P-1,), origins (P,), coef (P, D+1))`` of a piecewise-polynomial function.

    ``coef[i, j]`` multiplies ``(x - origins[i])**j`` on piece i = number of breaks <= x.
    """
    if isinstance(f, Constant):
        return np.zeros(0), np.zeros(1), np.array([[f.value]])
    if isinstance(f, Linear):
        return np.zeros(0), np.zeros(1), np.array([[f.intercept, f.slope]])
    if isinstance(f, Polynomial):
        return np.zeros(0), np.zeros(1), np.array([list(reversed(f.coefficients))], dtype=np.float64)
    if isinstance(f, Step):
        x0, x1, y0, y1 = f.start, f.end, f.start_value, f.end_value
        h, dy = x1 - x0, y1 - y0
        mid = [y0, 0.0, 0.0, 10.0 * dy / h**3, -15.0 * dy / h**4, 6.0 * dy / h**5]
        lo, hi = (y0, y1) if h > 0 else (y1, y0)
        z = [0.0] * 5
        return (
            np.array(sorted((x0, x1)), dtype=np.float64),
            np.array([min(x0, x1), x0, max(x0, x1)], dtype=np.float64),
            np.array([[lo, *z], mid, [hi, *z]], dtype=np.float64),
        )
    if isinstance(f, GCVSpline):
        breaks, origins, taylor = _gcvspl.pieces(f.x, _gcvspl_coefficients(f), f.degree)
        return breaks, origins, taylor * f.scale
    if not isinstance(f, (PiecewiseConstant, PiecewiseLinear, Spline)):
        raise TypeError(f"not a piecewise-polynomial function: {f!r}")
    x = np.asarray(f.x, dtype=np.float64)
    y = np.asarray(f.y, dtype=np.float64)
    if isinstance(f, PiecewiseConstant):
        return x[1:].copy(), np.concatenate([[x[0]], x[1:]]), y.reshape(-1, 1).copy()
    if isinstance(f, PiecewiseLinear):
        s = np.diff(y) / np.maximum(np.diff(x), TINY)
        coef = np.zeros((x.size + 1, 2))
        coef[0] = (y[0], s[0])
        coef[1:-1, 0], coef[1:-1, 1] = y[:-1], s
        coef[-1] = (y[-1], s[-1])
        return x.copy(), np.concatenate([[x[0]], x]), coef
    if isinstance(f, Spline):
        b, c, d = fmm_coefficients(x, y)
        coef = np.zeros((x.size + 1, 4))
        coef[0, :2] = (y[0], b[0])
        coef[1:-1] = np.stack([y[:-1], b[:-1], c[:-1], d[:-1]], axis=1)
        coef[-1, :2] = (y[-1], b[-1])
        return x.copy(), np.concatenate([[x[0]], x]), coef
    raise TypeError(f"not a piecewise-polynomial function: {f!r}")


_GCV_CACHE: dict[tuple, np.ndarray] = {}


def _gcvspl_coefficients(f: GCVSpline) -> np.ndarray:
    key = (f.degree, f.x, f.y, f.error_variance)
    c = _GCV_CACHE.get(key)
    if c is None:
        c = _GCV_CACHE[key] = _gcvspl.fit(f.x, f.y, f.degree, f.error_variance)
    return c


# -------------------------------------------------------------------------- composition
def compose(outer: Function, inner: Function) -> Function:
    """``outer(inner(x))`` as one function: exact folds where the types allow, else Composed.

    Folds: identity inner/outer; Linear o Linear; a Linear ``c x`` outer scales the
    inner function's values; a Linear ``a x`` inner (``a > 0``) rescales the outer
    function's abscissae (:func:`spec.scale_function`, exact for every type).
    """
    if isinstance(inner, Constant):
        v, _ = evaluate(outer, np.array([inner.value]))
        return Constant(float(v[0]))
    if isinstance(inner, Linear) and inner.is_identity:
        return outer
    if isinstance(outer, Linear) and outer.is_identity:
        return inner
    if isinstance(outer, Constant):
        return outer
    if isinstance(outer, Linear) and isinstance(inner, Linear):
        return Linear(outer.slope * inner.slope, outer.slope * inner.intercept + outer.intercept)
    if isinstance(outer, Linear) and outer.intercept == 0.0 and outer.slope > 0.0:
        return scale_function(inner, y=outer.slope)
    if isinstance(inner, Linear) and inner.intercept == 0.0 and inner.slope > 0.0:
        return scale_function(outer, x=1.0 / inner.slope)
    stages = [g for f in (inner, outer) for g in (f.stages if isinstance(f, Composed) else (f,))]
    return Composed(tuple(stages))


# ------------------------------------------------------------------------ torch evaluators
def _horner(cf: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``cf (..., D+1)`` ascending coefficients at ``u (...)`` -> value, derivative."""
    c = cf.unbind(-1)
    D = len(c) - 1
    if D == 3:  # the common case (SimmSplines), unrolled
        a, b, cc, d = c
        return a + u * (b + u * (cc + u * d)), b + u * (2.0 * cc + 3.0 * u * d)
    val = c[D]
    der = torch.zeros_like(u) if D == 0 else D * c[D]
    for j in range(D - 1, -1, -1):
        val = val * u + c[j]
        if j >= 1:
            der = der * u + j * c[j]
    return val, der


@dataclass(frozen=True)
class FunctionTable:
    """K piecewise polynomials packed for batched torch evaluation.

    ``breaks (K, P-1)`` padded with +inf; ``origin (K, P)``; ``coef (K, P, D+1)``
    ascending powers of ``u = x - origin``.  Piece i of function k applies where
    i = number of its breaks <= x.
    """

    breaks: torch.Tensor
    origin: torch.Tensor
    coef: torch.Tensor

    @staticmethod
    def build(functions: Sequence[Function], dtype=torch.float64) -> FunctionTable:
        parts = [piecewise_polynomial(f) for f in functions]
        K = len(parts)
        P = max([p[1].size for p in parts], default=1)
        D = max([p[2].shape[1] for p in parts], default=1) - 1
        breaks = np.full((K, max(P - 1, 1)), np.inf)
        origin = np.zeros((K, P))
        coef = np.zeros((K, P, D + 1))
        for k, (b, o, c) in enumerate(parts):
            breaks[k, : b.size] = b
            origin[k, : o.size] = o
            coef[k, : c.shape[0], : c.shape[1]] = c
        t = lambda v: torch.as_tensor(v, dtype=dtype)  # noqa: E731
        return FunctionTable(t(breaks), t(origin), t(coef))

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Evaluate function k at ``x[..., k]``: ``x (..., K)`` -> value, derivative ``(..., K)``."""
        K = self.breaks.shape[0]
        lead = x.shape[:-1]
        xt = x.reshape(-1, K).transpose(0, 1).contiguous()  # (K, B)
        i = torch.searchsorted(self.breaks, xt, right=True)  # (K, B)
        u = xt - torch.gather(self.origin, 1, i)
        cf = torch.gather(self.coef, 1, i.unsqueeze(-1).expand(-1, -1, self.coef.shape[-1]))
        val, der = _horner(cf, u)
        return (val.transpose(0, 1).reshape(*lead, K), der.transpose(0, 1).reshape(*lead, K))

    def to(self, dtype: torch.dtype) -> FunctionTable:
        return FunctionTable(self.breaks.to(dtype), self.origin.to(dtype), self.coef.to(dtype))


@dataclass(frozen=True)
class SineTable:
    """K sines ``A sin(w x + p) + offset``; tensors ``(K,)``."""

    amplitude: torch.Tensor
    omega: torch.Tensor
    phase: torch.Tensor
    offset: torch.Tensor

    @staticmethod
    def build(functions: Sequence[Sine], dtype=torch.float64) -> SineTable:
        cols = [[getattr(f, a) for f in functions] for a in ("amplitude", "omega", "phase", "offset")]
        return SineTable(*(torch.tensor(c, dtype=dtype) for c in cols))

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        arg = self.omega * x + self.phase
        return self.amplitude * torch.sin(arg) + self.offset, self.amplitude * self.omega * torch.cos(arg)

    def to(self, dtype: torch.dtype) -> SineTable:
        return SineTable(*(getattr(self, a).to(dtype) for a in ("amplitude", "omega", "phase", "offset")))


@dataclass(frozen=True)
class ExpressionGroup:
    """K parsed expressions, one column each."""

    trees: tuple

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = [_expr.evaluate(t, x[..., k]) for k, t in enumerate(self.trees)]
        return torch.stack([v for v, _ in out], -1), torch.stack([d for _, d in out], -1)

    def to(self, dtype: torch.dtype) -> ExpressionGroup:
        return self


@dataclass(frozen=True)
class ComposedGroup:
    """K composed functions padded to S stages (identity stages in front): ``stages[s]`` is
    the :class:`FunctionBank` of stage s for all K."""

    stages: tuple

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        d: torch.Tensor | None = None
        for bank in self.stages:
            x, dx = bank(x)
            d = dx if d is None else d * dx
        assert d is not None  # a composed function has >= 1 stage
        return x, d

    def to(self, dtype: torch.dtype) -> ComposedGroup:
        return ComposedGroup(tuple(b.to(dtype) for b in self.stages))


@dataclass(frozen=True)
class FunctionBank:
    """K functions, one per column: ``x (B, K)`` -> ``(value, derivative) (B, K)``.

    ``slope``/``intercept (K,)`` hold the Linear and Constant functions (zeros for the
    others); ``groups`` are ``(columns (Kg,) long, evaluator)`` pairs whose results
    replace those columns.
    """

    slope: torch.Tensor
    intercept: torch.Tensor
    groups: tuple = field(default=())

    @staticmethod
    def build(functions: Sequence[Function], dtype=torch.float64) -> FunctionBank:
        K = len(functions)
        slope = np.zeros(K)
        icpt = np.zeros(K)
        low: list[int] = []
        high: list[int] = []
        sines: list[tuple[int, Sine]] = []
        exprs: list[tuple[int, Expression]] = []
        comps: list[tuple[int, Composed]] = []
        for k, f in enumerate(functions):
            if isinstance(f, Constant):
                icpt[k] = f.value
            elif isinstance(f, Linear):
                slope[k], icpt[k] = f.slope, f.intercept
            elif isinstance(f, Sine):
                sines.append((k, f))
            elif isinstance(f, Expression):
                exprs.append((k, f))
            elif isinstance(f, Composed):
                comps.append((k, f))
            elif isinstance(f, _PP_TYPES):
                deg = degree(f)
                assert deg is not None  # every piecewise-polynomial type has one
                (low if deg <= 3 else high).append(k)
            else:
                raise TypeError(f"not a model function: {f!r}")
        groups: list[tuple[torch.Tensor, FunctionTable | SineTable | ExpressionGroup | ComposedGroup]] = []

        def idx(ks: Sequence[int]) -> torch.Tensor:
            return torch.tensor(ks, dtype=torch.long)

        for ks in (low, high):
            if ks:
                groups.append((idx(ks), FunctionTable.build([functions[k] for k in ks], dtype)))
        if sines:
            groups.append((idx([k for k, _ in sines]), SineTable.build([f for _, f in sines], dtype)))
        if exprs:
            trees = tuple(_expr.parse(f.expression, f.variable) for _, f in exprs)
            groups.append((idx([k for k, _ in exprs]), ExpressionGroup(trees)))
        if comps:
            S = max(len(f.stages) for _, f in comps)
            padded = [(Linear(),) * (S - len(f.stages)) + f.stages for _, f in comps]
            stages = tuple(FunctionBank.build([p[s] for p in padded], dtype) for s in range(S))
            groups.append((idx([k for k, _ in comps]), ComposedGroup(stages)))
        t = lambda v: torch.as_tensor(v, dtype=dtype)  # noqa: E731
        return FunctionBank(t(slope), t(icpt), tuple(groups))

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        v = self.slope * x + self.intercept
        dv = self.slope.expand(x.shape[0], -1)
        for cols, ev in self.groups:
            gv, gd = ev(x[:, cols])
            v = v.index_copy(1, cols, gv)
            dv = dv.index_copy(1, cols, gd)
        return v, dv

    def to(self, dtype: torch.dtype) -> FunctionBank:
        return FunctionBank(
            self.slope.to(dtype), self.intercept.to(dtype), tuple((c, ev.to(dtype)) for c, ev in self.groups)
        )


def evaluate(f: Function, x) -> tuple[np.ndarray, np.ndarray]:
    """Value and derivative of one function at ``x`` (numpy in and out; for loaders and tests)."""
    xa = np.asarray(x, dtype=np.float64)
    xt = torch.as_tensor(xa.reshape(-1, 1))
    v, d = FunctionBank.build([f])(xt)
    return v.numpy().reshape(xa.shape), d.numpy().reshape(xa.shape)
