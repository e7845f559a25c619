"""``ARBORIST_EXECUTOR=ray``: the frame-parallel stages on a local Ray instance (``.[ray]`` extra).

The outputs (stored arrays, export tree) are byte-identical to the local process pool's; progress,
cancellation and errors behave as with the other executors.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from app.db.engine import session_scope
from app.jobs.executors import make_executor
from app.runtime import Runtime
from app.services import clustering, exports, ingest, labeling, mapping, review
from app.settings import Settings
from pipeline.executor import Executor, ProcessPoolExecutor, RayExecutor
from tests.support.pipeline import SMALL_SIM

ray = pytest.importorskip("ray", reason="the ray extra is not installed: pip install -e '.[ray]'")


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def square(x: int) -> int:
    return x * x


def fail_on_two(x: int) -> int:
    if x == 2:
        raise ValueError("frames/000002.points.npy: truncated: expected 36992 bytes, found 1000")
    return x


def write_slowly(item: tuple[str, int]) -> int:
    folder, index = item
    time.sleep(0.2)
    (Path(folder) / f"{index:03d}.txt").write_text(str(index))
    return index


class Stop(Exception):
    pass


def test_map_keeps_order_and_reports_progress(local_ray: None) -> None:
    seen: list[tuple[int, int]] = []
    with RayExecutor(max_in_flight=3) as executor:
        out = executor.map(square, list(range(12)), on_progress=lambda d, t: seen.append((d, t)))
        assert executor.map(square, []) == []
    assert out == [x * x for x in range(12)]
    assert seen == [(d, 12) for d in range(1, 13)]


def test_a_task_error_is_the_item_own_exception(local_ray: None) -> None:
    with RayExecutor() as executor, pytest.raises(ValueError, match="truncated") as info:
        executor.map(fail_on_two, list(range(5)))
    assert type(info.value) is ValueError
    assert str(info.value) == (
        "frames/000002.points.npy: truncated: expected 36992 bytes, found 1000"
    )


def test_cancelling_from_progress_stops_and_waits_for_running_tasks(
    local_ray: None, tmp_path: Path
) -> None:
    def stop_after_two(done: int, total: int) -> None:
        if done == 2:
            raise Stop

    items = [(str(tmp_path), i) for i in range(40)]
    with RayExecutor(max_in_flight=2) as executor, pytest.raises(Stop):
        executor.map(write_slowly, items, on_progress=stop_after_two)
    written = sorted(p.name for p in tmp_path.iterdir())
    time.sleep(1.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == written  # nothing writes after map()
    assert 2 <= len(written) < 10


def test_settings_choose_ray_and_bad_arguments() -> None:
    executor = make_executor(Settings(executor="ray", ray_address="auto", executor_workers=3))
    assert isinstance(executor, RayExecutor)
    assert (executor.address, executor.num_cpus) == ("auto", 3)
    with pytest.raises(ValueError, match="num_cpus must be >= 0"):
        RayExecutor(num_cpus=-1)
    with pytest.raises(ValueError, match="max_in_flight must be >= 0"):
        RayExecutor(max_in_flight=-1)


def _tree(root: Path) -> dict[str, bytes]:
    """Every file's bytes; an array's metadata without its write time (the one field that differs
    between two runs on any executor)."""
    out = {}
    for path in sorted(root.rglob("*")):
        if not path.is_file():
            continue
        data = path.read_bytes()
        if path.name.endswith(".meta.json"):
            meta = json.loads(data)
            meta.pop("written_at")
            data = json.dumps(meta, sort_keys=True).encode()
        out[str(path.relative_to(root))] = data
    return out


def _run_pipeline(recording: Path, data_dir: Path, executor: Executor) -> dict[str, bytes]:
    """ingest, fuse, cluster, accept, labels, sparsify, export with ``executor``; the export tree
    and the stored arrays."""
    runtime = Runtime.open(Settings(data_dir=data_dir, executor="serial"))
    try:
        with session_scope(runtime.engine) as session:
            sequence = ingest.ingest_sequence(
                session, sequences_dir=runtime.settings.sequences_dir, data_dir=data_dir,
                path=recording, name="plot", actor_id=None, executor=executor,
            )  # fmt: skip
            sid = sequence.id or 0
            mapping.fuse_sequence(
                session, data_dir=data_dir, sequence_id=sid,
                params=mapping.FuseParams(max_range_m=6.0), actor_id=None, executor=executor,
            )  # fmt: skip
            run = clustering.cluster_sequence(
                session, data_dir=data_dir, sequence_id=sid,
                params=clustering.ClusterParams(min_cluster_points=300), actor_id=None,
            )  # fmt: skip
            assert review.accept_all_proposed(session, cluster_set_id=run.id or 0, actor_id=None)
            labeling.generate_labels(
                session, data_dir=data_dir, sequence_id=sid, params=labeling.LabelParams(),
                actor_id=None, executor=executor,
            )  # fmt: skip
            labeling.sparsify_sequence(
                session, data_dir=data_dir, sequence_id=sid, params=labeling.SparsifyParams(),
                actor_id=None, executor=executor,
            )  # fmt: skip
            out = data_dir / "exports" / "ds"
            exports.export_dataset(
                session, data_dir=data_dir, actor_id=None, executor=executor,
                params=exports.ExportParams(name="ds", sequences=["plot"], out_dir=str(out)),
            )  # fmt: skip
        stored = _tree(data_dir / "sequences" / str(sid))
        return {**{f"export/{k}": v for k, v in _tree(out).items()}, **stored}
    finally:
        runtime.close()


@pytest.mark.slow
def test_ray_outputs_are_byte_identical_to_the_local_pool(local_ray: None, tmp_path: Path) -> None:
    from dataclasses import replace

    from pipeline.sim import generate_sequence

    recording = tmp_path / "sim"
    generate_sequence(recording, replace(SMALL_SIM, n_frames=120))
    with ProcessPoolExecutor(2) as pool:
        local = _run_pipeline(recording, tmp_path / "local", pool)
    with RayExecutor() as on_ray:
        remote = _run_pipeline(recording, tmp_path / "ray", on_ray)
    assert any(k.startswith("export/training/velodyne/") for k in local)
    assert any(k.startswith("export/training/label_2/") for k in local)
    assert sorted(local) == sorted(remote)
    differing = [k for k in local if local[k] != remote[k]]
    assert differing == []
    labels = [v for k, v in local.items() if k.startswith("export/training/label_2/")]
    assert sum(len(v.splitlines()) for v in labels) > 0
    assert np.frombuffer(local["export/training/velodyne/000000.bin"], np.float32).size > 0


def test_an_ingest_job_runs_on_ray_with_progress(local_ray: None, tmp_path: Path) -> None:
    """ARBORIST_EXECUTOR=ray through the job worker: the job's frames run as Ray tasks."""
    from app.jobs.worker import Worker
    from app.models import Job, JobStatus
    from app.services import jobs as job_service
    from tests.support.folders import make_folder

    settings = Settings(data_dir=tmp_path / "data", executor="ray", heartbeat_s=0.2)
    runtime = Runtime.open(settings)
    try:
        folder = make_folder(settings.data_dir / "incoming" / "walk", frames=4)
        with session_scope(runtime.engine) as session:
            job = job_service.enqueue(
                session, kind="sequence.ingest", params={"path": str(folder), "name": "walk"},
                actor_id=None, actor_role=None,
            )  # fmt: skip
            job_id = job.id
        Worker(engine=runtime.engine, settings=settings).run_once()
        with session_scope(runtime.engine) as session:
            done = session.get(Job, job_id)
            assert done is not None
            assert done.status == JobStatus.succeeded, done.error
            assert done.progress == 1.0
            assert done.result["frames"] == 4
    finally:
        runtime.close()


def test_cli_starts_its_own_local_ray_instance(tmp_path: Path) -> None:
    """Without an initialized Ray, ARBORIST_EXECUTOR=ray starts a local instance of
    ARBORIST_EXECUTOR_WORKERS CPUs in the command's process (and it goes away with it)."""
    import os
    import subprocess
    import sys

    from tests.support.folders import make_folder

    folder = make_folder(tmp_path / "walk", frames=3)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ARBORIST_", "RAY_"))}
    env.update(
        ARBORIST_DATA_DIR=str(tmp_path / "data"), ARBORIST_EXECUTOR="ray",
        ARBORIST_EXECUTOR_WORKERS="2",
    )  # fmt: skip
    result = subprocess.run(
        [sys.executable, "-m", "app.cli.main", "ingest", str(folder), "--name", "walk"],
        cwd=Path(__file__).resolve().parents[1], env=env, capture_output=True, text=True,
        timeout=300, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert "ingested sequence walk (id 1): 3 frames" in result.stdout
