"""``arborist user``: accounts."""

from __future__ import annotations

import sys
from typing import Annotated

import typer

from app.cli.common import fail, open_runtime
from app.db.engine import session_scope
from app.models import Role, UserCreate, UserUpdate
from app.services import users as user_service
from app.services.errors import DomainError
from app.services.passwords import MIN_PASSWORD_LENGTH, generate_password

app = typer.Typer(help="User accounts.", no_args_is_help=True)


def _read_password(password_stdin: bool) -> tuple[str, bool]:
    if not password_stdin:
        return generate_password(), True
    password = sys.stdin.readline().rstrip("\r\n")
    if len(password) < MIN_PASSWORD_LENGTH:
        fail(f"password from stdin must have at least {MIN_PASSWORD_LENGTH} characters")
    return password, False


@app.command("add")
def add(
    username: Annotated[str, typer.Argument(help="Login name.")],
    role: Annotated[Role, typer.Option(help="admin, lead, annotator or viewer.")] = Role.annotator,
    password_stdin: Annotated[
        bool, typer.Option("--password-stdin", help="Read the password from the first stdin line.")
    ] = False,
) -> None:
    """Create a user. Without --password-stdin a password is generated and printed once."""
    password, generated = _read_password(password_stdin)
    runtime = open_runtime()
    try:
        with session_scope(runtime.engine) as session:
            data = UserCreate(username=username, role=role, password=password)
            user = user_service.create_user(session, data=data)
    except DomainError as exc:
        fail(exc.detail)
    except ValueError as exc:
        fail(str(exc))
    finally:
        runtime.close()
    typer.echo(f"created user {user.username} (role {user.role}, id {user.id})")
    if generated:
        typer.echo(f"password: {password}")


@app.command("passwd")
def passwd(
    username: Annotated[str, typer.Argument(help="Login name.")],
    password_stdin: Annotated[bool, typer.Option("--password-stdin")] = False,
) -> None:
    """Set a user's password (generated and printed unless --password-stdin)."""
    password, generated = _read_password(password_stdin)
    runtime = open_runtime()
    try:
        with session_scope(runtime.engine) as session:
            user = user_service.get_user_by_name(session, username=username)
            if user is None or user.id is None:
                fail(f"no user named {username!r}")
            user_service.update_user(session, user_id=user.id, data=UserUpdate(password=password))
    finally:
        runtime.close()
    typer.echo(f"password of {username} changed")
    if generated:
        typer.echo(f"password: {password}")


@app.command("list")
def list_users() -> None:
    """List users."""
    runtime = open_runtime()
    try:
        with session_scope(runtime.engine) as session:
            for user in user_service.list_users(session):
                state = "" if user.is_active else "  (inactive)"
                typer.echo(f"{user.id:>4}  {user.username:<24} {user.role}{state}")
    finally:
        runtime.close()
