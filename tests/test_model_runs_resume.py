"""A worker SIGKILLed mid-training: the re-queued job resumes from checkpoint_last.pt."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from sqlmodel import Session

from app.db.engine import session_scope
from app.models import JobStatus, ModelRunStatus
from app.runtime import Runtime
from app.services import jobs as job_service
from app.services import model_runs as model_service
from tests.test_model_runs import spec, tiny_export
from tests.test_worker_processes import _spawn, _wait


@pytest.mark.slow
def test_sigkilled_training_resumes_from_the_last_checkpoint(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    export = tiny_export(runtime.settings.data_dir / "exports")
    run, job = model_service.launch_training(
        session, data_dir=runtime.settings.data_dir, spec=spec(export, name="kill", epochs=3),
        actor_id=None, actor_role=None,
    )  # fmt: skip
    victim = _spawn(runtime.settings, idle_exit_s=120)
    first_epoch: dict[str, object] = {}

    def one_epoch_done() -> bool:
        with session_scope(runtime.engine) as s:
            row = model_service.get_model_run(s, model_run_id=run.id or 0)
            if row.epochs_done >= 1:
                first_epoch.update(row.metrics["history"][0])
                return True
            return False

    assert _wait(one_epoch_done, 180), "the first epoch never finished"
    victim.send_signal(signal.SIGKILL)
    victim.wait(timeout=10)
    with session_scope(runtime.engine) as s:
        row = model_service.get_model_run(s, model_run_id=run.id or 0)
        assert row.status == ModelRunStatus.training and row.epochs_done < 3
        killed_at = row.epochs_done

    rescuer = _spawn(runtime.settings, idle_exit_s=2 * runtime.settings.stale_after_s + 2)
    assert rescuer.wait(timeout=300) == 0
    with session_scope(runtime.engine) as s:
        done = job_service.get_job(s, job_id=job.id or 0)
        assert done.status == JobStatus.succeeded, done.error
        assert done.attempts == 2
        row = model_service.get_model_run(s, model_run_id=run.id or 0)
        assert row.status == ModelRunStatus.ready
        history = row.metrics["history"]
    assert [h["epoch"] for h in history] == [1, 2, 3]
    # Epoch 1 came back from the checkpoint, not from training it again (its wall time would
    # differ); the first attempt had got to epoch `killed_at`.
    assert history[0] == first_epoch
    assert killed_at >= 1
