"""Engine creation: SQLite with foreign keys and WAL, or any SQLAlchemy URL (PostgreSQL)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from sqlalchemy import event
from sqlalchemy.engine import URL, Engine, make_url
from sqlmodel import Session, create_engine

SQLITE_BUSY_TIMEOUT_MS = 30_000


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA synchronous=NORMAL")
    cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
    cursor.close()


def normalize_url(url: str) -> URL:
    """``url`` parsed; a plain ``postgresql://`` URL gets the psycopg (version 3) driver.

    SQLAlchemy's default PostgreSQL driver is psycopg2, which Arborist does not install; the
    ``postgres`` extra installs ``psycopg[binary]``. An explicit driver (``postgresql+psycopg2://``)
    is kept as given.
    """
    parsed = make_url(url)
    if parsed.drivername in ("postgresql", "postgres"):
        parsed = parsed.set(drivername="postgresql+psycopg")
    return parsed


def make_engine(url: str, *, echo: bool = False) -> Engine:
    """Create an engine for ``url``.

    For SQLite the parent directory is created, and every connection gets ``foreign_keys=ON``,
    ``journal_mode=WAL`` and a 30 s busy timeout so that several worker processes can share one file;
    other databases get ``pool_pre_ping`` (a dropped server connection is replaced, not reported).
    A ``postgresql://`` URL uses psycopg 3 (:func:`normalize_url`).
    """
    parsed = normalize_url(url)
    sqlite = parsed.get_backend_name() == "sqlite"
    # A SQLite connection is a local file handle that cannot drop: no ping before every checkout
    # (one extra statement per request); a server database keeps it.
    kwargs: dict[str, Any] = {"echo": echo, "pool_pre_ping": not sqlite}
    if sqlite:
        kwargs["connect_args"] = {
            "check_same_thread": False,
            "timeout": SQLITE_BUSY_TIMEOUT_MS / 1000,
        }
        if parsed.database and parsed.database != ":memory:":
            from pathlib import Path

            Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(parsed, **kwargs)
    if parsed.get_backend_name() == "sqlite":
        event.listen(engine, "connect", _sqlite_pragmas)
    return engine


@contextmanager
def session_scope(engine: Engine) -> Iterator[Session]:
    """A session that is closed on exit. Services decide when to commit."""
    session = Session(engine, expire_on_commit=False)
    try:
        yield session
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()
