"""The ``mocap`` command: ``mocap NAME ...`` is implemented by ``pipeline/cli/NAME.py``.

The CLI is the top layer (docs/architecture.md): a subcommand module may import any
other layer, and nothing below imports it.  A subcommand module defines ``HELP``
(one line), ``add_arguments(parser)`` and ``run(args) -> int``; this file only
dispatches, turns :class:`PipelineError` into one readable line on stderr, and sets
the exit status.
"""

from __future__ import annotations

import argparse
import ctypes
import importlib
import logging
import os
import sys

import torch

from ..core.errors import PipelineError

__all__ = ["main", "build_parser", "COMMANDS"]

#: subcommand -> the module implementing it (``pipeline/cli/<name>.py``)
COMMANDS: dict[str, str] = {
    name: f"{__name__}.{name}" for name in ("inspect", "model", "static", "map", "ik", "run", "qc")
}


def _tune_malloc() -> None:
    """Keep freed large blocks in the process (glibc): big tensors are allocated every
    solver iteration, and returning them to the OS each time costs page faults
    (notes/IK_SPEED.md: 8-20 % throughput).  Same as MALLOC_MMAP_MAX_=0 and a huge
    MALLOC_TRIM_THRESHOLD_ in the Makefile."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc
        return
    libc.mallopt(-4, 0)  # M_MMAP_MAX
    libc.mallopt(-1, 2**30)  # M_TRIM_THRESHOLD


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mocap",
        description="Marker motion capture to scaled models, joint angles and QC reports.",
    )
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-v info, -vv debug)"
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=int(os.environ.get("MOCAP_THREADS", "1")),
        help="torch intra-op threads (default 1, or $MOCAP_THREADS). More threads "
        "only help on an otherwise idle machine; with a busy core, small tensor "
        "ops slow down ~10x. Parallelise archives with `mocap run --jobs`.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, modname in COMMANDS.items():
        mod = importlib.import_module(modname)
        p = sub.add_parser(
            name,
            help=mod.HELP,
            description=mod.HELP,
            epilog=getattr(mod, "EPILOG", None),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
        format="%(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    if args.threads < 1:
        parser.error("--threads must be >= 1")
    torch.set_num_threads(args.threads)
    _tune_malloc()
    try:
        return int(args._run(args) or 0)
    except PipelineError as e:
        print(f"mocap {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"mocap {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
