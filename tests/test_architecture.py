"""Import direction: pipeline is the pure core; only the app factory imports app.api."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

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


def test_import_linter_contracts_hold() -> None:
    exe = shutil.which("lint-imports") or str(Path(sys.executable).parent / "lint-imports")
    result = subprocess.run(
        [exe, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Contracts: 3 kept, 0 broken." in result.stdout
