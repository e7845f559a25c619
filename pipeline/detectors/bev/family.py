"""The BEV detector as a :class:`~pipeline.detectors.family.DetectorFamily` (``FAMILY``).

A CenterPoint-style detector for trunks in one sparse pseudo-lidar frame: the frame is rasterised
to a bird's-eye-view grid over the camera's forward wedge (:mod:`~pipeline.detectors.bev.raster`),
a small 2-D CNN (:mod:`~pipeline.detectors.bev.model`) predicts a centre heatmap, sub-cell offsets
and sizes, and peaks of the heatmap become trunks (:mod:`~pipeline.detectors.bev.targets`). The
bottom height ``z_bottom_m`` comes from a regression head, like the diameter and the height.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from pipeline.detectors.base import TreeDetection
from pipeline.detectors.bev.config import BevConfig
from pipeline.detectors.bev.model import BevNet
from pipeline.detectors.bev.raster import rasterize
from pipeline.detectors.bev.targets import bev_losses, decode, encode_targets
from pipeline.detectors.family import DatasetStats, TrainingFrame

__all__ = ["FAMILY", "BevFamily"]


class BevFamily:
    """The BEV detector kind (module docstring); stateless."""

    kind = "bev"
    config_type = BevConfig

    def default_config(self) -> BevConfig:
        return BevConfig()

    def config_from_dict(self, values: Mapping[str, Any]) -> BevConfig:
        return BevConfig.from_dict(values)

    def build(self, config: BevConfig, stats: DatasetStats) -> torch.nn.Module:
        return BevNet(config)

    def collate(
        self, frames: Sequence[TrainingFrame], config: BevConfig, stats: DatasetStats
    ) -> dict[str, torch.Tensor]:
        """``grid`` (B, C, H, W) and the targets of :func:`encode_targets`, stacked (B, ., Ho, Wo)."""
        grids = [rasterize(f.points, config) for f in frames]
        targets = [encode_targets(f.trees, config, stats) for f in frames]
        batch = {"grid": torch.stack(grids)}
        for key in ("heatmap", "offset", "size", "mask"):
            batch[key] = torch.from_numpy(np.stack([t[key] for t in targets]))
        return batch

    def losses(
        self, model: torch.nn.Module, batch: Mapping[str, torch.Tensor], config: BevConfig
    ) -> dict[str, torch.Tensor]:
        return bev_losses(model(batch["grid"]), dict(batch), config)

    @torch.no_grad()
    def detect(
        self,
        model: torch.nn.Module,
        points: npt.NDArray[np.float32],
        config: BevConfig,
        stats: DatasetStats,
    ) -> tuple[TreeDetection, ...]:
        device = next(model.parameters()).device
        grid = rasterize(points, config)[None].to(device)
        out = model(grid)
        return decode(torch.sigmoid(out["heatmap"][0]), out["offset"][0], out["size"][0],
                      config, stats)  # fmt: skip


FAMILY = BevFamily()
