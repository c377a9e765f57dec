"""``DIR/report.html``: one self-contained page (inline CSS and images, no scripts, relative links).

Sections: run summary, failed sessions with their reasons, failed trials (unreadable
motion trials of sessions that ran) with reason and fix, QC flags (what to
check; each links to its session's section), pictures (marker offsets across
subjects, a markers x trials IK-residual heat map, a missing-data heat map), the
sessions table, one collapsible section per session (its flags, failure and fix,
joint-angle curves), joint-centre methods, lab frames, QC tables.  Tables are built with
``DataFrame.to_html``; every cell is HTML-escaped before links are added, ids are
made from session names by :func:`anchor`.  Pictures are palette PNGs embedded as
``data:`` URIs (:mod:`.figures`; ~10-25 kB per session), read from the run's
dataset (``DIR/dataset/``).  No wall-clock time is written, so the page depends
only on the outputs (``mocap qc`` rewrites the same page).  :func:`qc_folder`
computes the QC, writes its tables, the run-level dataset tables and this page:
the end of ``mocap run`` and all of ``mocap qc``.
"""

from __future__ import annotations

import base64
import html
import logging
import re
from collections.abc import Callable
from pathlib import Path
from urllib.parse import quote

import numpy as np
import pandas as pd

from ..core.atomic import atomic_write_text
from ..core.config import Config
from ..io.dataset import RunData
from .dataset import sync_dataset, write_run_tables
from .figures import AnglesFigure, angle_panels, heatmap_figure, offsets_figure
from .options import QCOptions
from .qc import QC_DIR, QCResult, compute_qc, write_qc

__all__ = ["render_report", "write_report", "REPORT", "anchor"]

_LOG = logging.getLogger(__name__)

