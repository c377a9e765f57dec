"""The public API (``pipeline``'s exports) is fully annotated; ``mypy pipeline`` (make test)
checks the annotations against the code."""

from __future__ import annotations

import inspect

import pytest

import pipeline


def _functions():
    for name in sorted(pipeline._LAZY):
        obj = getattr(pipeline, name)
        if inspect.isfunction(obj):
            yield name, obj


@pytest.mark.parametrize("name, fn", list(_functions()))
def test_every_parameter_and_return_is_annotated(name, fn):
    sig = inspect.signature(fn)
    missing = [p.name for p in sig.parameters.values() if p.annotation is inspect.Parameter.empty]
    assert not missing, f"pipeline.{name}: annotate {missing}"
    assert sig.return_annotation is not inspect.Signature.empty, f"pipeline.{name}: annotate the return type"


def test_the_tensor_arguments_are_tensors():
    for fn, args in (
        (pipeline.solve_ik, ("targets", "mask", "scale", "offsets", "weights", "active", "frames", "time")),
        (pipeline.fk, ("q", "scale", "offsets", "active")),
    ):
        ann = {k: p.annotation for k, p in inspect.signature(fn).parameters.items()}
        assert all("torch.Tensor" in ann[a] for a in args), {a: ann[a] for a in args}
