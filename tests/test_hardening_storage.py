"""Orphaned staging folders are swept at start-up and by ``arborist storage gc`` (issue 15, item 3)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.services.storage import sweep_orphans
from app.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
HOUR = 3600.0


def _staging(path: Path, *, age_s: float) -> Path:
    """A staging folder with one file, everything last modified ``age_s`` ago."""
    path.mkdir(parents=True)
    (path / "frames").mkdir()
    (path / "frames" / "000000.points.npy").write_bytes(b"x" * 10)
    when = time.time() - age_s
    for p in (path / "frames" / "000000.points.npy", path / "frames", path):
        os.utime(p, (when, when))
    return path


def _layout(data: Path) -> dict[str, Path]:
    return {
        "old_ingest": _staging(data / "sequences" / ".incoming-aa", age_s=2 * HOUR),
        "old_orphan": _staging(data / "sequences" / ".orphan-3-bb", age_s=2 * HOUR),
        "old_export": _staging(data / "exports" / ".kitti.tmp-cc", age_s=2 * HOUR),
        "live_ingest": _staging(data / "sequences" / ".incoming-dd", age_s=1.0),
        "sequence": _staging(data / "sequences" / "1", age_s=2 * HOUR),
        "dataset": _staging(data / "exports" / "kitti", age_s=2 * HOUR),
    }


def test_sweep_removes_only_old_staging_folders(tmp_path: Path) -> None:
    made = _layout(tmp_path / "data")
    removed = sweep_orphans(
        sequences_dir=tmp_path / "data" / "sequences",
        export_roots=[tmp_path / "data" / "exports"],
        older_than_s=HOUR,
    )
    assert sorted(removed) == sorted([made["old_ingest"], made["old_orphan"], made["old_export"]])
    assert {k for k, p in made.items() if p.exists()} == {"live_ingest", "sequence", "dataset"}
    with pytest.raises(ValueError, match="older_than_s"):
        sweep_orphans(sequences_dir=tmp_path, export_roots=[], older_than_s=-1)


def test_server_start_sweeps(tmp_path: Path) -> None:
    made = _layout(tmp_path / "data")
    settings = Settings(data_dir=tmp_path / "data", executor="serial", orphan_grace_s=HOUR)
    with TestClient(create_app(settings, start_worker=False)) as client:
        assert client.get("/api/health").status_code == 200
    assert {k for k, p in made.items() if p.exists()} == {"live_ingest", "sequence", "dataset"}


def test_storage_gc_command(tmp_path: Path) -> None:
    made = _layout(tmp_path / "data")
    env = dict(os.environ, ARBORIST_DATA_DIR=str(tmp_path / "data"))
    result = subprocess.run(
        [sys.executable, "-m", "app.cli.main", "storage", "gc", "--grace-s", "0"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "4 staging folder(s) removed" in result.stdout
    assert {k for k, p in made.items() if p.exists()} == {"sequence", "dataset"}
