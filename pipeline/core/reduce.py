"""Reductions whose result for one subject does not depend on the rest of the batch.

A subject's numbers must be the same bit for bit whether it is processed alone or
among seven others (a resumed run redoes a session alone; ``docs/archive.md``).
``torch.sum`` over a frame dimension breaks that: the batch pads every subject to
the longest trial (zeros) and torch sums long dimensions in blocks whose size
depends on the *padded* length, so the rounding of one subject's sum changes with
its batch mates (measured: 4e-16 m in a static average, growing to 2e-7 degrees in
the joint angles).  :func:`ordered_sum` adds the elements one after another in index
order (``cumsum`` is sequential on the CPU), so trailing zeros -- padding, masked
samples -- and the other subjects' sizes change nothing.  Costs one temporary of the
input's size; use it for reductions over frames (small tensors), not in inner loops.
"""

from __future__ import annotations

import torch

__all__ = ["ordered_sum"]


def ordered_sum(x: torch.Tensor, dim: int) -> torch.Tensor:
    """Sum of ``x`` over ``dim`` in index order (the dimension is removed).

    ``x (..., F, ...)`` -> ``(..., ...)``; each output element depends only on the
    elements it sums and their order, never on the other slices or on zeros after
    the last non-zero element.  An empty ``dim`` sums to zeros.
    """
    if x.shape[dim] == 0:
        return x.sum(dim)
    return x.cumsum(dim).select(dim, -1)
