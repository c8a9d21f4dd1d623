"""The package's shape: imports flow one way, with no cycle, and no class grows past a size one can review.

The import graph is read from the source with :mod:`ast` (no module is
imported), counting the imports inside functions too: a cycle hidden behind a
function-level import is still a cycle.  The CLI may defer imports (it keeps
``periodic-ds --help`` fast).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = SRC / "periodic_ds"
MAX_CLASS_LINES = 450
MAX_FUNCTION_LEVEL_IMPORTS = 5  # outside the CLI


def _module_name(path: Path) -> str:
    rel = path.relative_to(SRC).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict:
    return {_module_name(p): p for p in PKG.rglob("*.py")}


def _resolve(mod: str, is_pkg: bool, node: ast.ImportFrom | ast.Import, known: set) -> list:
    """Own modules an import statement refers to (a ``from X import name`` counts ``X.name`` if it is a module)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.split(".")[0] == "periodic_ds"]
    if node.level:
        base = mod.split(".") if is_pkg else mod.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    if target.split(".")[0] != "periodic_ds":
        return []
    out = []
    for a in node.names:
        sub = f"{target}.{a.name}"
        out.append(sub if sub in known else target)
    return out


def _graph():
    mods = _modules()
    known = set(mods)
    edges, nested = {m: set() for m in mods}, []
    for mod, path in mods.items():
        tree = ast.parse(path.read_text())
        is_pkg = path.name == "__init__.py"
        top = set(id(n) for n in tree.body)
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                if isinstance(node, ast.ImportFrom) and node.module == "__future__":
                    continue
                targets = [t for t in _resolve(mod, is_pkg, node, known) if t in known and t != mod]
                edges[mod].update(targets)
                if targets and id(node) not in top:
                    nested.append((mod, node.lineno, targets))
    return edges, nested


def _cycles(edges: dict) -> list:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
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

    sys.setrecursionlimit(max(1000, 10 * len(edges)))
    for v in edges:
        if v not in index:
            visit(v)
    return out


def _without_package_root(edges: dict) -> dict:
    """The root package's lazy re-exports (PEP 562, ``TYPE_CHECKING`` only) are not run-time imports."""
    return {m: {t for t in ts if t != "periodic_ds"} if m != "periodic_ds" else set() for m, ts in edges.items()}


def test_cycle_detection_finds_a_planted_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_between_the_package_modules():
    edges, _ = _graph()
    assert _cycles(_without_package_root(edges)) == []


def test_few_function_level_imports_outside_the_cli():
    _, nested = _graph()
    outside = [n for n in nested if not n[0].startswith("periodic_ds.cli")]
    assert len(outside) <= MAX_FUNCTION_LEVEL_IMPORTS, outside


def test_layers_flow_one_way():
    """The fitted system never imports the estimator, the checks or tuning; checks never import fit or tuning."""
    edges, _ = _graph()

    def reach(m, seen=None):
        seen = set() if seen is None else seen
        for t in edges.get(m, ()):
            if t not in seen:
                seen.add(t)
                reach(t, seen)
        return seen

    below = {"periodic_ds.system": ("periodic_ds.fit", "periodic_ds.verify", "periodic_ds.evaluation",
                                    "periodic_ds.tuning", "periodic_ds.plotting"),
             "periodic_ds.verify": ("periodic_ds.fit", "periodic_ds.tuning", "periodic_ds.plotting"),
             "periodic_ds.evaluation": ("periodic_ds.fit", "periodic_ds.tuning", "periodic_ds.plotting"),
             "periodic_ds.fit": ("periodic_ds.tuning", "periodic_ds.cli", "periodic_ds.sim", "periodic_ds.baselines"),
             "periodic_ds.datasets": ("periodic_ds.energy", "periodic_ds.system", "periodic_ds.fit")}
    for mod, forbidden in below.items():
        reached = reach(mod)
        bad = [r for r in reached if any(r == f or r.startswith(f + ".") for f in forbidden)]
        assert not bad, f"{mod} reaches {bad}"


def test_nothing_but_the_cli_imports_the_app():
    """The drawing page (``periodic_ds.app``, optional dependencies) is an application layer: a consumer only."""
    edges, _ = _graph()
    in_app = lambda m: m == "periodic_ds.app" or m.startswith("periodic_ds.app.")
    bad = [m for m, targets in edges.items() if not in_app(m) and m != "periodic_ds.cli" and any(map(in_app, targets))]
    assert not bad, bad


def test_no_class_is_too_long():
    for path in PKG.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef):
                n = node.end_lineno - node.lineno + 1
                assert n <= MAX_CLASS_LINES, f"{path.name}: class {node.name} has {n} lines"


@pytest.mark.parametrize("heavy", ["torch", "numba", "matplotlib", "sklearn", "fastapi"])
def test_importing_the_package_loads_no_heavy_module(heavy):
    code = f"import sys, periodic_ds; periodic_ds.__version__; print({heavy!r} in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_scripts_import_only_names_the_package_has():
    """benchmarks/, docs/ and examples/ are not imported by the suite: their imports of the package are checked here."""
    import importlib

    root = SRC.parent
    missing = []
    for path in [*root.glob("benchmarks/*.py"), *root.glob("docs/*.py"), *root.glob("examples/*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "periodic_ds":
                mod = importlib.import_module(node.module)
                for a in node.names:
                    if not hasattr(mod, a.name) and f"{node.module}.{a.name}" not in _modules():
                        missing.append(f"{path.relative_to(root)}: {node.module}.{a.name}")
    assert not missing
