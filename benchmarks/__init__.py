"""Speed and memory benchmarks, run by hand (never from the test suite).

Run them from the repository root as modules, e.g. ``.venv/bin/python -m benchmarks.simulate``.
Each script prints progress to stderr and its figures as one JSON object on the last line of
stdout; ``docs/benchmarks.md`` records the figures measured so far.

This module holds what the scripts share: the scratch folder (``.bench-tmp/``, removed after
each run), a sampler of the memory of a process tree, disk and machine facts.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
from datetime import datetime
from pathlib import Path
from types import FrameType
from typing import Any

import psutil

REPO_ROOT = Path(__file__).resolve().parents[1]
#: Scratch space of the benchmarks; every run deletes what it wrote there.
BENCH_TMP = REPO_ROOT / ".bench-tmp"
GIB = 1024**3
MIB = 1024**2


def log(message: str) -> None:
    """Progress for the person running the benchmark (stderr, so stdout stays machine-readable)."""
    print(f"[bench] {message}", file=sys.stderr, flush=True)


def emit(result: dict[str, Any]) -> None:
    """Print the figures as one JSON object, the last line of stdout."""
    print(json.dumps(result, sort_keys=False), flush=True)


def exit_cleanly_on_sigterm() -> None:
    """Turn SIGTERM into SystemExit so that ``finally`` blocks delete the scratch output."""

    def handler(signum: int, frame: FrameType | None) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, handler)


def scratch_dir(prefix: str) -> Path:
    """A new empty folder under :data:`BENCH_TMP`."""
    BENCH_TMP.mkdir(exist_ok=True)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    path = BENCH_TMP / f"{prefix}-{stamp}-{os.getpid()}"
    path.mkdir()
    return path


def remove_scratch(path: Path) -> None:
    """Delete ``path`` and, when nothing else is left in it, :data:`BENCH_TMP` itself."""
    shutil.rmtree(path, ignore_errors=True)
    with contextlib.suppress(OSError):  # other runs' folders are still there, or it is gone
        BENCH_TMP.rmdir()


def free_bytes(path: Path) -> int:
    """Free bytes on the filesystem holding ``path`` (or its nearest existing parent)."""
    p = Path(path)
    while not p.exists():
        p = p.parent
    return shutil.disk_usage(p).free


def tree_bytes(path: Path) -> int:
    """Sum of the sizes of the regular files below ``path`` (hard links counted once)."""
    seen: set[tuple[int, int]] = set()
    total = 0
    for dirpath, _dirs, files in os.walk(path):
        for name in files:
            st = os.lstat(os.path.join(dirpath, name))
            key = (st.st_dev, st.st_ino)
            if key not in seen:
                seen.add(key)
                total += st.st_size
    return total


def maxrss_bytes(who: int) -> int:
    """``getrusage(who).ru_maxrss`` in bytes (Linux reports KiB)."""
    return resource.getrusage(who).ru_maxrss * 1024


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _git(*args: str) -> str:
    try:
        done = subprocess.run(
            ["git", *args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=30, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return ""
    return done.stdout.strip()


def machine_info() -> dict[str, Any]:
    """What the figures were measured on; the load average shows how shared the machine was."""
    return {
        "date": datetime.now().isoformat(timespec="seconds"),
        "nproc": os.cpu_count(),
        "cpu_model": _cpu_model(),
        "machine": platform.machine(),
        "mem_total_gib": round(psutil.virtual_memory().total / GIB, 1),
        "python": platform.python_version(),
        "loadavg_1m_start": round(os.getloadavg()[0], 2),
        "git_head": _git("rev-parse", "--short", "HEAD") or None,
        "git_uncommitted_paths": len(_git("status", "--porcelain").splitlines()),
    }


class TreeMemorySampler:
    """Polls the memory of a process and all its descendants in a background thread.

    Each sample sums RSS (resident pages; shared library pages counted once per process, so an
    over-estimate) and PSS (shared pages divided among the processes sharing them; the best
    estimate of what the tree costs the machine) over the tree. Peaks between two samples are
    missed; ``ru_maxrss`` gives the exact peak of each single process. CPU time is summed over
    every process seen, from its last sample (pool workers reaped by a forkserver never reach
    ``RUSAGE_CHILDREN``, so this is the only place their CPU time shows).

    Parameters
    ----------
    pid : int
        Root of the tree.
    interval_s : float, default=0.1
        Time between samples.
    """

    def __init__(self, pid: int, interval_s: float = 0.1) -> None:
        self.pid = pid
        self.interval_s = interval_s
        self.peak_rss = 0
        self.peak_pss = 0
        self.peak_single_rss = 0
        self.max_processes = 0
        self.samples = 0
        self._cpu_s: dict[tuple[int, float], float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tree-memory", daemon=True)

    def __enter__(self) -> TreeMemorySampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _sample(self, root: psutil.Process) -> None:
        try:
            procs = [root, *root.children(recursive=True)]
        except psutil.Error:
            return
        rss = pss = 0
        alive = 0
        for proc in procs:
            try:
                info = proc.memory_full_info()
            except psutil.Error:
                continue  # exited between listing and reading
            alive += 1
            try:
                times = proc.cpu_times()
                self._cpu_s[(proc.pid, proc.create_time())] = times.user + times.system
            except psutil.Error:
                pass
            rss += info.rss
            pss += getattr(info, "pss", info.rss)
            self.peak_single_rss = max(self.peak_single_rss, info.rss)
        self.peak_rss = max(self.peak_rss, rss)
        self.peak_pss = max(self.peak_pss, pss)
        self.max_processes = max(self.max_processes, alive)
        self.samples += 1

    def _run(self) -> None:
        try:
            root = psutil.Process(self.pid)
        except psutil.Error:
            return
        while True:
            self._sample(root)
            if self._stop.wait(self.interval_s):
                self._sample(root)  # one last look before the caller reads the peaks
                return

    def figures(self, prefix: str = "") -> dict[str, Any]:
        """The peaks in MiB, keyed ``<prefix>sampled_tree_rss_mib`` and so on."""
        return {
            f"{prefix}sampled_tree_rss_mib": round(self.peak_rss / MIB, 1),
            f"{prefix}sampled_tree_pss_mib": round(self.peak_pss / MIB, 1),
            f"{prefix}sampled_single_process_rss_mib": round(self.peak_single_rss / MIB, 1),
            f"{prefix}sampled_max_processes": self.max_processes,
            f"{prefix}sampled_tree_cpu_s": round(sum(self._cpu_s.values()), 1),
            f"{prefix}samples": self.samples,
        }


def elapsed_since(start: float) -> float:
    """Seconds since ``start`` (a ``time.perf_counter()`` value), rounded to ms."""
    return round(time.perf_counter() - start, 3)


def numba_start_seconds(
    script: str, args: list[str], parts: tuple[str, ...], cache_dir: Path
) -> dict[str, float]:
    """Seconds of a numba-compiled step in two fresh interpreters sharing a new cache.

    ``script`` (run with ``python -c`` in the repository, ``args`` after it) prints wall and CPU
    seconds of each of ``parts`` in order; the first run compiles into the empty ``cache_dir``
    ("cold"), the second loads from it ("cached"). Keys ``{cold|cached}_{part}_{wall|cpu}_s``.
    """
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir))
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")])
    result: dict[str, float] = {}
    for label in ("cold", "cached"):
        done = subprocess.run(
            [sys.executable, "-c", script, *args],
            cwd=REPO_ROOT,
            env=env,
            capture_output=True,
            text=True,
            check=False,
        )
        if done.returncode:
            raise SystemExit(f"{label} start failed: {done.stderr.strip()}")
        values = [float(v) for v in done.stdout.split()]
        for i, part in enumerate(parts):
            result[f"{label}_{part}_wall_s"] = round(values[2 * i], 3)
            result[f"{label}_{part}_cpu_s"] = round(values[2 * i + 1], 3)
    return result
