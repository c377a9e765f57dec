"""``mocap static SESSION_DIR... --out DIR [--model full_body] [--config FILE]``.

Per session a folder ``DIR/<subject>/`` with ``scale_factors.csv``,
``joint_centers.csv``, ``markers.csv``, the scaled model as
``<subject>_scaled.osim`` and ``<subject>_scaled.toml``, and
``static_report.txt`` / ``static_report.json`` (components, methods,
warnings).  A session that cannot be read or processed gets a report with its
error (no model files), the others are still written; the exit status is 1
when any session failed.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

from ..config import load_config
from ..errors import PipelineError

HELP = "static trials -> joint centres, scale factors, scaled models (per session folder)"

log = logging.getLogger(__name__)


def add_arguments(p) -> None:
    p.add_argument("sessions", nargs="+", metavar="SESSION_DIR", help="session folders")
    p.add_argument("--out", required=True, help="output folder (one sub-folder per subject)")
    p.add_argument("--model", default="full_body",
                   help="built-in model name (full_body, right_arm, left_arm) or model file")
    p.add_argument("--config", help="run configuration TOML ([session], [static])")


def _report_text(rep: dict, input_warnings) -> str:
    lines = [f"subject: {rep['subject']}", f"static:  {rep['static']}", f"model:   {rep['model']}"]
    if not rep["ok"]:
        lines.append(f"ERROR: {rep['error']}")
    else:
        lines.append("components: " + ", ".join(f"{c} {'yes' if v else 'no'}"
                                                for c, v in rep["components"].items()))
        lines.append("joint centres: " + ", ".join(f"{j} {m}" for j, m in rep["joint_centres"].items()))
        lines.append(f"free coordinates: {rep['free_coordinates']}")
        lines.append(f"static fit RMS: {1000 * rep['fit_rms_m']:.2f} mm")
        lines.append(f"personalised markers: {len(rep['personalised_markers'])}")
        lines += [f"note: {n}" for n in rep["notes"]]
    lines += [f"warning: {w}" for w in rep.get("warnings", [])]
    lines += [f"input: {w}" for w in input_warnings]
    return "\n".join(lines) + "\n"


def _write_failure(out: Path, name: str, static, err: PipelineError) -> None:
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    rep = {"subject": name, "static": None if static is None else str(static), "model": None,
           "ok": False, "error": str(err)}
    (folder / "static_report.json").write_text(json.dumps(rep, indent=2) + "\n", encoding="utf-8")
    (folder / "static_report.txt").write_text(f"subject: {name}\nERROR: {err}\n", encoding="utf-8")


def run(args) -> int:
    from ..io.batch import build_batch
    from ..io.session import load_session
    from ..model.loaders import load_model
    from .api import process_static
    from .options import StaticOptions

    cfg = load_config(args.config)
    options = StaticOptions.from_config(cfg)
    model = load_model(args.model)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    failed = 0
    loaded = []
    for folder in args.sessions:
        try:
            loaded.append(load_session(folder, cfg))
        except PipelineError as e:
            failed += 1
            print(f"mocap static: {folder}: error: {e}", file=sys.stderr)
            _write_failure(out, Path(folder).resolve().name, None, e)
    names = [x.session.subject for x in loaded]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        from ..errors import SessionError
        raise SessionError(f"subject name(s) {sorted(dup)} used by several sessions",
                           fix='set subject = "..." in each session.toml')
    if loaded:
        batch = build_batch(loaded, keep_unknown=cfg["session"]["keep_unknown_markers"],
                            dtype=cfg["session"]["dtype"])
        result = process_static(batch, model, options=options)
        for s, subject in enumerate(result.subjects):
            folder = out / subject
            folder.mkdir(parents=True, exist_ok=True)
            rep = result.report(s)
            rep["input_warnings"] = list(batch.warnings[s])
            if bool(result.ok[s]):
                result.scale_factors(s).to_csv(folder / "scale_factors.csv", index=False)
                result.joint_centers(s).to_csv(folder / "joint_centers.csv", index=False)
                result.markers(s).to_csv(folder / "markers.csv", index=False)
                result.write_osim(s, folder / f"{subject}_scaled.osim")
                result.write_toml(s, folder / f"{subject}_scaled.toml")
            else:
                failed += 1
                print(f"mocap static: {subject}: error: {result.errors[s]}", file=sys.stderr)
            (folder / "static_report.json").write_text(json.dumps(rep, indent=2) + "\n", encoding="utf-8")
            (folder / "static_report.txt").write_text(_report_text(rep, batch.warnings[s]), encoding="utf-8")
            log.info("%s: written to %s", subject, folder)
    return 1 if failed else 0
