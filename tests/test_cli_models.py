"""``arborist train / detect / track / evaluate`` as real processes."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from app.db.engine import session_scope
from app.runtime import Runtime
from app.services import ingest
from app.settings import Settings
from pipeline.sim import generate_sequence
from tests.support.pipeline import SMALL_SIM
from tests.test_cli import run_cli
from tests.test_model_runs import tiny_export


@pytest.mark.slow
def test_train_detect_track_evaluate_commands(tmp_path: Path) -> None:
    data = tmp_path / "data"
    export = tiny_export(data / "exports")
    sim = tmp_path / "sim"
    generate_sequence(sim, dataclasses.replace(SMALL_SIM, n_frames=48))  # 6 frames
    runtime = Runtime.open(Settings(data_dir=data))
    try:
        with session_scope(runtime.engine) as session:
            ingest.ingest_sequence(
                session, sequences_dir=runtime.settings.sequences_dir, data_dir=data, path=sim,
                name="held", actor_id=None,
            )  # fmt: skip
    finally:
        runtime.close()

    trained = run_cli(data, "train", str(export), "--model", "bev", "--name", "cli-m",
                      "--epochs", "1", "--device", "cpu", "--seed", "3", timeout=300)  # fmt: skip
    assert trained.returncode == 0, trained.stderr
    assert "model cli-m (bev): ready, 1 epochs" in trained.stdout
    assert "epoch 1/1" in trained.stderr
    assert (data / "models" / "cli-m" / "checkpoint_best.pt").is_file()

    out = tmp_path / "det"
    detected = run_cli(data, "detect", "held", "--model", "cli-m", "--frames", "1:6:2",
                       "--out", str(out))  # fmt: skip
    assert detected.returncode == 0, detected.stderr
    assert "in 3 frames; 3 files" in detected.stdout
    assert sorted(p.name for p in out.iterdir()) == ["000001.txt", "000003.txt", "000005.txt"]
    for path in out.iterdir():
        assert all(len(line.split()) == 16 for line in path.read_text().splitlines())

    tracks = tmp_path / "trk"
    tracked = run_cli(data, "track", "held", "--model", "baseline", "--out", str(tracks))
    assert tracked.returncode == 0, tracked.stderr
    header = (tracks / "tree_map.csv").read_text().splitlines()[0]
    assert header == "id,x,y,diameter_m,diameter_sd_m,observations,first_frame,last_frame"
    assert json.loads((tracks / "tree_map.geojson").read_text())["type"] == "FeatureCollection"
    assert len(list((tracks / "tracks").glob("*.txt"))) == 6

    report = tmp_path / "rep"
    # The form: several names after one --model.
    evaluated = run_cli(data, "evaluate", "held", "--model", "baseline", "cli-m",
                        "--track", "--out", str(report))  # fmt: skip
    assert evaluated.returncode == 0, evaluated.stderr
    assert "(simulator truth)" in evaluated.stdout
    names = [m["name"] for m in json.loads((report / "report.json").read_text())["methods"]]
    assert names == ["baseline", "cli-m", "tracker (baseline)", "tracker (cli-m)"]
    assert {"counts_per_range.png", "errors_per_range.png", "tree_map.png"} <= {
        p.name for p in report.iterdir()
    }
