"""``IKOptions``: the settings of :func:`pipeline.ik.solve_ik` (run-config section ``[ik]``).

Used by ``mocap run`` and ``mocap ik`` (``--config``).  Each field is declared once,
with its default, bounds and help (:mod:`pipeline.core.config`); a new field is a new
``[ik]`` key, in ``configs/default.toml`` and the docs after
``python -m pipeline.core.config --write``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from ..core.config import Options, setting
from .robust import RobustRule
from .solver import LMOptions

__all__ = ["IKOptions"]

_DTYPES = {"float64": torch.float64, "float32": torch.float32}
#: stopping tolerances when IKOptions leaves them None (docs/ik.md "Convergence per frame";
#: float32 cannot resolve the float64 ones); gtol is not an option (a safety net only)
_DEFAULT_TOLERANCES = {
    "float64": {"xtol": 1e-5, "ftol": 1e-8, "mtol": 2e-5, "gtol": 1e-12},
    "float32": {"xtol": 1e-4, "ftol": 1e-6, "mtol": 1e-4, "gtol": 1e-8},
}


def _per_dtype(tol: str) -> str:
    """``"1e-5 (float64), 1e-4 (float32)"`` for the docs of an unset tolerance."""
    return ", ".join(
        f"{np.format_float_scientific(v[tol], trim='-', exp_digits=1)} ({d})"
        for d, v in _DEFAULT_TOLERANCES.items()
    )


@dataclass(frozen=True)
class IKOptions(Options, section="ik", doc="Marker inverse kinematics of the motion trials (`solve_ik`)"):
    """Settings of :func:`pipeline.ik.solve_ik` (the ``[ik]`` keys).

    A frame converges with a descent step below ``xtol``, one that moves the markers by
    less than ``mtol`` (RMS) or is predicted to lower the cost by less than ``ftol``
    (relative; such steps are taken without re-evaluating), or an accepted step that
    lowered the cost by less than ``ftol``.  ``warm_start``: also solve every frame from
    the previous frame's solution and keep the better one; frames whose two solutions
    differ by more than ``disagreement_deg`` are flagged.  ``rescue``: frames whose fit
    error exceeds ``rescue_factor`` x the median of their trial + ``rescue_margin`` are re-solved
    from the neighbouring frames' solutions and from the anatomical zero pose; the lowest
    cost wins (a changed solution is flagged like a disagreement).  ``chunk``: frames per
    solver batch, further capped so that one batch's working set (dense C x C and
    step x step blocks) stays within ``memory_mb``.
    """

    dtype: Literal["float64", "float32"] = setting(
        "float64", "floating-point precision of the solve (float32 is faster, with looser default tolerances)"
    )
    max_iterations: int = setting(60, "Levenberg-Marquardt iterations per frame", ge=1)
    xtol: float | None = setting(
        None,
        "converged when the largest step is below this (rad or m)",
        gt=0.0,
        unset=_per_dtype("xtol"),
    )
    ftol: float | None = setting(
        None,
        "converged when a step lowers (or is predicted to lower) the cost by less than this fraction",
        gt=0.0,
        unset=_per_dtype("ftol"),
    )
    mtol: float | None = setting(
        None,
        "converged when a step moves the markers by less than this (m RMS)",
        gt=0.0,
        unset=_per_dtype("mtol"),
    )
    lambda0: float = setting(1e-5, "initial Levenberg-Marquardt damping", gt=0.0)
    chunk: int = setting(
        10_000, "largest number of frames per solver batch (memory_mb may lower it, to 64 at least)", ge=1
    )
    memory_mb: int = setting(768, "working-set budget of one solver batch (MiB)", ge=1)
    sparse_start: bool = setting(
        True,
        "start a segment with too few markers for its own fit (an upper arm with one elbow marker) "
        "from its markers about the joint centre below a placed segment; off: such segments start "
        "at their defaults (docs/ik.md)",
    )
    warm_start: bool = setting(
        False,
        "also solve every frame from the previous frame's solution, keep the better one, flag disagreements",
    )
    disagreement_deg: float = setting(
        5.0, "flag a frame whose cold and warm solutions differ by more than this (degrees)", gt=0.0
    )
    rescue: bool = setting(
        True,
        "re-solve frames whose fit error is far above their trial's median from the neighbours' "
        "solutions and the zero pose",
    )
    rescue_factor: float = setting(
        2.0, "rescue frames whose marker RMS exceeds this x their trial's median + rescue_margin", gt=0.0
    )
    rescue_margin: float = setting(
        1e-3,
        "added to the rescue threshold (m): a trial fitted to a few tenths of a millimetre would "
        "otherwise re-solve frames over noise",
        ge=0.0,
    )
    min_markers: int = setting(3, "a frame with fewer observed markers is not solved (too_few_markers)", ge=1)
    observability: float = setting(
        1e-9,
        "a coordinate is determined in a frame when it moves the observed markers by more than this "
        "(m^2 per rad^2, mean squared)",
        ge=0.0,
    )
    marker_weights: Mapping[str, float] = setting(
        factory=dict,
        help="per-marker weights by model marker name (e.g. { RHEE = 2.0 }); others keep the model's weight",
        ge=0.0,
    )
    robust: bool = setting(
        True,
        "outlier-robust solve: frames with a marker far from the model, or with samples that cannot be "
        "marker positions (frozen, at the lab origin, duplicated), are solved again without them; "
        "every rejected sample is reported (docs/ik.md, Robust solve)",
    )
    robust_loss: Literal["geman_mcclure", "cauchy", "huber", "none"] = setting(
        "geman_mcclure",
        "IRLS weight that pulls the solution away from gross errors before the rejection "
        "(none = reject from the least-squares solution)",
    )
    robust_scale: Literal["median", "mad"] = setting(
        "median",
        "residual scale of a frame: median = its median marker residual, mad = median + 1.4826 MAD "
        "(threshold = reject_k x scale)",
    )
    robust_floor_mm: float = setting(
        5.0,
        "smallest residual scale of a frame (mm): a frame fitted to 0.1 mm rejects nothing for it",
        gt=0.0,
    )
    reject_k: float = setting(
        6.0, "reject a marker whose residual exceeds this x the frame's scale ...", gt=0.0
    )
    reject_min_mm: float = setting(
        100.0,
        "... and this (mm); also the cluster-fit tolerance of the robust start",
        gt=0.0,
    )
    robust_iterations: int = setting(2, "IRLS passes before the rejection", ge=0)
    robust_start: bool = setting(
        True, "closed-form start values leave out cluster markers far from the fit of the others"
    )
    detect_swaps: bool = setting(
        True,
        "test exchanged labels (left/right counterparts, markers of one segment) where two markers "
        "are far off together; report label_swap",
    )
    fix_swaps: bool = setting(
        True,
        "fit a found label swap with the labels exchanged (false: leave both markers out of those "
        "frames); the outputs record the exchange",
    )
    swap_min_mm: float = setting(
        30.0, "a label swap is tested where both markers are at least this far from the model (mm)", gt=0.0
    )
    swap_min_frames: int = setting(
        5,
        "a label swap is kept only when found in at least this many frames of a trial (a labelling error "
        "lasts; a frame or two that fit better exchanged are left to the outlier rejection)",
        ge=1,
    )
    flips: bool = setting(
        True,
        "unwrap periodic coordinates; re-solve frames whose joint angles jump by more than jump_deg "
        "from their neighbours' solutions (a stretch in another basin from its ends); report flips",
    )
    jump_deg: float = setting(
        30.0,
        "a free rotation changing by more than this between frames (degrees) is re-solved from the "
        "neighbours; a re-solution moving it by more than this is reported as a repaired flip",
        gt=0.0,
    )
    flip_deg: float = setting(
        90.0, "a jump larger than this (degrees) that stays after the re-solve is reported", gt=0.0
    )

    @property
    def torch_dtype(self) -> torch.dtype:
        return _DTYPES[self.dtype]

    def robust_rule(self) -> RobustRule | None:
        """The robust stage's settings in metres, None when ``robust`` is off."""
        if not self.robust:
            return None
        return RobustRule(
            loss=self.robust_loss,
            scale=self.robust_scale,
            floor=self.robust_floor_mm * 1e-3,
            k=self.reject_k,
            minimum=self.reject_min_mm * 1e-3,
            iterations=self.robust_iterations,
        )

    def lm(self) -> LMOptions:
        """The solver's stopping and damping settings (tolerances default per dtype)."""
        tol = _DEFAULT_TOLERANCES[self.dtype]
        return LMOptions(
            max_iterations=self.max_iterations,
            xtol=self.xtol or tol["xtol"],
            ftol=self.ftol or tol["ftol"],
            mtol=self.mtol or tol["mtol"],
            gtol=tol["gtol"],
            lambda0=self.lambda0,
            observability=self.observability,
            min_markers=self.min_markers,
        )
