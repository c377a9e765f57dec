"""The package's layering, from its import graph (ast): no cycle, no upward import, no import
inside a function except of an optional dependency.  docs/architecture.md states the rule.

Layers, bottom to top: ``core -> io -> model -> ik -> static -> gait -> report -> archive -> cli``.
The layer of ``pipeline.<name>...`` is ``<name>``; a module may import its own layer and the
layers below.  ``synth`` (test data) may import anything below ``report``, and nothing imports
it.  The root ``pipeline/__init__.py`` only maps names lazily (core.lazy): it counts as core.
Every import statement counts, at module level (``TYPE_CHECKING`` blocks included) or not.
The checker itself is tested on small planted packages at the end.
"""

from __future__ import annotations

import ast
import importlib
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "pipeline"
LAYERS = ("core", "io", "model", "ik", "static", "gait", "report", "archive", "cli")
#: side packages: may import the layers strictly below the named one; no layer imports them
SIDE = {"synth": "report"}
#: the only imports allowed inside functions: optional dependencies, with the reason
OPTIONAL_DEPENDENCIES = {
    "ezc3d": "compiled extension, needed for C3D only: TRC/TRB reading works where it cannot load",
    "dask": "optional: only RunData.to_dask (the dataset reads into pandas without it) and the "
    "cluster engine (pipeline/archive/cluster.py: dask.config)",
    "distributed": "optional (the `cluster` extra): mocap run --jobs N > 1 / --scheduler only",
}

# Known exceptions, each owned by another change in progress.  Empty these; never add to them.
ALLOWED_CYCLES: list[frozenset] = []
#: (module, imported module) inside functions
ALLOWED_FUNCTION_IMPORTS: set[tuple[str, str]] = set()


# ------------------------------------------------------------------ the checker
@dataclass(frozen=True)
class Import:
    src: str  # importing module
    dst: str  # imported module (deepest module of the package it names), or external top name
    line: int
    in_function: bool
    internal: bool


def module_names(root: Path, package: str) -> dict[str, Path]:
    out = {}
    for p in sorted((root / package).rglob("*.py")):
        parts = list(p.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _module_level(tree: ast.Module) -> set[int]:
    """ids of the import nodes that run at import time: top level, or in a top-level
    ``if``/``try`` (``TYPE_CHECKING``, ``try: import x except ImportError``)."""
    ids = set()
    for node in tree.body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            ids.add(id(node))
        elif isinstance(node, (ast.If, ast.Try)):
            ids |= {id(n) for n in ast.walk(node) if isinstance(n, (ast.Import, ast.ImportFrom))}
    return ids


def scan(root: Path, package: str = PACKAGE) -> tuple[dict[str, Path], list[Import]]:
    """Every import statement of every module of ``package`` under ``root``."""
    mods = module_names(root, package)

    def deepest(name: str) -> str | None:
        while name not in mods and "." in name:
            name = name.rsplit(".", 1)[0]
        return name if name in mods else None

    imports = []
    for m, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        top = _module_level(tree)
        here = m.split(".") if path.name == "__init__.py" else m.split(".")[:-1]
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here[: len(here) - (node.level - 1)]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                # `from pkg import submodule` names the submodule
                targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in mods else mod for a in node.names]
            else:
                continue
            for t in targets:
                internal = t == package or t.startswith(package + ".")
                dst = deepest(t) if internal else t.split(".")[0]
                if dst is None or dst == m:
                    continue
                imports.append(Import(m, dst, node.lineno, id(node) not in top, internal))
    return mods, imports


def layer_of(module: str, package: str = PACKAGE) -> str:
    parts = module.split(".")
    return "core" if len(parts) == 1 else parts[1]  # the root __init__ only maps names lazily


def upward_imports(imports: list[Import], package: str = PACKAGE) -> list[Import]:
    """Imports into a higher layer, of a side package, or by a side package of its bound or above."""
    rank = {name: i for i, name in enumerate(LAYERS)}
    bad = []
    for imp in imports:
        if not imp.internal:
            continue
        a, b = layer_of(imp.src, package), layer_of(imp.dst, package)
        if a == b:
            continue
        if b in SIDE or (a not in rank and a not in SIDE) or b not in rank:
            bad.append(imp)  # nothing imports a side package; unknown layers are errors
        elif a in SIDE:
            if rank[b] >= rank[SIDE[a]]:
                bad.append(imp)
        elif rank[b] > rank[a]:
            bad.append(imp)
    return bad


