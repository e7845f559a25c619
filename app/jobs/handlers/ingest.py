"""``sequence.ingest``: stream a recording from an import folder into a new sequence."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from app.db.engine import session_scope
from app.jobs.builtin import IngestParams
from app.jobs.context import JobContext
from app.jobs.executors import executor_scope
from app.services import ingest as ingest_service


def ingest_recording(ctx: JobContext, params: IngestParams) -> dict[str, Any]:
    settings = ctx.settings
    ctx.progress(0.0, f"checking the recording {params.path}", force=True)
    path = ingest_service.check_import_path(Path(params.path), settings.allowed_import_roots)
    ctx.progress(0.0, f"reading {path}", force=True)
    warnings: list[str] = []
    with executor_scope(settings) as executor, session_scope(ctx.engine) as session:
        sequence = ingest_service.ingest_sequence(
            session,
            sequences_dir=settings.sequences_dir,
            data_dir=settings.data_dir,
            path=path,
            name=params.name,
            fmt=params.format,
            options=params.options,
            description=params.description,
            actor_id=None,
            executor=executor,
            on_progress=ctx.progress_callback(0.0, 0.99),
            allowed_roots=settings.allowed_import_roots,
            limits=settings.ingest_limits,
            warnings=warnings,
            inventory=params.inventory,
        )
    return {
        "sequence_id": sequence.id,
        "name": sequence.name,
        "frames": sequence.frame_count,
        "warnings": warnings,
    }
