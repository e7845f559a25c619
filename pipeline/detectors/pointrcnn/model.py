"""The two-stage network: PointNet++ backbone, stage 1 heads, stage 2 head.

The training set's mean trunk (diameter, height, bottom; :class:`DatasetStats`) is stored in the
module as the buffer ``means`` = ``[mean_diameter_m, mean_height_m, mean_z_bottom_m]``, so that
it travels with the weights in a checkpoint and decodes exactly as in training.

Shapes: ``B`` frames of ``N`` points; input ``(B, N, 3 + C_in)`` (x y z [intensity]).
"""

from __future__ import annotations

import torch
from torch import nn

from pipeline.detectors.family import DatasetStats
from pipeline.detectors.pointrcnn import rcnn, rpn
from pipeline.detectors.pointrcnn.backbone import PointNet2Backbone
from pipeline.detectors.pointrcnn.config import PointRCNNConfig

__all__ = ["PointRCNN"]


class PointRCNN(nn.Module):
    """Tree PointRCNN (see :mod:`pipeline.detectors.pointrcnn`).

    Parameters
    ----------
    config : PointRCNNConfig
    stats : DatasetStats
        Training-set statistics; ``mean_diameter_m`` and ``mean_height_m`` must be > 0.
    """

    means: torch.Tensor

    def __init__(self, config: PointRCNNConfig, stats: DatasetStats) -> None:
        super().__init__()
        if not (stats.mean_diameter_m > 0 and stats.mean_height_m > 0):
            raise ValueError(
                "PointRCNN needs training labels with a mean diameter and height > 0, got "
                f"{stats.mean_diameter_m} m and {stats.mean_height_m} m"
            )
        self.config = config
        in_channels = 1 if config.use_intensity else 0
        self.backbone = PointNet2Backbone(
            in_channels, config.sa_npoints, config.sa_radii_m, config.sa_nsamples,
            config.sa_mlps, config.fp_mlps,
        )  # fmt: skip
        self.rpn = rpn.RPNHead(self.backbone.out_channels, config.loc_bins)
        self.rcnn = rcnn.RCNNHead(self.backbone.out_channels, config)
        means = [stats.mean_diameter_m, stats.mean_height_m, stats.mean_z_bottom_m]
        self.register_buffer("means", torch.tensor(means, dtype=torch.float32))

    def forward_rpn(self, points: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, N, 3 + C_in) -> ``xyz`` (B, N, 3), ``features`` (B, C, N), ``logits`` (B, N),
        ``reg`` (B, N, 4nb+3)."""
        xyz = points[..., :3].contiguous()
        extra = points[..., 3:].transpose(1, 2).contiguous() if self.config.use_intensity else None
        features = self.backbone(xyz, extra)
        logits, reg = self.rpn(features)
        return {"xyz": xyz, "features": features, "logits": logits, "reg": reg}

    def forward_rcnn(
        self, stage1: dict[str, torch.Tensor], rois: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Stage 2 on RoIs (B, R, 5) -> logits (B, R), residuals (B, R, 5), nonempty (B, R)."""
        fg_prob = torch.sigmoid(stage1["logits"]).detach()
        local, pooled, nonempty = rcnn.pool_rois(
            stage1["xyz"], stage1["features"], fg_prob, rois, self.config
        )
        logits, residual = self.rcnn(local, pooled)
        return logits, residual, nonempty

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Inference: refined trunks (B, P, 5), confidences (B, P) in [0, 1], valid (B, P).

        ``P = rpn_post_nms``; invalid rows (no proposal, or an empty RoI) have confidence 0.
        """
        stage1 = self.forward_rpn(points)
        rois, _, valid = rpn.proposals(
            stage1["xyz"], stage1["logits"], stage1["reg"], self.means, self.config
        )
        logits, residual, nonempty = self.forward_rcnn(stage1, rois)
        trunks = rcnn.apply_refinement(rois, residual)
        ok = valid & nonempty
        return trunks, torch.sigmoid(logits) * ok, ok
