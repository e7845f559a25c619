"""Trained detectors: launch and run training, the model registry, loading a model to detect.

A model is trained by :func:`pipeline.detectors.training.train` into ``<data_dir>/models/<name>/``
(``checkpoint_last.pt`` every epoch, ``checkpoint_best.pt``, ``metrics.json``). Its
:class:`~app.models.ModelRun` row records the spec, the datasets, every epoch's metrics (written
as the epoch ends, so the dashboard draws the curves while it trains), the checkpoint's size, the
device and the training time. Training the same run again (a re-queued job) resumes from
``checkpoint_last.pt``.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field
from sqlmodel import Session, col, select

from app.models import Dataset, Job, ModelRun, ModelRunStatus, Role, utcnow
from app.services import audit
from app.services import jobs as job_service
from app.services.errors import Conflict, InvalidInput, NotFound
from pipeline.export.manifest import read_manifest

if TYPE_CHECKING:
    from pipeline.detectors.registry import TrainedDetector
    from pipeline.detectors.training import EpochMetrics, TrainConfig

MODEL_KINDS = ("bev", "pointrcnn")
BEST_CHECKPOINT = "checkpoint_best.pt"
LAST_CHECKPOINT = "checkpoint_last.pt"

#: ``(fraction 0..1, message)``; must not raise (cancellation goes through ``should_stop``).
TrainProgress = Callable[[float, str], None]


class TrainSpec(BaseModel):
    """What to train (the parameters of ``model.train``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9_.-]+$")
    kind: Literal["bev", "pointrcnn"] = "bev"
    exports: list[str] = Field(
        min_length=1, description="Datasets (by name) or export folders to train on."
    )
    epochs: int | None = Field(default=None, ge=1, le=100_000)
    max_minutes: float | None = Field(default=None, gt=0)
    device: Literal["auto", "cpu", "cuda"] = "auto"
    seed: int = Field(default=0, ge=0)
    batch_size: int | None = Field(default=None, ge=1)
    learning_rate: float | None = Field(default=None, gt=0)
    family_config: dict[str, Any] = Field(
        default_factory=dict, description="Overrides of the family's hyperparameters."
    )


def models_dir(data_dir: Path, name: str) -> Path:
    return data_dir / "models" / name


def _resolve_exports(
    session: Session, data_dir: Path, spec: TrainSpec, export_roots: list[Path] | None
) -> list[tuple[int | None, Path]]:
    """``(dataset id or None, export folder)`` per entry; :class:`InvalidInput` for bad ones.

    An entry is a registered dataset's name, or an export folder that lies inside one of
    ``export_roots`` (default ``[data_dir / "exports"]``, the folders exports are written to).
    """
    roots = [Path(r).expanduser().resolve() for r in (export_roots or [data_dir / "exports"])]
    out: list[tuple[int | None, Path]] = []
    for entry in spec.exports:
        dataset = session.exec(select(Dataset).where(Dataset.name == entry)).first()
        if dataset is not None:
            folder = Path(dataset.path)
            folder = folder if folder.is_absolute() else data_dir / folder
            if not (folder / "manifest.json").is_file():
                raise InvalidInput(
                    f"dataset {entry!r} was deleted: its export folder {folder} is missing"
                )
            out.append((dataset.id, folder))
            continue
        folder = Path(entry).expanduser()
        if not folder.is_dir():
            raise InvalidInput(f"{entry!r} is neither a dataset name nor an export folder")
        if not any(folder.resolve().is_relative_to(root) for root in roots):
            allowed = ", ".join(str(r) for r in roots)
            raise InvalidInput(f"export folder {folder} must lie inside an export root ({allowed})")
        if not (folder / "manifest.json").is_file():
            raise InvalidInput(f"{folder} is not a KITTI export of this product (no manifest.json)")
        registered = _dataset_at(session, data_dir, folder)
        out.append((registered, folder.resolve()))
    for _, folder in out:
        try:
            totals = read_manifest(folder).totals()
        except (OSError, ValueError, KeyError) as exc:
            raise InvalidInput(f"export {folder}: unreadable manifest.json ({exc})") from exc
        if totals.get("labels", 0) <= 0:
            raise InvalidInput(f"export {folder} has no labels: nothing to train on")
    return out


def _dataset_at(session: Session, data_dir: Path, folder: Path) -> int | None:
    target = folder.resolve()
    for dataset in session.exec(select(Dataset)):
        path = Path(dataset.path)
        if (path if path.is_absolute() else data_dir / path).resolve() == target:
            return dataset.id
    return None


def _device(name: str) -> str:
    from pipeline.detectors.device import DeviceUnavailable, resolve_device

    try:
        return resolve_device(name).type
    except DeviceUnavailable as exc:
        raise InvalidInput(str(exc)) from exc


