"""Evaluation of detectors (and their tree maps) against a sequence's ground truth.

Ground truth is the simulator's when the sequence carries it (``ground_truth/trees.csv`` and
``poses_true.txt`` copied by ingest; :func:`pipeline.evaluation.truth.frame_truth`, ``"points"``
method), else a field inventory stored with the sequence (:mod:`app.services.inventory`; the trees
each frame shows by the ``"points"`` method with the recording's own poses,
:func:`pipeline.evaluation.truth.frame_truth_of_trees`), else the sequence's reviewed labels (the per-frame boxes of its latest label set, the
paper's own ground truth). Each detector's latest detection run is used (detecting first when
there is none), on the frames it shares with the truth. The report
(:mod:`pipeline.evaluation.report`) is written to ``<data_dir>/evaluations/<id>/`` and recorded
as an :class:`~app.models.Evaluation`; ``out_dir`` gets a copy.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from sqlmodel import Session, col, select

from app.models import Cluster, ClusterStatus, Evaluation, Sequence
from app.services import audit
from app.services import detection as detection_service
from app.services import tracking as tracking_service
from app.services.errors import InvalidInput, NotFound
from app.services.labeling import latest_label_set
from app.services.sequences import get_sequence, require_frames
from app.services.storage import ProgressCallback, sequence_store, storage_errors
from pipeline.detectors.base import TreeDetection
from pipeline.evaluation.truth import FrameTruth, TruthTrees
from pipeline.executor import Executor
from pipeline.io.formats.inventory import Inventory, read_stored_inventory
from pipeline.labels import labels_from_array
from pipeline.store.layout import label_set_key

if TYPE_CHECKING:
    from pipeline.tracking import TrackingResult

SIMULATOR = "simulator"
REVIEWED_LABELS = "reviewed_labels"
FIELD_INVENTORY = "field_inventory"
_TRUTH_FILE = "ground_truth/trees.csv"


class EvaluateJobParams(BaseModel):
    """Typed parameters of ``map.evaluate``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    sequence_id: int = Field(ge=1)
    models: list[str] = Field(min_length=1, description="Model names and/or 'baseline'.")
    track: bool = Field(default=False, description="Also track each detector; score tree maps.")


@dataclass(frozen=True, eq=False)
class Truth:
    """The trees each frame shows (camera frame) and the world's trees; ``source`` names it.

    ``world`` is the simulator's :class:`~pipeline.evaluation.truth.TruthTrees`, or rows
    ``[x_m, y_m, diameter_m]`` (world frame) of the reviewed run's accepted trees.
    """

    source: str
    frames: dict[int, FrameTruth]
    world: TruthTrees | np.ndarray | None


def sequence_truth(session: Session, *, data_dir: Path, sequence: Sequence) -> Truth:
    """The sequence's ground truth (module docstring); :class:`InvalidInput` when it has none."""
    store = sequence_store(data_dir, sequence)
    if (store.root / _TRUTH_FILE).is_file():
        from pipeline.evaluation.truth import frame_truth, world_trees

        try:
            per_frame = frame_truth(store.root, method="points")
            world = world_trees(store.root)
        except ValueError as exc:
            raise InvalidInput(f"ground truth of {sequence.name!r}: {exc}") from exc
        return Truth(SIMULATOR, dict(per_frame), world)
    found = _inventory(store.root, sequence)
    if found is not None:
        from pipeline.evaluation.truth import frame_truth_of_trees, inventory_trees

        trees = inventory_trees(found)
        try:
            per_frame = frame_truth_of_trees(store.root, trees)
        except ValueError as exc:
            raise InvalidInput(f"field inventory of {sequence.name!r}: {exc}") from exc
        return Truth(FIELD_INVENTORY, dict(per_frame), trees)
    label_set = latest_label_set(session, sequence_id=sequence.id or 0)
    if label_set is None:
        raise InvalidInput(
            f"sequence {sequence.name!r} has no ground truth: neither the simulator's "
            "(ground_truth/trees.csv), nor a field inventory (arborist inventory attach), nor "
            "reviewed labels (generate them: the labels.generate job, or arborist labels)"
        )
    if not sequence.review_complete:
        raise InvalidInput(
            f"sequence {sequence.name!r}: its labels are not reviewed (finish the review, then "
            "generate the labels again: labels.generate, or arborist labels) and it has no simulator ground truth"
        )
    with storage_errors():
        boxes = np.asarray(store.read(label_set_key(label_set.id or 0)))
    labels = labels_from_array(boxes, n_frames=sequence.frame_count)
    frames = {
        i: FrameTruth(
            ids=np.array([f.cluster_id for f in found], dtype=np.int64),
            trees=np.array(
                [[f.box.x, f.box.y, (f.box.dx + f.box.dy) / 2] for f in found], dtype=np.float64
            ).reshape(-1, 3),
            trunk_points=np.array([f.points_inside for f in found], dtype=np.int64),
            method="labels",
        )
        for i, found in enumerate(labels)
    }
    accepted = session.exec(
        select(Cluster)
        .where(Cluster.cluster_set_id == label_set.cluster_set_id)
        .where(Cluster.status == ClusterStatus.accepted)
        .order_by(col(Cluster.label))
    ).all()
    rows = np.array(
        [
            [
                c.trunk_x_m if c.trunk_x_m is not None else c.box_cx,
                c.trunk_y_m if c.trunk_y_m is not None else c.box_cy,
                c.diameter_m if c.diameter_m is not None else (c.box_dx + c.box_dy) / 2,
            ]
            for c in accepted
        ],
        dtype=np.float64,
    ).reshape(-1, 3)
    return Truth(REVIEWED_LABELS, frames, rows)


