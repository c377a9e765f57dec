"""Run configuration (pipeline/core/config.py): settings declared once on the options dataclasses,
TOML validation with file and line, the generated configs/default.toml and docs tables."""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import pytest

import pipeline
import pipeline.core.config as config
from pipeline.core.config import (
    DEFAULT_CONFIG,
    DEFAULTS_ORIGIN,
    Options,
    config_from_dict,
    key_lines,
    load_config,
    registered_sections,
    setting,
)
from pipeline.core.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]


def test_defaults():
    s = load_config()["session"]
    assert s["static_patterns"] == ("static", "cal", "stand", "tpose")
    assert s["extensions"] == (".trc", ".trb", ".c3d")
    assert s["resources"] is None and s["personal_precedence"] == ("personal.dat", "vsk", "c3d")
    assert s["keep_unknown_markers"] is True and s["dtype"] == "float64"
    assert load_config().origins[("session", "dtype")] == DEFAULTS_ORIGIN
    assert list(registered_sections()) == ["session", "static", "ik", "gait", "run", "qc"]


def test_every_options_class_equals_its_defaults():
    cfg = load_config()
    for sec in registered_sections().values():
        assert sec.options.from_config(cfg) == sec.options(), sec.name


def test_user_file_overrides_single_keys_and_resolves_paths(tmp_path):
    f = tmp_path / "run.toml"
    f.write_text('[session]\nstatic_patterns = ["still"]\nresources = "res/mocap"\n')
    cfg = load_config(f)
    s = cfg["session"]
    assert s["static_patterns"] == ("still",) and s["extensions"] == (".trc", ".trb", ".c3d")
    assert s["resources"] == (tmp_path / "res" / "mocap").resolve()
    assert cfg.origins[("session", "resources")] == str(f) and cfg.sources == (str(f),)


@pytest.mark.parametrize(
    "text, message, line",
    [
        ("[sesion]\n", r"unknown section \[sesion\].*did you mean \['session'\]", 1),
        ("\n[session]\nstatic_pattern = ['x']\n", "unknown key 'static_pattern'.*static_patterns", 3),
        ("[session]\nstatic_patterns = 'static'\n", "expected a list", 2),
        ("[session]\nstatic_patterns = []\n", "non-empty list", 2),
        ("[session]\nstatic_patterns = ['static', ' ']\n", "empty strings", 2),
        ("[session]\nextensions = ['trc']\n", "like \\['.trc'", 2),
        ("[session]\n# dtype = 1\ndtype = 'float16'\n", "'float16' not allowed", 3),
        ("[session]\nkeep_unknown_markers = 'yes'\n", "expected true or false", 2),
        ("[session]\npersonal_precedence = ['vsk', 'vsk']\n", r"twice: \['vsk'\]", 2),
        ("[session]\npersonal_precedence = ['csv']\n", "'csv' not allowed", 2),
        ("session = 3\n", "must be a table", 1),
        ("[session\n", "invalid TOML", 1),
        (
            '[run]\nmodel = """\n[ik]\nchunk = 1\n"""\n[ik]\nchunk = 0\n',
            r"\[ik\]\.chunk: must be >= 1, not 0",
            7,
        ),
        ("ik.rescue_factor = -1\n", r"rescue_factor: must be > 0", 1),
        ("[ik]\nmarker_weights = { RHEE = -1 }\n", r"'RHEE': must be >= 0", 2),
        ("[ik.marker_weights]\nRHEE = 'x'\n", "expected a number", 1),
        ("[ik]\nxtol = 0\n", r"xtol: must be > 0", 2),
        ("[static]\nmin_present_fraction = 1.5\n", r"must be in \(0, 1\]", 2),
        ("[run]\nik_dtype = 'float32'\n", r"\[run\] ik_dtype has moved to \[ik\] dtype", 2),
        ("[run]\nwarm_start = true\n", r"fix: write `warm_start = true` under \[ik\]", 2),
        ("[qc]\nmin_subjects = 2.5\n", "expected an integer", 2),
        ("[qc]\nmax_gap_s = inf\n", "finite", 2),
        ("[qc]\nmax_gap_s = true\n", "a number", 2),
        ("[session]\nresources = 3\n", "expected a path", 2),
    ],
)
def test_bad_configs_name_the_file_and_line(tmp_path, text, message, line):
    f = tmp_path / "run.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message) as ei:
        load_config(f)
    assert ei.value.path == str(f) and ei.value.line == line
    assert str(ei.value).startswith(f"{f}:{line}: ")


