"""``python -m pipeline.synth --archive DIR --seed N [--subjects N] ...``: write a synthetic archive."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence

from ..core.errors import PipelineError
from .files import ARCHIVE_OPTIONS, PLAN_SETS, write_archive


def main(argv: Sequence[str] | None = None) -> int:
    o = ARCHIVE_OPTIONS
    p = argparse.ArgumentParser(
        prog="python -m pipeline.synth", description="Write synthetic session folders with ground truth."
    )
    p.add_argument("--archive", required=True, help="output folder (one session folder per subject)")
    p.add_argument("--seed", type=int, required=True, help="random seed (same seed -> same files)")
    p.add_argument(
        "--plan",
        choices=sorted(PLAN_SETS),
        default="layouts",
        help="session plans: 'layouts' (four naming styles and formats, cycling) or 'samples' (the "
        "data_samples/ archive: the four layouts, a misplaced marker, a broken session)",
    )
    p.add_argument("--subjects", type=int, default=None, help="number of subjects (default: one per plan)")
    p.add_argument("--model", default="full_body", help="built-in model name or model file")
    p.add_argument("--rate", type=float, default=o.rate, help=f"frame rate, Hz (default {o.rate:g})")
    p.add_argument("--static-frames", type=int, default=o.static_frames)
    p.add_argument("--motion-frames", type=int, default=o.motion_frames)
    p.add_argument("--motions", type=int, default=o.motions, help="motion trials per subject")
    p.add_argument("--noise-mm", type=float, default=o.noise_mm, help="measurement noise SD per axis")
    p.add_argument(
        "--placement-mm",
        type=float,
        default=o.placement_mm,
        help="marker placement SD per axis (non-fixed markers)",
    )
    p.add_argument("--dropout", type=float, default=o.dropout, help="probability a sample is missing")
    p.add_argument("--gaps", type=float, default=o.gaps, help="mean number of gaps per trial")
    a = p.parse_args(argv)
    try:
        options = dataclasses.replace(
            o,
            rate=a.rate,
            static_frames=a.static_frames,
            motion_frames=a.motion_frames,
            motions=a.motions,
            noise_mm=a.noise_mm,
            placement_mm=a.placement_mm,
            dropout=a.dropout,
            gaps=a.gaps,
        )
        plans = PLAN_SETS[a.plan]
        n = a.subjects if a.subjects is not None else len(plans)
        folders = write_archive(a.archive, seed=a.seed, n=n, model=a.model, options=options, plans=plans)
    except (PipelineError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    for f in folders:
        print(f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
