"""``DIR/report.html``: one self-contained page (inline CSS, no scripts, relative links).

Sections: run summary, failed sessions with their reasons, QC flags (what to
check), sessions with links to their folders and files, joint-centre methods,
QC tables.  Built with ``DataFrame.to_html``; every cell is HTML-escaped
before links are added.  No wall-clock time is written, so the page depends
only on the outputs (``mocap qc`` rewrites the same page).  :func:`qc_folder`
computes the QC, writes its tables and this page: the end of ``mocap run`` and
all of ``mocap qc``.
"""

from __future__ import annotations

import html
from collections.abc import Callable
from pathlib import Path
from urllib.parse import quote

import numpy as np
import pandas as pd

from ..core.atomic import atomic_write_text
from ..core.config import Config
from .options import QCOptions
from .qc import QC_DIR, QCResult, compute_qc, write_qc

__all__ = ["render_report", "write_report", "REPORT"]

REPORT = "report.html"
_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:1.5em;color:#222}
h1{font-size:1.4em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;font-size:.85em;margin:.4em 0}
th,td{border:1px solid #ccc;padding:.2em .45em;text-align:left;vertical-align:top}
th{background:#f0f0f0}tr:nth-child(even) td{background:#fafafa}
.error td{background:#fde8e8!important}.ok{color:#176117}.bad{color:#a00;font-weight:bold}
.kv td:first-child{font-weight:bold}.note{color:#555;font-size:.9em}
"""


def _esc(v) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return ""
    if isinstance(v, (float, np.floating)):
        x = float(v)
        return f"{x:.3g}" if abs(x) < 1e4 else f"{x:.0f}"
    return html.escape(str(v))


def _link(href: str, text: str) -> str:
    return f'<a href="{quote(href)}">{html.escape(text)}</a>'


def _table(
    df: pd.DataFrame | None, links: dict[str, Callable[[dict], str]] | None = None, *, empty: str = "none"
) -> str:
    if df is None or not len(df):
        return f'<p class="note">{html.escape(empty)}</p>'
    shown = df.copy().astype(object)
    for c in shown.columns:
        shown[c] = [_esc(v) for v in df[c]]
    for c, make in (links or {}).items():
        shown[c] = [make(row) for row in df.to_dict("records")]
    return shown.to_html(index=False, escape=False, border=0, na_rep="")


def _summary(qc: QCResult, out: Path) -> str:
    s = qc.sessions
    start = next((r for r in qc.run if r.get("event") == "start"), {})
    end = next((r for r in qc.run if r.get("event") == "end"), {})
    n_fail = int((s["status"] != "done").sum())
    rows = [
        ("output folder", str(out)),
        ("archive roots", ", ".join(start.get("roots") or []) or "(unknown)"),
        ("model", start.get("model") or ""),
        ("mocap-pipeline", start.get("version") or ""),
        ("run started / ended (UTC)", f"{start.get('time', '')} / {end.get('time', 'not finished')}"),
        ("run time", f"{end['seconds']:.1f} s" if "seconds" in end else ""),
        ("sessions", f"{len(s)} ({int((s['status'] == 'done').sum())} done, {n_fail} failed)"),
        (
            "this run",
            f"{end.get('processed', '?')} processed, {end.get('skipped', '?')} up to date (skipped)",
        ),
        ("motion frames (this run)", str(end.get("frames", ""))),
        (
            "QC flags",
            ", ".join(f"{k} {v}" for k, v in qc.flags["check"].value_counts().sort_index().items())
            if len(qc.flags)
            else "none",
        ),
    ]
    cells = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(str(v))}</td></tr>" for k, v in rows)
    status = (
        '<p class="ok">Every session done.</p>'
        if n_fail == 0
        else f'<p class="bad">{n_fail} session(s) failed: see below.</p>'
    )
    return f'<table class="kv">{cells}</table>{status}'


def render_report(out_dir: str | Path, qc: QCResult) -> str:
    """The HTML text of the report (see the module docstring)."""
    out = Path(out_dir)
    s = qc.sessions

    def folder_link(r):
        return (
            _link(f"{r['session']}/", r["session"]) if (out / r["session"]).is_dir() else _esc(r["session"])
        )

    def files_link(r):
        links = [
            _link(f"{r['session']}/{f}", f)
            for f in ("static_report.txt", "ik_summary.csv", "missing_data.csv", "error.txt")
            if (out / r["session"] / f).is_file()
        ]
        return " ".join(links)

    failed = s[s["status"] != "done"][
        ["session", "stage", "error", "fix", "error_path", "error_marker"]
    ].copy()
    # a PipelineError's text already ends in "-- fix: ..."; show the fix column only otherwise
    failed["fix"] = [None if "-- fix:" in str(e) else f for e, f in zip(failed["error"], failed["fix"])]
    fl = (
        qc.flags[
            ["severity", "check", "session", "trial", "marker", "value", "unit", "z", "threshold", "message"]
        ]
        if len(qc.flags)
        else qc.flags
    )
    sess = s[
        [
            "session",
            "status",
            "subject",
            "trials",
            "frames",
            "fit_rms_mm",
            "ik_rms_mm",
            "warnings",
            "flags",
            "seconds",
        ]
    ].assign(files="")
    qc_links = " ".join(_link(f"{QC_DIR}/{n}.csv", f"{n}.csv") for n in qc.tables)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>mocap run report: {html.escape(out.name)}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>mocap run report: {html.escape(out.name)}</h1>",
        "<h2>Run summary</h2>",
        _summary(qc, out),
        "<h2>Failed sessions</h2>",
        _table(
            failed,
            {
                "session": lambda r: (
                    _link(f"{r['session']}/error.txt", r["session"])
                    if (out / r["session"] / "error.txt").is_file()
                    else _esc(r["session"])
                )
            },
            empty="none",
        ),
        "<h2>QC flags: what to check</h2>",
        '<p class="note">Marker offsets are compared in the unscaled model frame (offset / segment scale) '
        "against the dataset median; z = deviation / (1.4826 MAD), largest axis.  Thresholds: "
        "the [qc] section of the run configuration.</p>",
        _table(fl, {"session": folder_link}, empty="no flags"),
        "<h2>Sessions</h2>",
        _table(sess, {"session": folder_link, "files": files_link}),
        "<h2>Joint-centre methods</h2>",
        _table(qc.tables.get("joint_centre_methods"), empty="none"),
        "<h2>Lab frames</h2>",
        '<p class="note">Positions in the outputs (joint_centers.csv x/y/z, markers.csv static_* / '
        "fitted_*) are in each file's own lab frame; the models, IK and the .mot files work in the "
        "model frame, model = R lab (R per session below; lab = R<sup>T</sup> model).</p>",
        _table(qc.tables.get("lab_frames"), {"session": folder_link}, empty="none"),
        "<h2>QC tables</h2>",
        f"<p>{qc_links}</p>",
        "</body></html>",
        "",
    ]
    return "\n".join(parts)


def write_report(out_dir: str | Path, qc: QCResult) -> Path:
    """Write ``DIR/report.html`` atomically."""
    return atomic_write_text(Path(out_dir) / REPORT, render_report(out_dir, qc))


def qc_folder(out: str | Path, config: Config) -> QCResult:
    """Compute and write the QC tables (``DIR/qc/*.csv``) and ``DIR/report.html`` of ``out``.

    What ``mocap qc`` does, and ``mocap run`` at its end; returns the QCResult.
    """
    qc = compute_qc(out, QCOptions.from_config(config))
    write_qc(out, qc)
    write_report(out, qc)
    return qc