def test_missing_file():
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config("/nonexistent/run.toml")


def test_key_lines():
    text = (
        "top = 1\n"
        "[ik]  # solver\n"
        "dtype = 'float32'\n"
        "arr = [\n  'not = a key',\n]\n"
        's = """\nfake = 1\n"""\n'
        "'quoted key' = 2\n"
        "a.b = 3\n"
        "[ik.marker_weights]\n"
        "RHEE = 2.0\n"
        "[[runs]]\n"
        "x = 1\n"
    )
    tomllib.loads(text)  # the scan is only meaningful on valid TOML
    lines = key_lines(text)
    assert lines[("top",)] == 1 and lines[("ik",)] == 2 and lines[("ik", "dtype")] == 3
    assert lines[("ik", "arr")] == 4 and ("ik", "not") not in lines and ("ik", "fake") not in lines
    assert lines[("ik", "quoted key")] == 10 and lines[("ik", "a", "b")] == 11
    assert lines[("ik", "marker_weights")] == 12 and lines[("ik", "marker_weights", "RHEE")] == 13


# --------------------------------------------------------------------------- declaring a section


def _demo_classes():
    """A throw-away section declared exactly as the real ones are (one field = one key)."""

    def _even(v):
        return None if v % 2 == 0 else "must be even"

    @dataclass(frozen=True)
    class DemoOptions(Options, section="test_demo", doc="demo", moved={"old": "test_demo.n"}):
        n: int = setting(2, "a positive even count", ge=1, check=_even)
        w: tuple[float, ...] = setting((1.0,), "weights", gt=0, nonempty=True)
        mode: Literal["a", "b"] = setting("a", "mode")
        tol: float | None = setting(None, "tolerance", gt=0, unset="automatic")
        names: Mapping[str, float] = setting(factory=dict, help="per-name values", le=10)
        where: Path | None = setting(None, "a folder")
        plain: bool = False  # no setting(): still a key (no help text)

    return DemoOptions


@pytest.fixture()
def demo(monkeypatch):
    monkeypatch.setattr(config, "_CLASSES", dict(config._CLASSES))  # undone after the test
    monkeypatch.setattr(config, "_DEFAULTS", {})
    return _demo_classes()


