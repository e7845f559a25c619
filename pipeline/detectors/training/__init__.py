"""The shared trainer of detector families on the project's KITTI exports."""

from pipeline.detectors.training.augment import AugmentConfig, augment_frame
from pipeline.detectors.training.config import TrainConfig
from pipeline.detectors.training.dataset import (
    InputPreparation,
    dataset_stats,
    load_split,
    read_input_preparation,
)
from pipeline.detectors.training.metrics import BinMetrics, EpochMetrics
from pipeline.detectors.training.trainer import TrainResult, train

__all__ = [
    "AugmentConfig",
    "BinMetrics",
    "EpochMetrics",
    "InputPreparation",
    "TrainConfig",
    "TrainResult",
    "augment_frame",
    "dataset_stats",
    "load_split",
    "read_input_preparation",
    "train",
]