def check_spec(
    session: Session, *, data_dir: Path, spec: TrainSpec, export_roots: list[Path] | None = None
) -> None:
    """Everything that can be checked before training: :class:`InvalidInput` / :class:`Conflict`."""
    existing = get_model_by_name(session, name=spec.name, missing_ok=True)
    if existing is not None:
        raise Conflict(f"a model named {spec.name!r} already exists")
    _resolve_exports(session, data_dir, spec, export_roots)
    _device(spec.device)
    _train_config(spec)


def launch_training(
    session: Session,
    *,
    data_dir: Path,
    spec: TrainSpec,
    actor_id: int | None,
    actor_role: Role | None,
    export_roots: list[Path] | None = None,
) -> tuple[ModelRun, Job]:
    """Check the spec, queue a ``model.train`` job and register the run (queued). Commits."""
    check_spec(session, data_dir=data_dir, spec=spec, export_roots=export_roots)
    # The run is flushed before the job is committed (enqueue commits both), so that a worker
    # claiming the job at once finds it (queued, no job yet: see _run_for) instead of racing it.
    run = _new_run(session, data_dir, spec, export_roots, actor_id=actor_id, job_id=None)
    job = job_service.enqueue(
        session,
        kind="model.train",
        params=spec.model_dump(mode="json"),
        actor_id=actor_id,
        actor_role=actor_role,
    )
    session.refresh(run)
    if run.job_id is None:
        run.job_id = job.id
        session.add(run)
        session.commit()
        session.refresh(run)
    return run, job


def _new_run(
    session: Session,
    data_dir: Path,
    spec: TrainSpec,
    export_roots: list[Path] | None,
    *,
    actor_id: int | None,
    job_id: int | None,
) -> ModelRun:
    exports = _resolve_exports(session, data_dir, spec, export_roots)
    run = ModelRun(
        name=spec.name,
        kind=spec.kind,
        config={"spec": spec.model_dump(mode="json")},
        dataset_ids=[i for i, _ in exports if i is not None],
        dataset_paths=[str(p) for _, p in exports],
        job_id=job_id,
        created_by_id=actor_id,
    )
    session.add(run)
    session.flush()
    audit.record(
        session,
        user_id=actor_id,
        action="model.register",
        object_type="model_run",
        object_id=run.id,
        after={"name": spec.name, "kind": spec.kind, "exports": run.dataset_paths},
    )
    return run


def _run_for(
    session: Session,
    data_dir: Path,
    spec: TrainSpec,
    export_roots: list[Path] | None,
    *,
    actor_id: int | None,
    job_id: int | None,
) -> ModelRun:
    run = get_model_by_name(session, name=spec.name, missing_ok=True)
    if run is None:
        return _new_run(session, data_dir, spec, export_roots, actor_id=actor_id, job_id=job_id)
    if run.status == ModelRunStatus.ready:
        raise Conflict(f"model {spec.name!r} is already trained")
    if run.status == ModelRunStatus.queued and run.job_id is None and job_id is not None:
        run.job_id = job_id  # launched by launch_training, claimed before it noted the job
    if run.job_id != job_id or run.kind != spec.kind:
        raise Conflict(f"a model named {spec.name!r} already exists (another training run)")
    return run


def _train_config(spec: TrainSpec) -> TrainConfig:
    from pipeline.detectors.registry import get_family
    from pipeline.detectors.training import TrainConfig

    values: dict[str, Any] = {
        "family": spec.kind, "device": spec.device, "seed": spec.seed,
        "family_config": spec.family_config,
    }  # fmt: skip
    for key in ("epochs", "max_minutes", "batch_size", "learning_rate"):
        value = getattr(spec, key)
        if value is not None:
            values[key] = value
    try:
        config = TrainConfig(**values)
        get_family(spec.kind).config_from_dict(config.family_config)
    except ValueError as exc:
        raise InvalidInput(f"training configuration: {exc}") from exc
    return config


