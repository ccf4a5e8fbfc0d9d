"""The package's layout rules, read from the source: sizes, import cycles, private names, argparse.

Functions at most 120 lines, modules at most 600, module docstrings at most 30 lines; no import
cycle between modules (imports inside functions count; those under ``if TYPE_CHECKING:`` do not,
they never run); no ``from x import _y`` of another module's private name or private module, in
``src/`` or ``tests/``; ``argparse`` imported only under ``panelrectify.cli``; no production module
imports the simulator (only ``evaluation``, ``cli`` and the numba warm-up may).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from helpers import ROOT

SRC = ROOT / "src"
MAX_FUNCTION, MAX_MODULE, MAX_DOCSTRING = 120, 600, 30


def _modules() -> dict[str, tuple[Path, bool, ast.Module]]:
    out = {}
    for p in sorted((SRC / "panelrectify").rglob("*.py")):
        parts = list(p.relative_to(SRC).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        name = ".".join(parts[:-1] if is_pkg else parts)
        out[name] = (p, is_pkg, ast.parse(p.read_text(encoding="utf-8")))
    return out


MODULES = _modules()


def _runtime_nodes(tree: ast.Module):
    """Every node except those under ``if TYPE_CHECKING:``."""
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", getattr(node.test, "attr", "")) == "TYPE_CHECKING":
            skip.update(id(n) for sub in node.body for n in ast.walk(sub))
    return [n for n in ast.walk(tree) if id(n) not in skip]


def _absolute(name: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = name.split(".")[: None if is_pkg else -1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(name: str, is_pkg: bool, tree: ast.Module) -> list[tuple[str, str | None]]:
    """``(module, imported name or None)`` of every run-time import."""
    out: list[tuple[str, str | None]] = []
    for node in _runtime_nodes(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            out += [(_absolute(name, is_pkg, node), a.name) for a in node.names]
    return out


def _private(dotted: str) -> int | None:
    """Index of the first private part of a dotted name (``_x``, not ``__x__``), or None."""
    return next((k for k, q in enumerate(dotted.split(".")) if q.startswith("_") and not q.startswith("__")), None)


def test_sizes():
    too_long = []
    for name, (path, _, tree) in MODULES.items():
        n = len(path.read_text(encoding="utf-8").splitlines())
        if n > MAX_MODULE:
            too_long.append(f"module {name}: {n} lines")
        doc = ast.get_docstring(tree, clean=False) or ""
        if len(doc.splitlines()) > MAX_DOCSTRING:
            too_long.append(f"module docstring of {name}: {len(doc.splitlines())} lines")
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                k = node.end_lineno - node.lineno + 1
                if k > MAX_FUNCTION:
                    too_long.append(f"function {name}.{node.name}: {k} lines")
    assert not too_long, "; ".join(too_long)


def _graph() -> dict[str, set[str]]:
    g: dict[str, set[str]] = {m: set() for m in MODULES}
    for name, (_, is_pkg, tree) in MODULES.items():
        for mod, attr in _imports(name, is_pkg, tree):
            if attr is not None and f"{mod}.{attr}" in MODULES:
                g[name].add(f"{mod}.{attr}")
            elif mod in MODULES and mod != name:
                g[name].add(mod)
    return g


def _cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out = []
    counter = 0
    for root in g:
        if root in index:
            continue
        work = [(root, iter(sorted(g[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(g[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle():
    cycles = _cycles(_graph())
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def _private_imports(importer: str, is_pkg: bool, tree: ast.Module) -> list[str]:
    bad = []
    for mod, attr in _imports(importer, is_pkg, tree):
        if not mod.startswith("panelrectify"):
            continue
        full = mod if attr is None else f"{mod}.{attr}"
        k = _private(full)
        if k is None:
            continue
        owner = ".".join(full.split(".")[:k])  # the package or module the private part belongs to
        if not (importer == owner or importer.startswith(owner + ".")):
            bad.append(f"{importer} imports {full}")
    return bad


@pytest.mark.parametrize("where", ["src", "tests"])
def test_no_private_names_across_modules(where):
    bad = []
    if where == "src":
        for name, (_, is_pkg, tree) in MODULES.items():
            bad += _private_imports(name, is_pkg, tree)
    else:
        for p in sorted((ROOT / "tests").rglob("*.py")):
            bad += _private_imports(f"tests.{p.stem}", False, ast.parse(p.read_text(encoding="utf-8")))
    assert not bad, "; ".join(bad)


def test_argparse_and_the_simulator_stay_where_they_belong():
    argparse_users, simulator_users = [], []
    for name, (_, is_pkg, tree) in MODULES.items():
        mods = {m for m, _ in _imports(name, is_pkg, tree)}
        if "argparse" in mods and not name.startswith("panelrectify.cli"):
            argparse_users.append(name)
        sim = any(m == "panelrectify.simulate" or m.startswith("panelrectify.simulate.") for m in mods)
        allowed = ("panelrectify.simulate", "panelrectify.evaluation", "panelrectify.cli", "panelrectify._warm")
        if sim and not any(name == a or name.startswith(a + ".") for a in allowed):
            simulator_users.append(name)
    assert not argparse_users, f"argparse outside panelrectify.cli: {argparse_users}"
    assert not simulator_users, f"production modules importing the simulator: {simulator_users}"


def test_private_import_finder_finds_one():
    tree = ast.parse("from ..measure.estimate import _check\nfrom . import _kernels\nfrom ..mapping import grid\n")
    assert _private_imports("panelrectify.measure.psf", False, tree) == [
        "panelrectify.measure.psf imports panelrectify.measure.estimate._check"]
    assert _private_imports("panelrectify.rectify.gpu", False, ast.parse("from . import _cuda_kernels")) == []
    assert _private_imports("panelrectify.calibrate.x", False, ast.parse("from ..rectify import _cuda_kernels")) == [
        "panelrectify.calibrate.x imports panelrectify.rectify._cuda_kernels"]
