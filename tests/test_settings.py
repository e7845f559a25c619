"""Settings: environment prefix, defaults, the generated secret key."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest
from pydantic import ValidationError

from app.settings import ExecutorKind, Settings


def test_defaults(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.chdir(tmp_path)
    for name in ("DATA_DIR", "DATABASE_URL", "HOST", "PORT", "EXECUTOR"):
        monkeypatch.delenv(f"ARBORIST_{name}", raising=False)
    settings = Settings()
    assert settings.data_dir == tmp_path / "arborist-data"
    assert (
        settings.resolved_database_url == f"sqlite:///{tmp_path / 'arborist-data' / 'arborist.db'}"
    )
    assert (settings.host, settings.port, settings.executor) == (
        "127.0.0.1",
        8000,
        ExecutorKind.local,
    )
    assert not (tmp_path / "arborist-data").exists(), "settings must not touch the disk"


def test_environment_prefix(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("ARBORIST_DATA_DIR", str(tmp_path / "d"))
    monkeypatch.setenv("ARBORIST_DATABASE_URL", "postgresql://u@h/db")
    monkeypatch.setenv("ARBORIST_PORT", "9001")
    monkeypatch.setenv("ARBORIST_EXECUTOR", "serial")
    settings = Settings()
    assert settings.data_dir == tmp_path / "d"
    assert settings.resolved_database_url == "postgresql://u@h/db"
    assert settings.port == 9001
    assert settings.executor == ExecutorKind.serial


def test_bad_values_are_rejected(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ARBORIST_PORT", "70000")
    with pytest.raises(ValidationError, match="port"):
        Settings()
    monkeypatch.setenv("ARBORIST_PORT", "8000")
    monkeypatch.setenv("ARBORIST_EXECUTOR", "threads")
    with pytest.raises(ValidationError, match="executor"):
        Settings()


def test_secret_key_generated_once_with_private_mode(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path / "d")
    key = settings.load_secret_key()
    path = tmp_path / "d" / "secret_key"
    assert len(key) >= 48
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert Settings(data_dir=tmp_path / "d").load_secret_key() == key
    assert Settings(data_dir=tmp_path / "other").load_secret_key() != key


def test_short_secret_key_file_is_refused(tmp_path: Path) -> None:
    (tmp_path / "secret_key").write_text("short\n")
    with pytest.raises(ValueError, match="shorter than 32"):
        Settings(data_dir=tmp_path).load_secret_key()


def test_explicit_secret_key_wins(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, secret_key="x" * 40)
    assert settings.load_secret_key() == "x" * 40
    assert not (tmp_path / "secret_key").exists()
