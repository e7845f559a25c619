"""Migration control: upgrade, downgrade, and the start-up check that refuses an out-of-date database."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import inspect
from sqlalchemy.engine import Engine

MIGRATIONS_DIR = Path(__file__).resolve().parents[2] / "migrations"


class DatabaseOutOfDate(RuntimeError):
    """The database schema is older (or newer) than this version of Arborist expects."""


def alembic_config(url: str) -> Config:
    """An Alembic config for ``url`` using the project's ``migrations/`` directory."""
    if not (MIGRATIONS_DIR / "env.py").is_file():
        raise RuntimeError(f"migrations directory not found at {MIGRATIONS_DIR}")
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def head_revision() -> str:
    heads = ScriptDirectory.from_config(alembic_config("sqlite://")).get_heads()
    if len(heads) != 1:
        raise RuntimeError(f"migrations have {len(heads)} heads; expected exactly one")
    return heads[0]


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def upgrade(url: str, revision: str = "head") -> None:
    command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str) -> None:
    command.downgrade(alembic_config(url), revision)


def ensure_schema(engine: Engine, url: str) -> str:
    """Migrate an empty database to head; refuse one that is at another revision.

    Returns what was done: ``"created"`` or ``"current"``. Raises :class:`DatabaseOutOfDate` with a
    message saying how to upgrade.
    """
    head = head_revision()
    current = current_revision(engine)
    if current == head:
        return "current"
    if current is None:
        tables = set(inspect(engine).get_table_names()) - {"alembic_version"}
        if tables:
            raise DatabaseOutOfDate(
                f"database {engine.url!r} has tables ({', '.join(sorted(tables)[:5])}) but no "
                "migration revision; it was not created by Arborist"
            )
        upgrade(url)
        return "created"
    known = {
        rev.revision for rev in ScriptDirectory.from_config(alembic_config(url)).walk_revisions()
    }
    if current not in known:
        raise DatabaseOutOfDate(
            f"database is at revision {current}, which this version of Arborist does not know "
            f"(expected {head}); it was written by a newer version"
        )
    raise DatabaseOutOfDate(
        f"database is at revision {current} but this version of Arborist needs {head}; "
        "back up the data directory and run `arborist db upgrade`"
    )
