"""Model runs: training into the registry, bad input, detection runs, KITTI results, the job."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from sqlmodel import Session

from app.jobs.worker import Worker
from app.models import Dataset, JobStatus, ModelRunStatus, Sequence, SequenceStatus
from app.runtime import Runtime
from app.services import detection as detection_service
from app.services import jobs as job_service
from app.services import model_runs as model_service
from app.services.errors import Conflict, InvalidInput
from pipeline.detectors.base import DETECTION_COLUMNS
from pipeline.export import ExportConfig, ExportSequence, export_kitti
from pipeline.geometry.boxes import Box3D
from pipeline.io.formats.kitti import read_label_file
from pipeline.io.sequence.records import Calibration
from pipeline.labels import FrameLabel
from pipeline.store.arraystore import ArrayStore

CALIB = Calibration(
    fx_px=200.0, fy_px=200.0, cx_px=160.0, cy_px=90.0,
    image_width_px=320, image_height_px=180, baseline_m=0.12,
)  # fmt: skip
#: A small BEV network (coarse cells, few channels) so that tests train in seconds.
SMALL_BEV = {"cell_m": 0.2, "channels": [8, 8, 16]}
TREES = ((3.0, 0.5, 0.30), (5.0, -1.5, 0.40), (7.0, 1.0, 0.25))


def trunk_points(seed: int, trees: tuple[tuple[float, float, float], ...] = TREES) -> np.ndarray:
    """(N, 4) points: a flat ground and vertical trunk surfaces (x, y, diameter), camera frame."""
    rng = np.random.default_rng(seed)
    ground = np.column_stack(
        [rng.uniform(1, 12, 1500), rng.uniform(-5, 5, 1500), rng.normal(-1.5, 0.01, 1500)]
    )
    parts = [ground]
    for x, y, d in trees:
        angle = rng.uniform(-np.pi / 2, np.pi / 2, 400) + np.pi  # the side facing the camera
        z = rng.uniform(-1.5, 2.5, 400)
        parts.append(np.column_stack([x + d / 2 * np.cos(angle), y + d / 2 * np.sin(angle), z]))
    pts = np.vstack(parts)
    return np.column_stack([pts, np.ones(len(pts))]).astype(np.float32)


def tree_labels(trees: tuple[tuple[float, float, float], ...] = TREES) -> tuple[FrameLabel, ...]:
    return tuple(
        FrameLabel(k, Box3D(x, y, 0.5, d, d, 4.0), 400) for k, (x, y, d) in enumerate(trees)
    )


def tiny_export(root: Path, name: str = "tiny", *, labels: bool = True) -> Path:
    """A KITTI export of two sequences (train 'walk_a', 2 frames; val 'walk_b', 1 frame)."""
    sequences = []
    for seq, indices in (("walk_a", [0, 1]), ("walk_b", [0])):
        store = ArrayStore(root.parent / f"{root.name}-stores" / name / seq)
        for i in indices:
            store.write_frame(i, trunk_points(i + 10 * len(seq)), kind="sparse")
        frame_labels = tuple(tree_labels() if labels else () for _ in indices)
        sequences.append(ExportSequence(seq, store.root, CALIB, tuple(indices), frame_labels, None))
    out = root / name
    export_kitti(sequences, out, ExportConfig(val_sequences=("walk_b",)))
    return out


def spec(export: Path, name: str = "m1", **kw: object) -> model_service.TrainSpec:
    values: dict[str, object] = {
        "name": name, "kind": "bev", "exports": [str(export)], "epochs": 2, "device": "cpu",
        "batch_size": 2, "family_config": SMALL_BEV,
    }  # fmt: skip
    values.update(kw)
    return model_service.TrainSpec.model_validate(values)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(export folder, checkpoint) of a 1-epoch BEV run, trained once for the module."""
    from pipeline.detectors.training import TrainConfig, train

    root = tmp_path_factory.mktemp("trained")
    export = tiny_export(root)
    result = train(
        [export],
        root / "run",
        TrainConfig(epochs=1, batch_size=2, device="cpu", family_config=SMALL_BEV),
    )
    return export, result.checkpoint_best