def train_model(
    session: Session,
    *,
    data_dir: Path,
    spec: TrainSpec,
    actor_id: int | None,
    job_id: int | None = None,
    on_progress: TrainProgress | None = None,
    should_stop: Callable[[], bool] | None = None,
    export_roots: list[Path] | None = None,
) -> ModelRun:
    """Train (or resume training) the model ``spec.name``. Commits after every epoch.

    Returns the run: ``ready`` when training ended (epochs done, time bound or early stop),
    ``cancelled`` when ``should_stop`` asked to stop. Bad input raises :class:`InvalidInput`
    before anything is written; a failure during training marks the run ``failed`` and re-raises
    (as :class:`InvalidInput` for what the trainer reports as bad input: a checkpoint of another
    kind, a corrupt one, CUDA missing, exports without validation frames).
    """
    from pipeline.detectors.training import train

    exports = _resolve_exports(session, data_dir, spec, export_roots)
    device = _device(spec.device)
    config = _train_config(spec)
    run = _run_for(session, data_dir, spec, export_roots, actor_id=actor_id, job_id=job_id)
    out_dir = models_dir(data_dir, spec.name)
    run.status = ModelRunStatus.training
    run.device = device
    run.config = {"spec": spec.model_dump(mode="json"), "train": config.as_dict()}
    run.error = ""
    run.updated_at = utcnow()
    session.add(run)
    session.commit()

    def on_epoch(metrics: EpochMetrics) -> None:
        history = [h for h in run.metrics.get("history", []) if h.get("epoch") != metrics.epoch]
        history.append(metrics.as_dict())
        history.sort(key=lambda h: int(h.get("epoch", 0)))
        run.metrics = {**run.metrics, "history": history}
        run.epochs_done = metrics.epoch
        run.train_seconds = metrics.elapsed_s
        run.updated_at = utcnow()
        session.add(run)
        session.commit()
        if on_progress is not None:
            on_progress(
                *_fraction_and_eta(
                    metrics.epoch, config.epochs, config.max_minutes, metrics.elapsed_s
                )
            )

    try:
        result = train(
            [p for _, p in exports],
            out_dir,
            config,
            on_epoch=on_epoch,
            should_stop=should_stop,
            resume=True,
        )
    except ValueError as exc:  # corrupt checkpoint, checkpoint of another kind, bad export
        _mark_failed(session, run, str(exc))
        raise InvalidInput(f"training {spec.name!r}: {exc}") from exc
    except BaseException as exc:
        _mark_failed(session, run, f"{type(exc).__name__}: {exc}")
        raise
    best = result.checkpoint_best
    run.metrics = {
        "history": [h.as_dict() for h in result.history],
        "best_epoch": result.best_epoch,
        "best_val_loss": result.best_val_loss if math.isfinite(result.best_val_loss) else None,
        "stop_reason": result.stop_reason,
        "measurement_sd_m": _best_measurement_sd(result),
    }
    run.epochs_done = result.epochs
    run.train_seconds = result.elapsed_s
    run.device = result.device
    if best.is_file():
        run.checkpoint_path = _relative(best, data_dir)
        run.checkpoint_bytes = best.stat().st_size
    if result.stop_reason == "stopped":
        run.status = ModelRunStatus.cancelled
    elif best.is_file():
        run.status = ModelRunStatus.ready
    else:
        run.status = ModelRunStatus.failed
        run.error = f"training ended ({result.stop_reason}) without {BEST_CHECKPOINT}"
    run.updated_at = utcnow()
    session.add(run)
    audit.record(
        session,
        user_id=actor_id,
        action="model.train",
        object_type="model_run",
        object_id=run.id,
        after={"status": str(run.status), "epochs": run.epochs_done, "device": run.device},
    )
    session.commit()
    session.refresh(run)
    return run


def _relative(path: Path, data_dir: Path) -> str:
    resolved, root = path.resolve(), data_dir.resolve()
    return str(resolved.relative_to(root)) if resolved.is_relative_to(root) else str(resolved)


def _fraction_and_eta(
    epoch: int, total_epochs: int | None, max_minutes: float | None, elapsed_s: float
) -> tuple[float, str]:
    fractions = []
    if total_epochs:
        fractions.append(min(1.0, epoch / total_epochs))
    if max_minutes:
        fractions.append(min(1.0, elapsed_s / (max_minutes * 60)))
    fraction = max(fractions) if fractions else 0.0
    message = f"epoch {epoch}" + (f"/{total_epochs}" if total_epochs else "")
    if 0 < fraction < 1:
        eta = elapsed_s * (1 - fraction) / fraction
        message += f", ETA {_duration(eta)}"
    return min(fraction, 0.99), message


def _duration(seconds: float) -> str:
    s = round(seconds)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def _mark_failed(session: Session, run: ModelRun, error: str) -> None:
    session.rollback()
    fresh = session.get(ModelRun, run.id)
    if fresh is None:
        return
    fresh.status = ModelRunStatus.failed
    fresh.error = error[:4000]
    fresh.updated_at = utcnow()
    session.add(fresh)
    session.commit()


# --- the registry ---------------------------------------------------------------------------


