"""`mocap run`: a session whose static fails for naming carries the mapping proposal in its
error.txt, the manifest and report.html; accepting the draft makes it run."""

from __future__ import annotations

import json

from pipeline.cli import main
from tests.static.test_real_statics import UNKNOWN_NAMES, renamed_trc


def test_run_reports_the_mapping_proposal(tmp_path, shared_data):
    root = tmp_path / "lab"
    s = root / "S01"
    s.mkdir(parents=True)
    g = shared_data / "opensim" / "gait2392"
    renamed_trc(g / "subject01_static.trc", s / "subject01_static.trc", UNKNOWN_NAMES)
    walk = {k: v for k, v in UNKNOWN_NAMES.items() if "Toe" in k or "Acromium" in k}
    renamed_trc(g / "subject01_walk1.trc", s / "subject01_walk1.trc", walk)
    out = tmp_path / "out"
    assert main(["run", str(root), "--out", str(out)]) == 1
    err = (out / "S01" / "error.txt").read_text()
    assert "stage:   static" in err and "map R.Toe.Nail -> RToe (" in err
    assert "likeliest unmatched markers: RToe: 'R.Toe.Nail'" in err
    rec = [json.loads(x) for x in (out / "manifest.jsonl").read_text().splitlines()]
    rec = [r for r in rec if r.get("kind") == "session" and r["session"] == "S01"][0]
    assert rec["status"] == "failed" and "L.Shoulder.Pad -> LShoulder" in rec["error"]["fix"]
    html = (out / "report.html").read_text()
    assert "map R.Toe.Nail -&gt; RToe" in html or "map R.Toe.Nail -> RToe" in html

    # the one edit: accept the draft, rerun
    assert main(["map", str(s), "--write", "importVariables.txt"]) == 0
    assert main(["run", str(root), "--out", str(out), "--retry-failed"]) == 0
    rec = [json.loads(x) for x in (out / "manifest.jsonl").read_text().splitlines()]
    last = [r for r in rec if r.get("kind") == "session" and r["session"] == "S01"][-1]
    assert last["status"] == "done"
