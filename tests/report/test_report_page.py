"""report.html of `make demo`: pictures, a section per session, flags linking to it, escaping,
size; and the page rendered by headless Chromium (loads, no errors, every image decoded)."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
from io import BytesIO
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from pipeline.io.dataset import open_run, partition_dir
from pipeline.report.dataset import write_parquet
from pipeline.report.figures import AnglesFigure
from pipeline.report.html import anchor, render_report
from pipeline.report.qc import compute_qc

_IMG = re.compile(r'<img alt="([^"]*)" src="data:image/png;base64,([A-Za-z0-9+/=]+)">')


def _page(out: Path) -> str:
    return (out / "report.html").read_text(encoding="utf-8")


def test_page_has_pictures_sections_and_links(demo_run):
    page = _page(demo_run)
    assert "<script" not in page.lower()  # one self-contained page, no scripts
    imgs = {alt: base64.b64decode(data) for alt, data in _IMG.findall(page)}
    done = [f"joint angles of S0{k}" for k in range(1, 6)]
    assert set(imgs) == {"marker offsets", "IK residual heat map", "missing-data heat map", *done}
    for alt, png in imgs.items():
        im = Image.open(BytesIO(png))
        assert im.format == "PNG" and im.width >= 300 and im.height >= 150, alt
        assert len(png) < (60_000 if alt in done else 150_000), (alt, len(png))
    assert len(page) < 600_000
    # every session has a section; the failed and the flagged one are open, with their reasons
    for s in ("S01", "S02", "S03", "S04", "S05", "S06"):
        assert f'<details id="{anchor(s)}"' in page
    assert re.search(r'<details id="session-S06" class="bad" open>', page)
    assert re.search(r'<details id="session-S05" class="flagged" open>', page)
    assert re.search(r'<details id="session-S01" class="">', page)  # collapsed
    s06 = page[page.index('id="session-S06"') :].split("</details>", 1)[0]
    assert "truncated C3D" in s06 and "re-export the trial" in s06 and "S06_static.c3d" in s06
    # every QC flag links to its session's section
    flags = pd.read_csv(demo_run / "qc" / "flags.csv")
    assert sorted(zip(flags["check"], flags["session"])) == [
        ("marker_offset", "S05"),
        ("session_failed", "S06"),
    ]
    table = page[page.index("<h2>QC flags") :].split("</table>", 1)[0]
    assert (
        table.count('<a href="#session-S05">S05</a>') == 1
        and table.count('<a href="#session-S06">S06</a>') == 1
    )
    ids = set(re.findall(r'id="([^"]+)"', page))
    assert set(re.findall(r'href="#([^"]+)"', page)) <= ids


def test_mocap_qc_rewrites_the_same_page(demo_run, tmp_path):
    from pipeline.cli import main as cli_main

    out = tmp_path / "out"
    shutil.copytree(demo_run, out)
    page = (demo_run / "report.html").read_text()
    assert cli_main(["qc", str(out)]) == 0
    new = (out / "report.html").read_text()
    # the same pictures, byte for byte; only the output folder's path differs
    assert new.replace(str(out), "") == page.replace(str(demo_run), "")


def test_hostile_names_are_escaped(demo_run, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(demo_run, out)
    qc = compute_qc(out)
    evil = '<img src=x onerror=alert(1)>"&$\\frac{'  # HTML, and mathtext that would not parse
    qc.tables["sessions"]["subject"] = evil
    qc.tables["flags"].loc[:, "marker"] = evil
    qc.tables["flags"].loc[:, "message"] = evil
    qc.tables["marker_offsets"]["marker"] = evil
    page = render_report(out, qc)
    assert "onerror=alert" not in page.replace("onerror=alert(1)&gt;", "")
    assert "&lt;img src=x onerror=alert(1)&gt;&quot;&amp;$\\frac{" in page
    assert len(_IMG.findall(page)) == 8  # the offsets picture drew the label as text
    assert anchor('a<b>"c d') == "session-a.3c.b.3e..22.c.20.d" and anchor("S-01_x") == "session-S-01_x"


def _chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if path := shutil.which(name):
            return path
    pytest.skip(
        "Chromium is not installed (apt-get install -y chromium; .ci/run installs it where apt works)"
    )


_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
]
_PROBE = """<script>
window.__errors = [];
window.addEventListener("error", e => window.__errors.push(String(e.message || ("failed: " + (e.target && e.target.tagName)))), true);
window.addEventListener("load", () => {
  const imgs = [...document.images];
  document.querySelectorAll("details").forEach(d => d.open = true);
  const r = {images: imgs.length, decoded: imgs.filter(i => i.complete && i.naturalWidth > 0).length,
             errors: window.__errors, details: document.querySelectorAll("details").length,
             title: document.title};
  const pre = document.createElement("pre"); pre.id = "probe"; pre.textContent = JSON.stringify(r);
  document.body.appendChild(pre);
});
</script>"""


def _browser(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    profile = tmp_path / f"profile{len(list(tmp_path.glob('profile*')))}"
    cmd = [_chromium(), *_FLAGS, f"--user-data-dir={profile}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


def test_chromium_renders_the_page_with_its_images(demo_run, tmp_path):
    page = _page(demo_run)
    n_img = len(_IMG.findall(page))
    probe = tmp_path / "probe.html"
    probe.write_text(page.replace("</head>", _PROBE + "</head>", 1), encoding="utf-8")
    r = _browser(tmp_path, "--virtual-time-budget=15000", "--dump-dom", probe.as_uri())
    m = re.search(r'<pre id="probe">(.*?)</pre>', r.stdout, re.S)
    assert m, (r.returncode, r.stderr[-2000:])
    res = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    assert res["errors"] == [] and res["details"] == 6
    assert res["images"] == n_img == 8 and res["decoded"] == n_img
    assert res["title"] == f"mocap run report: {demo_run.name}"

    shot = tmp_path / "report.png"
    r = _browser(
        tmp_path, f"--screenshot={shot}", "--window-size=1280,2200", (demo_run / "report.html").as_uri()
    )
    assert shot.is_file(), (r.returncode, r.stderr[-2000:])
    im = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert im.shape[:2] == (2200, 1280)
    colourful = (im.max(-1) - im.min(-1)) > 60  # the pictures, not grey text on white
    assert colourful.mean() > 0.02


def test_gait_cycles_give_mean_and_sd_curves(demo_run, tmp_path):
    """With a gait stage's ``curves`` table in the dataset, a session's panels show the mean +- SD
    over its used cycles per side (here planted for S01: 3 used right cycles, 1 unused)."""
    out = tmp_path / "out"
    shutil.copytree(demo_run, out)
    pct = np.linspace(0.0, 100.0, 101)
    rows = []
    for cycle, (amp, used) in enumerate([(50.0, True), (60.0, True), (70.0, True), (500.0, False)]):
        rows.append(
            pd.DataFrame(
                {
                    "trial": "S01_walk01",
                    "side": "right",
                    "cycle": cycle + 1,
                    "used": used,
                    "percent": pct,
                    "knee_flexion_deg": amp * np.sin(np.pi * pct / 100.0),
                }
            )
        )
    curves = pd.concat(rows, ignore_index=True)
    shutil.rmtree(out / "dataset" / "curves")  # the demo's own cycles (tests/gait/test_run_gait.py)
    part = partition_dir(out, "curves", "S01")
    part.mkdir(parents=True)
    write_parquet(part / "part-0.parquet", "curves", curves.assign(subject="S01"))
    assert set(open_run(out).curves["session"]) == {"S01"}
    page = render_report(out, compute_qc(out))
    s01 = page[page.index('id="session-S01"') :].split("</details>", 1)[0]
    s02 = page[page.index('id="session-S02"') :].split("</details>", 1)[0]
    assert "mean ± SD per gait cycle" in s01 and "over time, every trial" in s02

    fig = AnglesFigure([("knee_flexion", "knee_flexion_r", "knee_flexion_l")])
    png = fig.render(open_run(out).session_table("angles", "S01"), curves=curves)
    assert png is not None and Image.open(BytesIO(png)).format == "PNG"
    ax = fig.axes[0]
    (mean,) = ax.lines  # the right side only: no left cycles
    np.testing.assert_allclose(mean.get_xdata(), pct)
    np.testing.assert_allclose(
        mean.get_ydata(), 60.0 * np.sin(np.pi * pct / 100.0), atol=1e-9
    )  # unused left out
    band = ax.collections[0].get_paths()[0].vertices[:, 1]
    sd = np.std([50.0, 60.0, 70.0], ddof=1)
    assert band.max() == pytest.approx(60.0 + sd, abs=1e-6) and band.min() == pytest.approx(
        0.0 - 0.0, abs=1e-6
    )
