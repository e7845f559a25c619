"""Run a command against a throw-away PostgreSQL server: ``python scripts/pg_throwaway.py -- CMD ...``.

What ``make test-postgres`` uses. It

1. finds the server binaries (``/usr/lib/postgresql/<version>/bin``, or ``pg_ctl`` on ``PATH``) and,
   when there are none, installs Debian's ``postgresql`` package with ``apt-get`` (root or sudo);
2. creates a cluster with ``initdb`` in a fresh temporary folder (trust authentication, no fsync:
   the data is thrown away) and starts it with ``pg_ctl`` on a free port of 127.0.0.1, as the
   ``postgres`` system user when run as root (the server refuses to run as root; the user is created
   when missing);
3. runs ``CMD`` with ``ARBORIST_DATABASE_URL=postgresql://arborist@127.0.0.1:<port>/arborist`` (a
   superuser, so the test set-up can create one database per test) and returns its exit status;
4. stops the server and removes the folder, also when ``CMD`` fails or is interrupted.

Standard library only: it runs before the project's dependencies matter.
"""

from __future__ import annotations

import argparse
import glob
import os
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

SERVICE_USER = "postgres"
ROLE = "arborist"
DATABASE = "arborist"


def _log(message: str) -> None:
    print(f"pg_throwaway: {message}", file=sys.stderr, flush=True)


def find_bindir() -> Path | None:
    """The folder holding ``initdb``, ``pg_ctl`` and ``postgres`` (newest version), or None."""
    candidates = sorted(
        glob.glob("/usr/lib/postgresql/*/bin"), key=lambda p: int(Path(p).parent.name)
    )
    for folder in reversed(candidates):
        if (Path(folder) / "initdb").is_file() and (Path(folder) / "pg_ctl").is_file():
            return Path(folder)
    pg_ctl = shutil.which("pg_ctl")
    if pg_ctl and shutil.which("initdb"):
        return Path(pg_ctl).resolve().parent
    return None


def install_server() -> Path:
    """Install Debian's ``postgresql`` package (root, or with sudo) and return its bin folder."""
    prefix: list[str] = [] if os.geteuid() == 0 else ["sudo"]
    if not shutil.which("apt-get"):
        raise SystemExit(
            "pg_throwaway: no PostgreSQL server binaries and no apt-get to install them"
        )
    _log("installing Debian's postgresql package (apt-get)")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    subprocess.run([*prefix, "apt-get", "update", "-qq"], check=True, env=env)
    subprocess.run(
        [*prefix, "apt-get", "install", "-y", "-qq", "--no-install-recommends", "postgresql"],
        check=True,
        env=env,
    )
    bindir = find_bindir()
    if bindir is None:
        raise SystemExit("pg_throwaway: postgresql was installed but initdb/pg_ctl are not found")
    return bindir


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _as_service_user() -> list[str]:
    """The command prefix that runs a server binary as a non-root user (empty when not root)."""
    if os.geteuid() != 0:
        return []
    try:
        pwd.getpwnam(SERVICE_USER)
    except KeyError:
        _log(f"creating the system user {SERVICE_USER!r}")
        subprocess.run(
            [
                "useradd",
                "--system",
                "--no-create-home",
                "--shell",
                "/usr/sbin/nologin",
                SERVICE_USER,
            ],
            check=True,
        )
    return ["runuser", "-u", SERVICE_USER, "--"]


class ThrowawayServer:
    """One cluster in a temporary folder; ``start()`` then ``stop()``."""

    def __init__(self, bindir: Path) -> None:
        self.bindir = bindir
        self.root = Path(tempfile.mkdtemp(prefix="arborist-pg-"))
        self.datadir = self.root / "data"
        self.sockdir = self.root / "sock"
        self.logfile = self.root / "server.log"
        self.port = free_port()
        self.prefix = _as_service_user()
        self.started = False

    @property
    def url(self) -> str:
        return f"postgresql://{ROLE}@127.0.0.1:{self.port}/{DATABASE}"

    def _run(self, *args: str) -> None:
        subprocess.run([*self.prefix, *args], check=True, stdout=subprocess.DEVNULL)

    def start(self) -> None:
        self.sockdir.mkdir()
        os.chmod(self.root, 0o755)
        if self.prefix:
            owner = pwd.getpwnam(SERVICE_USER)
            for path in (self.root, self.sockdir):
                os.chown(path, owner.pw_uid, owner.pw_gid)
        self._run(
            str(self.bindir / "initdb"),
            "-D",
            str(self.datadir),
            "-U",
            ROLE,
            "--auth=trust",
            "--encoding=UTF8",
            "--locale=C",
        )
        options = (
            f"-p {self.port} -k {self.sockdir} -c listen_addresses=127.0.0.1 -c fsync=off "
            "-c synchronous_commit=off -c full_page_writes=off -c max_connections=300"
        )
        self._run(
            str(self.bindir / "pg_ctl"),
            "-D",
            str(self.datadir),
            "-l",
            str(self.logfile),
            "-o",
            options,
            "-w",
            "start",
        )
        self.started = True
        self._run(
            str(self.bindir / "createdb"),
            "-h",
            "127.0.0.1",
            "-p",
            str(self.port),
            "-U",
            ROLE,
            DATABASE,
        )
        _log(f"server {self.bindir.parent.name} running at {self.url} (files in {self.root})")

    def stop(self) -> None:
        if self.started:
            subprocess.run(
                [
                    *self.prefix,
                    str(self.bindir / "pg_ctl"),
                    "-D",
                    str(self.datadir),
                    "-m",
                    "fast",
                    "-w",
                    "stop",
                ],
                check=False,
                stdout=subprocess.DEVNULL,
            )
            self.started = False
        shutil.rmtree(self.root, ignore_errors=True)
        _log("server stopped and removed")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", nargs="+", help="the command to run (after --)")
    args = parser.parse_args(argv)
    bindir = find_bindir() or install_server()
    server = ThrowawayServer(bindir)
    child: subprocess.Popen[bytes] | None = None
    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, _interrupt)
    try:
        server.start()
        env = {**os.environ, "ARBORIST_DATABASE_URL": server.url}
        child = subprocess.Popen(args.command, env=env)
        return child.wait()
    except KeyboardInterrupt:
        if child is not None and child.poll() is None:
            child.terminate()
            child.wait()
        return 130
    finally:
        server.stop()


def _interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


if __name__ == "__main__":
    sys.exit(main())
