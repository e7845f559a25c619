"""``arborist db``: schema migrations."""

from __future__ import annotations

from typing import Annotated

import typer

app = typer.Typer(help="Database schema migrations.", no_args_is_help=True)


@app.command()
def upgrade(revision: Annotated[str, typer.Argument(help="Target revision.")] = "head") -> None:
    """Apply migrations up to REVISION (default: the newest)."""
    from app.db import migrate
    from app.db.engine import make_engine
    from app.settings import get_settings

    settings = get_settings()
    settings.prepare()
    url = settings.resolved_database_url
    migrate.upgrade(url, revision)
    engine = make_engine(url)
    typer.echo(f"database at revision {migrate.current_revision(engine)}")
    engine.dispose()


@app.command()
def downgrade(
    revision: Annotated[str, typer.Argument(help="Target revision, e.g. -1 or base.")],
) -> None:
    """Revert migrations down to REVISION."""
    from app.db import migrate
    from app.db.engine import make_engine
    from app.settings import get_settings

    url = get_settings().resolved_database_url
    migrate.downgrade(url, revision)
    engine = make_engine(url)
    typer.echo(f"database at revision {migrate.current_revision(engine) or 'base'}")
    engine.dispose()


@app.command()
def current() -> None:
    """Show the database's revision and the newest one this version knows."""
    from app.db import migrate
    from app.db.engine import make_engine
    from app.settings import get_settings

    engine = make_engine(get_settings().resolved_database_url)
    typer.echo(f"current: {migrate.current_revision(engine) or 'none'}")
    typer.echo(f"head:    {migrate.head_revision()}")
    engine.dispose()
