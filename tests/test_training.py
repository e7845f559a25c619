"""The shared trainer on a toy export: files, metrics, resume, stopping rules, bad checkpoints."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from pipeline.detectors.training import EpochMetrics, TrainConfig, train
from pipeline.detectors.training.augment import AugmentConfig
from pipeline.detectors.training.checkpoint import read_checkpoint, write_checkpoint
from tests.test_training_data import make_export

TINY = {"x_max_m": 9.6, "y_half_width_m": 3.2, "channels": [8, 16, 32]}


def config(**changes: object) -> TrainConfig:
    values: dict[str, object] = {
        "family": "bev", "epochs": 3, "batch_size": 2, "learning_rate": 0.01, "seed": 3,
        "device": "cpu", "family_config": TINY, "patience_epochs": None,
    }  # fmt: skip
    values.update(changes)
    return TrainConfig(**values)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def export(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_export(tmp_path_factory.mktemp("export"))


def weights(path: Path) -> dict[str, torch.Tensor]:
    return read_checkpoint(path)["model_state"]


def same_weights(a: Path, b: Path) -> bool:
    wa, wb = weights(a), weights(b)
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def test_train_writes_checkpoints_metrics_and_reports_epochs(export: Path, tmp_path: Path) -> None:
    seen: list[EpochMetrics] = []
    result = train([export], tmp_path / "run", config(), on_epoch=seen.append)
    assert result.epochs == 3 and result.stop_reason == "epochs" and result.device == "cpu"
    assert [m.epoch for m in seen] == [1, 2, 3] and result.history == tuple(seen)
    for name in ("checkpoint_last.pt", "checkpoint_best.pt", "metrics.json", "config.json"):
        assert (tmp_path / "run" / name).is_file()
    m = seen[-1]
    assert set(m.train_losses) == {"total", "heatmap", "offset", "size"}
    assert len(m.bins) == 15 and m.bins[0].lo_m == 0.0 and m.bins[1].hi_m == 2.0
    assert sum(b.matched + b.missed for b in m.bins) == 8  # 2 val frames x 4 trees
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert len(metrics["epochs"]) == 3 and metrics["best_epoch"] == result.best_epoch
    assert metrics["stats"]["trees"] == 12  # the training split's labels only
    assert TrainConfig.from_dict(json.loads((tmp_path / "run" / "config.json").read_text())) == (
        config()
    )
    best = read_checkpoint(tmp_path / "run" / "checkpoint_best.pt")
    assert best["epoch"] == result.best_epoch and best["kind"] == "bev"
    assert best["input_preparation"]["fx_px"] == 528.0


def test_resume_gives_the_same_weights_as_an_uninterrupted_run(
    export: Path, tmp_path: Path
) -> None:
    train([export], tmp_path / "full", config(epochs=3))
    train([export], tmp_path / "split", config(epochs=1))
    resumed = train([export], tmp_path / "split", config(epochs=3))
    assert resumed.epochs == 3 and len(resumed.history) == 3
    assert same_weights(tmp_path / "full" / "checkpoint_last.pt",
                        tmp_path / "split" / "checkpoint_last.pt")  # fmt: skip
    # Stopped mid-epoch (a cancelled or killed job): the unfinished epoch is redone exactly.
    polls = iter(range(1000))

    def stop_in_epoch_2() -> bool:
        return next(polls) == 3  # batches: 2 per epoch, so poll 3 is in epoch 2

    stopped = train([export], tmp_path / "stop", config(epochs=3), should_stop=stop_in_epoch_2)
    assert stopped.stop_reason == "stopped" and stopped.epochs == 1
    train([export], tmp_path / "stop", config(epochs=3))
    assert same_weights(tmp_path / "full" / "checkpoint_last.pt",
                        tmp_path / "stop" / "checkpoint_last.pt")  # fmt: skip


def test_resume_refuses_other_settings(export: Path, tmp_path: Path) -> None:
    train([export], tmp_path / "run", config(epochs=1))
    with pytest.raises(ValueError, match=r"other settings .*learning_rate"):
        train([export], tmp_path / "run", config(epochs=2, learning_rate=0.5))
    fresh = train([export], tmp_path / "run", config(epochs=1, learning_rate=0.5), resume=False)
    assert fresh.epochs == 1


def test_max_minutes_and_early_stopping(export: Path, tmp_path: Path) -> None:
    timed = train([export], tmp_path / "t", config(epochs=5, max_minutes=1e-6))
    assert timed.stop_reason == "max_minutes" and timed.epochs == 1
    assert (tmp_path / "t" / "checkpoint_best.pt").is_file()
    early = train([export], tmp_path / "e", config(epochs=5, patience_epochs=1,
                                                   min_improvement=1e9))  # fmt: skip
    assert early.stop_reason == "early_stopping" and early.epochs == 2 and early.best_epoch == 1


def test_corrupt_checkpoint_and_other_kind_raise_clear_errors(export: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    train([export], run, config(epochs=1))
    last = run / "checkpoint_last.pt"
    data = read_checkpoint(last)
    write_checkpoint(last, {**data, "kind": "pointrcnn"})
    with pytest.raises(ValueError, match="'pointrcnn' detector, not of 'bev'"):
        train([export], run, config(epochs=2))
    last.write_bytes(last.read_bytes()[:100])
    with pytest.raises(ValueError, match="corrupt or unreadable"):
        train([export], run, config(epochs=2))
    (tmp_path / "x.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt or unreadable"):
        read_checkpoint(tmp_path / "x.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "y.pt")
    with pytest.raises(ValueError, match="not an Arborist detector checkpoint"):
        read_checkpoint(tmp_path / "y.pt")


def test_train_config_validation_and_round_trip() -> None:
    c = config(augment=AugmentConfig(scale_range=(0.9, 1.2)), max_minutes=15.0)
    assert TrainConfig.from_dict(json.loads(json.dumps(c.as_dict()))) == c
    for bad, message in (
        ({"family": "yolo"}, "family must be one of"),
        ({"epochs": 0}, "epochs must be an integer >= 1"),
        ({"max_minutes": -1.0}, "max_minutes must be > 0"),
        ({"device": "tpu"}, "device must be one of"),
        ({"patience_epochs": 0}, "patience_epochs"),
        ({"learning_rate": 0.0}, "learning_rate must be > 0"),
    ):
        with pytest.raises(ValueError, match=message):
            config(**bad)
    with pytest.raises(ValueError, match="unknown keys"):
        TrainConfig.from_dict({"epoch": 3})


def test_bad_family_config_and_missing_export(export: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown keys"):
        train([export], tmp_path / "r", config(family_config={"cells": 2}))
    with pytest.raises(ValueError, match="does not exist"):
        train([tmp_path / "deleted"], tmp_path / "r", config())
