"""``mocap map SESSION_OR_TRIAL... [--write importVariables.txt] [--force] [--json]``.

The mapping assistant (:mod:`pipeline.static.mapping`) on the static trial of each
session folder (or on each trial file): a complete marker name -> keyword proposal
with a confidence and the reason per line, the likeliest markers for every keyword
the model needs that the names do not give, and the critical keywords that stay
unresolved.  ``--write NAME`` writes a draft ``importVariables.txt`` (into each
session folder, or next to each trial; an absolute path for a single input) and
never overwrites an existing file without ``--force``.  The exit status is 1 when
an input cannot be read or a draft could not be written.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..core.atomic import atomic_write_text
from ..core.config import load_config
from ..core.errors import PipelineError
from ..core.vocabulary import vocabulary_for
from ..io.readers import read_trial
from ..io.session import load_session
from ..model.loaders import load_model
from ..static.mapping import propose_for_trial

HELP = "propose marker name -> keyword mappings for static trials (draft importVariables.txt)"


def add_arguments(p) -> None:
    p.add_argument("inputs", nargs="+", metavar="SESSION_OR_TRIAL", help="session folders or trial files")
    p.add_argument("--write", metavar="FILE", help="write a draft mapping file (e.g. importVariables.txt)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --write file")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument(
        "--model", default="full_body", help="built-in model name or model file (.toml, .jnt, .osim)"
    )
    p.add_argument("--config", help="run configuration TOML ([session])")


def _static_of(item: Path, cfg):
    """(static Trial, its vocabulary, folder for --write, up_known)."""
    if item.is_dir():
        ls = load_session(item, cfg)
        return ls.static, ls.vocabulary, item, False
    vocab = vocabulary_for(cfg["session"].get("vocabulary"))
    return read_trial(item, vocabulary=vocab), vocab, item.parent, False


def _text(p) -> str:
    out = [f"== {p.trial} (model {p.model})"]
    r = p.registration
    if r is not None:
        out.append(
            f"   model placed by {r.method}: scale {r.scale:.3f}, {r.pairs} pairs, "
            f"RMS {1000 * r.rms:.0f} mm, lab up {r.up}"
        )
    width = max((len(x.marker) for x in p.lines), default=6)
    for x in p.lines:
        kw = x.keyword or "-"
        out.append(f"   {x.marker:<{width}}  {kw:<16} {x.confidence:4.2f}  {x.source}: {x.reason}")
    if p.missing:
        out.append("   keywords the names do not give, likeliest markers:")
        for k in p.missing:
            out.append(f"     {p.candidates_text([k])}")
    if p.unresolved:
        out.append("   still unresolved with this proposal:")
        out += [f"     {c}: {t}" for c, t in p.unresolved.items()]
    else:
        out.append("   every component of the model is resolved")
    s = p.summary()
    if s:
        out.append(f"   {s}")
    return "\n".join(out)


def run(args) -> int:
    cfg = load_config(args.config)
    model = load_model(args.model)
    if args.write and Path(args.write).is_absolute() and len(args.inputs) > 1:
        raise PipelineError(
            f"--write {args.write} is an absolute path but {len(args.inputs)} inputs were given",
            fix="give a file name (written into each session folder) or one input",
        )
    status = 0
    results = []
    for raw in args.inputs:
        item = Path(raw)
        try:
            trial, vocab, folder, _ = _static_of(item, cfg)
            p = propose_for_trial(trial, model, vocabulary=vocab)
        except PipelineError as e:
            print(f"mocap map: {raw}: error: {e}", file=sys.stderr)
            status = 1
            continue
        written = None
        if args.write:
            dest = Path(args.write) if Path(args.write).is_absolute() else folder / args.write
            if dest.exists() and not args.force:
                print(f"mocap map: {dest} exists: not overwritten (use --force)", file=sys.stderr)
                status = 1
            else:
                atomic_write_text(dest, p.import_variables_text())
                written = str(dest)
        results.append((p, written))
    if args.json:
        print(json.dumps([{**p.to_dict(), "written": w} for p, w in results], indent=2))
    else:
        for p, w in results:
            print(_text(p))
            if w:
                print(f"   draft written: {w}")
    return status
