"""Export destinations stay inside the export folders (issue 15, item 1)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, func, select

from app.models import Job, Role, User
from app.runtime import Runtime
from app.services import exports as export_service
from app.services.errors import InvalidInput
from app.settings import Settings
from tests.conftest import bearer

ROOT = Path(__file__).resolve().parents[1]


def _tree(path: Path) -> set[str]:
    return {str(p.relative_to(path)) for p in path.rglob("*") if "arborist.db" not in p.name}


def _launch(client: TestClient, headers: dict[str, str], **params: object) -> int:
    body = {"kind": "dataset.export", "params": {"sequences": ["s"], **params}}
    return client.post("/api/jobs", json=body, headers=headers).status_code


BAD_PARAMS: list[dict[str, str]] = [
    {"name": "ok", "out_dir": "/tmp/arborist-pwn-{tmp}"},
    {"name": "ok", "out_dir": "../x"},
    {"name": "ok", "out_dir": "exports/../../x"},
    {"name": "ok", "out_dir": "."},
    {"name": "ok", "out_dir": ".."},
    {"name": "ok", "out_dir": "a/./b"},
    {"name": "ok", "out_dir": ".hidden"},
    {"name": "ok", "out_dir": "a\x00b"},
    {"name": "ok", "out_dir": "{data}"},
    {"name": "ok", "out_dir": "{data}/exports"},
    {"name": "ok", "out_dir": "{data}/sequences/x"},
    {"name": "."},
    {"name": ".."},
    {"name": ".x"},
]


def test_api_refuses_destinations_outside_the_exports_folder(
    client: TestClient, users: dict[Role, User], tmp_path: Path
) -> None:
    data = tmp_path / "data"
    headers = bearer(client, "lead")
    before = _tree(tmp_path)
    for params in BAD_PARAMS:
        filled = {
            k: v.replace("{tmp}", tmp_path.name).replace("{data}", str(data))
            for k, v in params.items()
        }
        assert _launch(client, headers, **filled) == 422, filled
    assert _tree(tmp_path) == before
    assert not Path(f"/tmp/arborist-pwn-{tmp_path.name}").exists()
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    with Session(runtime.engine) as session:
        assert session.exec(select(func.count()).select_from(Job)).one() == 0


def test_api_accepts_a_plain_name_and_a_path_inside_the_exports_folder(
    client: TestClient, users: dict[Role, User], tmp_path: Path
) -> None:
    headers = bearer(client, "lead")
    assert _launch(client, headers, name="a") == 201
    assert _launch(client, headers, name="b", out_dir="team/b") == 201
    inside = tmp_path / "data" / "exports" / "c"
    assert _launch(client, headers, name="c", out_dir=str(inside)) == 201
    assert _launch(client, bearer(client, "viewer"), name="d", out_dir="../d") == 403


def test_resolve_export_dir_rules(tmp_path: Path) -> None:
    root = tmp_path / "exports"
    other = tmp_path / "shared"
    root.mkdir()
    other.mkdir()
    roots = [root, other]
    resolve = export_service.resolve_export_dir
    assert resolve(name="ds", out_dir=None, export_roots=roots) == root / "ds"
    assert resolve(name="ds", out_dir="x/y", export_roots=roots) == root / "x" / "y"
    assert resolve(name="ds", out_dir=str(other / "z"), export_roots=roots) == other / "z"
    (root / "link").symlink_to(tmp_path)
    for bad in ("link/x", str(other), str(tmp_path / "elsewhere"), "/", "", "a//b", "x/.."):
        with pytest.raises(InvalidInput):
            resolve(name="ds", out_dir=bad, export_roots=roots)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exports", "shared"]


def test_service_refuses_before_anything_is_created(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    params = export_service.ExportParams(
        name="ds", sequences=["missing"], out_dir=str(tmp_path / "outside")
    )
    with pytest.raises(InvalidInput, match="inside an export folder"):
        export_service.export_dataset(
            session, data_dir=runtime.settings.data_dir, params=params, actor_id=None
        )
    assert not (tmp_path / "outside").exists()


def test_configured_export_roots_are_honoured(tmp_path: Path) -> None:
    shared = tmp_path / "team-exports"
    settings = Settings(data_dir=tmp_path / "data", export_roots=[shared])
    assert settings.allowed_export_roots == [shared.resolve()]
    settings.prepare()
    assert shared.is_dir()


def test_cli_refuses_an_outside_destination(tmp_path: Path) -> None:
    env = dict(os.environ, ARBORIST_DATA_DIR=str(tmp_path / "data"))
    outside = tmp_path / "outside"
    result = subprocess.run(
        [sys.executable, "-m", "app.cli.main", "export", "w", "--out", str(outside)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode != 0
    assert "inside an export folder" in result.stderr
    assert not outside.exists()
