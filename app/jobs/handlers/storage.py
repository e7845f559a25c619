"""``storage.verify``: full checksum of every array stored for a sequence, frame-parallel."""

from __future__ import annotations

from functools import partial
from typing import Any

from app.db.engine import session_scope
from app.jobs.builtin import VerifyStorageParams
from app.jobs.context import JobContext
from app.jobs.executors import executor_scope
from app.services import sequences as sequence_service
from pipeline.store.arraystore import ArrayStore, verify_array


def verify_sequence_storage(ctx: JobContext, params: VerifyStorageParams) -> dict[str, Any]:
    ctx.progress(0.0, "listing the stored arrays", force=True)
    with session_scope(ctx.engine) as session:
        sequence = sequence_service.get_sequence(session, sequence_id=params.sequence_id)
        root = sequence_service.storage_path(ctx.settings.data_dir, sequence)
    keys = ArrayStore(root).keys()
    ctx.progress(0.0, f"checking {len(keys)} arrays", force=True)
    with executor_scope(ctx.settings) as executor:
        outcomes = executor.map(
            partial(verify_array, str(root)), keys, on_progress=ctx.progress_callback()
        )
    problems = [{"key": k, "problem": p} for k, p in zip(keys, outcomes, strict=True) if p]
    result = {
        "sequence_id": params.sequence_id,
        "arrays": len(keys),
        "ok": len(keys) - len(problems),
        "problems": problems,
    }
    ctx.progress(1.0, f"{len(problems)} problem(s) in {len(keys)} arrays", force=True)
    return result
