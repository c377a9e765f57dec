"""A session's output bytes do not depend on which sessions share its batch (issue 14 item 11).

A resumed run redoes an interrupted session alone, or with other batch mates; its files
must come out byte for byte as in the uninterrupted run.  The archive mixes the four
synthetic layouts (different marker sets, so different free coordinates and batch columns;
one without its legs, so with fallback drivers) with a real OpenSim session (other frame
count, rate, units and markers).
"""

from __future__ import annotations

import torch

from pipeline.archive import run_archive
from pipeline.core.reduce import ordered_sum

IMPORT = (
    "R.Toe.Tip\tmarker\tRToe\nL.Toe.Tip\tmarker\tLToe\nR.Acromium\tmarker\tRShoulder\n"
    "L.Acromium\tmarker\tLShoulder\n"
)


def _session_bytes(out):
    """Every file of the session folders and of their dataset partitions (the run-level
    tables, ``dataset/*.parquet``, hold timings and are left out like ``qc/``)."""
    return {
        str(p.relative_to(out)): p.read_bytes()
        for d in sorted(out.iterdir())
        if d.is_dir() and d.name not in ("qc",) and not d.name.startswith(".")
        for p in sorted(d.rglob("*"))
        if p.is_file() and not (d.name == "dataset" and p.parent == d)
    }


def test_batch_size_1_and_8_write_the_same_bytes(tiny_pool, tmp_path, shared_data):
    root = tmp_path / "archive"
    root.mkdir()
    for s in ("S01", "S02", "S03", "S04"):
        (root / s).symlink_to(tiny_pool / s)
    g = root / "g2392"
    g.mkdir()
    for n in ("subject01_static.trc", "subject01_walk1.trc"):
        (g / n).symlink_to(shared_data / "opensim" / "gait2392" / n)
    (g / "importVariables.txt").write_text(IMPORT)
    one = run_archive([root], tmp_path / "b1", overrides={"run": {"batch_size": 1}})
    eight = run_archive([root], tmp_path / "b8", overrides={"run": {"batch_size": 8}})
    assert one.done == eight.done == 5
    a, b = _session_bytes(tmp_path / "b1"), _session_bytes(tmp_path / "b8")
    assert sorted(a) == sorted(b) and len(a) > 40
    assert [k for k in a if a[k] != b[k]] == []


def test_ordered_sum_ignores_padding_and_neighbours():
    torch.manual_seed(3)
    x = torch.randn(1, 30, 40, 3, dtype=torch.float64)
    padded = torch.cat([x, torch.zeros(1, 10, 40, 3, dtype=torch.float64)], 1)
    batch = torch.cat([padded, torch.randn(3, 40, 40, 3, dtype=torch.float64)], 0)
    ref = ordered_sum(x, 1)
    assert torch.equal(ordered_sum(padded, 1), ref)
    assert torch.equal(ordered_sum(batch, 1)[:1], ref)
    assert torch.allclose(ref, x.sum(1), rtol=0, atol=1e-13)
    assert ordered_sum(torch.zeros(2, 0, 3), 1).shape == (2, 3)
