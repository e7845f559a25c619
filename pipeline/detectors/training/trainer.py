"""The shared trainer: any :class:`~pipeline.detectors.family.DetectorFamily` on KITTI exports.

:func:`train` reads the exports' train and val splits (:mod:`.dataset`), computes the
:class:`~pipeline.detectors.family.DatasetStats` of the training split, builds the family's
network with seeded weights and trains it with AdamW. Every epoch it

1. shuffles the training frames and augments them, both with generators seeded by
   ``(seed, epoch)`` (so a resumed run draws exactly what an uninterrupted one would);
2. steps over batches of ``batch_size`` frames, polling ``should_stop()`` before each;
3. computes the validation loss (eval mode, no augmentation), calibrates the score threshold that
   maximises the validation F1 within 10 m (:func:`~.metrics.calibrate_score_threshold`: a
   loaded model keeps only detections above it), the range bias along the viewing ray
   (:func:`~.metrics.fit_range_bias`: a loaded model removes it) and the paper's per-range-bin
   scores of the kept, corrected validation detections against the validation labels
   (:mod:`.metrics`);
4. writes ``checkpoint_last.pt`` (weights, optimiser and RNG state, history, the validation
   errors as the tracker's measurement noise ``measurement_sd_m``), and
   ``checkpoint_best.pt`` when the validation loss improved by more than ``min_improvement``;
   rewrites ``metrics.json``; calls ``on_epoch(EpochMetrics)``.

It stops after ``epochs`` epochs, at the end of the epoch that crosses ``max_minutes`` (training
time summed over resumptions), after ``patience_epochs`` epochs without improvement, or when
``should_stop()`` returns True (the unfinished epoch is discarded: ``checkpoint_last.pt`` still
holds the last finished one, so resuming continues exactly). ``config.json`` holds the
:class:`TrainConfig`. With ``resume=True`` and a ``checkpoint_last.pt`` in ``out_dir`` training
continues after its epoch; its kind and config must match (only ``epochs``, ``max_minutes`` and
``device`` may differ).

On the CPU, a resumed run ends with the same weights as an uninterrupted one of the same seed.
"""

from __future__ import annotations

import dataclasses
import json
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.detectors.device import resolve_device, torch_threads
from pipeline.detectors.family import DatasetStats, DetectorFamily, TrainingFrame
from pipeline.detectors.registry import get_family
from pipeline.detectors.training.augment import augment_frame
from pipeline.detectors.training.checkpoint import read_checkpoint, write_checkpoint
from pipeline.detectors.training.config import RESUMABLE_CHANGES, TrainConfig
from pipeline.detectors.training.dataset import dataset_stats, load_split, read_input_preparation
from pipeline.detectors.training.metrics import (
    EpochMetrics,
    calibrate_score_threshold,
    fit_range_bias,
    measurement_sd,
    range_bin_metrics,
    remove_range_bias,
)
from pipeline.store.atomic import write_atomic

__all__ = ["TrainResult", "train"]

