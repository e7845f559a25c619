"""Browser-test fixtures: a real ``arborist serve`` in a subprocess, and Debian's Chromium.

Never runs ``playwright install``: the browser is ``/usr/bin/chromium``. Tests using these fixtures
are skipped when it is missing, unless ``CI`` is set (then they fail loudly).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import create_database, drop_database, on_postgres

REPO_ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
LEAD_NAME = "lead1"
LEAD_PASSWORD = "lead-password-123"
SERVER_START_TIMEOUT_S = 30.0


def require_browser() -> None:
    """Skip (or, under CI, fail) when Chromium or the playwright package is missing."""
    problems = []
    if not CHROMIUM.exists():
        problems.append(f"{CHROMIUM} is missing (apt-get install chromium)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        problems.append("the playwright package is not installed")
    if not problems:
        return
    message = "browser tests need Chromium and playwright: " + "; ".join(problems)
    if os.environ.get("CI"):
        pytest.fail(message, pytrace=False)
    pytest.skip(message, allow_module_level=True)


@dataclass
class Server:
    base_url: str
    data_dir: Path
    log_path: Path
    process: subprocess.Popen[bytes]
    database_url: str  # SQLite in data_dir, or the server's own database (make test-postgres)

    def log_tail(self, chars: int = 4000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-chars:]
        except OSError:
            return "(no server log)"


def _free_port() -> int:
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _server_env(data_dir: Path, database_url: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ARBORIST_")}
    env.update(
        ARBORIST_DATA_DIR=str(data_dir),
        ARBORIST_DATABASE_URL=database_url,
        ARBORIST_EXECUTOR="serial",  # no process pool: the test machine is small
        ARBORIST_WORKER_POLL_S="0.2",
        ARBORIST_HEARTBEAT_S="0.5",
        PYTHONUNBUFFERED="1",
    )
    return env


def _health(base_url: str) -> dict[str, Any] | None:
    try:
        with urllib.request.urlopen(f"{base_url}/api/health", timeout=2) as response:
            if response.status == 200:
                return json.loads(response.read())  # type: ignore[no-any-return]
    except (urllib.error.URLError, OSError, ValueError):
        return None
    return None


@pytest.fixture(scope="session")
def arborist_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """``arborist serve`` on a free port with a fresh data dir and one lead user (lead1)."""
    require_browser()
    root = tmp_path_factory.mktemp("arborist-browser")
    data_dir = root / "data"
    database_url = f"sqlite:///{data_dir / 'arborist.db'}"
    pg_name = None
    if on_postgres():
        pg_name = f"arborist_browser_{os.getpid()}"
        database_url = create_database(pg_name)
    env = _server_env(data_dir, database_url)

    created = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli.main",
            "user",
            "add",
            LEAD_NAME,
            "--role",
            "lead",
            "--password-stdin",
        ],
        input=f"{LEAD_PASSWORD}\n",
        capture_output=True,
        text=True,
        cwd=REPO_ROOT,
        env=env,
        timeout=120,
        check=False,
    )
    assert created.returncode == 0, (
        f"`arborist user add` failed ({created.returncode}):\n{created.stdout}\n{created.stderr}"
    )

    port = _free_port()
    base_url = f"http://127.0.0.1:{port}"
    log_path = root / "server.log"
    with log_path.open("wb") as log:
        process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "app.cli.main",
                "serve",
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
            ],
            cwd=REPO_ROOT,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    server = Server(
        base_url=base_url,
        data_dir=data_dir,
        log_path=log_path,
        process=process,
        database_url=database_url,
    )
    try:
        deadline = time.monotonic() + SERVER_START_TIMEOUT_S
        while _health(base_url) is None:
            if process.poll() is not None:
                pytest.fail(
                    f"arborist serve exited with {process.returncode}:\n{server.log_tail()}",
                    pytrace=False,
                )
            if time.monotonic() > deadline:
                pytest.fail(
                    f"arborist serve not healthy after {SERVER_START_TIMEOUT_S:.0f} s:\n"
                    f"{server.log_tail()}",
                    pytrace=False,
                )
            time.sleep(0.2)
        yield server
    finally:
        if process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=5)
        if pg_name is not None:
            drop_database(pg_name)


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    require_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        instance = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield instance
        finally:
            instance.close()


@pytest.fixture
def page_errors() -> list[str]:
    """Uncaught JavaScript errors of the test's page; tests assert it stays empty."""
    return []


@pytest.fixture
def page(browser: Any, arborist_server: Server, page_errors: list[str]) -> Iterator[Any]:
    """A fresh browser context (no cookies) and page, with ``base_url`` set to the server."""
    context = browser.new_context(
        base_url=arborist_server.base_url, viewport={"width": 1280, "height": 900}
    )
    context.set_default_timeout(10_000)
    tab = context.new_page()
    tab.on("pageerror", lambda exc: page_errors.append(str(exc)))
    try:
        yield tab
    finally:
        context.close()
