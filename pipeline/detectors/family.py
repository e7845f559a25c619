"""What a trainable detector family provides to the shared trainer (:mod:`pipeline.detectors.training`).

A *family* (``"bev"``, ``"pointrcnn"``) is a small object that knows how to build its network,
turn labelled frames into a batch, compute its losses and decode a network's output into
:class:`~pipeline.detectors.base.TreeDetection` rows. The trainer owns everything else: reading
exports, augmentation, the optimiser, seeds, devices, checkpoints, resume, early stopping and
per-epoch validation metrics. A checkpoint records the family's ``kind``, its frozen config and the
:class:`DatasetStats` it was trained with, so a loaded model decodes exactly as in training.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import torch

from pipeline.detectors.base import TreeDetection

__all__ = ["DatasetStats", "DetectorFamily", "TrainingFrame"]


@dataclass(frozen=True, eq=False)
class TrainingFrame:
    """One labelled frame of a KITTI export, in our camera frame (x forward, y left, z up).

    Attributes
    ----------
    sequence : str
        Name of the sequence the frame came from (the export's train / val split is by sequence).
    frame_id : str
        The export's six-digit id (``"000123"``).
    points : ndarray of shape (N, 4), float32
        x, y, z (m), intensity, as the export's ``velodyne`` file holds them.
    trees : tuple of TreeDetection
        The frame's labels as trunks (score 1.0).
    """

    sequence: str
    frame_id: str
    points: npt.NDArray[np.float32]
    trees: tuple[TreeDetection, ...]


@dataclass(frozen=True)
class DatasetStats:
    """Statistics of the training labels that a family may use (anchors, mean size).

    All in metres; computed by the trainer from the training split only.
    """

    frames: int
    trees: int
    mean_diameter_m: float
    mean_height_m: float
    mean_z_bottom_m: float

    def as_dict(self) -> dict[str, float | int]:
        return {
            "frames": self.frames, "trees": self.trees,
            "mean_diameter_m": self.mean_diameter_m, "mean_height_m": self.mean_height_m,
            "mean_z_bottom_m": self.mean_z_bottom_m,
        }  # fmt: skip


class DetectorFamily(Protocol):
    """A trainable detector kind (see the module docstring).

    ``config_type`` is the family's frozen dataclass of hyperparameters; ``default_config()``
    returns its defaults; ``config_from_dict`` rebuilds one from a checkpoint (raising
    ``ValueError`` on unknown or invalid keys).
    """

    kind: str

    def default_config(self) -> Any: ...

    def config_from_dict(self, values: Mapping[str, Any]) -> Any: ...

    def build(self, config: Any, stats: DatasetStats) -> torch.nn.Module: ...

    def collate(
        self, frames: Sequence[TrainingFrame], config: Any, stats: DatasetStats
    ) -> dict[str, torch.Tensor]:
        """A training batch (inputs and targets) on the CPU; the trainer moves it to the device."""
        ...

    def losses(
        self, model: torch.nn.Module, batch: Mapping[str, torch.Tensor], config: Any
    ) -> dict[str, torch.Tensor]:
        """Named scalar loss terms; ``"total"`` is the one minimised."""
        ...

    @torch.no_grad()
    def detect(
        self,
        model: torch.nn.Module,
        points: npt.NDArray[np.float32],
        config: Any,
        stats: DatasetStats,
    ) -> tuple[TreeDetection, ...]:
        """Trees in one (N, 4) frame, by decreasing score (the model in eval mode)."""
        ...
