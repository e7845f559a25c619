"""Engine options per backend: SQLite without a ping per checkout, server databases with one."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import text

from app.db.engine import make_engine


def test_sqlite_has_no_pre_ping_and_its_pragmas(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'a.db'}")
    try:
        assert engine.pool._pre_ping is False
        with engine.connect() as conn:
            assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
            assert conn.execute(text("PRAGMA synchronous")).scalar() == 1  # NORMAL
            assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
    finally:
        engine.dispose()


def test_server_databases_keep_the_pre_ping() -> None:
    engine = make_engine("postgresql+psycopg://user:pw@127.0.0.1:1/db")  # never connected
    try:
        assert engine.pool._pre_ping is True
    finally:
        engine.dispose()
