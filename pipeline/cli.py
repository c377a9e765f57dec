"""The ``mocap`` command.  Each subcommand lives in the package it belongs to.

A subcommand module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``; this file only dispatches, turns :class:`PipelineError`
into one readable line on stderr, and sets the exit status.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from .errors import PipelineError

#: subcommand -> module implementing it (imported only when used)
COMMANDS: dict[str, str] = {
    "inspect": "pipeline.io.inspect",
    "model": "pipeline.model.describe",
    "static": "pipeline.static.command",
    "ik": "pipeline.ik.command",
    "run": "pipeline.archive.command",
    "qc": "pipeline.report.command",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mocap",
        description="Marker motion capture to scaled models, joint angles and QC reports.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output (-v info, -vv debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, modname in COMMANDS.items():
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as e:
            if e.name != modname:
                raise
            continue  # not built yet
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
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