REPORT = "report.html"
_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:1.5em;color:#222}
h1{font-size:1.4em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;font-size:.85em;margin:.4em 0}
th,td{border:1px solid #ccc;padding:.2em .45em;text-align:left;vertical-align:top}
th{background:#f0f0f0}tr:nth-child(even) td{background:#fafafa}
.error td{background:#fde8e8!important}.ok{color:#176117}.bad{color:#a00;font-weight:bold}
.kv td:first-child{font-weight:bold}.note{color:#555;font-size:.9em}
img{max-width:100%;height:auto;display:block;margin:.3em 0}
details{border:1px solid #ddd;border-radius:3px;margin:.25em 0;padding:.1em .5em}
details[open]{background:#fcfcfc}summary{cursor:pointer;padding:.15em 0}
details.bad{border-color:#e0a0a0}details.flagged{border-color:#e8c070}
.tag{display:inline-block;font-size:.8em;padding:0 .4em;border-radius:2px;margin-left:.4em}
.tag.bad{background:#fde8e8}.tag.warn{background:#fdf3dc}.tag.ok{background:#e8f5e8}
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


def anchor(session: str) -> str:
    """The id of a session's section: ``session-`` + the name with every character outside
    ``[A-Za-z0-9_-]`` written as ``.XX.`` (hex code): unique, and safe in ids and URLs."""
    return "session-" + re.sub(r"[^A-Za-z0-9_-]", lambda m: f".{ord(m.group()):x}.", str(session))


def _img(png: bytes | None, alt: str, empty: str = "no data") -> str:
    if png is None:
        return f'<p class="note">{html.escape(empty)}</p>'
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _residual_matrix(data: RunData | None, sessions: list[str]):
    """Median IK residual (mm) per marker (rows) x trial (columns) from ``marker_errors``."""
    cols, groups, parts = [], [], []
    if data is None or "marker_errors" not in data.tables:
        return None
    for sname in sessions:
        e = data.session_table("marker_errors", sname, columns=["trial", "marker", "residual"])
        if not len(e):
            continue
        med = e.groupby(["trial", "marker"], sort=True)["residual"].median().unstack("trial")
        for t in med.columns:
            cols.append(f"{sname} {t}" if not str(t).startswith(sname) else str(t))
            groups.append(sname)
        parts.append(med)
    if not parts:
        return None
    m = pd.concat(parts, axis=1)
    m.columns = range(m.shape[1])
    return m.sort_index(), cols, groups


def _missing_matrix(missing: pd.DataFrame | None):
    """Missing fraction per keyword marker (rows) x motion trial (columns) from the QC table."""
    if missing is None or not len(missing):
        return None
    key = missing["session"].astype(str) + "\x00" + missing["trial"].astype(str)
    m = missing.assign(_k=key).pivot_table(
        index="marker", columns="_k", values="missing_fraction", aggfunc="max"
    )
    order = list(dict.fromkeys(key))
    m = m.reindex(columns=order)
    sess = [k.split("\x00", 1)[0] for k in order]
    cols = [k.split("\x00", 1)[1] for k in order]
    cols = [c if c.startswith(s) else f"{s} {c}" for s, c in zip(sess, cols)]
    return m.sort_index(), cols, sess


def _angle_ranges(data: RunData | None, sessions: list[str]) -> dict[str, float]:
    """Per rotational coordinate: median over sessions of its 5-95 % range (deg)."""
    if data is None or "angles" not in data.tables:
        return {}
    per: dict[str, list[float]] = {}
    for sname in sessions:
        a = data.session_table("angles", sname)
        units = a.attrs.get("units", {})
        for c, u in units.items():
            if u != "deg" or c not in a.columns:
                continue
            v = a[c].to_numpy(float)
            v = v[np.isfinite(v)]
            if v.size:
                per.setdefault(c, []).append(float(np.percentile(v, 95) - np.percentile(v, 5)))
    return {c: float(np.median(v)) for c, v in per.items()}


def _session_section(r: dict, out: Path, qc: QCResult, data: RunData | None, panels, has_curves: bool) -> str:
    """One ``<details>`` per session: status, failure and fix, its flags, links, joint angles."""
    name = str(r["session"])
    flags = qc.flags[qc.flags["session"] == name] if len(qc.flags) else qc.flags
    failed = r["status"] != "done"
    n_flags = len(flags)
    cls = "bad" if failed else "flagged" if n_flags else ""
    tags = [f'<span class="tag {"bad" if failed else "ok"}">{html.escape(str(r["status"]))}</span>']
    if n_flags:
        tags.append(f'<span class="tag warn">{n_flags} flag(s)</span>')
    facts = []
    for key, label, fmt in (
        ("trials", "trial(s)", "{:.0f}"),
        ("frames", "frames", "{:.0f}"),
        ("ik_rms_mm", "mm IK RMS", "{:.1f}"),
    ):
        v = r.get(key)
        if v is not None and not (isinstance(v, float) and not np.isfinite(v)):
            facts.append(f"{fmt.format(float(v))} {label}")
    head = (
        f"<summary><b>{html.escape(name)}</b>{''.join(tags)} "
        f'<span class="note">{html.escape(" · ".join(facts))}</span></summary>'
    )
    body = []
    links = []
    if (out / name).is_dir():
        links.append(_link(f"{name}/", "folder"))
        for f in ("static_report.txt", "ik_summary.csv", "missing_data.csv", "error.txt"):
            if (out / name / f).is_file():
                links.append(_link(f"{name}/{f}", f))
    if links:
        body.append(f"<p>{' '.join(links)}</p>")
    if failed:
        rows = [("stage", r.get("stage")), ("error", r.get("error")), ("file", r.get("error_path"))]
        if "-- fix:" not in str(r.get("error")):
            rows.append(("fix", r.get("fix")))
        cells = "".join(
            f"<tr><td>{html.escape(k)}</td><td>{_esc(v)}</td></tr>" for k, v in rows if _esc(v) != ""
        )
        body.append(f'<table class="kv error">{cells}</table>')
    if n_flags:
        body.append(_table(flags[["severity", "check", "trial", "marker", "value", "unit", "z", "message"]]))
    if data is not None and not failed:
        a = data.session_table("angles", name) if "angles" in data.tables else None
        curves = data.session_table("curves", name) if has_curves else None
        if curves is not None and "used" in curves.columns:
            curves = curves[curves["used"].fillna(False).astype(bool)]
        if curves is not None and not len(curves):
            curves = None  # no usable gait cycle: the trials over time
        png = panels.render(a, curves=curves)
        kind = "mean ± SD per gait cycle" if curves is not None else "over time, every trial"
        body.append(
            f'<p class="note">Joint angles ({kind}; right red, left blue dashed).</p>'
            + _img(png, f"joint angles of {name}", "no joint angles")
        )
    open_ = " open" if failed or n_flags else ""
    return f'<details id="{anchor(name)}" class="{cls}"{open_}>{head}{"".join(body)}</details>'


def _heatmap_section(heading: str, note: str, matrix, empty: str, *, alt: str, **figure) -> str:
    """``<h2>``, a note and the heat map of ``matrix`` = ``(rows x columns DataFrame, column
    labels, column groups)`` from :func:`_residual_matrix` / :func:`_missing_matrix`."""
    head = f"<h2>{html.escape(heading)}</h2>"
    if matrix is None:
        return head + f'<p class="note">{html.escape(empty)}</p>'
    m, cols, groups = matrix
    png = heatmap_figure(m.to_numpy(float), [str(x) for x in m.index], cols, groups=groups, **figure)
    return head + f'<p class="note">{html.escape(note)}</p>' + _img(png, alt)


def _pictures(qc: QCResult, data: RunData | None, done: list[str]) -> str:
    parts = ["<h2>Marker offsets across subjects</h2>"]
    parts.append(
        '<p class="note">Per personalised marker, each subject\'s distance from the dataset median '
        "placement (offset divided by the segment's scale factors, in the subject's millimetres); "
        "flagged subjects in red and named.  Markers worn by fewer than [qc] min_subjects are not "
        "judged.</p>"
    )
    parts.append(_img(offsets_figure(qc.tables.get("marker_offsets")), "marker offsets", "no offsets"))
    res = _residual_matrix(data, done)
    vals = res[0].to_numpy(float) if res is not None else np.zeros((0, 0))
    vmax = float(np.nanpercentile(vals, 99)) if np.isfinite(vals).any() else 1.0
    parts.append(
        _heatmap_section(
            "IK residuals: markers × trials",
            "Median residual of each marker over each trial's frames (mm); grey: not in the trial.",
            res,
            "no IK residuals",
            alt="IK residual heat map",
            title="median IK residual per marker and trial",
            label="mm",
            vmax=max(vmax, 1.0),
            cmap="magma_r",
        )
    )
    parts.append(
        _heatmap_section(
            "Missing data: markers × trials",
            "Fraction of each motion trial's frames without the marker (keyword markers; 1 = absent "
            "from the file).",
            _missing_matrix(qc.tables.get("missing")),
            "no motion trials",
            alt="missing-data heat map",
            title="missing fraction per marker and trial",
            label="fraction of frames missing",
            vmax=1.0,
            cmap="Reds",
        )
    )
    return "\n".join(parts)


def render_report(out_dir: str | Path, qc: QCResult) -> str:
    """The HTML text of the report (see the module docstring)."""
    out = Path(out_dir)
    s = qc.sessions
    data = RunData(out) if (out / "dataset").is_dir() else None
    done = [str(x) for x in s.loc[s["status"] == "done", "session"]]

    def section_link(r):
        return f'<a href="#{anchor(r["session"])}">{html.escape(str(r["session"]))}</a>'

    def files_link(r):
        links = [
            _link(f"{r['session']}/{f}", f)
            for f in ("static_report.txt", "ik_summary.csv", "missing_data.csv", "error.txt")
            if (out / r["session"] / f).is_file()
        ]
        return " ".join(links)

    def folder_link(r):
        return (
            _link(f"{r['session']}/", r["session"]) if (out / r["session"]).is_dir() else _esc(r["session"])
        )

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
    tf = qc.tables.get("trial_findings")
    failed_trials = (
        tf[tf["code"] == "trial_failed"][["session", "file", "message", "fix"]].rename(
            columns={"file": "trial", "message": "reason"}
        )
        if tf is not None and len(tf)
        else None
    )
    sess = s[
        [
            "session",
            "status",
            "subject",
            "trials",
            "trials_failed",
            "frames",
            "fit_rms_mm",
            "ik_rms_mm",
            "warnings",
            "flags",
            "seconds",
        ]
    ].assign(folder="", files="")
    ranges = _angle_ranges(data, done)
    panels = AnglesFigure(angle_panels(ranges))
    has_curves = data is not None and "curves" in data.tables
    sections = [_session_section(r, out, qc, data, panels, has_curves) for r in s.to_dict("records")]
    qc_links = " ".join(_link(f"{QC_DIR}/{n}.csv", f"{n}.csv") for n in qc.tables)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>mocap run report: {html.escape(out.name)}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>mocap run report: {html.escape(out.name)}</h1>",
        "<h2>Run summary</h2>",
        _summary(qc, out),
        "<h2>Failed sessions</h2>",
        _table(failed, {"session": section_link}, empty="none"),
        "<h2>Failed trials</h2>",
        '<p class="note">Motion trials that could not be read; their sessions were processed '
        "without them.</p>",
        _table(failed_trials, {"session": folder_link}, empty="none"),
        "<h2>QC flags: what to check</h2>",
        '<p class="note">Marker offsets are compared in the unscaled model frame (offset / segment scale) '
        "against the dataset median; z = deviation / (1.4826 MAD), largest axis.  Thresholds: "
        "the [qc] section of the run configuration.  A session name leads to its section.</p>",
        _table(fl, {"session": section_link}, empty="no flags"),
        _pictures(qc, data, done),
        "<h2>Sessions</h2>",
        _table(sess, {"session": section_link, "folder": folder_link, "files": files_link}),
        '<h2 id="session-sections">Session details</h2>',
        '<p class="note">Click a session to open it; failed and flagged sessions are open.</p>',
        "\n".join(sections),
        "<h2>Joint-centre methods</h2>",
        _table(qc.tables.get("joint_centre_methods"), empty="none"),
        "<h2>Lab frames</h2>",
        '<p class="note">Positions in the outputs (joint_centers.csv x/y/z, markers.csv static_* / '
        "fitted_*) are in each file's own lab frame; the models, IK and the .mot files work in the "
        "model frame, model = R lab (R per session below; lab = R<sup>T</sup> model).</p>",
        _table(qc.tables.get("lab_frames"), {"session": section_link}, empty="none"),
        "<h2>QC tables</h2>",
        f"<p>{qc_links}; the same as Parquet in {_link('dataset/', 'dataset/')} "
        "(<code>pipeline.open_run(DIR)</code>, docs/dataset.md).</p>",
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
    sync_dataset(out, qc.sessions)
    write_run_tables(out, qc)
    write_report(out, qc)
    return qc
