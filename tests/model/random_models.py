"""Random kinematic models for property tests (every step kind and function type)."""

from __future__ import annotations

import numpy as np

from pipeline.model.functions import compose
from pipeline.model.spec import (
    Constant,
    Coordinate,
    Expression,
    Frame,
    GCVSpline,
    Joint,
    Linear,
    Marker,
    Model,
    PiecewiseConstant,
    PiecewiseLinear,
    Polynomial,
    Segment,
    Sine,
    Spline,
    Step,
    Transform,
    order_joints,
)

EXPRESSIONS = ("0.3*x^2-sin(2*x)", "exp(-x^2)*0.5+0.1*x", "tanh(x)*0.4-x/7", "min(x,0.4)+0.2*square(x)")


def _unit(rng):
    v = rng.normal(size=3)
    return tuple(float(x) for x in v / np.linalg.norm(v))


def _knots(rng, least: int, most: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    xs = np.sort(rng.uniform(-1.5, 1.5, size=int(rng.integers(least, most + 1))))
    xs = xs + np.arange(xs.size) * 1e-3
    return tuple(map(float, xs)), tuple(float(v) for v in rng.normal(size=xs.size) * 0.1)


def random_function(rng, composed: bool = True):
    """One non-trivial function of any spec type (OpenSim's whole set), values ~0.1-1."""
    r = int(rng.integers(0, 10 if composed else 9))
    if r == 0:
        return Spline(*_knots(rng, 2, 7))
    if r == 1:
        return PiecewiseLinear(*_knots(rng, 2, 5))
    if r == 2:
        return PiecewiseConstant(*_knots(rng, 1, 5))
    if r == 3:
        return Polynomial(tuple(float(v) for v in rng.normal(size=int(rng.integers(1, 7))) * 0.2))
    if r == 4:
        a, b = sorted(rng.uniform(-1.2, 1.2, 2))
        a, b = (a, b + 0.1) if rng.random() < 0.5 else (b + 0.1, a)
        return Step(float(a), float(b), float(rng.normal() * 0.2), float(rng.normal() * 0.2))
    if r == 5:
        return Sine(*(float(v) for v in rng.normal(size=4) * (0.3, 1.5, 1.0, 0.1)))
    if r == 6:
        deg = int(rng.choice([1, 3, 5, 7]))
        x, y = _knots(rng, deg + 1, deg + 5)
        return GCVSpline(deg, x, y, float(rng.choice([0.0, 1e-3, -1.0])))
    if r in (7, 8):
        return Expression(str(rng.choice(EXPRESSIONS)))
    return compose(random_function(rng, False), random_function(rng, False))


def random_model(
    seed: int, n_segments: int = 7, n_markers: int = 12, *, every_function: bool = False
) -> Model:
    """``every_function``: coupled steps use every function type (:func:`random_function`)."""
    rng = np.random.default_rng(seed)
    segs = [Segment("ground")] + [Segment(f"s{i}") for i in range(1, n_segments)]
    coords = []
    joints = []
    for i in range(1, n_segments):
        parent = f"s{rng.integers(0, i)}" if i > 1 else "ground"
        if parent == "s0":
            parent = "ground"
        steps = []
        for _k in range(int(rng.integers(1, 6))):
            kind = "rotation" if rng.random() < 0.6 else "translation"
            r = rng.random()
            if r < 0.15:
                steps.append(Transform(kind, _unit(rng), Constant(float(rng.normal() * 0.2))))
                continue
            name = f"q{len(coords)}"
            rot = rng.random() < 0.7
            coords.append(
                Coordinate(
                    name, "rotational" if rot else "translational", float(rng.normal() * 0.1), (-2.0, 2.0)
                )
            )
            if every_function and r >= 0.55:
                fn = random_function(rng)
            elif r < 0.55:
                fn = Linear(1.0, 0.0)
            elif r < 0.7:
                fn = Linear(float(rng.normal()), float(rng.normal() * 0.1))
            elif r < 0.85:
                xs = np.sort(rng.uniform(-1.5, 1.5, size=int(rng.integers(2, 7))))
                xs = xs + np.arange(xs.size) * 1e-3
                fn = Spline(tuple(map(float, xs)), tuple(float(v) for v in rng.normal(size=xs.size) * 0.1))
            else:
                xs = np.sort(rng.uniform(-1.5, 1.5, size=int(rng.integers(2, 5))))
                xs = xs + np.arange(xs.size) * 1e-3
                fn = PiecewiseLinear(
                    tuple(map(float, xs)), tuple(float(v) for v in rng.normal(size=xs.size) * 0.1)
                )
            fb = (
                tuple(f"q{int(rng.integers(0, len(coords) - 1))}" for _ in range(int(rng.integers(0, 2))))
                if len(coords) > 1
                else ()
            )
            steps.append(
                Transform(
                    kind, tuple(float(a) * float(rng.uniform(0.5, 2)) for a in _unit(rng)), fn, name, fb
                )
            )
        pf = Frame.from_xyz_euler(rng.normal(size=3) * 0.2, rng.normal(size=3))
        cf = Frame.from_xyz_euler(rng.normal(size=3) * 0.1, rng.normal(size=3))
        joints.append(Joint(f"j{i}", parent, f"s{i}", tuple(steps), pf, cf))
    markers = tuple(
        Marker(
            f"m{k}", f"s{int(rng.integers(1, n_segments))}", tuple(float(v) for v in rng.normal(size=3) * 0.2)
        )
        for k in range(n_markers)
    )
    model = Model(f"random{seed}", tuple(segs), order_joints(joints, "ground"), tuple(coords), markers)
    return model.check()
