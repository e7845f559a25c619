"""A worker process for the multi-process tests: ``python -m tests.support.worker_proc``.

Settings come from ARBORIST_* environment variables. Exits after ``--idle-exit`` seconds without work.
"""

from __future__ import annotations

import argparse
import time

from app.jobs.worker import Worker
from app.runtime import Runtime
from app.settings import Settings
from tests.support.jobkinds import register_test_kinds


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--idle-exit", type=float, default=3.0)
    args = parser.parse_args()
    runtime = Runtime.open(Settings())
    register_test_kinds()
    worker = Worker(engine=runtime.engine, settings=runtime.settings)
    idle_since = time.monotonic()
    try:
        while True:
            job = worker.run_once()
            if job is not None:
                idle_since = time.monotonic()
            elif time.monotonic() - idle_since > args.idle_exit:
                break
            else:
                time.sleep(runtime.settings.worker_poll_s)
    finally:
        runtime.close()


if __name__ == "__main__":
    main()