def test_a_section_is_one_dataclass(demo, tmp_path):
    sec = registered_sections()["test_demo"]
    kinds = {k: (s.kind, s.item, s.optional) for k, s in sec.keys.items()}
    assert kinds == {
        "n": ("int", None, False),
        "w": ("list", "float", False),
        "mode": ("str", None, False),
        "tol": ("float", None, True),
        "names": ("table", "float", False),
        "where": ("path", None, True),
        "plain": ("bool", None, False),
    }
    assert sec.keys["mode"].choices == ("a", "b") and sec.keys["plain"].help == ""
    assert load_config()["test_demo"] == {
        "n": 2,
        "w": (1.0,),
        "mode": "a",
        "tol": None,
        "names": {},
        "where": None,
        "plain": False,
    }
    f = tmp_path / "d.toml"
    f.write_text('[test_demo]\nn = 4\nw = [1, 2.5]\ntol = 1e-3\nwhere = "sub"\n[test_demo.names]\nx = 3\n')
    o = demo.from_config(load_config(f))
    assert (o.n, o.w, o.tol, o.names, o.where) == (4, (1.0, 2.5), 1e-3, {"x": 3.0}, tmp_path / "sub")
    assert demo.from_dict({"n": 6}) == dataclasses.replace(demo(), n=6)
    for bad, msg in (
        ({"n": 0}, "must be >= 1"),
        ({"n": 3}, "must be even"),
        ({"n": 1.5}, "an integer"),
        ({"n": True}, "an integer"),
        ({"w": []}, "non-empty"),
        ({"w": [1, "x"]}, "a number"),
        ({"w": [0.0]}, "must be > 0"),
        ({"mode": "c"}, "'c' not allowed"),
        ({"names": {"x": 11}}, "'x': must be <= 10"),
        ({"names": [1]}, "expected a table"),
        ({"old": 2}, r"\[test_demo\] old has moved to \[test_demo\] n"),
        ({"nn": 2}, r"unknown key 'nn'.*did you mean \['n'\]"),
    ):
        with pytest.raises(ConfigError, match=msg):
            config_from_dict({"test_demo": bad}, source="demo.toml")
        with pytest.raises(ConfigError, match=msg):
            demo.from_dict(bad)


def test_python_construction_is_validated_and_normalised(demo):
    o = demo(w=[2, 3], names={"a": 1})
    assert o.w == (2.0, 3.0) and isinstance(o.w, tuple) and o.names == {"a": 1.0}
    with pytest.raises(ConfigError, match=r"\[test_demo\]\.n: must be >= 1"):
        demo(n=-2)
    with pytest.raises(ConfigError, match="'z' not allowed"):
        demo(mode="z")


def test_own_post_init_runs_after_the_declared_checks(monkeypatch):
    monkeypatch.setattr(config, "_CLASSES", dict(config._CLASSES))

    @dataclass(frozen=True)
    class Pair(Options, section="test_pair"):
        lo: float = setting(0.0, "low", ge=0)
        hi: float = setting(1.0, "high", ge=0)

        def __post_init__(self):  # no super() call: the declared checks still run first
            if self.lo > self.hi:
                raise ConfigError("[test_pair] lo must not exceed hi")

    with pytest.raises(ConfigError, match=r"lo: must be >= 0"):
        Pair(lo=-1)
    with pytest.raises(ConfigError, match="must not exceed"):
        Pair(lo=2)
    assert Pair(hi=3).hi == 3.0


def test_options_pickle_and_replace():
    import pickle

    from pipeline.ik import IKOptions

    o = IKOptions(dtype="float32", marker_weights={"RHEE": 2})
    assert pickle.loads(pickle.dumps(o)) == o and o.marker_weights == {"RHEE": 2.0}
    assert dataclasses.replace(o, chunk=5).chunk == 5
    with pytest.raises(ConfigError, match="chunk: must be >= 1"):
        dataclasses.replace(o, chunk=0)


def test_declaration_mistakes_are_caught(monkeypatch):
    monkeypatch.setattr(config, "_CLASSES", dict(config._CLASSES))

    @dataclass(frozen=True)
    class BadDefault(Options, section="test_bad_default"):
        n: int = setting(0, "count", ge=1)

    with pytest.raises(TypeError, match="declared default is invalid"):
        BadDefault.section()

    @dataclass(frozen=True)
    class BadType(Options, section="test_bad_type"):
        n: list[int] = setting(factory=list, help="use tuple[int, ...]")

    with pytest.raises(TypeError, match="unsupported setting type"):
        BadType.section()
    with pytest.raises(ValueError, match=r"\[qc\] declared twice"):

        class Again(Options, section="qc"):
            pass

    with pytest.raises(TypeError, match="needs a default"):
        setting()


# --------------------------------------------------------------------------- the real sections