def test_train_model_registers_metrics_checkpoint_and_progress(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    export = tiny_export(runtime.settings.data_dir / "exports")
    messages: list[tuple[float, str]] = []
    run = model_service.train_model(
        session, data_dir=runtime.settings.data_dir, spec=spec(export), actor_id=None,
        on_progress=lambda f, m: messages.append((f, m)),
    )  # fmt: skip
    assert run.status == ModelRunStatus.ready
    assert run.kind == "bev" and run.device == "cpu" and run.epochs_done == 2
    assert [h["epoch"] for h in run.metrics["history"]] == [1, 2]
    assert {"train_losses", "val_losses", "bins"} <= set(run.metrics["history"][0])
    assert run.metrics["stop_reason"] == "epochs"
    assert run.checkpoint_path == "models/m1/checkpoint_best.pt"
    checkpoint = runtime.settings.data_dir / run.checkpoint_path
    assert run.checkpoint_bytes == checkpoint.stat().st_size > 0
    assert run.train_seconds > 0
    assert run.dataset_paths == [str(export.resolve())] and run.dataset_ids == []
    assert messages[0][1].startswith("epoch 1/2, ETA ")
    assert messages[0][0] == pytest.approx(0.5)
    with pytest.raises(Conflict, match="already trained"):
        model_service.train_model(
            session, data_dir=runtime.settings.data_dir, spec=spec(export), actor_id=None
        )


def test_bad_input_is_refused_before_anything_is_stored(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    data_dir = runtime.settings.data_dir
    unlabelled = tiny_export(runtime.settings.data_dir / "exports", "empty", labels=False)
    with pytest.raises(InvalidInput, match="has no labels"):
        model_service.check_spec(session, data_dir=data_dir, spec=spec(unlabelled))
    with pytest.raises(InvalidInput, match="neither a dataset name nor an export folder"):
        model_service.check_spec(session, data_dir=data_dir, spec=spec(tmp_path / "nowhere"))
    outside = tiny_export(tmp_path, "outside")
    with pytest.raises(InvalidInput, match="must lie inside an export root"):
        model_service.check_spec(session, data_dir=data_dir, spec=spec(outside))
    model_service.check_spec(
        session, data_dir=data_dir, spec=spec(outside), export_roots=[tmp_path]
    )
    session.add(Dataset(name="gone", path="exports/gone"))
    session.commit()
    with pytest.raises(InvalidInput, match="dataset 'gone' was deleted"):
        model_service.check_spec(
            session, data_dir=data_dir, spec=model_service.TrainSpec(name="m", exports=["gone"])
        )
    if not torch.cuda.is_available():
        export = tiny_export(runtime.settings.data_dir / "exports")
        with pytest.raises(InvalidInput, match="CUDA was requested"):
            model_service.train_model(
                session, data_dir=data_dir, spec=spec(export, device="cuda"), actor_id=None
            )
    with pytest.raises(InvalidInput, match="unknown model 'nope'"):
        model_service.ready_model(session, name="nope")
    assert model_service.list_model_runs(session) == []
    assert not any((data_dir / "models").glob("*"))


def _sequence(session: Session, data_dir: Path, frames: int = 3) -> Sequence:
    sequence = Sequence(
        name="held", status=SequenceStatus.ready, frame_count=frames, storage_dir="sequences/9",
        calibration={
            "fx": CALIB.fx_px, "fy": CALIB.fy_px, "cx": CALIB.cx_px, "cy": CALIB.cy_px,
            "image_width": CALIB.image_width_px, "image_height": CALIB.image_height_px,
            "baseline": CALIB.baseline_m,
        },
    )  # fmt: skip
    session.add(sequence)
    session.commit()
    store = ArrayStore(data_dir / "sequences/9")
    for i in range(frames):
        store.write_frame(i, trunk_points(100 + i)[:, :3].copy(), kind="frames")
    return sequence


def _register(session: Session, data_dir: Path, checkpoint: Path, kind: str = "bev") -> None:
    target = data_dir / "models" / "m" / "checkpoint_best.pt"
    target.parent.mkdir(parents=True)
    target.write_bytes(checkpoint.read_bytes())
    from app.models import ModelRun

    session.add(
        ModelRun(
            name="m", kind=kind, status=ModelRunStatus.ready,
            checkpoint_path="models/m/checkpoint_best.pt", checkpoint_bytes=target.stat().st_size,
        )
    )  # fmt: skip
    session.commit()


def test_detect_with_a_model_stores_a_run_and_writes_kitti_results(
    runtime: Runtime, session: Session, tmp_path: Path, trained: tuple[Path, Path]
) -> None:
    data_dir = runtime.settings.data_dir
    _register(session, data_dir, trained[1])
    sequence = _sequence(session, data_dir)
    run = detection_service.detect(
        session, data_dir=data_dir, sequence_id=sequence.id or 0, model="m", frames="0:3:2",
        actor_id=None,
    )  # fmt: skip
    assert run.frames == [0, 2] and run.kind == "bev" and run.detector == "m"
    stored = ArrayStore(data_dir / "sequences/9").read(run.array_key)
    assert stored.shape == (run.detection_count, len(DETECTION_COLUMNS))
    assert set(stored[:, 0].astype(int)) <= {0, 2}
    found = detection_service.read_detections(data_dir=data_dir, sequence=sequence, run=run)
    assert sorted(found) == [0, 2]
    out = tmp_path / "kitti"
    files = detection_service.write_kitti_results(
        data_dir=data_dir, sequence=sequence, run=run, out_dir=out
    )
    assert [f.name for f in files] == ["000000.txt", "000002.txt"]
    for path in files:
        for label in read_label_file(path):
            assert label.type == "Tree" and label.score is not None
        for line in path.read_text().splitlines():
            assert len(line.split()) == 16
    assert (
        detection_service.latest_detection_run(session, sequence_id=sequence.id or 0, detector="m")
        == run
    )


def test_corrupt_checkpoint_and_checkpoint_of_another_kind(
    runtime: Runtime, session: Session, trained: tuple[Path, Path], tmp_path: Path
) -> None:
    data_dir = runtime.settings.data_dir
    _register(session, data_dir, trained[1], kind="pointrcnn")
    sequence = _sequence(session, data_dir)
    with pytest.raises(InvalidInput, match="holds a 'bev' model, but the model is registered"):
        detection_service.detect(
            session, data_dir=data_dir, sequence_id=sequence.id or 0, model="m", actor_id=None
        )
    (data_dir / "models/m/checkpoint_best.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InvalidInput, match="checkpoint of model 'm' is unusable"):
        detection_service.detect(
            session, data_dir=data_dir, sequence_id=sequence.id or 0, model="m", actor_id=None
        )
    assert detection_service.list_detection_runs(session, sequence_id=sequence.id or 0) == []


@pytest.mark.parametrize(
    ("text", "expected"),
    [(None, [0, 1, 2, 3, 4, 5]), ("", [0, 1, 2, 3, 4, 5]), ("1:5:2", [1, 3]), ("::3", [0, 3]),
     ("4:", [4, 5]), (":2", [0, 1]), ("3", [3]), ("-2:", [4, 5])],
)  # fmt: skip
def test_parse_frames(text: str | None, expected: list[int]) -> None:
    assert detection_service.parse_frames(text, 6) == expected


@pytest.mark.parametrize("text", ["a:b", "1:2:0", "9", "7:9", "1:2:3:4"])
def test_parse_frames_refuses(text: str) -> None:
    with pytest.raises(InvalidInput):
        detection_service.parse_frames(text, 6)


def test_training_job_end_to_end_through_the_worker(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    export = tiny_export(runtime.settings.data_dir / "exports")
    run, job = model_service.launch_training(
        session, data_dir=runtime.settings.data_dir, spec=spec(export, name="jobbed", epochs=1),
        actor_id=None, actor_role=None,
    )  # fmt: skip
    assert run.status == ModelRunStatus.queued and run.job_id == job.id
    worker = Worker(engine=runtime.engine, settings=runtime.settings)
    assert worker.run_once() is not None
    session.expire_all()
    done = job_service.get_job(session, job_id=job.id or 0)
    assert done.status == JobStatus.succeeded, done.error
    assert done.result["status"] == "ready" and done.result["epochs"] == 1
    fresh = model_service.get_model_run(session, model_run_id=run.id or 0)
    assert fresh.status == ModelRunStatus.ready and fresh.job_id == job.id
    with pytest.raises(Conflict, match="already exists"):
        model_service.launch_training(
            session, data_dir=runtime.settings.data_dir, spec=spec(export, name="jobbed"),
            actor_id=None, actor_role=None,
        )  # fmt: skip


def test_cancelling_the_training_job_stops_after_a_checkpoint(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    import time

    from app.jobs.worker import WorkerThread

    export = tiny_export(runtime.settings.data_dir / "exports")
    run, job = model_service.launch_training(
        session, data_dir=runtime.settings.data_dir, spec=spec(export, name="stop", epochs=500),
        actor_id=None, actor_role=None,
    )  # fmt: skip
    thread = WorkerThread(Worker(engine=runtime.engine, settings=runtime.settings))
    thread.start()
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            session.expire_all()
            if model_service.get_model_run(session, model_run_id=run.id or 0).epochs_done >= 1:
                break
            time.sleep(0.1)
        job_service.request_cancel(session, job_id=job.id or 0, actor_id=None)
        while time.monotonic() < deadline:
            session.expire_all()
            if job_service.get_job(session, job_id=job.id or 0).status == JobStatus.cancelled:
                break
            time.sleep(0.1)
    finally:
        thread.stop(timeout_s=60)
    session.expire_all()
    assert job_service.get_job(session, job_id=job.id or 0).status == JobStatus.cancelled
    stopped = model_service.get_model_run(session, model_run_id=run.id or 0)
    assert stopped.status == ModelRunStatus.cancelled
    assert 1 <= stopped.epochs_done < 500 and stopped.metrics["stop_reason"] == "stopped"
    assert (runtime.settings.data_dir / "models/stop/checkpoint_last.pt").is_file()


def test_a_run_whose_job_was_cancelled_while_queued_shows_cancelled(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    export = tiny_export(runtime.settings.data_dir / "exports")
    _run, job = model_service.launch_training(
        session, data_dir=runtime.settings.data_dir, spec=spec(export, name="q"),
        actor_id=None, actor_role=None,
    )  # fmt: skip
    job_service.request_cancel(session, job_id=job.id or 0, actor_id=None)
    listed = model_service.list_model_runs(session)
    assert [(r.name, r.status) for r in listed] == [("q", ModelRunStatus.cancelled)]
