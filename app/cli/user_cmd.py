"""``arborist user``: accounts."""

from __future__ import annotations

import sys
from typing import Annotated

import typer

from app.cli.common import domain_errors, fail, open_runtime, table
from app.cli.options import RoleName

app = typer.Typer(help="User accounts.", no_args_is_help=True)

USER_HEADERS = ["ID", "USERNAME", "ROLE", "ACTIVE"]


def _read_password(password_stdin: bool) -> tuple[str, bool]:
    from app.services.passwords import MIN_PASSWORD_LENGTH, generate_password

    if not password_stdin:
        return generate_password(), True
    password = sys.stdin.readline().rstrip("\r\n")
    if len(password) < MIN_PASSWORD_LENGTH:
        fail(f"password from stdin must have at least {MIN_PASSWORD_LENGTH} characters")
    return password, False


@app.command("add")
def add(
    username: Annotated[str, typer.Argument(help="Login name.")],
    role: Annotated[RoleName, typer.Option(help="The user's role.")] = RoleName.annotator,
    password_stdin: Annotated[
        bool, typer.Option("--password-stdin", help="Read the password from the first stdin line.")
    ] = False,
) -> None:
    """Create a user. Without --password-stdin a password is generated and printed once."""
    from app.db.engine import session_scope
    from app.models import Role, UserCreate
    from app.services import users as user_service

    password, generated = _read_password(password_stdin)
    runtime = open_runtime()
    try:
        with domain_errors(), session_scope(runtime.engine) as session:
            try:
                data = UserCreate(username=username, role=Role(role.value), password=password)
            except ValueError as exc:
                fail(exc, flags={"username": "USERNAME", "password": "the password"})
            user = user_service.create_user(session, data=data)
    finally:
        runtime.close()
    typer.echo(f"created user {user.username} (role {user.role}, id {user.id})")
    if generated:
        typer.echo(f"password: {password}")


@app.command("passwd")
def passwd(
    username: Annotated[str, typer.Argument(help="Login name.")],
    password_stdin: Annotated[
        bool, typer.Option("--password-stdin", help="Read the password from the first stdin line.")
    ] = False,
) -> None:
    """Set a user's password (generated and printed unless --password-stdin)."""
    from app.db.engine import session_scope
    from app.models import UserUpdate
    from app.services import users as user_service

    password, generated = _read_password(password_stdin)
    runtime = open_runtime()
    try:
        with domain_errors(), session_scope(runtime.engine) as session:
            user = user_service.get_user_by_name(session, username=username)
            if user is None or user.id is None:
                fail(f"no user named {username!r}")
            try:
                data = UserUpdate(password=password)
            except ValueError as exc:
                fail(exc, flags={"password": "the password"})
            user_service.update_user(session, user_id=user.id, data=data)
    finally:
        runtime.close()
    typer.echo(f"password of {username} changed")
    if generated:
        typer.echo(f"password: {password}")


@app.command("list")
def list_users() -> None:
    """List users as a table."""
    from app.db.engine import session_scope
    from app.services import users as user_service

    runtime = open_runtime()
    try:
        with session_scope(runtime.engine) as session:
            rows: list[list[object]] = [
                [user.id, user.username, user.role, "yes" if user.is_active else "no"]
                for user in user_service.list_users(session)
            ]
    finally:
        runtime.close()
    if not rows:
        typer.echo("no users")
        return
    typer.echo(table(USER_HEADERS, rows, right={0}))