def _inventory(root: Path, sequence: Sequence) -> Inventory | None:
    try:
        found = read_stored_inventory(root)
    except ValueError as exc:
        raise InvalidInput(f"field inventory of {sequence.name!r}: {exc}") from exc
    return None if found is None else found[0]


def evaluations_dir(data_dir: Path, evaluation_id: int) -> Path:
    return data_dir / "evaluations" / str(evaluation_id)


def evaluate(
    session: Session,
    *,
    data_dir: Path,
    sequence_id: int,
    models: list[str],
    track: bool = False,
    actor_id: int | None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
    job_id: int | None = None,
    out_dir: Path | None = None,
) -> Evaluation:
    """Build, store and record the report (module docstring). Commits."""
    from pipeline.evaluation.report import build_report, write_report

    if not models or len(set(models)) != len(models):
        raise InvalidInput("give each detector once (model names or 'baseline')")
    sequence = get_sequence(session, sequence_id=sequence_id)
    require_frames(sequence, command="evaluate")
    truth = sequence_truth(session, data_dir=data_dir, sequence=sequence)
    detections: dict[str, dict[int, tuple[TreeDetection, ...]]] = {}
    tracking: dict[str, TrackingResult] = {}
    runs: dict[str, int | None] = {}
    covered: set[int] | None = None  # frames every run processed (with or without detections)
    for name in models:
        run = detection_service.latest_detection_run(
            session, sequence_id=sequence_id, detector=name
        ) or detection_service.detect(
            session, data_dir=data_dir, sequence_id=sequence_id, model=name, actor_id=actor_id,
            executor=executor, on_progress=on_progress, job_id=job_id,
        )  # fmt: skip
        runs[name] = run.id
        found = detection_service.read_detections(data_dir=data_dir, sequence=sequence, run=run)
        processed = set(run.frames) & set(truth.frames)
        covered = processed if covered is None else covered & processed
        # A processed frame with no detection is a frame where this detector missed everything:
        # it stays in the evaluation (its trees count as missed), with an empty detection list.
        detections[name] = {i: found.get(i, ()) for i in sorted(processed)}
        if track:
            tracking[f"tracker ({name})"] = tracking_service.tracking_result(
                data_dir=data_dir, sequence=sequence, run=run,
                params=tracking_service.resolve_params(
                    session, run, tracking_service.TrackerParams()
                ),
            )  # fmt: skip
    shared = covered or set()
    detections = {name: {i: d[i] for i in sorted(shared)} for name, d in detections.items()}
    if not shared:
        raise InvalidInput(
            f"the detection runs of {', '.join(models)} share no frame with the ground truth"
        )
    poses = tracking_service.camera_poses(data_dir=data_dir, sequence=sequence)
    try:
        report = build_report(
            truth={i: truth.frames[i] for i in sorted(shared)},
            detections=detections,
            tracking=tracking or None,
            world_truth=truth.world,
            path_xy=poses[:, :2, 3],
            title=f"{sequence.name} ({truth.source} truth)",
            metadata={"sequence": sequence.name, "truth": truth.source, "detection_runs": runs},
        )
    except ValueError as exc:
        raise InvalidInput(f"evaluation of {sequence.name!r}: {exc}") from exc
    evaluation = Evaluation(
        sequence_id=sequence_id,
        detectors=list(models),
        track=track,
        truth_source=truth.source,
        params={"models": list(models), "track": track},
        job_id=job_id,
        created_by_id=actor_id,
    )
    session.add(evaluation)
    session.flush()
    folder = evaluations_dir(data_dir, evaluation.id or 0)
    try:
        written = write_report(folder, report)
        summary = _summary(folder)
        if out_dir is not None:
            shutil.copytree(folder, out_dir, dirs_exist_ok=True)
    except BaseException:
        session.rollback()
        shutil.rmtree(folder, ignore_errors=True)
        raise
    evaluation.report_dir = str(folder.relative_to(data_dir))
    evaluation.files = sorted(written)
    evaluation.summary = summary
    audit.record(
        session,
        user_id=actor_id,
        action="map.evaluate",
        object_type="sequence",
        object_id=sequence_id,
        after={"detectors": list(models), "track": track, "truth": truth.source},
    )
    session.commit()
    session.refresh(evaluation)
    return evaluation


def _summary(folder: Path) -> dict[str, Any]:
    import json

    path = folder / "report.json"
    if not path.is_file():
        raise InvalidInput(f"the report has no report.json ({folder})")
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def list_evaluations(session: Session, *, sequence_id: int | None = None) -> list[Evaluation]:
    query = select(Evaluation)
    if sequence_id is not None:
        query = query.where(Evaluation.sequence_id == sequence_id)
    return list(session.exec(query.order_by(col(Evaluation.id).desc())))


def get_evaluation(session: Session, *, evaluation_id: int) -> Evaluation:
    evaluation = session.get(Evaluation, evaluation_id)
    if evaluation is None:
        raise NotFound(f"evaluation {evaluation_id} not found")
    return evaluation


def evaluation_file(evaluation: Evaluation, *, data_dir: Path, name: str) -> Path:
    """One file of the report (a name listed in ``files``); :class:`NotFound` otherwise."""
    if name not in evaluation.files:
        raise NotFound(f"evaluation {evaluation.id} has no file {name!r}")
    path = data_dir / evaluation.report_dir / name
    if not path.is_file():
        raise NotFound(f"the file {name!r} of evaluation {evaluation.id} is missing")
    return path
