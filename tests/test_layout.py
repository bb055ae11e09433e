"""The layout: folders are stages, every import points down, each package names its public face.

Read from the sources with `ast` (every import statement: module level, inside functions and under
``TYPE_CHECKING``), so a circle or an upward import fails here before it fails at import time.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from collections import defaultdict
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("ibr", "harness")

STAGES = {"errors": 0, "processes": 0, "machine": 0, "scene": 1, "render": 2, "score": 3, "evaluate": 4,
          "outputs": 5, "placement": 6, "measure": 7, "jobs": 8, "suite": 9, "cli": 10,
          "pytest_plugin": 11}
"""harness's stages, lowest first: a module may import from its own stage and those below (ibr is below all)."""

COMMAND_PROTOCOL = {"add_arguments", "run"}
"""Names every ``harness.cli.<command>`` module defines, with one meaning: the dispatcher's protocol."""


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@cache
def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


@cache
def _lazy_faces() -> dict[str, dict[str, str]]:
    """Per package, its lazily attached public names and the module each comes from (`ibr.lazy.attach`)."""
    faces = {}
    for name, path in _modules().items():
        if path.name != "__init__.py":
            continue
        for node in ast.walk(_tree(path)):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "attach":
                mapping = ast.literal_eval(node.args[1])
                faces[name] = {k: f"{name}.{v.split(':')[0]}" for k, v in mapping.items()}
    return faces


def _imported(module: str, path: Path) -> set[str]:
    """The modules of ``PACKAGES`` (or ``tests``) that ``module`` imports anywhere in its source."""
    mods, out = _modules(), set()
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
                base = ".".join(base[:len(base) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module
            for a in node.names:
                full = f"{base}.{a.name}"
                out.add(full if full in mods else _lazy_faces().get(base, {}).get(a.name, base))
    return {m for m in out if m.split(".")[0] in (*PACKAGES, "tests")}


@cache
def _graph() -> dict[str, set[str]]:
    return {m: _imported(m, p) for m, p in _modules().items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module, or a module importing itself (Tarjan)."""
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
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
            if len(comp) > 1 or v in graph[v]:
                found.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_no_import_circle_in_ibr_or_harness():
    assert _cycles(_graph()) == []


def test_cycle_finder_finds_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def _stage(module: str) -> int | None:
    parts = module.split(".")
    return -1 if parts[0] == "ibr" else STAGES.get(parts[1]) if len(parts) > 1 else None


def test_every_import_points_down_the_stages():
    up = sorted(f"{m} -> {t}" for m, targets in _graph().items() for t in targets
                if t.split(".")[0] in PACKAGES and None not in (_stage(m), _stage(t)) and _stage(t) > _stage(m))
    assert up == []
    assert set(STAGES) == {_module_name(p).split(".")[1] for p in (ROOT / "harness").iterdir()
                           if p.suffix == ".py" and p.stem != "__init__" or (p / "__init__.py").exists()}


def test_ibr_imports_neither_harness_nor_a_renderer():
    for m, p in _modules().items():
        if m.startswith("ibr"):
            assert not any(t.startswith("harness") for t in _graph()[m]), m
            assert "mitsuba" not in p.read_text() or "never imports mitsuba" in p.read_text() or m == "ibr", m


def test_harness_top_level_is_small_and_every_package_names_its_face():
    top = [p for p in (ROOT / "harness").glob("*.py")]
    assert len(top) <= 6, [p.name for p in top]
    for name, path in _modules().items():
        if path.name == "__init__.py":
            text = path.read_text()
            assert "__all__" in text, f"{name} has no __all__"


def test_the_command_line_imports_only_the_chosen_command():
    """No import inside a function of harness/cli/, but the dispatcher's one import of the chosen command."""
    nested = []
    for path in sorted((ROOT / "harness" / "cli").glob("*.py")):
        for fn in ast.walk(_tree(path)):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                nested += [f"{path.name}:{n.lineno}" for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert nested == []
    dispatcher = (ROOT / "harness" / "cli" / "__init__.py").read_text()
    assert dispatcher.count("import_module(") == 1
    code = ("import sys\nfrom harness.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in sys.modules if m.startswith(('harness.cli.', 'mitsuba', 'drjit', 'numpy', "
            "'scipy', 'moderngl', 'numba'))))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "usage: ibr-harness" in proc.stdout and "bench" in proc.stdout
    assert proc.stdout.strip().splitlines()[-1] == "[]"


def _tree_imports(folder: Path) -> dict[str, set[str]]:
    out = {}
    for p in sorted(folder.rglob("*.py")):
        names = set()
        for node in ast.walk(_tree(p)):
            if isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names.add(node.module)
        out[str(p.relative_to(ROOT))] = names
    return out


def test_production_and_benchmarks_import_nothing_from_tests():
    for folder in ("harness", "ibr", "benchmarks", "examples"):
        bad = {f: sorted(n for n in names if n.split(".")[0] == "tests")
               for f, names in _tree_imports(ROOT / folder).items()}
        assert not any(bad.values()), bad


def test_ibr_tests_need_ibr_alone():
    bad = {f: sorted(n for n in names if n.split(".")[0] in ("harness", "mitsuba", "drjit") or
                     n.startswith("tests.harness") or n.startswith("tests.integration"))
           for f, names in _tree_imports(ROOT / "tests" / "ibr").items()}
    assert not any(bad.values()), bad


def test_no_public_name_means_two_things():
    """A public module-level name is defined in one module of ibr and harness (the CLI's protocol aside)."""
    where = defaultdict(list)
    for name, path in _modules().items():
        for node in _tree(path).body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                names = [node.name]
            elif isinstance(node, ast.Assign):
                names = [t.id for t in node.targets if isinstance(t, ast.Name)]
            elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                names = [node.target.id]
            else:
                continue
            for n in names:
                if n.startswith("_") or (name.startswith("harness.cli.") and n in COMMAND_PROTOCOL):
                    continue
                where[n].append(name)
    assert {n: ms for n, ms in where.items() if len(ms) > 1} == {}
