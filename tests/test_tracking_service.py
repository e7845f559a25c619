"""The tracking service on a scripted sequence: a stored detection run -> tracks and tree map."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sqlmodel import Session

from app.models import DetectionRun, Sequence, SequenceStatus
from app.runtime import Runtime
from app.services import tracking as tracking_service
from app.services.errors import InvalidInput
from pipeline.detectors.base import TreeDetection, detections_to_array
from pipeline.store.arraystore import ArrayStore
from pipeline.store.layout import POSES_KEY, detection_run_key

#: Two trees in the world (x, y, diameter), metres; the camera walks along +x from the origin.
WORLD = ((6.0, 1.0, 0.30), (8.0, -1.5, 0.45))
FRAMES = 8
STEP_M = 0.25
CALIBRATION = {"fx": 200.0, "fy": 200.0, "cx": 160.0, "cy": 90.0, "image_width": 320,
               "image_height": 180, "baseline": 0.12}  # fmt: skip


def _pose(k: int) -> np.ndarray:
    pose = np.eye(4)
    pose[0, 3] = k * STEP_M
    return pose


def scripted(session: Session, data_dir: Path, *, detector: str = "baseline") -> Sequence:
    """A sequence whose detection run sees both trees exactly in every frame."""
    sequence = Sequence(
        name="scripted", status=SequenceStatus.ready, frame_count=FRAMES,
        storage_dir="sequences/7", calibration=CALIBRATION,
    )  # fmt: skip
    session.add(sequence)
    session.commit()
    store = ArrayStore(data_dir / "sequences/7")
    store.write(POSES_KEY, np.stack([_pose(k) for k in range(FRAMES)]))
    per_frame = [
        tuple(TreeDetection(x - k * STEP_M, y, -1.3, d, 5.0, score=0.9) for x, y, d in WORLD)
        for k in range(FRAMES)
    ]
    run = DetectionRun(
        sequence_id=sequence.id or 0, detector=detector, kind="baseline",
        frames=list(range(FRAMES)), array_key="", detection_count=2 * FRAMES,
    )  # fmt: skip
    session.add(run)
    session.flush()
    run.array_key = detection_run_key(run.id or 0)
    store.write(run.array_key, detections_to_array(list(range(FRAMES)), per_frame))
    session.commit()
    return sequence


def test_track_stores_the_tree_map_tracks_and_files(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    data_dir = runtime.settings.data_dir
    sequence = scripted(session, data_dir)
    run = tracking_service.track(
        session, data_dir=data_dir, sequence_id=sequence.id or 0, model="baseline", actor_id=None
    )
    assert run.tree_count == 2 and run.detector == "baseline"
    rows = tracking_service.tree_map_rows(data_dir=data_dir, sequence=sequence, run=run)
    got = sorted((r["x"], r["y"], r["diameter_m"]) for r in rows)
    np.testing.assert_allclose(got, sorted(WORLD), atol=1e-9)
    assert [r["observations"] for r in rows] == [FRAMES, FRAMES]
    assert all(r["first_frame"] == 0 and r["last_frame"] == FRAMES - 1 for r in rows)
    tracks = ArrayStore(data_dir / "sequences/7").read(run.tracks_key)
    assert tracks.shape[1] == 10 and set(tracks[:, 0].astype(int)) == set(range(FRAMES))

    out = tmp_path / "out"
    tracking_service.write_outputs(data_dir=data_dir, sequence=sequence, run=run, out_dir=out)
    lines = (out / "tree_map.csv").read_text().splitlines()
    assert lines[0] == "id,x,y,diameter_m,diameter_sd_m,observations,first_frame,last_frame"
    assert len(lines) == 3
    geo = json.loads((out / "tree_map.geojson").read_text())
    assert geo["type"] == "FeatureCollection" and len(geo["features"]) == 2
    files = sorted(p.name for p in (out / "tracks").glob("*.txt"))
    assert files == [f"{k:06d}.txt" for k in range(FRAMES)]
    # Confirmed after min_hits = 3 detections: frames 0 and 1 list no confirmed track.
    assert (out / "tracks" / "000000.txt").read_text().strip() == ""
    last = (out / "tracks" / f"{FRAMES - 1:06d}.txt").read_text().splitlines()
    assert len(last) == 2 and all(len(line.split()) == 18 for line in last)
    assert tracking_service.list_track_runs(session, sequence_id=sequence.id or 0) == [run]


def test_track_refuses_bad_parameters_and_stores_nothing(
    runtime: Runtime, session: Session
) -> None:
    data_dir = runtime.settings.data_dir
    sequence = scripted(session, data_dir)
    with pytest.raises(InvalidInput, match="measurement_sd_m"):
        tracking_service.track(
            session, data_dir=data_dir, sequence_id=sequence.id or 0, model="baseline",
            params=tracking_service.TrackerParams(measurement_sd_m=(0.0, 0.1, 0.1)),
            actor_id=None,
        )  # fmt: skip
    with pytest.raises(InvalidInput, match="unknown model 'nope'"):
        tracking_service.track(
            session, data_dir=data_dir, sequence_id=sequence.id or 0, model="nope", actor_id=None
        )
    assert tracking_service.list_track_runs(session, sequence_id=sequence.id or 0) == []
    assert not (data_dir / "sequences/7/trackruns").exists()


def test_map_track_job_through_the_worker(runtime: Runtime, session: Session) -> None:
    from app.jobs.worker import Worker
    from app.models import JobStatus
    from app.services import jobs as job_service

    sequence = scripted(session, runtime.settings.data_dir)
    job = job_service.enqueue(
        session, kind="map.track", params={"sequence_id": sequence.id, "model": "baseline"},
        actor_id=None,
    )  # fmt: skip
    assert Worker(engine=runtime.engine, settings=runtime.settings).run_once() is not None
    session.expire_all()
    done = job_service.get_job(session, job_id=job.id or 0)
    assert done.status == JobStatus.succeeded, done.error
    assert done.result["trees"] == 2


def test_measurement_noise_defaults_to_the_models_validation_errors(
    runtime: Runtime, session: Session
) -> None:
    from app.models import ModelRun

    data_dir = runtime.settings.data_dir
    sequence = scripted(session, data_dir)
    run = session.get(DetectionRun, 1)
    assert run is not None
    default = tracking_service.TrackerParams()
    # The baseline has no recorded validation errors: the tracker's default.
    assert tracking_service.resolve_params(session, run, default).measurement_sd_m == (
        0.15, 0.10, 0.05,
    )  # fmt: skip
    model = ModelRun(name="bev-a", kind="bev", metrics={"measurement_sd_m": [0.2, 0.07, 0.03]})
    session.add(model)
    session.commit()
    run.model_run_id = model.id
    session.commit()
    assert tracking_service.resolve_params(session, run, default).measurement_sd_m == (
        0.2, 0.07, 0.03,
    )  # fmt: skip
    given = tracking_service.TrackerParams(measurement_sd_m=(0.3, 0.3, 0.1))
    assert tracking_service.resolve_params(session, run, given) is given
    tracked = tracking_service.track(
        session, data_dir=data_dir, sequence_id=sequence.id or 0, model="baseline", actor_id=None
    )
    # The run records the noise it used.
    assert tracked.params["measurement_sd_m"] == [0.2, 0.07, 0.03]
