"""Benchmark: the API under a team of annotators (p95 <= 100 ms at 50 users, saturation >= 423/s).

Set-up (not timed): a sequence of the demo's size in a fresh data dir: a synthetic plot map
(:func:`benchmarks.viewer.synthetic_map`, ``--points`` points, ``--trees`` trees: the demo plot
has 28) written as the ``map.ply`` of a tiny simulated sequence folder, then ``arborist ingest``,
``fuse --provided`` and ``cluster`` (the paper's defaults); ``--users`` annotators. The server is
started as the product starts it: ``arborist serve`` (uvicorn, in-process job worker) on a free
port of 127.0.0.1, in a subprocess, on SQLite in the data dir or on ``--database-url``.

Load: ``--users`` simulated annotators (each signed in with its own session, bearer token), one
asyncio task each on one HTTP/1.1 keep-alive connection each (httpx), looping for ``--seconds``:

1. ``list``: ``GET /api/sequences/{id}/clusters`` (the run's clusters);
2. ``get``: ``GET /api/clusters/{cid}`` of a random cluster of that list;
3. ``act`` on it, with the version just read: ``accept`` a proposed cluster (or ``delete`` it, one in
   four), ``restore`` an accepted or deleted one, ``promote`` a candidate (``POST .../actions``),
   or, one loop in five, ``edit``: ``POST /api/clusters/{cid}/fit-box``;
4. one loop in three, ``undo``: ``POST /api/sequences/{id}/review/undo`` (the user's latest edit);
5. ``progress``: ``GET /api/sequences/{id}/review/progress``;

then ``--think-s`` of think time. A 409 (another annotator changed the cluster first, or there is
nothing of the user's left to undo) is what the API answers under concurrency: counted as
``conflicts``, not as errors. ``errors`` are every other non-2xx answer, transport errors and
timeouts (``--timeout-s``). A second run of ``--saturation-seconds`` with no think time gives
``saturation_requests_per_s``.

Latencies are client-side (from sending to the whole body read), per request type; ``p50_ms``,
``p95_ms`` and ``p99_ms`` are the worst request type's. ``server_cpu_ms_per_request`` is the server
process's CPU time (user + system, all threads) over the run divided by its requests.

Usage (from the repository root)::

    .venv/bin/python -m benchmarks.api_load [--users 50] [--seconds 60] [--think-s 1]
        [--saturation-seconds 30] [--points 300000] [--trees 28] [--database-url URL]
        [--data-dir DIR] [--keep]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import random
import shutil
import statistics
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import httpx
import psutil

from benchmarks import (
    REPO_ROOT,
    emit,
    exit_cleanly_on_sigterm,
    log,
    machine_info,
    remove_scratch,
    scratch_dir,
)
from benchmarks.viewer import _free_port, synthetic_map, write_ply

TYPES = ("list", "get", "act", "edit", "undo", "progress")
TARGET_P95_MS = 100.0
TARGET_SATURATION = 423.0  # 3x the 141 requests/s measured before (issue 16)
PASSWORD = "load-password-123"
NEXT_ACTION = {"proposed": "accept", "accepted": "restore", "deleted": "restore",
               "candidate": "promote"}  # fmt: skip


def _env(data_dir: Path, database_url: str | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ARBORIST_")}
    env.update(ARBORIST_DATA_DIR=str(data_dir), ARBORIST_EXECUTOR="serial", PYTHONUNBUFFERED="1")
    if database_url:
        env["ARBORIST_DATABASE_URL"] = database_url
    return env


def cli(env: dict[str, str], *args: str) -> str:
    started = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "app.cli.main", *args],
        cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=1800, check=False,
    )  # fmt: skip
    if done.returncode != 0:
        raise SystemExit(f"arborist {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}")
    log(f"arborist {args[0]}: {time.perf_counter() - started:.1f} s  {done.stdout.strip()[-160:]}")
    return done.stdout


ADD_USERS = """
import sys
from app.db.engine import session_scope
from app.models import Role, UserCreate
from app.runtime import Runtime
from app.services import users
from app.settings import get_settings
runtime = Runtime.open(get_settings())
with session_scope(runtime.engine) as session:
    for i in range(int(sys.argv[1])):
        users.create_user(session, data=UserCreate(
            username=f"annotator{i:03d}", role=Role.annotator, password=sys.argv[2]))
