"""Import direction: pipeline is the pure core; only the app factory imports app.api; layers of the
app (import-linter); no import cycles between the modules of a package."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _imports(package: str) -> dict[Path, set[str]]:
    found: dict[Path, set[str]] = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module)
        found[path] = names
    return found


def _top(name: str) -> str:
    return name.split(".")[0]


def _module_graph(*packages: str) -> dict[str, set[str]]:
    """Module -> the modules of ``packages`` it imports, anywhere in its source.

    Imports inside functions and ``TYPE_CHECKING`` blocks count: a deferred import still ties two
    modules together. ``from a.b import c`` names the module ``a.b.c`` when that is a module, else
    ``a.b``; importing a submodule is not counted as importing its parent packages.
    """
    paths: dict[str, Path] = {}
    for path in sorted(p for package in packages for p in (ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        paths[".".join(parts)] = path

    def resolve(name: str) -> str | None:
        while name and name not in paths:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for module, path in paths.items():
        targets: list[str] = []
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets.extend(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    package_parts = module.split(".")
                    if path.name != "__init__.py":
                        package_parts = package_parts[:-1]
                    kept = package_parts[: len(package_parts) - (node.level - 1)]
                    base = ".".join([*kept, *([node.module] if node.module else [])])
                targets.extend(f"{base}.{alias.name}" for alias in node.names)
        graph[module] = {r for t in targets if (r := resolve(t)) is not None and r != module}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def test_pipeline_imports_nothing_from_app_labeler_or_the_web() -> None:
    forbidden = {"app", "labeler", "fastapi", "sqlmodel", "sqlalchemy", "starlette", "viser"}
    bad = {
        str(path.relative_to(ROOT)): sorted(n for n in names if _top(n) in forbidden)
        for path, names in _imports("pipeline").items()
    }
    assert {k: v for k, v in bad.items() if v} == {}


def test_only_the_app_factory_imports_app_api() -> None:
    offenders = []
    for package in ("app", "labeler", "pipeline"):
        for path, names in _imports(package).items():
            rel = path.relative_to(ROOT)
            if rel.parts[:2] == ("app", "api") or rel == Path("app/main.py"):
                continue
            if any(n == "app.api" or n.startswith("app.api.") for n in names):
                offenders.append(str(rel))
    assert offenders == []


def test_services_do_not_import_the_web_framework() -> None:
    bad = [
        str(path.relative_to(ROOT))
        for path, names in _imports("app/services").items()
        if any(_top(n) in {"fastapi", "starlette"} for n in names)
    ]
    assert bad == []


KNOWN_KNOTS: tuple[tuple[str, ...], ...] = ()
"""Cycles known and to be untied. Exact: a new cycle fails, and so does a knot that was untied
but is still listed here (remove it)."""


def _known(*packages: str) -> list[list[str]]:
    return sorted(
        sorted(knot)
        for knot in KNOWN_KNOTS
        if all(any(m.split(".")[0] == p for p in packages) for m in knot)
    )


def test_cycle_finder_finds_a_knot_and_only_it() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e", "d"}, "f": set()}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"x": {"y"}, "y": set()}) == []


def test_module_graph_sees_deferred_and_relative_imports() -> None:
    graph = _module_graph("pipeline")
    assert "pipeline.store.atomic" in graph["pipeline.io.sequence.files"]
    assert "pipeline.io.sequence.records" not in graph["pipeline.io.sequence.records"]
    assert all(target.startswith("pipeline") for targets in graph.values() for target in targets)


@pytest.mark.parametrize("package", ["pipeline", "app", "labeler"])
def test_no_import_cycles_between_modules(package: str) -> None:
    assert _cycles(_module_graph(package)) == _known(package)


def test_no_import_cycles_across_the_packages() -> None:
    graph = _module_graph("app", "labeler", "pipeline")
    assert "app.services.jobs" in graph["app.jobs.worker"]  # edges between packages are seen
    assert _cycles(graph) == _known("app", "labeler", "pipeline")


def test_import_linter_contracts_hold() -> None:
    exe = shutil.which("lint-imports") or str(Path(sys.executable).parent / "lint-imports")
    result = subprocess.run(
        [exe, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Contracts: 5 kept, 0 broken." in result.stdout
