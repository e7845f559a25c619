"""Detector kinds by name, and trained detectors from their checkpoints.

:data:`FAMILIES` maps a trainable kind to the import path ``"module:ATTRIBUTE"`` of its
:class:`~pipeline.detectors.family.DetectorFamily`; :func:`get_family` imports it (a kind whose
module is missing is reported as unavailable, never replaced). :func:`load_detector` rebuilds a
trained detector from a checkpoint (:mod:`pipeline.detectors.training.checkpoint`) as a
:class:`~pipeline.detectors.base.Detector`; :func:`baseline_detector` is the paper's DBSCAN
baseline behind the same interface.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import torch

from pipeline.detectors.base import TreeDetection
from pipeline.detectors.device import resolve_device
from pipeline.detectors.family import DatasetStats, DetectorFamily

if TYPE_CHECKING:
    from pipeline.baseline import BaselineConfig
    from pipeline.detectors.baseline import BaselineDetector

__all__ = [
    "FAMILIES",
    "FamilyUnavailable",
    "TrainedDetector",
    "baseline_detector",
    "get_family",
    "load_detector",
]

#: Trainable detector kinds: kind -> ``"module:ATTRIBUTE"`` of its family object.
FAMILIES: dict[str, str] = {
    "bev": "pipeline.detectors.bev.family:FAMILY",
    "pointrcnn": "pipeline.detectors.pointrcnn.family:FAMILY",
}


class FamilyUnavailable(ValueError):
    """A known detector kind whose implementation cannot be imported here."""


def get_family(kind: str) -> DetectorFamily:
    """The family object of ``kind``.

    Raises
    ------
    ValueError
        ``kind`` is not in :data:`FAMILIES`.
    FamilyUnavailable
        Its module (or one of its imports) is missing or fails to import; the message says why.
    """
    if kind not in FAMILIES:
        raise ValueError(f"unknown detector kind {kind!r}; known kinds: {sorted(FAMILIES)}")
    module_name, _, attribute = FAMILIES[kind].partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise FamilyUnavailable(
            f"detector kind {kind!r} is not available: {module_name} cannot be imported ({exc})"
        ) from exc
    family = getattr(module, attribute, None)
    if family is None or getattr(family, "kind", None) != kind:
        raise FamilyUnavailable(
            f"detector kind {kind!r} is not available: {FAMILIES[kind]} is not its family"
        )
    return family


@dataclass(frozen=True, eq=False)
class TrainedDetector:
    """A trained family network behind the :class:`~pipeline.detectors.base.Detector` protocol.

    ``detect`` takes a sparse (N, 4) cloud (or (N, 3), intensity 0) as the training export held
    it, or a dense organized (H, W, 3) frame, which it first sparsifies as the export was
    (:class:`~pipeline.detectors.training.dataset.InputPreparation`, recorded in the checkpoint;
    the camera's intrinsics are the training export's unless ``intrinsics`` replaces them).
    ``measurement_sd_m`` is the checkpoint's validation error (sd of x, y, diameter, metres), the
    tracker's default measurement noise for this model, or None when it was not recorded.
    ``score_threshold``: detections scoring below it are dropped (the threshold calibrated on the
    validation frames in training; None keeps every decoded detection). ``range_bias_per_m``:
    each kept detection is moved along its viewing ray by ``-k r**2`` (the bias fitted on the
    validation frames, :func:`pipeline.detectors.training.metrics.fit_range_bias`; None: not moved).
    """

    name: str
    family: DetectorFamily
    model: torch.nn.Module
    config: Any
    stats: DatasetStats
    preparation: Any
    intrinsics: tuple[float, float, float, float]
    measurement_sd_m: tuple[float, float, float] | None = None
    score_threshold: float | None = None
    range_bias_per_m: float | None = None

    def sparse_input(
        self, points: npt.ArrayLike, colors: npt.ArrayLike | None = None
    ) -> npt.NDArray[np.float32]:
        """The (N, 4) float32 cloud the network sees (finite rows only)."""
        from pipeline.sparsify import sparsify

        pts = np.asarray(points)
        if pts.ndim == 3 and pts.shape[2] == 3:
            fx, fy, cx, cy = self.intrinsics
            return sparsify(
                pts.astype(np.float32, copy=False), config=self.preparation.sparsify,
                fx_px=fx, fy_px=fy, cx_px=cx, cy_px=cy, colors=colors,
            )  # fmt: skip
        if pts.ndim != 2 or pts.shape[1] not in (3, 4):
            raise ValueError(f"points must have shape (N, 4), (N, 3) or (H, W, 3), got {pts.shape}")
        out = np.zeros((len(pts), 4), np.float32)
        out[:, : pts.shape[1]] = pts
        return out[np.all(np.isfinite(out), axis=1)]

    def detect(
        self, points: npt.ArrayLike, *, colors: npt.ArrayLike | None = None
    ) -> tuple[TreeDetection, ...]:
        """Trees in one frame, by decreasing score (``colors`` only for a dense frame)."""
        sparse = self.sparse_input(points, colors)
        found = self.family.detect(self.model, sparse, self.config, self.stats)
        if self.score_threshold is not None:
            found = tuple(d for d in found if d.score >= self.score_threshold)
        if self.range_bias_per_m is not None:
            from pipeline.detectors.training.metrics import remove_range_bias

            found = remove_range_bias(found, self.range_bias_per_m)
        return found


def load_detector(
    checkpoint_path: Path | str,
    device: str = "cpu",
    *,
    intrinsics: tuple[float, float, float, float] | None = None,
) -> TrainedDetector:
    """The trained detector of a checkpoint, in eval mode on ``device``.

    Parameters
    ----------
    checkpoint_path : path
        ``checkpoint_best.pt`` or ``checkpoint_last.pt`` of a training run.
    device : {"auto", "cpu", "cuda"}, default="cpu"
    intrinsics : (fx, fy, cx, cy) in px, optional
        Camera of the dense frames to be sparsified, when it is not the training export's.

    Raises
    ------
    ValueError
        Corrupt or foreign file, unknown kind, invalid recorded config (the message names the
        file); :class:`FamilyUnavailable` when its kind cannot be imported;
        :class:`~pipeline.detectors.device.DeviceUnavailable` for CUDA without CUDA.
    """
    from pipeline.detectors.training.checkpoint import read_checkpoint
    from pipeline.detectors.training.dataset import InputPreparation

    path = Path(checkpoint_path)
    data = read_checkpoint(path)
    family = get_family(str(data["kind"]))
    torch_device = resolve_device(device)
    try:
        config = family.config_from_dict(data["family_config"])
        stats = DatasetStats(**data["stats"])
        preparation = InputPreparation.from_dict(data["input_preparation"])
        model = family.build(config, stats)
        model.load_state_dict(data["model_state"])
    except (TypeError, KeyError, RuntimeError, ValueError) as exc:
        raise ValueError(f"{path}: the checkpoint does not rebuild its model: {exc}") from exc
    model.to(torch_device).eval()
    camera = intrinsics or (preparation.fx_px, preparation.fy_px, preparation.cx_px,
                            preparation.cy_px)  # fmt: skip
    sd = data.get("measurement_sd_m")
    measured = None if sd is None else (float(sd[0]), float(sd[1]), float(sd[2]))
    threshold, bias = data.get("score_threshold"), data.get("range_bias_per_m")
    return TrainedDetector(
        family.kind, family, model, config, stats, preparation, camera, measured,
        None if threshold is None else float(threshold), None if bias is None else float(bias),
    )  # fmt: skip


def baseline_detector(config: BaselineConfig | None = None) -> BaselineDetector:
    """The paper's single-frame DBSCAN baseline (default: the paper's parameters)."""
    from pipeline.baseline import BaselineConfig
    from pipeline.detectors.baseline import BaselineDetector

    return BaselineDetector(config or BaselineConfig())
