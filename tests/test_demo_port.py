"""A second ``arborist demo`` next to a server on the same port fails at once and changes nothing."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

from app.cli.demo import PortInUse, check_port_free
from tests.test_cli import run_cli


def _listener() -> tuple[socket.socket, int]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    sock.listen()
    return sock, sock.getsockname()[1]


def test_check_port_free_names_the_port_and_the_setting() -> None:
    sock, port = _listener()
    with sock, pytest.raises(PortInUse, match=rf"port {port} .*ARBORIST_PORT"):
        check_port_free("127.0.0.1", port)
    check_port_free("127.0.0.1", port)  # closed now: free again


def test_demo_on_a_busy_port_fails_before_any_work(tmp_path: Path) -> None:
    sock, port = _listener()
    with sock:
        started = time.monotonic()
        result = run_cli(tmp_path, "demo", "--host", "127.0.0.1", "--port", str(port), timeout=60)
        elapsed = time.monotonic() - started
    assert result.returncode == 1
    assert f"port {port}" in result.stderr
    assert "ARBORIST_PORT" in result.stderr
    assert elapsed < 30
    # Nothing was prepared: no database, no simulated plot, no admin password printed.
    assert "password" not in result.stdout
    assert not (tmp_path / "incoming").exists()
    assert not list(tmp_path.glob("*.db"))
