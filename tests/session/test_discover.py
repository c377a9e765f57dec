"""Session folder discovery and loading (symlinked real trials, temp side files)."""

from __future__ import annotations

import pytest

from pipeline.core.config import load_config
from pipeline.core.errors import ConfigError, MarkerSetError, SessionError
from pipeline.io.session import discover_session, load_session
from tests.session.conftest import GAIT2392, HELEN_HAYES, PIG

T = "\t"


def test_static_found_by_name(make_session):
    s = discover_session(make_session("S01", GAIT2392))
    assert s.subject == "S01" and s.static.name == "subject01_static.trc"
    assert [p.name for p in s.motions] == ["subject01_walk1.trc"]
    assert (s.import_variables, s.personal, s.vsk, s.settings) == (None, None, None, None)
    hh = discover_session(make_session("HH", HELEN_HAYES))
    assert hh.static.name == "HHStatic.trb" and [p.name for p in hh.motions] == ["HHMotion.trb", "gait.trb"]
    pig = discover_session(make_session("BELT_C", PIG))  # "cal" in PiG_Calibration
    assert pig.static.name.startswith("PiG_Calibration") and len(pig.motions) == 1


def test_no_static_and_ambiguous_static(make_session):
    walk_only = make_session("W", {"subject01_walk1.trc": GAIT2392["subject01_walk1.trc"]})
    with pytest.raises(SessionError, match=r"no static trial among \['subject01_walk1.trc'\]") as ei:
        discover_session(walk_only)
    assert "session.toml" in ei.value.fix
    two = make_session("X", {**GAIT2392, "PiG_Calibration.c3d": PIG["PiG_Calibration-FlatFoot-Full.c3d"]})
    with pytest.raises(
        SessionError,
        match="several static-trial candidates among "
        r"\['PiG_Calibration.c3d', 'subject01_static.trc'\]",
    ) as ei:
        discover_session(two)
    assert 'static = "<file>"' in ei.value.fix
    (two / "session.toml").write_text(
        'static = "subject01_static.trc"\nsubject = "Anna"\nexclude = ["pig_*"]\n'
    )
    s = discover_session(two)
    assert s.static.name == "subject01_static.trc" and s.subject == "Anna"
    assert [p.name for p in s.motions] == ["subject01_walk1.trc"]


def test_configurable_patterns_and_extensions(make_session):
    folder = make_session(
        "S",
        {
            "S01_ruhe.trc": GAIT2392["subject01_static.trc"],
            "S01_gehen.trc": GAIT2392["subject01_walk1.trc"],
            "HHMotion.TRB": HELEN_HAYES["HHMotion.trb"],
        },
    )
    cfg = load_config().with_values("session", static_patterns=["RUHE"])
    s = discover_session(folder, cfg)
    assert s.static.name == "S01_ruhe.trc" and [p.name for p in s.motions] == [
        "HHMotion.TRB",
        "S01_gehen.trc",
    ]
    only_trc = cfg.with_values("session", extensions=[".trc"])
    assert [p.name for p in discover_session(folder, only_trc).motions] == ["S01_gehen.trc"]