runtime.close()
"""


def prepare(work: Path, env: dict[str, str], args: argparse.Namespace) -> int:
    """The sequence id of a clustered plot of ``args.points`` points, with ``args.users`` users."""
    folder = work / "plot"
    cli(env, "simulate", str(folder), "--seed", str(args.seed), "--frames", "16", "--stride", "8",
        "--width", "64", "--height", "36", "--no-drift", "--workers", "1")  # fmt: skip
    points, colors = synthetic_map(args.points, args.trees, args.seed)
    write_ply(folder / "map.ply", points, colors)
    out = cli(env, "ingest", str(folder), "--name", "load-plot")
    sequence_id = int(out.split("(id ", 1)[1].split(")", 1)[0])
    cli(env, "fuse", "load-plot", "--provided")
    cli(env, "cluster", "load-plot")
    subprocess.run(
        [sys.executable, "-c", ADD_USERS, str(args.users), PASSWORD],
        cwd=REPO_ROOT, env=env, check=True, timeout=600,
    )  # fmt: skip
    return sequence_id


class Server:
    """``arborist serve`` on a free loopback port, in a subprocess."""

    def __init__(self, env: dict[str, str], log_path: Path) -> None:
        self.port = _free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self._log = log_path.open("wb")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "app.cli.main", "serve", "--host", "127.0.0.1",
             "--port", str(self.port)],
            cwd=REPO_ROOT, env=env, stdin=subprocess.DEVNULL, stdout=self._log,
            stderr=subprocess.STDOUT,
        )  # fmt: skip
        self.log_path = log_path

    def wait_ready(self) -> None:
        deadline = time.monotonic() + 180  # a loaded 2-core machine takes a while to import
        while True:
            try:
                if httpx.get(f"{self.base}/api/health", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"arborist serve did not start:\n{self.log_path.read_text()}")
            time.sleep(0.2)

    def cpu_s(self) -> float:
        """CPU seconds (user + system) of the server process and its children so far."""
        proc = psutil.Process(self.process.pid)
        total = 0.0
        for p in (proc, *proc.children(recursive=True)):
            times = p.cpu_times()
            total += times.user + times.system
        return total

    def stop(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=5)
        self._log.close()


class Tally:
    """Latencies and outcomes per request type."""

    def __init__(self) -> None:
        self.ms: dict[str, list[float]] = defaultdict(list)
        self.errors: dict[str, int] = defaultdict(int)
        self.conflicts: dict[str, int] = defaultdict(int)
        self.samples: list[str] = []

    def add(self, kind: str, ms: float, status: int | None, detail: str = "") -> None:
        self.ms[kind].append(ms)
        if status == 409:
            self.conflicts[kind] += 1
        elif status is None or not 200 <= status < 300:
            self.errors[kind] += 1
            if len(self.samples) < 5:
                self.samples.append(f"{kind}: {status} {detail[:200]}")

    def total(self) -> int:
        return sum(len(v) for v in self.ms.values())


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))]


async def call(
    client: httpx.AsyncClient, tally: Tally, kind: str, method: str, url: str, body: Any = None
) -> Any:
    start = time.perf_counter()
    try:
        response = await client.request(method, url, json=body)
        ms = 1000 * (time.perf_counter() - start)
    except httpx.HTTPError as exc:
        tally.add(kind, 1000 * (time.perf_counter() - start), None, repr(exc))
        return None
    tally.add(kind, ms, response.status_code, response.text)
    return response.json() if response.status_code == 200 else None


async def annotator(
    client: httpx.AsyncClient, tally: Tally, sequence_id: int, think_s: float, stop_at: float,
    rng: random.Random,
) -> None:  # fmt: skip
    loop = 0
    while time.perf_counter() < stop_at:
        loop += 1
        page = await call(client, tally, "list", "GET", f"/api/sequences/{sequence_id}/clusters")
        rows = [] if page is None else [r for r in page["data"] if r["point_count"] > 0]
        if rows:
            cid = rng.choice(rows)["id"]
            cluster = await call(client, tally, "get", "GET", f"/api/clusters/{cid}")
            if cluster is not None:
                if rng.random() < 0.2:
                    await call(client, tally, "edit", "POST", f"/api/clusters/{cid}/fit-box",
                               {"version": cluster["version"]})  # fmt: skip
                else:
                    action = NEXT_ACTION[cluster["status"]]
                    if action == "accept" and rng.random() < 0.25:
                        action = "delete"
                    await call(client, tally, "act", "POST", f"/api/clusters/{cid}/actions",
                               {"action": action, "version": cluster["version"]})  # fmt: skip
        if loop % 3 == 0:
            await call(client, tally, "undo", "POST", f"/api/sequences/{sequence_id}/review/undo")
        await call(
            client, tally, "progress", "GET", f"/api/sequences/{sequence_id}/review/progress"
        )
        if think_s > 0:
            await asyncio.sleep(think_s)


def find_sequence(base: str, token: str) -> int:
    """The id of the ``load-plot`` sequence of a prepared data dir."""
    response = httpx.get(f"{base}/api/sequences", headers={"Authorization": f"Bearer {token}"})
    for row in response.json()["data"]:
        if row["name"] == "load-plot":
            return int(row["id"])
    raise SystemExit("the data dir holds no load-plot sequence")


async def login_all(base: str, users: int) -> list[str]:
    async with httpx.AsyncClient(base_url=base, timeout=60) as client:
        tokens = []
        for i in range(users):
            response = await client.post(
                "/api/auth/login", json={"username": f"annotator{i:03d}", "password": PASSWORD}
            )
            if response.status_code != 200:
                raise SystemExit(f"login of annotator{i:03d} failed: {response.text}")
            tokens.append(response.json()["token"])
        return tokens


async def load(
    base: str, tokens: list[str], sequence_id: int, think_s: float, seconds: float,
    timeout_s: float, seed: int,
) -> tuple[Tally, float]:  # fmt: skip
    tally = Tally()
    clients = [
        httpx.AsyncClient(
            base_url=base,
            timeout=timeout_s,
            headers={"Authorization": f"Bearer {t}"},
            limits=httpx.Limits(max_connections=1, max_keepalive_connections=1),
        )
        for t in tokens
    ]
    started = time.perf_counter()
    stop_at = started + seconds
    try:
        await asyncio.gather(*(
            annotator(c, tally, sequence_id, think_s, stop_at, random.Random(seed * 1000 + i))
            for i, c in enumerate(clients)
        ))  # fmt: skip
    finally:
        await asyncio.gather(*(c.aclose() for c in clients))
    return tally, time.perf_counter() - started


def figures(tally: Tally, elapsed_s: float, server_cpu_s: float) -> dict[str, Any]:
    per_type = {
        kind: {
            "count": len(tally.ms[kind]),
            "p50_ms": round(pct(tally.ms[kind], 50), 1),
            "p95_ms": round(pct(tally.ms[kind], 95), 1),
            "p99_ms": round(pct(tally.ms[kind], 99), 1),
            "mean_ms": round(statistics.fmean(tally.ms[kind]), 1),
            "errors": tally.errors[kind],
            "conflicts": tally.conflicts[kind],
        }
        for kind in TYPES
        if tally.ms[kind]
    }
    total = tally.total()
    return {
        "requests": total,
        "requests_per_s": round(total / elapsed_s, 1),
        "p50_ms": max(v["p50_ms"] for v in per_type.values()),
        "p95_ms": max(v["p95_ms"] for v in per_type.values()),
        "p99_ms": max(v["p99_ms"] for v in per_type.values()),
        "errors": sum(tally.errors.values()),
        "conflicts": sum(tally.conflicts.values()),
        "server_cpu_ms_per_request": round(1000 * server_cpu_s / max(total, 1), 2),
        "per_type": per_type,
        "error_samples": tally.samples,
    }


def measure(server: Server, tokens: list[str], sequence_id: int, think_s: float, seconds: float,
            args: argparse.Namespace) -> dict[str, Any]:  # fmt: skip
    cpu0 = server.cpu_s()
    tally, elapsed = asyncio.run(
        load(server.base, tokens, sequence_id, think_s, seconds, args.timeout_s, args.seed)
    )
    result = figures(tally, elapsed, server.cpu_s() - cpu0)
    log(f"think {think_s} s: {result['requests_per_s']} req/s, worst p95 {result['p95_ms']} ms, "
        f"{result['errors']} errors, {result['conflicts']} conflicts")  # fmt: skip
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--users", type=int, default=50, help="simulated annotators")
    parser.add_argument("--seconds", type=float, default=60.0, help="length of the main run")
    parser.add_argument("--think-s", type=float, default=1.0, help="think time between loops")
    parser.add_argument("--saturation-seconds", type=float, default=30.0,
                        help="length of the run with no think time (0: skip it)")  # fmt: skip
    parser.add_argument("--points", type=int, default=300_000, help="points of the plot map")
    parser.add_argument("--trees", type=int, default=28, help="trees (the demo plot has 28)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--timeout-s", type=float, default=30.0, help="per request")
    parser.add_argument("--database-url", default=None, help="SQLAlchemy URL (default: SQLite)")
    parser.add_argument("--keep", action="store_true", help="keep the scratch folder")
    parser.add_argument("--data-dir", type=Path, default=None,
                        help="start from a copy of this prepared data dir (a --keep run's data/)")  # fmt: skip
    args = parser.parse_args(argv)
    if args.users < 1 or args.seconds <= 0 or args.think_s < 0 or args.saturation_seconds < 0:
        parser.error("--users >= 1, --seconds > 0, --think-s >= 0, --saturation-seconds >= 0")
    exit_cleanly_on_sigterm()
    info = machine_info()
    work = scratch_dir("api-load")
    env = _env(work / "data", args.database_url)
    try:
        if args.data_dir is None:
            sequence_id = prepare(work, env, args)
        else:
            shutil.copytree(args.data_dir, work / "data")
        server = Server(env, work / "server.log")
        try:
            server.wait_ready()
            tokens = asyncio.run(login_all(server.base, args.users))
            if args.data_dir is not None:
                sequence_id = find_sequence(server.base, tokens[0])
            main_run = measure(server, tokens, sequence_id, args.think_s, args.seconds, args)
            saturation = (
                measure(server, tokens, sequence_id, 0.0, args.saturation_seconds, args)
                if args.saturation_seconds > 0
                else None
            )
        finally:
            server.stop()
        backend = (args.database_url or "sqlite").split(":", 1)[0]
        result: dict[str, Any] = {
            "benchmark": "api_load",
            **info,
            "database": backend,
            "points": args.points,
            "trees": args.trees,
            "loadavg_1m_end": round(os.getloadavg()[0], 2),
            **{k: v for k, v in main_run.items() if k not in ("p50_ms", "p95_ms", "p99_ms")},
            "saturation": saturation,
            "target_p95_ms": TARGET_P95_MS,
            "target_saturation_requests_per_s": TARGET_SATURATION,
            "meets_targets": bool(
                saturation is not None
                and main_run["p95_ms"] <= TARGET_P95_MS
                and main_run["errors"] == 0
                and saturation["requests_per_s"] >= TARGET_SATURATION
            ),
            "users": args.users,
            "seconds": args.seconds,
            "think_s": args.think_s,
            "p50_ms": main_run["p50_ms"],
            "p95_ms": main_run["p95_ms"],
            "p99_ms": main_run["p99_ms"],
            "errors": main_run["errors"],
            "saturation_requests_per_s": (
                None if saturation is None else saturation["requests_per_s"]
            ),
        }
        emit(result)
    finally:
        if args.keep:
            log(f"kept {work}")
        else:
            remove_scratch(work)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
