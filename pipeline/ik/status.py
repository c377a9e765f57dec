"""Per-frame solver status: an :class:`~enum.IntEnum` stored as ``int8`` in tensors.

Every tensor of statuses (``LMOutput.status (B,)``, ``IKResult.status (S, F)``, the static
fit's ``FitResult.status (S,)``) holds these codes; code compares against the members, never
against literal numbers.  The labels (``Status.label``) are what the output files write
(``converged``, ``max_iterations``, ``too_few_markers``, ``stalled`` in the per-frame CSV
and the IK summary columns), so renaming a member changes the files.
"""

from __future__ import annotations

from enum import IntEnum

import torch

__all__ = ["Status", "STATUS_DTYPE", "SOLVER_OUTCOMES", "is_solved", "status_labels"]

#: dtype of every status tensor
STATUS_DTYPE = torch.int8


class Status(IntEnum):
    """Outcome of one frame (or one subject's static fit).

    CONVERGED: a stopping rule of the solver held (``docs/ik.md``, "Convergence per frame").
    MAX_ITERATIONS: stopped at ``max_iterations`` without converging; the last iterate is
    kept and reported.
    TOO_FEW_MARKERS: fewer than ``min_markers`` weighted markers: not solved (NaN).
    STALLED: stopped when the damping grew past ``LMOptions.lambda_max``: no step lowers
    the cost any more, though no stopping rule held (round-off at the minimum, a kink of
    a spline, a bound); the last iterate is kept and reported.  Usually the minimum to the
    precision of the arithmetic -- but it did not meet the tolerances asked for.
    PADDING: not a frame of the trial (padding after a shorter trial of the batch).
    NOT_ATTEMPTED: the same code as PADDING, named for the static fit's subjects that
    were not attempted (their static failed before the fit).
    """

    CONVERGED = 0
    MAX_ITERATIONS = 1
    TOO_FEW_MARKERS = 2
    STALLED = 3
    PADDING = -1
    NOT_ATTEMPTED = -1  # alias of PADDING (same code)

    @property
    def label(self) -> str:
        """The text the output files write: the member name in lower case."""
        return self.name.lower()


#: what the solver can return for a real frame, in the order of the summary columns
SOLVER_OUTCOMES: tuple[Status, ...] = (
    Status.CONVERGED,
    Status.MAX_ITERATIONS,
    Status.TOO_FEW_MARKERS,
    Status.STALLED,
)


def is_solved(status: torch.Tensor) -> torch.Tensor:
    """``(...)`` bool: frames that have a solution (converged, or stopped at the iteration
    limit or stalled, with the last iterate), from ``status (...)``."""
    return (status == Status.CONVERGED) | (status == Status.MAX_ITERATIONS) | (status == Status.STALLED)


def status_labels(status: torch.Tensor) -> list[str]:
    """``status (N,)`` -> the ``N`` labels (``Status.label``) the output files write."""
    return [Status(int(v)).label for v in status.tolist()]
