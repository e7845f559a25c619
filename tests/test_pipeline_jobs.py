"""Every pipeline stage runs as a job through the worker, with recorded parameters and progress."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sqlmodel import Session

from app.jobs.worker import Worker
from app.models import JobStatus, Role
from app.runtime import Runtime
from app.services import jobs as job_service
from pipeline.sim import generate_sequence
from tests.support.pipeline import SMALL_SIM


def _run(runtime: Runtime, session: Session, kind: str, params: dict[str, Any]) -> dict[str, Any]:
    job = job_service.enqueue(
        session, kind=kind, params=params, actor_id=None, actor_role=Role.lead
    )
    ran = Worker(engine=runtime.engine, settings=runtime.settings).run_once()
    assert ran is not None
    assert ran.id == job.id
    row = job_service.get_job(session, job_id=job.id or 0)
    session.refresh(row)
    assert row.status == JobStatus.succeeded, row.error
    assert row.progress == 1.0
    assert row.result is not None
    return row.result


def test_stages_as_jobs(runtime: Runtime, session: Session, tmp_path: Path) -> None:
    incoming = runtime.settings.data_dir / "incoming" / "walk"
    generate_sequence(incoming, SMALL_SIM)
    ingested = _run(runtime, session, "sequence.ingest", {"path": str(incoming), "name": "walk"})
    seq = ingested["sequence_id"]
    fused = _run(runtime, session, "map.fuse", {"sequence_id": seq, "fuse": {"max_range_m": 6}})
    assert fused["map_point_count"] > 0
    clustered = _run(
        runtime, session, "map.cluster",
        {"sequence_id": seq, "cluster": {"min_cluster_points": 300}},
    )  # fmt: skip
    assert clustered["by_status"].get("proposed", 0) >= 2
    from app.services import review

    review.accept_all_proposed(session, cluster_set_id=clustered["cluster_set_id"], actor_id=None)
    labeled = _run(runtime, session, "labels.generate", {"sequence_id": seq})
    assert labeled["boxes"] > 0
    sparse = _run(runtime, session, "frames.sparsify", {"sequence_id": seq})
    assert sparse["sparse_points"] > 0
    exported = _run(runtime, session, "dataset.export", {"name": "walk-ds", "sequences": ["walk"]})
    assert exported["frames"] == 30
    assert (runtime.settings.data_dir / exported["path"] / "manifest.json").is_file()
    base = _run(
        runtime, session, "detect.baseline",
        {"sequence_id": seq, "baseline": {"min_cluster_points": 300}},
    )  # fmt: skip
    assert base["detections"] >= 0
    bad = job_service.enqueue(
        session, kind="map.cluster", params={"sequence_id": 999}, actor_id=None
    )
    Worker(engine=runtime.engine, settings=runtime.settings).run_once()
    row = job_service.get_job(session, job_id=bad.id or 0)
    session.refresh(row)
    assert row.status == JobStatus.failed
    assert row.message == "sequence 999 not found"
