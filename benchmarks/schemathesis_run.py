"""Schemathesis against a real ``arborist serve``, authenticated as a lead: no server errors.

    .venv/bin/python -m benchmarks.schemathesis_run [--max-examples 30] [--max-time-s 300]

Starts ``arborist serve --no-worker`` on a free port with a fresh data directory (SQLite, or the
database ``ARBORIST_DATABASE_URL`` names), creates a lead and a small simulated, ingested sequence
(so that routes with an id meet a real row as well as missing ones), logs in, and runs
``schemathesis run`` on the served OpenAPI schema with the lead's bearer token and every check
(``not_a_server_error`` among them). Logout is excluded: it would end the token mid-run.

The last stdout line is one JSON object: ``cases`` (requests schemathesis made), ``server_errors``
(5xx answers), ``failures`` (every failed check, by kind), ``operations`` and the exit status.
Needs the ``bench`` extra (``pip install -e '.[bench]'``: schemathesis).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from collections import Counter
from pathlib import Path
from typing import Any

from benchmarks import (
    REPO_ROOT,
    emit,
    exit_cleanly_on_sigterm,
    log,
    machine_info,
    remove_scratch,
    scratch_dir,
)

LEAD = "lead-fuzz"
LEAD_PASSWORD = "lead-fuzz-password-1"


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _cli(env: dict[str, str], *args: str, stdin: str | None = None) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "app.cli.main", *args],
        cwd=REPO_ROOT,
        env=env,
        input=stdin,
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        raise SystemExit(f"arborist {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}")
    return done.stdout


def _wait_healthy(
    base: str, server: subprocess.Popen[bytes], log_path: Path, timeout_s: float = 120
) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server.poll() is not None:
            tail = log_path.read_text(errors="replace")[-3000:]
            raise SystemExit(f"arborist serve exited with {server.returncode}:\n{tail}")
        try:
            with urllib.request.urlopen(f"{base}/api/health", timeout=2) as response:
                if response.status == 200:
                    return
        except OSError:
            time.sleep(0.3)
    raise SystemExit(f"arborist serve not healthy after {timeout_s:.0f} s")


def _login(base: str) -> str:
    body = json.dumps({"username": LEAD, "password": LEAD_PASSWORD}).encode()
    request = urllib.request.Request(
        f"{base}/api/auth/login", data=body, headers={"Content-Type": "application/json"}
    )
    with urllib.request.urlopen(request, timeout=30) as response:
        return str(json.loads(response.read())["token"])


def _summarize(report_path: Path) -> dict[str, Any]:
    """Counts from schemathesis' NDJSON event stream."""
    cases = 0
    statuses: Counter[int] = Counter()
    failures: Counter[str] = Counter()
    examples: dict[str, str] = {}
    operations: set[str] = set()
    for line in report_path.read_text().splitlines():
        event = json.loads(line)
        for kind, payload in event.items():
            if kind != "ScenarioFinished":
                continue
            recorder = payload.get("recorder", {})
            label = recorder.get("label", "")
            operations.add(label)
            for interaction in recorder.get("interactions", {}).values():
                response = interaction.get("response") or {}
                if "status_code" in response:
                    cases += 1
                    statuses[int(response["status_code"])] += 1
            for checks in recorder.get("checks", {}).values():
                for check in checks:
                    if str(check.get("status")).lower() == "failure":
                        failure = (check.get("failure_info") or {}).get("failure") or {}
                        name = (
                            f"{failure.get('code', '?')} {failure.get('title', check.get('name'))}"
                        )
                        failures[name] += 1
                        examples.setdefault(f"{name} {label}", str(check.get("failure_info"))[:400])
    return {
        "cases": cases,
        "server_errors": sum(n for code, n in statuses.items() if code >= 500),
        "statuses": {str(k): v for k, v in sorted(statuses.items())},
        "failures": dict(failures),
        "failure_examples": examples,
        "operations": len(operations),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-examples", type=int, default=30, help="examples per operation")
    parser.add_argument("--max-time-s", type=int, default=300, help="schemathesis time budget")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--no-sequence", action="store_true", help="skip the simulated sequence")
    args = parser.parse_args()
    if shutil.which("schemathesis", path=str(Path(sys.executable).parent)) is None:
        raise SystemExit("schemathesis is not installed: pip install -e '.[bench]'")
    exit_cleanly_on_sigterm()
    scratch = scratch_dir("schemathesis")
    data = scratch / "data"
    env = {k: v for k, v in os.environ.items() if not k.startswith("ARBORIST_")}
    env.update(ARBORIST_DATA_DIR=str(data), ARBORIST_EXECUTOR="serial", PYTHONPATH=str(REPO_ROOT))
    if os.environ.get("ARBORIST_DATABASE_URL"):
        env["ARBORIST_DATABASE_URL"] = os.environ["ARBORIST_DATABASE_URL"]
    server: subprocess.Popen[bytes] | None = None
    try:
        _cli(env, "user", "add", LEAD, "--role", "lead", "--password-stdin", stdin=LEAD_PASSWORD)
        if not args.no_sequence:
            log("simulating and ingesting a 3-frame sequence")
            sim = scratch / "walk"
            _cli(env, "simulate", str(sim), "--frames", "3", "--trees", "4", "--width", "64",
                 "--height", "48", "--workers", "1")  # fmt: skip
            _cli(env, "ingest", str(sim), "--name", "walk")
        port = _free_port()
        base = f"http://127.0.0.1:{port}"
        log_path = scratch / "server.log"
        with log_path.open("wb") as server_log:
            server = subprocess.Popen(
                [sys.executable, "-m", "app.cli.main", "serve", "--no-worker", "--port", str(port)],
                cwd=REPO_ROOT,
                env=env,
                stdout=server_log,
                stderr=subprocess.STDOUT,
            )
        _wait_healthy(base, server, log_path)
        token = _login(base)
        events = scratch / "events.ndjson"
        command = [
            str(Path(sys.executable).parent / "schemathesis"),
            "run",
            f"{base}/openapi.json",
            "--header",
            f"Authorization: Bearer {token}",
            "--checks",
            "all",
            "--exclude-path",
            "/api/auth/logout",
            "--max-examples",
            str(args.max_examples),
            "--max-time",
            str(args.max_time_s),
            "--seed",
            str(args.seed),
            "--workers",
            "1",
            "--no-color",
            "--report",
            "ndjson",
            "--report-ndjson-path",
            str(events),
        ]
        log("running schemathesis (" + " ".join(c for c in command if "Bearer" not in c) + ")")
        started = time.monotonic()
        done = subprocess.run(command, cwd=scratch, capture_output=True, text=True, check=False)
        seconds = time.monotonic() - started
        sys.stderr.write(done.stdout[-6000:] + done.stderr[-3000:])
        if os.environ.get("SCHEMATHESIS_KEEP_EVENTS"):
            shutil.copy(events, os.environ["SCHEMATHESIS_KEEP_EVENTS"])
        summary = _summarize(events)
        server_log_text = log_path.read_text(errors="replace")
        emit(
            {
                "benchmark": "schemathesis_run",
                "database": "postgresql" if "ARBORIST_DATABASE_URL" in env else "sqlite",
                "max_examples": args.max_examples,
                "seconds": round(seconds, 1),
                "schemathesis_exit_status": done.returncode,
                "tracebacks_in_server_log": server_log_text.count("Traceback"),
                **summary,
                "machine": machine_info(),
            }
        )
    finally:
        if server is not None and server.poll() is None:
            server.terminate()
            server.wait(timeout=30)
        remove_scratch(scratch)


if __name__ == "__main__":
    main()
