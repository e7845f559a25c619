"""The frozen hyperparameters of the tree PointRCNN (:class:`PointRCNNConfig`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

__all__ = ["PointRCNNConfig", "config_from_dict"]


@dataclass(frozen=True)
class PointRCNNConfig:
    """Hyperparameters of the two-stage tree detector (defaults: small, for CPU training).

    Trees are upright trunks: boxes have no heading (yaw is always 0), so there is no heading bin
    or residual anywhere, unlike PointRCNN's cars.

    Parameters
    ----------
    num_points : int, default=4096
        Points per frame fed to the network (frames are sampled down, or repeated up, to it).
    max_range_m : float, default=15.0
        Points farther than this horizontally from the camera are dropped before sampling, metres.
    use_intensity : bool, default=False
        Feed the export's intensity column as a point feature.
    sa_npoints : tuple of int, default=(1024, 256, 64, 16)
        Centres of each set abstraction level.
    sa_radii_m : tuple of float, default=(0.3, 0.6, 1.2, 2.4)
        Ball query radius of each level, metres.
    sa_nsamples : tuple of int, default=(16, 16, 16, 16)
        Neighbours per centre of each level.
    sa_mlps : tuple of tuples of int, default=((16, 32), (32, 64), (64, 96), (96, 128))
        Shared MLP widths of each level.
    fp_mlps : tuple of tuples of int, default=((64, 64), (64, 64), (96, 96), (128, 128))
        Widths of the feature propagation ending at each level (index 0 ends at the points).
    foreground_enlarge_m : float, default=0.2
        Points inside a label's box grown by this much on every side but outside the box itself
        are ignored by the segmentation loss (uncertain borders), metres.
    focal_alpha : float, default=0.25
        Focal loss weight of the foreground class, in (0, 1).
    focal_gamma : float, default=2.0
        Focal loss focusing exponent, >= 0.
    loc_scope_m : float, default=1.0
        Stage 1 searches a tree's centre within this distance (along x and along y) of the point
        that proposes it, metres.
    loc_bin_m : float, default=0.2
        Bin size of the x and y centre bins, metres (``2 * loc_scope_m / loc_bin_m`` bins).
    rpn_score_threshold : float, default=0.3
        Points with a lower foreground probability propose no box.
    proposal_cell_m : float, default=0.1
        Of the boxes proposed with centres in one BEV cell of this size, only the best-scoring
        one is kept before NMS, metres.
    rpn_pre_nms : int, default=512
        Highest-scoring of those boxes that enter stage 1 NMS.
    rpn_post_nms : int, default=32
        Proposals kept after stage 1 NMS (per frame).
    nms_iou : float, default=0.1
        BEV IoU above which the lower-scoring box is suppressed (stage 1 and final).
    nms_min_side_m : float, default=0.5
        For NMS, trunk squares are at least this wide, so near-duplicates of thin trunks overlap.
    roi_enlarge_m : float, default=0.4
        Stage 2 pools the points within a proposal's box grown by this on every side, metres.
    roi_points : int, default=128
        Points pooled per proposal.
    rcnn_rois_per_frame : int, default=32
        Proposals per frame that stage 2 trains on (jittered labels, stage 1 proposals, random).
    rcnn_gt_jitter_per_tree : int, default=4
        Jittered copies of each label among the training proposals.
    rcnn_pos_distance_m : float, default=0.25
        Stage 2 confidence target: a proposal whose BEV centre lies within this of a label's
        centre is a tree (target 1) ...
    rcnn_neg_distance_m : float, default=0.5
        ... and one farther than this from every label is background (target 0); those between
        are ignored by the confidence loss. Metres.
    rcnn_reg_distance_m : float, default=0.5
        Proposals within this of a label's centre are trained to refine onto it, metres.
    rcnn_widths : tuple of int, default=(64, 64)
        Shared MLP of stage 2 on the pooled points (after merging local and backbone features).
    rcnn_fc : int, default=64
        Width of stage 2's fully connected layer.
    score_threshold : float, default=0.5
        Detections with a lower final confidence are dropped.
    max_detections : int, default=50
        Most detections returned per frame.
    """

    num_points: int = 4096
    max_range_m: float = 15.0
    use_intensity: bool = False
    sa_npoints: tuple[int, ...] = (1024, 256, 64, 16)
    sa_radii_m: tuple[float, ...] = (0.3, 0.6, 1.2, 2.4)
    sa_nsamples: tuple[int, ...] = (16, 16, 16, 16)
    sa_mlps: tuple[tuple[int, ...], ...] = ((16, 32), (32, 64), (64, 96), (96, 128))
    fp_mlps: tuple[tuple[int, ...], ...] = ((64, 64), (64, 64), (96, 96), (128, 128))
    foreground_enlarge_m: float = 0.2
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    loc_scope_m: float = 1.0
    loc_bin_m: float = 0.2
    rpn_score_threshold: float = 0.3
    proposal_cell_m: float = 0.1
    rpn_pre_nms: int = 512
    rpn_post_nms: int = 32
    nms_iou: float = 0.1
    nms_min_side_m: float = 0.5
    roi_enlarge_m: float = 0.4
    roi_points: int = 128
    rcnn_rois_per_frame: int = 32
    rcnn_gt_jitter_per_tree: int = 4
    rcnn_pos_distance_m: float = 0.25
    rcnn_neg_distance_m: float = 0.5
    rcnn_reg_distance_m: float = 0.5
    rcnn_widths: tuple[int, ...] = (64, 64)
    rcnn_fc: int = 64
    score_threshold: float = 0.5
    max_detections: int = 50

    def __post_init__(self) -> None:
        def fail(message: str) -> None:
            raise ValueError(f"PointRCNNConfig: {message}")

        for name in ("num_points", "rpn_pre_nms", "rpn_post_nms", "roi_points", "rcnn_fc",
                     "rcnn_rois_per_frame", "max_detections"):  # fmt: skip
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                fail(f"{name} must be an integer >= 1, got {value!r}")
        if not (
            isinstance(self.rcnn_gt_jitter_per_tree, int) and self.rcnn_gt_jitter_per_tree >= 0
        ):
            fail(
                f"rcnn_gt_jitter_per_tree must be an integer >= 0, got {self.rcnn_gt_jitter_per_tree!r}"
            )
        for name in ("max_range_m", "loc_scope_m", "loc_bin_m", "roi_enlarge_m", "nms_min_side_m",
                     "proposal_cell_m",
                     "rcnn_pos_distance_m", "rcnn_neg_distance_m", "rcnn_reg_distance_m"):  # fmt: skip
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                fail(f"{name} must be a number > 0 (metres), got {value!r}")
        if not (math.isfinite(self.foreground_enlarge_m) and self.foreground_enlarge_m >= 0):
            fail(f"foreground_enlarge_m must be >= 0, got {self.foreground_enlarge_m!r}")
        if not 0 < self.focal_alpha < 1:
            fail(f"focal_alpha must be in (0, 1), got {self.focal_alpha!r}")
        if not self.focal_gamma >= 0:
            fail(f"focal_gamma must be >= 0, got {self.focal_gamma!r}")
        for name in ("rpn_score_threshold", "score_threshold", "nms_iou"):
            value = getattr(self, name)
            if not 0 <= value <= 1:
                fail(f"{name} must be in [0, 1], got {value!r}")
        if self.loc_bin_m > 2 * self.loc_scope_m:
            fail("loc_bin_m must be at most 2 * loc_scope_m")
        if not self.rcnn_pos_distance_m <= self.rcnn_neg_distance_m:
            fail("rcnn_pos_distance_m must be <= rcnn_neg_distance_m")
        levels = len(self.sa_npoints)
        if levels < 1:
            fail("at least one set abstraction level is needed")
        for name in ("sa_radii_m", "sa_nsamples", "sa_mlps", "fp_mlps"):
            if len(getattr(self, name)) != levels:
                fail(f"{name} needs {levels} entries (one per level of sa_npoints)")
        if any(not isinstance(n, int) or n < 1 for n in (*self.sa_npoints, *self.sa_nsamples)):
            fail("sa_npoints and sa_nsamples must be integers >= 1")
        if any(not r > 0 for r in self.sa_radii_m):
            fail("sa_radii_m must be > 0")
        if list(self.sa_npoints) != sorted(self.sa_npoints, reverse=True):
            fail("sa_npoints must not increase from level to level")
        if self.sa_npoints[0] > self.num_points:
            fail("sa_npoints[0] must be <= num_points")
        for name in ("sa_mlps", "fp_mlps"):
            for widths in getattr(self, name):
                if len(widths) < 1 or any(not isinstance(w, int) or w < 1 for w in widths):
                    fail(f"{name} entries must be non-empty tuples of integers >= 1")
        if len(self.rcnn_widths) < 1 or any(w < 1 for w in self.rcnn_widths):
            fail("rcnn_widths must be a non-empty tuple of integers >= 1")

    @property
    def loc_bins(self) -> int:
        """Number of x (and of y) centre bins of stage 1."""
        return max(1, round(2 * self.loc_scope_m / self.loc_bin_m))

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (tuples become lists)."""
        return asdict(self)


def _tupled(value: Any) -> Any:
    if isinstance(value, list | tuple):
        return tuple(_tupled(v) for v in value)
    return value


def config_from_dict(values: Mapping[str, Any]) -> PointRCNNConfig:
    """Rebuild a config from :meth:`PointRCNNConfig.as_dict` output (lists accepted for tuples).

    Raises
    ------
    ValueError
        On unknown keys or invalid values.
    """
    known = {f.name for f in fields(PointRCNNConfig)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"PointRCNNConfig: unknown keys {unknown}")
    return PointRCNNConfig(**{k: _tupled(v) for k, v in values.items()})
