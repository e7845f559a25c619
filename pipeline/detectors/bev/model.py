"""The BEV network: a small U-shaped 2-D CNN with CenterPoint-style heads.

Input (B, N_CHANNELS, H, W) (:func:`~pipeline.detectors.bev.raster.rasterize`); stages at full,
half and quarter resolution with widths ``c1, c2, c3 = config.channels``; the quarter stage is
upsampled and joined with the half stage, where the heads run: ``heatmap`` logits (B, 1, H/2,
W/2), ``offset`` (B, 2, H/2, W/2) and ``size`` (B, 3, H/2, W/2) (:mod:`~pipeline.detectors.bev.targets`).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from pipeline.detectors.bev.config import BevConfig
from pipeline.detectors.bev.raster import N_CHANNELS

__all__ = ["BevNet"]

#: Initial heatmap bias: a prior probability of 0.01 per cell (RetinaNet / CenterNet practice).
HEATMAP_PRIOR = 0.01


def _conv(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class BevNet(nn.Module):
    """See the module docstring."""

    def __init__(self, config: BevConfig) -> None:
        super().__init__()
        c1, c2, c3 = config.channels
        self.stage1 = _conv(N_CHANNELS, c1)
        self.stage2 = nn.Sequential(_conv(c1, c2, stride=2), _conv(c2, c2))
        self.stage3 = nn.Sequential(_conv(c2, c3, stride=2), _conv(c3, c3))
        self.up = nn.Sequential(
            nn.ConvTranspose2d(c3, c2, 2, stride=2, bias=False),
            nn.BatchNorm2d(c2),
            nn.ReLU(inplace=True),
        )
        self.join = _conv(2 * c2, c2)
        self.heatmap = nn.Conv2d(c2, 1, 1)
        self.offset = nn.Conv2d(c2, 2, 1)
        self.size = nn.Conv2d(c2, 3, 1)
        heat_bias, offset_bias = self.heatmap.bias, self.offset.bias
        assert heat_bias is not None and offset_bias is not None  # Conv2d(bias=True)
        with torch.no_grad():
            heat_bias.fill_(-math.log((1 - HEATMAP_PRIOR) / HEATMAP_PRIOR))
            offset_bias.fill_(0.5)

    def forward(self, grid: torch.Tensor) -> dict[str, torch.Tensor]:
        half = self.stage2(self.stage1(grid))
        joined = self.join(torch.cat([half, self.up(self.stage3(half))], dim=1))
        return {
            "heatmap": self.heatmap(joined),
            "offset": self.offset(joined),
            "size": self.size(joined),
        }