def test_folder_errors(tmp_path, make_session):
    with pytest.raises(SessionError, match="not a folder"):
        discover_session(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("x")
    with pytest.raises(SessionError, match="no trial files"):
        discover_session(tmp_path / "empty")
    static_only = make_session("St", {"a_static.trc": GAIT2392["subject01_static.trc"]})
    assert discover_session(static_only).warnings == (f"{static_only}: no motion trials (static only)",)


@pytest.mark.parametrize(
    "toml, error, message",
    [
        ('statik = "a.trc"\n', ConfigError, "unknown key 'statik'"),
        ("motions = 'walk'\n", ConfigError, "motions must be a list of strings"),
        ("subject = 3\n", ConfigError, "subject must be a string"),
        ("static = [\n", ConfigError, "invalid TOML"),
        ('static = "nope.trc"\n', SessionError, "static 'nope.trc' named in session.toml does not exist"),
        ('static = "subject01_static.trc"\nmotions = ["run*"]\n', SessionError, "'run\\*' matches no trial"),
        ('static = "subject01_static.trc"\npersonal = "p.dat"\n', SessionError, "personal 'p.dat'"),
    ],
)
def test_bad_session_toml(make_session, toml, error, message):
    folder = make_session("S", GAIT2392, {"session.toml": toml})
    with pytest.raises(error, match=message) as ei:
        discover_session(folder)
    assert str(folder) in str(ei.value)


def test_side_files_and_resources(make_session, tmp_path):
    res = tmp_path / "SIMMResources"
    res.mkdir()
    (res / "importVariables.txt").write_text(f"R.Toe.Tip{T}marker{T}RToe\nL.Toe.Tip{T}marker{T}LToe\n")
    folder = make_session(
        "S01",
        GAIT2392,
        {
            "Personal.DAT": "mass = 72.6 kg\n",
            "S01.vsk": "<KinematicModel><Parameters><StaticParameter NAME='Bodymass' VALUE='70'/>"
            "<StaticParameter NAME='Height' VALUE='1803.4'/></Parameters></KinematicModel>",
        },
    )
    cfg = load_config().with_values("session", resources=str(res))
    s = discover_session(folder, cfg)
    assert s.import_variables == res / "importVariables.txt"
    assert s.personal.name == "Personal.DAT" and s.vsk.name == "S01.vsk"
    loaded = load_session(s, cfg)
    assert loaded.personal.mass == 72.6 and loaded.personal.height == pytest.approx(1.8034)
    assert loaded.personal.sources["mass"].startswith("personal.dat ")
    assert loaded.personal.sources["height"].endswith("S01.vsk:Height")
    assert any("mass: 72.6 from personal.dat" in w for w in loaded.warnings)
    st = loaded.static
    assert st.keywords[st.names.index("R.Toe.Tip")] == "RToe"
    assert loaded.vocabulary.evaluate([k for k in st.keywords if k])["lower_body"].satisfied
    # precedence is configurable: VSK first
    vsk_first = cfg.with_values("session", personal_precedence=["vsk", "personal.dat"])
    assert load_session(folder, vsk_first).personal.mass == 70.0
    (folder / "S02.vsk").write_text("<KinematicModel/>")
    with pytest.raises(SessionError, match="several VSK files"):
        discover_session(folder, cfg)


def test_pig_personal_from_c3d_processing(make_session):
    loaded = load_session(make_session("BELT_C", PIG))
    assert loaded.personal.mass == 47.5 and loaded.personal.height == pytest.approx(1.505)
    assert loaded.personal.knee_diameter_l == pytest.approx(0.105)
    assert loaded.personal.sources["mass"].endswith("PiG_Calibration-FlatFoot-Full.c3d:PROCESSING:Bodymass")
    assert loaded.static.first_frame == 30 and loaded.motions[0].first_frame == 148


def test_two_markers_claiming_one_keyword(make_session):
    folder = make_session("S01", GAIT2392, {"importVariables.txt": f"R.Toe.Tip{T}marker{T}RHeel\n"})
    with pytest.raises(MarkerSetError, match="'R.Heel' and 'R.Toe.Tip' both resolve to keyword RHeel") as ei:
        load_session(folder)
    assert ei.value.path.endswith("subject01_static.trc")


def test_unreadable_motion_trial_is_left_out_with_a_finding(make_session):
    """Issue 14 item 7: one unreadable motion trial no longer fails its session."""
    folder = make_session("S01", GAIT2392, {"broken_walk.trc": "PathFileType\t4\n"})
    ls = load_session(folder)
    assert [t.path.name for t in ls.motions] == ["subject01_walk1.trc"]
    (f,) = [f for f in ls.findings if f.code == "trial_failed"]
    assert (f.severity, f.file, f.details["type"]) == ("error", "broken_walk.trc", "UnreadableTrialError")
    assert "header" in f.message and "re-export" in f.fix
    assert f.details["path"].endswith("broken_walk.trc")
    assert any("broken_walk.trc: unreadable" in w for w in ls.warnings)


def test_unreadable_static_trial_fails_the_session(make_session):
    from pipeline.core.errors import UnreadableTrialError

    folder = make_session(
        "S02",
        {"subject01_walk1.trc": GAIT2392["subject01_walk1.trc"]},
        {"S02_static.trc": "PathFileType\t4\n"},
    )
    with pytest.raises(UnreadableTrialError) as ei:
        load_session(folder)
    assert ei.value.path.endswith("S02_static.trc")