LAST = "checkpoint_last.pt"
BEST = "checkpoint_best.pt"


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` did.

    Attributes
    ----------
    out_dir : Path
    epochs : int
        Completed epochs (over resumptions).
    best_epoch : int
        Epoch of ``checkpoint_best.pt`` (0 when no epoch finished).
    best_val_loss : float
    stop_reason : {"epochs", "max_minutes", "early_stopping", "stopped"}
    elapsed_s : float
        Training wall time over resumptions, seconds.
    device : str
    history : tuple of EpochMetrics
    """

    out_dir: Path
    epochs: int
    best_epoch: int
    best_val_loss: float
    stop_reason: str
    elapsed_s: float
    device: str
    history: tuple[EpochMetrics, ...]

    @property
    def checkpoint_best(self) -> Path:
        return self.out_dir / BEST

    @property
    def checkpoint_last(self) -> Path:
        return self.out_dir / LAST


def _seed_all(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _rng_state() -> dict[str, Any]:
    """Global generators' states in types that ``torch.load(weights_only=True)`` accepts."""
    name, key, pos, has_gauss, gauss = np.random.get_state(legacy=True)
    return {
        "torch": torch.get_rng_state(),
        "numpy": [str(name), [int(v) for v in key], int(pos), int(has_gauss), float(gauss)],
        "python": random.getstate(),
    }


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    name, key, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((name, np.asarray(key, dtype=np.uint32), pos, has_gauss, gauss))
    random.setstate(state["python"])


def _batches(
    frames: Sequence[TrainingFrame], config: TrainConfig, epoch: int
) -> list[list[TrainingFrame]]:
    rng = np.random.default_rng([config.seed, epoch])
    order = rng.permutation(len(frames))
    augmented = [augment_frame(frames[i], config.augment, rng) for i in order]
    size = config.batch_size
    return [augmented[k : k + size] for k in range(0, len(augmented), size)]


def _to(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device) for k, v in batch.items()}


def _validate(
    family: DetectorFamily,
    model: torch.nn.Module,
    frames: Sequence[TrainingFrame],
    config: TrainConfig,
    family_config: Any,
    stats: DatasetStats,
    device: torch.device,
) -> tuple[dict[str, float], list[tuple[Any, ...]]]:
    model.eval()
    sums: dict[str, float] = {}
    with torch.no_grad():
        for k in range(0, len(frames), config.batch_size):
            chunk = frames[k : k + config.batch_size]
            batch = _to(family.collate(chunk, family_config, stats), device)
            for name, value in family.losses(model, batch, family_config).items():
                sums[name] = sums.get(name, 0.0) + float(value) * len(chunk)
        found = [family.detect(model, f.points, family_config, stats) for f in frames]
    return {k: v / len(frames) for k, v in sums.items()}, found


def _config_dict(family_config: Any) -> dict[str, Any]:
    """A family config as plain values: its ``as_dict()`` when it has one, else the dataclass's."""
    if hasattr(family_config, "as_dict"):
        return dict(family_config.as_dict())
    return dataclasses.asdict(family_config)


def _write_json(path: Path, data: Any) -> None:
    text = json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n"
    write_atomic(path, text.encode("utf-8"))


def _resume_state(out_dir: Path, config: TrainConfig) -> dict[str, Any] | None:
    path = out_dir / LAST
    if not path.exists():
        return None
    state = read_checkpoint(path, kind=config.family)
    saved = TrainConfig.from_dict(state["train_config"]).as_dict()
    wanted = config.as_dict()
    changed = sorted(k for k in wanted if k not in RESUMABLE_CHANGES and saved[k] != wanted[k])
    if changed:
        raise ValueError(
            f"{path} was trained with other settings ({', '.join(changed)}); "
            "use a new output folder or resume=False"
        )
    return state


def train(
    export_dirs: Sequence[Path | str],
    out_dir: Path | str,
    config: TrainConfig | None = None,
    *,
    on_epoch: Callable[[EpochMetrics], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    resume: bool = True,
) -> TrainResult:
    """Train a detector on KITTI exports (module docstring).

    Parameters
    ----------
    export_dirs : sequence of path
        One or more exports; their train splits are trained on, their val splits validate.
    out_dir : path
        Where checkpoints, ``metrics.json`` and ``config.json`` go (created if needed).
    config : TrainConfig, default=TrainConfig()
    on_epoch : callable of EpochMetrics, optional
        Called after each finished epoch, after its checkpoint is written.
    should_stop : callable returning bool, optional
        Polled before every batch; True stops training cleanly (module docstring).
    resume : bool, default=True
        Continue from ``out_dir/checkpoint_last.pt`` when it exists.

    Raises
    ------
    ValueError
        Bad exports (:func:`~.dataset.load_split`), no validation frames, an unknown or
        unavailable family, a corrupt checkpoint or one of another kind or config.
    DeviceUnavailable
        ``device="cuda"`` without CUDA.

    Torch runs on ``config.num_threads`` CPU threads meanwhile
    (:func:`~pipeline.detectors.device.torch_threads`), restored afterwards.
    """
    config = TrainConfig() if config is None else config
    with torch_threads(config.num_threads):
        return _train(export_dirs, out_dir, config, on_epoch, should_stop, resume)


def _train(
    export_dirs: Sequence[Path | str],
    out_dir: Path | str,
    config: TrainConfig,
    on_epoch: Callable[[EpochMetrics], None] | None,
    should_stop: Callable[[], bool] | None,
    resume: bool,
) -> TrainResult:
    out = Path(out_dir)
    dirs = [Path(d) for d in export_dirs]
    family = get_family(config.family)
    device = resolve_device(config.device)
    family_config = family.config_from_dict(config.family_config)
    train_frames = load_split(dirs, "train")
    val_frames = load_split(dirs, "val")
    preparation = read_input_preparation(dirs)
    state = _resume_state(out, config) if resume else None
    stats = DatasetStats(**state["stats"]) if state else dataset_stats(train_frames)

    _seed_all(config.seed)
    model = family.build(family_config, stats).to(device)
    optimizer = torch.optim.AdamW(
        model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
    )
    history: list[EpochMetrics] = []
    epoch, best_loss, best_epoch, since_best, elapsed = 0, float("inf"), 0, 0, 0.0
    if state is not None:
        model.load_state_dict(state["model_state"])
        optimizer.load_state_dict(state["optimizer_state"])
        _set_rng_state(state["rng_state"])
        epoch, best_epoch = int(state["epoch"]), int(state["best_epoch"])
        best_loss, since_best = float(state["best_val_loss"]), int(state["epochs_since_best"])
        elapsed = float(state["elapsed_s"])
        history = [EpochMetrics.from_dict(h) for h in state["history"]]
    out.mkdir(parents=True, exist_ok=True)
    _write_json(out / "config.json", config.as_dict())
    common = {
        "kind": family.kind, "family_config": _config_dict(family_config),
        "stats": stats.as_dict(), "input_preparation": preparation.as_dict(),
        "train_config": config.as_dict(),
    }  # fmt: skip

    def result(reason: str) -> TrainResult:
        return TrainResult(out, epoch, best_epoch, best_loss, reason, elapsed, str(device),
                           tuple(history))  # fmt: skip

    def budget_spent() -> bool:
        return config.max_minutes is not None and elapsed >= config.max_minutes * 60.0

    if budget_spent():
        return result("max_minutes")
    if config.patience_epochs is not None and since_best >= config.patience_epochs:
        return result("early_stopping")
    while epoch < config.epochs:
        start = time.perf_counter()
        model.train()
        sums: dict[str, float] = {}
        batches = _batches(train_frames, config, epoch)
        for batch_frames in batches:
            if should_stop is not None and should_stop():
                return result("stopped")
            batch = _to(family.collate(batch_frames, family_config, stats), device)
            losses = family.losses(model, batch, family_config)
            if not torch.isfinite(losses["total"]):
                raise ValueError(
                    f"training diverged at epoch {epoch + 1}: the loss is not finite; "
                    "try a smaller learning_rate"
                )
            optimizer.zero_grad(set_to_none=True)
            losses["total"].backward()
            optimizer.step()
            for name, value in losses.items():
                sums[name] = sums.get(name, 0.0) + float(value.detach())
        val_losses, found = _validate(
            family, model, val_frames, config, family_config, stats, device
        )
        threshold, _ = calibrate_score_threshold(val_frames, found)
        found = [tuple(d for d in f if d.score >= threshold) for f in found]
        range_bias = fit_range_bias(val_frames, found)
        if range_bias is not None:
            found = [remove_range_bias(f, range_bias) for f in found]
        epoch += 1
        improved = val_losses["total"] < best_loss - config.min_improvement
        if improved:
            best_loss, best_epoch, since_best = val_losses["total"], epoch, 0
        else:
            since_best += 1
        seconds = time.perf_counter() - start
        elapsed += seconds
        metrics = EpochMetrics(
            epoch=epoch, seconds=seconds, elapsed_s=elapsed,
            learning_rate=float(optimizer.param_groups[0]["lr"]),
            train_losses={k: v / len(batches) for k, v in sums.items()},
            val_losses=val_losses, bins=range_bin_metrics(val_frames, found), best=improved,
            measurement_sd_m=measurement_sd(val_frames, found), score_threshold=threshold,
            range_bias_per_m=range_bias,
        )  # fmt: skip
        history.append(metrics)
        payload = {
            **common, "model_state": model.state_dict(), "epoch": epoch,
            "optimizer_state": optimizer.state_dict(), "rng_state": _rng_state(),
            "best_val_loss": best_loss, "best_epoch": best_epoch,
            "epochs_since_best": since_best, "elapsed_s": elapsed,
            "history": [h.as_dict() for h in history],
            "measurement_sd_m": metrics.as_dict()["measurement_sd_m"],
            "score_threshold": threshold, "range_bias_per_m": range_bias,
        }  # fmt: skip
        if improved:
            write_checkpoint(out / BEST, payload)
        write_checkpoint(out / LAST, payload)
        _write_json(out / "metrics.json", {
            "kind": family.kind, "device": str(device), "best_epoch": best_epoch,
            "best_val_loss": best_loss, "stats": stats.as_dict(),
            "input_preparation": preparation.as_dict(),
            "epochs": [h.as_dict() for h in history],
        })  # fmt: skip
        if on_epoch is not None:
            on_epoch(metrics)
        if budget_spent():
            return result("max_minutes")
        if config.patience_epochs is not None and since_best >= config.patience_epochs:
            return result("early_stopping")
    return result("epochs")