def _reconcile(session: Session, runs: list[ModelRun]) -> list[ModelRun]:
    """Runs still ``queued``/``training`` whose job has ended without training them (cancelled
    while queued, failed after its workers kept dying) take the job's outcome. Commits if any."""
    changed = False
    for run in runs:
        if run.status not in (ModelRunStatus.queued, ModelRunStatus.training) or not run.job_id:
            continue
        job = session.get(Job, run.job_id)
        if job is None or str(job.status) not in ("failed", "cancelled"):
            continue
        run.status = ModelRunStatus(str(job.status))
        run.error = (job.error or "")[:4000] if str(job.status) == "failed" else ""
        run.updated_at = utcnow()
        session.add(run)
        changed = True
    if changed:
        session.commit()
        for run in runs:
            session.refresh(run)
    return runs


def list_model_runs(session: Session) -> list[ModelRun]:
    return _reconcile(session, list(session.exec(select(ModelRun).order_by(col(ModelRun.id)))))


def _best_measurement_sd(result: Any) -> list[float] | None:
    """The best epoch's validation errors (sd of x, y, diameter, metres): the tracker's default
    measurement noise for this model."""
    for h in result.history:
        if h.epoch == result.best_epoch and h.measurement_sd_m is not None:
            return [float(v) for v in h.measurement_sd_m]
    return None


def get_model_run(session: Session, *, model_run_id: int) -> ModelRun:
    run = session.get(ModelRun, model_run_id)
    if run is None:
        raise NotFound(f"model run {model_run_id} not found")
    return _reconcile(session, [run])[0]


def get_model_by_name(session: Session, *, name: str, missing_ok: bool = False) -> ModelRun | None:
    run = session.exec(select(ModelRun).where(ModelRun.name == name)).first()
    if run is None and not missing_ok:
        raise NotFound(f"no model named {name!r}")
    return run


def ready_model(session: Session, *, name: str) -> ModelRun:
    """The trained model ``name``; :class:`InvalidInput` when unknown or not trained."""
    run = get_model_by_name(session, name=name, missing_ok=True)
    if run is None:
        known = ", ".join(r.name for r in list_model_runs(session)) or "none"
        raise InvalidInput(f"unknown model {name!r} (models: {known}; or 'baseline')")
    if run.status != ModelRunStatus.ready or not run.checkpoint_path:
        raise InvalidInput(f"model {name!r} is {run.status}, not trained: it has no checkpoint")
    return run


def checkpoint_file(run: ModelRun, *, data_dir: Path) -> Path:
    """The run's best checkpoint file; :class:`NotFound` when there is none."""
    if not run.checkpoint_path:
        raise NotFound(f"model {run.name!r} has no checkpoint")
    path = Path(run.checkpoint_path)
    path = path if path.is_absolute() else data_dir / path
    if not path.is_file():
        raise NotFound(f"the checkpoint of model {run.name!r} is missing ({path})")
    return path


def model_detector(
    run: ModelRun,
    *,
    data_dir: Path,
    device: str = "cpu",
    intrinsics: tuple[float, float, float, float] | None = None,
) -> TrainedDetector:
    """Load the run's checkpoint; :class:`InvalidInput` for a corrupt one or one of another kind.

    ``intrinsics`` ``(fx, fy, cx, cy)`` (px) are the camera of the dense frames it will be handed
    (sparsified as in training); default the training export's.
    """
    from pipeline.detectors.registry import load_detector

    path = checkpoint_file(run, data_dir=data_dir)
    try:
        detector = load_detector(path, device=device, intrinsics=intrinsics)
    except ValueError as exc:
        raise InvalidInput(f"checkpoint of model {run.name!r} is unusable: {exc}") from exc
    if detector.name != run.kind:
        raise InvalidInput(
            f"checkpoint of model {run.name!r} holds a {detector.name!r} model, "
            f"but the model is registered as {run.kind!r}"
        )
    return detector


def delete_model_run(
    session: Session, *, model_run_id: int, data_dir: Path, actor_id: int | None
) -> None:
    """Delete a model that is not training, and its checkpoints. Commits, then removes files."""
    run = get_model_run(session, model_run_id=model_run_id)
    if run.status in (ModelRunStatus.training, ModelRunStatus.queued) and run.job_id is not None:
        job = session.get(Job, run.job_id)
        if job is not None and str(job.status) in ("queued", "running"):
            raise Conflict(f"model {run.name!r} is still training (job {job.id}); cancel it first")
    audit.record(
        session,
        user_id=actor_id,
        action="model.delete",
        object_type="model_run",
        object_id=model_run_id,
        before={"name": run.name, "kind": run.kind, "status": str(run.status)},
    )
    directory = models_dir(data_dir, run.name)
    session.delete(run)
    session.commit()
    if directory.is_dir():
        shutil.rmtree(directory, ignore_errors=True)
