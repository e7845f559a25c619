"""The running application's shared state: settings, engine, secret key, in-process worker."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from sqlalchemy.engine import Engine

from app.db.engine import make_engine
from app.db.migrate import ensure_schema
from app.jobs.builtin import register_builtin
from app.jobs.worker import Worker, WorkerThread
from app.settings import Settings

log = logging.getLogger(__name__)


@dataclass
class Runtime:
    settings: Settings
    engine: Engine
    secret_key: str
    worker_threads: list[WorkerThread] = field(default_factory=list)

    @classmethod
    def open(cls, settings: Settings) -> Runtime:
        """Prepare the data directory, check or create the schema, register the job kinds.

        Raises ``app.db.migrate.DatabaseOutOfDate`` for a database at another revision.
        """
        settings.prepare()
        url = settings.resolved_database_url
        engine = make_engine(url)
        outcome = ensure_schema(engine, url)
        if outcome == "created":
            log.info("created database schema at %s", url)
        register_builtin()
        return cls(settings=settings, engine=engine, secret_key=settings.load_secret_key())

    def start_worker(self) -> None:
        thread = WorkerThread(Worker(engine=self.engine, settings=self.settings))
        thread.start()
        self.worker_threads.append(thread)

    def close(self) -> None:
        for thread in self.worker_threads:
            thread.stop()
        self.worker_threads.clear()
        self.engine.dispose()
