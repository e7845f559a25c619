"""``FAMILY``: the tree PointRCNN as a :class:`~pipeline.detectors.family.DetectorFamily`.

The shared trainer (:mod:`pipeline.detectors.training`) drives it: :meth:`PointRCNNFamily.build`
makes the network for a config and the training set's statistics, :meth:`~PointRCNNFamily.collate`
turns labelled frames into a batch, :meth:`~PointRCNNFamily.losses` computes the named loss terms
of both stages (trained jointly, end to end) and :meth:`~PointRCNNFamily.detect` decodes one frame.

Input preparation of a frame (training and detection alike): rows with a non-finite coordinate
are dropped, then points farther than ``max_range_m`` horizontally; the rest are sampled to
exactly ``num_points`` (a random subset without replacement when there are more, every point
plus random repeats when there are fewer), in random order. Training uses the global torch RNG
(the trainer seeds it); detection uses a fixed seed, so the same frame always gives the same
detections.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from pipeline.detectors.base import TreeDetection
from pipeline.detectors.family import DatasetStats, TrainingFrame
from pipeline.detectors.pointrcnn import rcnn, rpn
from pipeline.detectors.pointrcnn.boxes import bev_nms, trunk_rows
from pipeline.detectors.pointrcnn.config import PointRCNNConfig, config_from_dict
from pipeline.detectors.pointrcnn.model import PointRCNN

__all__ = ["FAMILY", "PointRCNNFamily", "prepare_points"]

#: Seed of the point sampling at detection time.
DETECT_SEED = 0


def prepare_points(
    points: npt.ArrayLike, config: PointRCNNConfig, generator: torch.Generator | None = None
) -> torch.Tensor:
    """One frame's network input (module docstring): shape (num_points, 3 or 4), float32.

    Parameters
    ----------
    points : array of shape (N, 3) or (N, 4)
        x y z (m) [intensity], our camera frame.
    config : PointRCNNConfig
    generator : torch.Generator, optional
        RNG of the sampling (the global one when None).

    Raises
    ------
    ValueError
        Wrong shape, intensity asked for but absent, or no point left within range.
    """
    arr = np.asarray(points, dtype=np.float32)
    if arr.ndim != 2 or arr.shape[1] not in (3, 4):
        raise ValueError(f"points must have shape (N, 3) or (N, 4), got {arr.shape}")
    if config.use_intensity and arr.shape[1] != 4:
        raise ValueError("this model uses intensity: points must have shape (N, 4)")
    arr = arr[:, :4] if config.use_intensity else arr[:, :3]
    arr = arr[np.isfinite(arr).all(axis=1)]
    arr = arr[np.hypot(arr[:, 0], arr[:, 1]) <= config.max_range_m]
    if len(arr) == 0:
        raise ValueError(f"no finite point within {config.max_range_m} m of the camera")
    tensor = torch.from_numpy(arr)
    n, want = len(arr), config.num_points
    if n >= want:
        pick = torch.randperm(n, generator=generator)[:want]
    else:
        extra = torch.randint(0, n, (want - n,), generator=generator)
        pick = torch.cat([torch.arange(n), extra])[torch.randperm(want, generator=generator)]
    return tensor[pick]


class PointRCNNFamily:
    """The PointRCNN detector kind (module docstring); stateless."""

    kind = "pointrcnn"
    config_type = PointRCNNConfig

    def default_config(self) -> PointRCNNConfig:
        return PointRCNNConfig()

    def config_from_dict(self, values: Mapping[str, Any]) -> PointRCNNConfig:
        return config_from_dict(values)

    def build(self, config: PointRCNNConfig, stats: DatasetStats) -> torch.nn.Module:
        return PointRCNN(config, stats)

    def collate(
        self, frames: Sequence[TrainingFrame], config: PointRCNNConfig, stats: DatasetStats
    ) -> dict[str, torch.Tensor]:
        """A batch of ``B`` frames.

        Keys: ``points`` (B, N, 3 or 4) float32, ``trunks`` (B, T, 5) labels padded with zeros
        (T = most labels of a frame, at least 1), ``n_trunks`` (B,) int64, ``seg_labels`` (B, N)
        int64 (1 foreground, 0 background, -1 ignored), ``point_trunk`` (B, N, 5) the label each
        foreground point lies in.
        """
        if not frames:
            raise ValueError("collate needs at least one frame")
        pts = []
        for frame in frames:
            try:
                pts.append(prepare_points(frame.points, config))
            except ValueError as err:
                raise ValueError(f"frame {frame.sequence}/{frame.frame_id}: {err}") from err
        points = torch.stack(pts)
        rows = [trunk_rows(frame.trees) for frame in frames]
        n_trunks = torch.tensor([len(r) for r in rows], dtype=torch.long)
        trunks = torch.zeros(len(frames), max(1, int(n_trunks.max())), 5)
        for b, r in enumerate(rows):
            trunks[b, : len(r)] = r
        seg_labels, point_trunk = rpn.point_targets(
            points[..., :3], trunks, n_trunks, config.foreground_enlarge_m
        )
        return {
            "points": points, "trunks": trunks, "n_trunks": n_trunks,
            "seg_labels": seg_labels, "point_trunk": point_trunk,
        }  # fmt: skip

    def losses(
        self, model: torch.nn.Module, batch: Mapping[str, torch.Tensor], config: PointRCNNConfig
    ) -> dict[str, torch.Tensor]:
        """``rpn_seg`` (focal), ``rpn_bin``, ``rpn_res``, ``rpn_size``, ``rcnn_cls``,
        ``rcnn_reg`` and their sum ``total``."""
        if not isinstance(model, PointRCNN):
            raise TypeError(f"expected a PointRCNN, got {type(model).__name__}")
        stage1 = model.forward_rpn(batch["points"])
        labels = batch["seg_labels"]
        out = {"rpn_seg": rpn.focal_loss(stage1["logits"], labels, config.focal_alpha,
                                         config.focal_gamma)}  # fmt: skip
        out |= rpn.regression_loss(
            stage1["reg"], stage1["xyz"], batch["point_trunk"], labels == 1, model.means, config
        )
        proposed, _, valid = rpn.proposals(
            stage1["xyz"], stage1["logits"].detach(), stage1["reg"].detach(), model.means, config
        )
        rois = rcnn.training_rois(
            stage1["xyz"], batch["trunks"], batch["n_trunks"], proposed, valid, model.means, config
        )
        logits, residual, nonempty = model.forward_rcnn(stage1, rois)
        cls_labels, target, regress = rcnn.refinement_targets(
            rois, batch["trunks"], batch["n_trunks"], config
        )
        out |= rcnn.rcnn_losses(logits, residual, cls_labels, target, regress, nonempty)
        out["total"] = torch.stack(list(out.values())).sum()
        return out

    @torch.no_grad()
    def detect(
        self,
        model: torch.nn.Module,
        points: npt.NDArray[np.float32],
        config: PointRCNNConfig,
        stats: DatasetStats,
    ) -> tuple[TreeDetection, ...]:
        """Trees in one (N, 3 or 4) frame, by decreasing confidence (the model in eval mode).

        Final boxes go through BEV NMS once more (refinement can move two proposals onto one
        trunk), then ``score_threshold`` and ``max_detections`` apply. A frame with no point in
        range has no trees.
        """
        if not isinstance(model, PointRCNN):
            raise TypeError(f"expected a PointRCNN, got {type(model).__name__}")
        arr = np.asarray(points, dtype=np.float32)
        if arr.ndim == 2 and arr.shape[1] in (3, 4):
            finite = np.isfinite(arr[:, :3]).all(axis=1)
            in_range = np.hypot(arr[finite, 0], arr[finite, 1]) <= config.max_range_m
            if not in_range.any():
                return ()
        generator = torch.Generator().manual_seed(DETECT_SEED)
        device = model.means.device
        batch = prepare_points(arr, config, generator).unsqueeze(0).to(device)
        trunks, scores, valid = model(batch)
        trunks, scores = trunks[0][valid[0]], scores[0][valid[0]]
        keep = bev_nms(trunks, scores, config.nms_iou, min_side_m=config.nms_min_side_m,
                       max_keep=config.max_detections)  # fmt: skip
        trunks, scores = trunks[keep].double().cpu(), scores[keep].double().cpu()
        good = scores >= config.score_threshold
        return tuple(
            TreeDetection(row[0], row[1], row[2], row[3], row[4], s)
            for row, s in zip(trunks[good].tolist(), scores[good].tolist(), strict=True)
        )


FAMILY = PointRCNNFamily()