def test_every_setting_has_a_help_text():
    missing = [s.where for sec in registered_sections().values() for s in sec.keys.values() if not s.help]
    assert not missing, f"give these a help text with setting(default, 'help', ...): {missing}"


def test_every_options_class_of_the_package_is_a_registered_section():
    for m in pkgutil.walk_packages(pipeline.__path__, "pipeline."):
        if m.name.endswith("__main__"):
            continue
        importlib.import_module(m.name)
    declared = {c for c in _subclasses(Options) if c.__module__.startswith("pipeline.")}
    registered = {sec.options for sec in registered_sections().values()}
    assert declared == registered
    assert {c.__module__ for c in declared} == set(config.SECTION_PROVIDERS)


def _subclasses(cls):
    for c in cls.__subclasses__():
        yield c
        yield from _subclasses(c)


def test_generated_files_are_current():
    stale = config.stale_files(ROOT)
    assert not stale, f"out of date: {[str(p) for p in stale]}; run `python -m pipeline.core.config --write`"
    assert DEFAULT_CONFIG == ROOT / "configs" / "default.toml"


def test_default_toml_holds_the_defaults():
    data = tomllib.loads(DEFAULT_CONFIG.read_text(encoding="utf-8"))
    cfg = load_config(DEFAULT_CONFIG)
    assert {s: dict(v) for s, v in cfg.sections.items()} == {
        s: dict(v) for s, v in load_config().sections.items()
    }
    sections = registered_sections()
    assert list(data) == list(sections)
    for name, sec in sections.items():  # every key is written, except unset optional ones
        unset = {k for k, s in sec.keys.items() if s.default is None and s.kind != "path"}
        assert set(data[name]) == set(sec.keys) - unset


def _other_value(s):
    """A valid value different from the default, for every kind of setting."""
    if s.kind == "bool":
        return not s.default
    if s.choices is not None and s.kind != "list":
        return next(c for c in s.choices if c != s.default)
    if s.kind == "list":
        if s.choices is not None:
            return [s.default[-1]] if len(s.default) > 1 else [c for c in s.choices if c not in s.default][:1]
        return list(s.default[:1]) if len(s.default) > 1 else [s.default[0] + "x"]
    if s.kind == "table":
        return {"RHEE": 2.0}
    if s.kind == "path":
        return "elsewhere"
    if s.kind == "str":
        return s.default + "_x"
    base = s.default if s.default is not None else 1e-3
    v = base + 1 if s.kind == "int" else base * 1.5 if base else 0.25
    if s.le is not None and v > s.le:
        v = (base + (s.gt if s.gt is not None else s.ge or 0.0)) / 2
    return v


@pytest.mark.parametrize("section", ["session", "static", "ik", "gait", "run", "qc"])
def test_every_key_is_settable_from_a_file(section, tmp_path):
    """Each declared field of the section is a key a run config can set (the [ik] promise)."""
    sec = registered_sections()[section]
    values = {k: _other_value(s) for k, s in sec.keys.items()}
    f = tmp_path / "all.toml"
    f.write_text(f"[{section}]\n" + "\n".join(f"{k} = {config._toml_value(v)}" for k, v in values.items()))
    o = sec.options.from_config(load_config(f))
    for k, s in sec.keys.items():
        assert getattr(o, k) == s.parse(values[k], base=tmp_path) != s.default, k


def test_with_values():
    c = load_config().with_values("session", static_patterns=["ruhe"])
    assert c["session"]["static_patterns"] == ("ruhe",) and c["session"]["dtype"] == "float64"
    with pytest.raises(ConfigError, match="unknown key"):
        load_config().with_values("session", nope=1)
    with pytest.raises(KeyError, match="no config section"):
        load_config()["ik_nonexistent"]


def test_generator_command(capsys):
    assert config.main([]) == 0
    assert capsys.readouterr().out == DEFAULT_CONFIG.read_text(encoding="utf-8")
    assert config.main(["--check"]) == 0
