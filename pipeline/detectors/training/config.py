"""The trainer's frozen configuration, :class:`TrainConfig`."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal

from pipeline.detectors.device import DEVICE_NAMES
from pipeline.detectors.training.augment import AugmentConfig

__all__ = ["FAMILY_KINDS", "TrainConfig"]

FAMILY_KINDS: tuple[str, ...] = ("bev", "pointrcnn")
#: Fields that may change between a run and its resumption (they bound it, not what it learns).
RESUMABLE_CHANGES: frozenset[str] = frozenset({"epochs", "max_minutes", "device", "num_threads"})


@dataclass(frozen=True)
class TrainConfig:
    """How :func:`~pipeline.detectors.training.trainer.train` trains a detector.

    Parameters
    ----------
    family : {"bev", "pointrcnn"}, default="bev"
        Detector kind (:data:`pipeline.detectors.registry.FAMILIES`).
    epochs : int, default=60
        Most passes over the training split, >= 1.
    max_minutes : float or None, default=None
        Wall-time budget (minutes, > 0, counted over resumptions too): training stops at the end
        of the epoch that crosses it, keeping the best checkpoint. None: no budget.
    batch_size : int, default=4
        Frames per optimiser step, >= 1.
    learning_rate : float, default=0.002
        AdamW step size, > 0.
    weight_decay : float, default=0.0001
        AdamW decoupled weight decay, >= 0.
    seed : int, default=0
        Seeds the weights, the frame order and the augmentation, >= 0.
    device : {"auto", "cpu", "cuda"}, default="auto"
        See :func:`pipeline.detectors.device.resolve_device`.
    augment : AugmentConfig, default=AugmentConfig()
        Augmentation of training frames (validation frames are never augmented).
    patience_epochs : int or None, default=15
        Early stopping: stop when the validation loss has not improved for this many epochs
        (>= 1); None never stops early.
    min_improvement : float, default=0.0
        Smallest decrease of the validation loss that counts as an improvement, >= 0.
    family_config : mapping, default={}
        Overrides of the family's default hyperparameters (keys of its config dataclass).
    num_threads : int or None, default=None
        CPU threads torch uses while training (>= 1); None: ``$ARBORIST_TORCH_THREADS``, else
        torch's default (one per core). On a shared CPU 1 is often fastest
        (:func:`pipeline.detectors.device.resolve_threads`).
    """

    family: Literal["bev", "pointrcnn"] = "bev"
    epochs: int = 60
    max_minutes: float | None = None
    batch_size: int = 4
    learning_rate: float = 0.002
    weight_decay: float = 0.0001
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    patience_epochs: int | None = 15
    min_improvement: float = 0.0
    family_config: Mapping[str, Any] = field(default_factory=dict)
    num_threads: int | None = None

    def __post_init__(self) -> None:
        if self.family not in FAMILY_KINDS:
            raise ValueError(
                f"TrainConfig: family must be one of {FAMILY_KINDS}, got {self.family!r}"
            )
        for name in ("epochs", "batch_size"):
            value = getattr(self, name)
            if not _is_int(value) or value < 1:
                raise ValueError(f"TrainConfig: {name} must be an integer >= 1, got {value!r}")
        if not _is_int(self.seed) or self.seed < 0:
            raise ValueError(f"TrainConfig: seed must be an integer >= 0, got {self.seed!r}")
        if self.max_minutes is not None and not _positive(self.max_minutes):
            raise ValueError(
                f"TrainConfig: max_minutes must be > 0 or None, got {self.max_minutes!r}"
            )
        if not _positive(self.learning_rate):
            raise ValueError(f"TrainConfig: learning_rate must be > 0, got {self.learning_rate!r}")
        for name in ("weight_decay", "min_improvement"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"TrainConfig: {name} must be >= 0, got {value!r}")
        if self.device not in DEVICE_NAMES:
            raise ValueError(
                f"TrainConfig: device must be one of {DEVICE_NAMES}, got {self.device!r}"
            )
        if not isinstance(self.augment, AugmentConfig):
            raise ValueError("TrainConfig: augment must be an AugmentConfig")
        p = self.patience_epochs
        if p is not None and (not _is_int(p) or p < 1):
            raise ValueError(
                f"TrainConfig: patience_epochs must be an integer >= 1 or None, got {p!r}"
            )
        n = self.num_threads
        if n is not None and (not _is_int(n) or n < 1):
            raise ValueError(f"TrainConfig: num_threads must be an integer >= 1 or None, got {n!r}")
        if not isinstance(self.family_config, Mapping):
            raise ValueError("TrainConfig: family_config must be a mapping")
        object.__setattr__(self, "family_config", dict(self.family_config))

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready values (``augment`` as a dict, ``scale_range`` as a list)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        augment = asdict(self.augment)
        augment["scale_range"] = list(self.augment.scale_range)
        out["augment"] = augment
        out["family_config"] = dict(self.family_config)
        return out

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> TrainConfig:
        """Inverse of :meth:`as_dict`; ``ValueError`` for unknown keys or invalid values."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"TrainConfig: unknown keys {unknown}")
        kwargs = dict(values)
        if "augment" in kwargs and not isinstance(kwargs["augment"], AugmentConfig):
            a = dict(kwargs["augment"])
            if "scale_range" in a:
                a["scale_range"] = tuple(a["scale_range"])
            try:
                kwargs["augment"] = AugmentConfig(**a)
            except TypeError as exc:
                raise ValueError(f"TrainConfig: invalid augment {a}: {exc}") from exc
        return cls(**kwargs)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _positive(value: object) -> bool:
    return isinstance(value, int | float) and math.isfinite(value) and value > 0
