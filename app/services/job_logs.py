"""Per-job log files: ``<data_dir>/logs/jobs/<id>.log``, one timestamped line per event.

The worker writes the job's start, its progress messages (each new one), warnings logged while the
handler ran, and how it ended; the Job page shows the tail. A log that cannot be written is reported
in the server log and never fails the job (the job row stays the record of what happened).
"""

from __future__ import annotations

import logging
import os
import threading
from collections import deque
from datetime import UTC, datetime
from pathlib import Path

log = logging.getLogger(__name__)

MAX_LINE_CHARS = 2000
"""Longer lines (a traceback) are cut, so one event stays one line."""


def log_path(data_dir: Path, job_id: int) -> Path:
    """The log file of job ``job_id`` (it may not exist yet)."""
    if job_id < 1:
        raise ValueError("job_id must be a positive integer")
    return data_dir / "logs" / "jobs" / f"{job_id}.log"


def append(data_dir: Path, job_id: int, text: str) -> None:
    """Append one line (UTC time, then ``text`` with newlines folded) to the job's log."""
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M:%S")
    line = " | ".join(part for part in str(text).splitlines() if part.strip())[:MAX_LINE_CHARS]
    path = log_path(data_dir, job_id)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o640)
        with os.fdopen(fd, "a", encoding="utf-8") as handle:
            handle.write(f"{stamp} {line}\n")
    except OSError as exc:
        log.warning("job %s: cannot write its log %s: %s", job_id, path, exc)


def tail(data_dir: Path, job_id: int, *, lines: int = 200) -> tuple[list[str], bool]:
    """The last ``lines`` lines of the job's log (none when it has no log) and whether older
    lines were left out."""
    if lines < 1:
        raise ValueError("lines must be at least 1")
    path = log_path(data_dir, job_id)
    if not path.is_file():
        return [], False
    kept: deque[str] = deque(maxlen=lines)
    total = 0
    with path.open(encoding="utf-8", errors="replace") as handle:
        for line in handle:
            kept.append(line.rstrip("\n"))
            total += 1
    return list(kept), total > len(kept)


class ThreadLogHandler(logging.Handler):
    """Copies the records logged by one thread (the job's) at ``level`` or above into its log."""

    def __init__(self, *, data_dir: Path, job_id: int, level: int = logging.INFO) -> None:
        super().__init__(level)
        self.data_dir = data_dir
        self.job_id = job_id
        self.thread_id = threading.get_ident()

    def emit(self, record: logging.LogRecord) -> None:
        if record.thread != self.thread_id or record.name == __name__:
            return
        try:
            append(self.data_dir, self.job_id, f"{record.levelname.lower()}: {record.getMessage()}")
        except Exception:  # logging must never raise into the job
            self.handleError(record)
