"""Fuzzing: mutated real TRC, TRB and C3D files give a valid Trial or a PipelineError.

Seeds are small real files (the quirk TRCs, TRBs cut to a few frames, C3Ds
written by ``write_c3d`` from real trials, and three small wild C3Ds that only
the project's decoder reads: SGI big-endian, DEC, a non-standard parameter
section) so that each example costs about a millisecond.  Mutations: bit flips, truncation, u16/float overwrites with
extreme values (huge counts), chunk deletion/duplication/insertion and
headers grafted from another seed.  Any other exception fails; a hang kills
the run through faulthandler after 60 s.  Derandomized for reproducibility.
"""

from __future__ import annotations

import faulthandler
import logging
import math
import random
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline import read_trial
from pipeline.core.errors import PipelineError
from pipeline.io.c3d import write_c3d
from pipeline.io.trial import Trial

logging.getLogger("pipeline.io.readers").setLevel(logging.CRITICAL)

SETTINGS = dict(
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
U16 = [0, 1, 2, 3, 0x7F, 0x80, 0xFF, 0x100, 0x600, 0x7FFF, 0x8000, 0xFFFE, 0xFFFF]
TOKENS = [
    b"\t",
    b"\n",
    b"\r\n",
    b" ",
    b"",
    b"nan",
    b"NaN",
    b"-",
    b"e",
    b"E+",
    b"1e999",
    b"inf",
    b"0",
    b"9" * 40,
    b"Frame#",
    b"Time",
    b"X1",
    b"\t\t\t",
    b"\n\n",
    b"mm",
    b"PathFileType\t4",
    b"\xc3\xa9",
    b"\xff",
    b"abc",
]
F32 = [math.nan, math.inf, -math.inf, -1.0, 0.0, 1e-30, 1e30, -1e30, 9999999.0]


def _small_trb(raw: bytes, frames: int) -> bytes:
    hi, lo = struct.unpack_from("<HH", raw, 8)
    pos = (hi << 16 | lo) * 4
    for _ in range(frames):
        pos += 4 * struct.unpack_from("<H", raw, pos + 8)[0]
    return raw[:pos]


@pytest.fixture(scope="module")
def seeds(shared_data, tmp_path_factory):
    q = shared_data / "trc_quirks"
    d = tmp_path_factory.mktemp("seeds")
    c3d = []
    for name in ("exampleFormat.trc", "dataWithNaNsOfDifferentCases.trc"):
        t = read_trial(q / name)
        c3d.append(write_c3d(d / (name + ".c3d"), t.replace(first_frame=7)).read_bytes())
    return {
        ".trc": [
            (q / n).read_bytes()
            for n in (
                "exampleFormat.trc",
                "dataWithEformat.trc",
                "dataWithNaNsOfDifferentCases.trc",
                "gait10dof18musc_walk_CRLF_line_ending.trc",
            )
        ],
        ".trb": [
            _small_trb((shared_data / "btk/Anto.trb").read_bytes(), 3),
            _small_trb((shared_data / "btk/HHMotion.trb").read_bytes(), 192),
        ],
        # + real files for the project's decoder: big-endian, DEC, a non-standard section
        ".c3d": c3d
        + [
            (shared_data / "wild/c3d" / n).read_bytes()
            for n in (
                "c3d.org_sample02_sgi_int.c3d",
                "c3d.org_sample02_DEC_INT.C3D",
                "others_badParameterOffset.c3d",
            )
        ],
    }


@st.composite
def mutated(draw, pool: list[bytes], others: list[bytes]) -> bytes:
    """A seed with 1-4 mutations at uniformly drawn places.

    Hypothesis draws only the seed of a ``random.Random``: its own integers
    cluster at 0, which would mostly break the magic bytes.
    """
    b = bytearray(draw(st.sampled_from(pool)))
    text = b.startswith(b"PathFileType")
    rnd = random.Random(draw(st.integers(0, 2**63)))
    for _ in range(rnd.randint(1, 4)):
        n = len(b)
        if n < 24:
            break
        lo = 0 if rnd.random() < 0.1 else 12  # spare the magic most of the time
        i = rnd.randint(lo, min(n, 4096) - 4)  # most structure lives in the first 4 KB
        op = rnd.choice(["flip", "cut", "u16", "f32", "del", "dup", "ins", "graft"])
        if text and op in ("u16", "f32", "flip") and rnd.random() < 0.9:
            op = "token"  # keep a TRC text so that its parser, not the sniffer, is hit
        if op == "token":
            b[i : i + rnd.randint(0, 8)] = rnd.choice(TOKENS)
        elif op == "flip":
            for _ in range(rnd.randint(1, 8)):
                j = rnd.randrange(lo, n)
                b[j] ^= 1 << rnd.randrange(8)
        elif op == "cut":
            b = b[: rnd.randrange(lo, n)]
        elif op == "u16":
            b[i : i + 2] = struct.pack("<H", rnd.choice(U16))
        elif op == "f32":
            b[i : i + 4] = struct.pack("<f", rnd.choice(F32))
        elif op == "del":
            del b[i : i + rnd.randint(1, 600)]
        elif op == "dup":
            b[i:i] = b[rnd.randrange(n) :][: rnd.randint(1, 600)]
        elif op == "ins":
            b[i:i] = bytes(rnd.randrange(256) for _ in range(rnd.randint(1, 32)))
        else:  # another seed's header in front of this body
            other = rnd.choice(others)
            k = rnd.randint(1, min(len(other), 2048))
            b = bytearray(other[:k]) + b[k:]
    return bytes(b)


def _outcome(path) -> None:
    faulthandler.dump_traceback_later(60, exit=True)
    try:
        t = read_trial(path)
    except PipelineError as e:
        assert str(path) in str(e)
        return
    finally:
        faulthandler.cancel_dump_traceback_later()
    assert isinstance(t, Trial)
    assert t.positions.dtype == np.float64 and t.positions.shape == (t.n_frames, len(t.names), 3)
    assert t.n_frames >= 1 and t.n_markers >= 1
    p = t.positions
    assert np.all(np.isfinite(p) | np.isnan(p))
    assert math.isfinite(t.rate) and t.rate > 0 and t.first_frame >= 1
    assert len(set(t.names)) == len(t.names)


def _run(seeds, tmp_path_factory, ext, n):
    d = tmp_path_factory.mktemp("fuzz" + ext[1:])
    others = [s for e, pool in seeds.items() if e != ext for s in pool]

    @settings(max_examples=n, **SETTINGS)
    @given(data=mutated(seeds[ext], others))
    def run(data):
        p = d / f"case{ext}"
        p.write_bytes(data)
        _outcome(p)

    run()


def test_fuzz_trc(seeds, tmp_path_factory):
    _run(seeds, tmp_path_factory, ".trc", 1200)


def test_fuzz_trb(seeds, tmp_path_factory):
    _run(seeds, tmp_path_factory, ".trb", 1000)


def test_fuzz_c3d(seeds, tmp_path_factory):
    _run(seeds, tmp_path_factory, ".c3d", 1000)
