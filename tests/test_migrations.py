"""Migrations: empty -> head, downgrade/upgrade round trip, models match, start-up refusal."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect, text
from sqlmodel import SQLModel

import app.models  # noqa: F401
from app.db import migrate
from app.db.engine import make_engine
from app.runtime import Runtime
from app.settings import Settings
from tests.conftest import database_url

TABLES = {
    "user",
    "auth_session",
    "sequence",
    "frame",
    "cluster_set",
    "cluster",
    "job",
    "dataset",
    "model_run",
    "audit_event",
    "label_set",
    "detection_run",
    "track_run",
    "evaluation",
    "review_task",
}


def _url(tmp_path: Path) -> str:
    """SQLite in ``tmp_path``, or the test's fresh PostgreSQL database (``make test-postgres``)."""
    return database_url(tmp_path)


def test_empty_to_head_creates_every_table(tmp_path: Path) -> None:
    url = _url(tmp_path)
    migrate.upgrade(url)
    engine = make_engine(url)
    assert set(inspect(engine).get_table_names()) == TABLES | {"alembic_version"}
    assert migrate.current_revision(engine) == migrate.head_revision()
    if not url.startswith("sqlite"):
        engine.dispose()
        return
    with engine.connect() as conn:
        assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
    engine.dispose()


def test_models_match_the_migrations(tmp_path: Path) -> None:
    url = _url(tmp_path)
    migrate.upgrade(url)
    engine = make_engine(url)
    with engine.connect() as conn:
        diff = compare_metadata(MigrationContext.configure(conn), SQLModel.metadata)
    engine.dispose()
    assert diff == [], f"models and migrations differ; write a revision: {diff}"


def test_downgrade_upgrade_round_trip(tmp_path: Path) -> None:
    url = _url(tmp_path)
    migrate.upgrade(url)
    migrate.downgrade(url, "base")
    engine = make_engine(url)
    assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
    assert migrate.current_revision(engine) is None
    migrate.upgrade(url)
    inspector = inspect(engine)
    assert set(inspector.get_table_names()) == TABLES | {"alembic_version"}
    engine.dispose()


def test_foreign_keys_are_enforced(tmp_path: Path) -> None:
    url = _url(tmp_path)
    migrate.upgrade(url)
    engine = make_engine(url)
    with engine.begin() as conn, pytest.raises(Exception, match=r"(?i)foreign key"):
        conn.execute(
            text(
                'INSERT INTO frame (sequence_id, "index", timestamp_s, pose, point_count, '
                "has_image) VALUES (999, 0, 0.0, '[]', 0, false)"
            )
        )
    engine.dispose()


def test_startup_migrates_empty_and_refuses_out_of_date(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path / "data")
    runtime = Runtime.open(settings)  # empty -> head
    runtime.close()
    engine = make_engine(settings.resolved_database_url)
    with engine.begin() as conn:
        conn.execute(text("UPDATE alembic_version SET version_num = 'old0'"))
    engine.dispose()
    with pytest.raises(migrate.DatabaseOutOfDate, match="does not know"):
        Runtime.open(settings)


def test_startup_refuses_older_revision_with_upgrade_hint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    settings = Settings(data_dir=tmp_path / "data")
    Runtime.open(settings).close()
    monkeypatch.setattr(migrate, "head_revision", lambda: "9999")
    with pytest.raises(migrate.DatabaseOutOfDate, match="run `arborist db upgrade`"):
        Runtime.open(settings)


def test_startup_refuses_foreign_database(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path / "data")
    settings.prepare()
    engine = make_engine(settings.resolved_database_url)
    with engine.begin() as conn:
        conn.execute(text("CREATE TABLE stuff (id INTEGER PRIMARY KEY)"))
    engine.dispose()
    with pytest.raises(migrate.DatabaseOutOfDate, match="not created by Arborist"):
        Runtime.open(settings)


def test_upgrade_keeps_existing_rows(tmp_path: Path) -> None:
    url = _url(tmp_path)
    migrate.upgrade(url, "0001")
    engine = make_engine(url)
    with engine.begin() as conn:
        conn.execute(
            text(
                "INSERT INTO sequence (name, source, description, source_format, calibration, "
                "frame_count, status, storage_dir, review_complete, created_at, updated_at) VALUES "
                "('old', '', '', 'folder', '{}', 3, 'ready', 'sequences/1', false, "
                "'2026-01-01 00:00:00', '2026-01-01 00:00:00')"
            )
        )
    migrate.upgrade(url)
    with engine.connect() as conn:
        row = conn.execute(
            text("SELECT name, frame_count, map_point_count, map_params FROM sequence")
        ).one()
    engine.dispose()
    assert tuple(row[:3]) == ("old", 3, 0)
    params = row[3]  # JSON text on SQLite, decoded by the driver on PostgreSQL
    assert (json.loads(params) if isinstance(params, str) else params) == {}