def cycles(mods: dict[str, Path], imports: list[Import]) -> list[frozenset[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for imp in imports:
        if imp.internal:
            graph[imp.src].add(imp.dst)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = set()
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.add(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(frozenset(comp))
    return out


def function_level_imports(imports: list[Import], allowed=frozenset()) -> list[Import]:
    return [
        imp
        for imp in imports
        if imp.in_function and imp.dst not in OPTIONAL_DEPENDENCIES and (imp.src, imp.dst) not in allowed
    ]


def _show(imps: list[Import], *, lines: bool = True) -> list[str]:
    return [f"{i.src}{f':{i.line}' if lines else ''} imports {i.dst}" for i in imps]


# ------------------------------------------------------------------ the package
@pytest.fixture(scope="module")
def graph():
    return scan(ROOT)


def test_no_import_cycles(graph):
    mods, imports = graph
    found = cycles(mods, imports)
    assert [sorted(c) for c in found if c not in ALLOWED_CYCLES] == []
    stale = [sorted(c) for c in ALLOWED_CYCLES if c not in found]
    assert stale == [], "this cycle is gone: remove it from ALLOWED_CYCLES"


def test_no_upward_imports(graph):
    _, imports = graph
    assert _show(upward_imports(imports)) == []


def test_no_function_level_imports_except_optional_dependencies(graph):
    _, imports = graph
    assert _show(function_level_imports(imports, ALLOWED_FUNCTION_IMPORTS)) == []
    used = {(i.src, i.dst) for i in imports if i.in_function}
    assert sorted(ALLOWED_FUNCTION_IMPORTS - used) == [], "fixed: remove it from ALLOWED_FUNCTION_IMPORTS"


def test_every_layer_and_side_package_exists_or_is_planned():
    present = {p.name for p in (ROOT / PACKAGE).iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert present - set(LAYERS) - set(SIDE) == set()  # a new subpackage needs its place in LAYERS
    assert set(LAYERS) - present <= {"gait"}  # gait: planned, not built yet


def test_one_export_style_explicit_all_resolving_downwards():
    """Every subpackage ``__init__`` declares ``__all__``; every name resolves; a lazy export
    never points into a higher layer."""
    rank = {name: i for i, name in enumerate(LAYERS)}
    for m, path in module_names(ROOT, PACKAGE).items():
        if path.name != "__init__.py":
            continue
        pkg = importlib.import_module(m)
        assert isinstance(getattr(pkg, "__all__", None), list), f"{m}: no explicit __all__"
        for name in pkg.__all__:
            getattr(pkg, name)
        for target in getattr(pkg, "_LAZY", {}).values():
            resolved = importlib.util.resolve_name(target, m)
            a, b = layer_of(m), layer_of(resolved)
            assert m == PACKAGE or a == b or (a in rank and b in rank and rank[b] <= rank[a]), (m, target)


def test_solve_motions_is_exported_where_users_look():
    import pipeline
    import pipeline.ik
    from pipeline.ik.session import solve_motions

    assert pipeline.solve_motions is solve_motions and pipeline.ik.solve_motions is solve_motions


# ------------------------------------------------------------------ the checker, on planted faults
def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / PACKAGE / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(text))
    for d in [tmp_path / PACKAGE, *(tmp_path / PACKAGE).rglob("*")]:
        if d.is_dir() and not (d / "__init__.py").exists():
            (d / "__init__.py").write_text("")
    return tmp_path


CLEAN = {
    "core/a.py": "import numpy\n",
    "io/b.py": "from ..core import a\nfrom ..core.a import numpy\n",
    "model/c.py": "from ..io.b import a\n\ndef f():\n    import ezc3d\n",
    "cli/run.py": "from ..model import c\nfrom ..io import b\n",
    "synth/s.py": "from ..model.c import a\n",
    "__init__.py": "from .core import a\n",
}


def test_the_checker_passes_a_clean_package(tmp_path):
    mods, imports = scan(_package(tmp_path, CLEAN))
    assert cycles(mods, imports) == []
    assert upward_imports(imports) == []
    assert function_level_imports(imports) == []
    assert {(i.src, i.dst) for i in imports if i.internal} >= {
        ("pipeline.io.b", "pipeline.core.a"),
        ("pipeline.cli.run", "pipeline.model.c"),
        ("pipeline", "pipeline.core.a"),
    }


@pytest.mark.parametrize(
    "planted, kind, expect",
    [
        ({"core/a.py": "from ..io import b\n"}, "upward", "pipeline.core.a imports pipeline.io.b"),
        (
            {"io/b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..cli.run import x\n"},
            "upward",
            "pipeline.io.b imports pipeline.cli.run",
        ),
        (
            {"report/r.py": "import pipeline.archive.z\n", "archive/z.py": ""},
            "upward",
            "pipeline.report.r imports pipeline.archive.z",
        ),
        (
            {"synth/s.py": "from ..report import q\n", "report/q.py": ""},
            "upward",
            "pipeline.synth.s imports pipeline.report.q",
        ),
        ({"model/c.py": "from ..synth import s\n"}, "upward", "pipeline.model.c imports pipeline.synth.s"),
        ({"extra/x.py": "from ..core import a\n"}, "upward", "pipeline.extra.x imports pipeline.core.a"),
        (
            {"model/c.py": "def f():\n    from ..io import b\n"},
            "function",
            "pipeline.model.c imports pipeline.io.b",
        ),
        (
            {"model/c.py": "class C:\n    def f(self):\n        import pandas\n"},
            "function",
            "pipeline.model.c imports pandas",
        ),
        (
            {"io/b.py": "from . import d\n", "io/d.py": "def f():\n    from .b import x\n"},
            "cycle",
            ["pipeline.io.b", "pipeline.io.d"],
        ),
        (
            {
                "io/b.py": "from .d import y\n",
                "io/d.py": "from .e import z\n",
                "io/e.py": "from . import b\n",
            },
            "cycle",
            ["pipeline.io.b", "pipeline.io.d", "pipeline.io.e"],
        ),
    ],
)
def test_the_checker_finds_planted_violations(tmp_path, planted, kind, expect):
    mods, imports = scan(_package(tmp_path, {**CLEAN, **planted}))
    if kind == "upward":
        assert expect in _show(upward_imports(imports), lines=False)
    elif kind == "function":
        assert expect in _show(function_level_imports(imports), lines=False)
    else:
        assert [sorted(c) for c in cycles(mods, imports)] == [expect]
