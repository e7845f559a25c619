"""Shared CLI helpers: opening the runtime, and every error as one plain sentence.

Nothing heavy is imported here at module level: ``arborist --help`` imports this module, and it
must not pull in SQLAlchemy, Alembic or the services (the runtime is imported when opened).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any, NoReturn

import typer

if TYPE_CHECKING:
    from sqlmodel import Session

    from app.runtime import Runtime
    from app.settings import Settings

_PYDANTIC_URL = re.compile(r"\s*For further information visit https?://errors\.pydantic\.dev\S*")
_VALUE_ERROR = re.compile(r"\b(Value|Assertion) error, ")
_SHOULD = re.compile(r"^(Input|String|List|Value|Dictionary|Tuple|Set|Decimal|Url) should\b")


def plain(message: str) -> str:
    """``message`` without pydantic's documentation links and ``Value error,`` prefixes."""
    return _VALUE_ERROR.sub("", _PYDANTIC_URL.sub("", message)).strip()


def should_sentence(subject: str, message: str) -> str | None:
    """``"<subject> should be ..."`` for a pydantic ``Input should be ...`` message, else None."""
    message = plain(message)
    if not _SHOULD.match(message):
        return None
    return _SHOULD.sub(f"{subject} should", message, count=1)


Flags = Mapping[str, str] | Callable[[str], str]
"""How a parameter model's field is spelled on the command line (default ``--field-name``)."""


def _flag(field: str, flags: Flags) -> str:
    if callable(flags):
        return flags(field)
    return flags.get(field, "--" + field.replace("_", "-"))


def env_name(field: str) -> str:
    """The environment variable of a settings field: ``data_dir`` -> ``ARBORIST_DATA_DIR``."""
    return f"ARBORIST_{field.upper()}"


def _validation_sentence(errors: list[dict[str, Any]], flags: Flags) -> str:
    parts = []
    for error in errors:
        names = [str(p) for p in error.get("loc", ()) if isinstance(p, str)]
        message = plain(str(error.get("msg", "is not valid")))
        if not names:
            parts.append(message[:1].lower() + message[1:])
            continue
        flag = _flag(names[-1], flags)
        if _SHOULD.match(message):
            text = _SHOULD.sub(f"{flag} should", message, count=1)
        else:
            text = f"{flag}: {message[:1].lower() + message[1:]}"
        if "input" in error and not isinstance(error["input"], dict | list):
            text += f" (got {error['input']!r})"
        parts.append(text)
    return "; ".join(parts) or "the options are not valid"


def error_sentence(exc: BaseException, flags: Flags | None = None) -> str:
    """One plain sentence for ``exc``, naming the command-line flags.

    A pydantic ``ValidationError`` of a service's parameter model becomes e.g. ``--eps-m should
    be greater than 0 (got -1.0)``: field ``eps_m`` is flag ``--eps-m`` unless ``flags`` maps it
    to another spelling (``{"n_lines": "--lines"}``). Service errors give their ``detail``; any
    other exception its text. Never a pydantic URL.
    """
    flags = flags or {}
    errors = getattr(exc, "errors", None)
    if callable(errors) and type(exc).__name__ == "ValidationError":
        return _validation_sentence(errors(include_url=False), flags)
    detail = getattr(exc, "detail", None)
    return plain(detail if isinstance(detail, str) else str(exc))


def fail(message: str | BaseException, code: int = 1, flags: Flags | None = None) -> NoReturn:
    """Print ``error: <one sentence>`` on stderr and exit with ``code``."""
    text = error_sentence(message, flags) if isinstance(message, BaseException) else plain(message)
    typer.secho(f"error: {text}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def build_params(model: Any, flags: Flags | None = None, **values: Any) -> Any:
    """``model(**values)``; a bad value exits 2 with :func:`error_sentence` (flags named)."""
    try:
        return model(**values)
    except ValueError as exc:  # pydantic's ValidationError is a ValueError
        fail(exc, code=2, flags=flags)


def open_runtime(settings: Settings | None = None) -> Runtime:
    """The runtime for the current settings; a readable error (exit 1) when the schema is wrong."""
    from app.db.migrate import DatabaseOutOfDate
    from app.runtime import Runtime
    from app.settings import get_settings

    try:
        return Runtime.open(settings or get_settings())
    except DatabaseOutOfDate as exc:
        fail(str(exc))
    except ValueError as exc:  # e.g. a settings value from the environment
        fail(exc, flags=env_name if getattr(exc, "title", "") == "Settings" else None)


@contextmanager
def domain_errors() -> Iterator[None]:
    """Turn a service's ``DomainError`` into ``error: <detail>`` and exit 1."""
    from app.services.errors import DomainError

    try:
        yield
    except DomainError as exc:
        fail(exc.detail)


def table(headers: list[str], rows: list[list[object]], right: set[int] | None = None) -> str:
    """A plain-text table: a header row, a rule, then ``rows``; columns in ``right`` right-aligned.

    >>> print(table(["ID", "NAME"], [[1, "ann"], [12, "bo"]], right={0}))
    ID  NAME
    --  ----
     1  ann
    12  bo
    """
    right = right or set()
    cells = [[str(c) for c in row] for row in rows]
    widths = [max([len(h), *(len(r[i]) for r in cells)]) for i, h in enumerate(headers)]

    def line(values: list[str]) -> str:
        padded = [
            v.rjust(widths[i]) if i in right else v.ljust(widths[i]) for i, v in enumerate(values)
        ]
        return "  ".join(padded).rstrip()

    rule = ["-" * w for w in widths]
    return "\n".join([line(headers), line(rule), *(line(r) for r in cells)])


@contextmanager
def cli_session() -> Iterator[tuple[Runtime, Session]]:
    """The runtime and a database session for one command; domain errors as one sentence."""
    from app.db.engine import session_scope

    runtime = open_runtime()
    try:
        with domain_errors(), session_scope(runtime.engine) as session:
            yield runtime, session
    finally:
        runtime.close()


@contextmanager
def progress_bar(desc: str, *, leave: bool = True) -> Iterator[Callable[[int, int], None]]:
    """A ``(done, total)`` progress callback drawing a tqdm bar labelled ``desc`` (on a terminal)."""
    from tqdm import tqdm

    bar = tqdm(total=0, unit="frame", desc=desc, disable=None, leave=leave)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        yield progress
    finally:
        bar.close()
