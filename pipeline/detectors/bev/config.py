"""Hyperparameters of the BEV detector (:mod:`pipeline.detectors.bev`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

__all__ = ["OUTPUT_STRIDE", "BevConfig"]

#: Input cells per output cell along each axis (the network halves the grid once before its heads).
OUTPUT_STRIDE = 2


@dataclass(frozen=True)
class BevConfig:
    """The grid, the network and the decoding of the BEV detector.

    The grid covers ``x`` (forward) in ``[x_min_m, x_max_m)`` and ``y`` (left) in
    ``[-y_half_width_m, y_half_width_m)`` with square cells of ``cell_m``; its ``(H, W)`` =
    ``(nx, ny)`` cells must both be multiples of 4 (two stride-2 stages). Heads run on the grid
    halved (:data:`OUTPUT_STRIDE`), i.e. cells of ``2 * cell_m``.

    Parameters
    ----------
    x_min_m, x_max_m : float, default=0.0, 15.2
        Forward extent of the grid (m).
    y_half_width_m : float, default=11.2
        Half the lateral extent (m).
    cell_m : float, default=0.1
        Input cell size (m), > 0.
    z_min_m, z_max_m : float, default=-3.0, 5.0
        Points outside this height band (m, camera frame) are ignored; heights are normalised by
        it.
    channels : tuple of 3 int, default=(16, 32, 64)
        Widths of the full-, half- and quarter-resolution stages.
    sigma_min_cells : float, default=0.8
        Smallest standard deviation of a Gaussian heatmap target (output cells); a trunk's is
        ``max(sigma_min_cells, diameter / (2 * output cell))``.
    focal_alpha, focal_beta : float, default=2.0, 4.0
        Exponents of the CenterNet focal loss (hard examples, down-weighting near centres).
    offset_weight, size_weight : float, default=1.0, 1.0
        Weights of the sub-cell offset and of the size (diameter, height, z bottom) L1 losses.
    score_threshold : float, default=0.1
        Smallest heatmap peak decoded as a tree, in (0, 1). Training calibrates a higher
        threshold on the validation frames, which a loaded model applies on top
        (:func:`pipeline.detectors.training.metrics.calibrate_score_threshold`).
    max_detections : int, default=100
        Most trees reported per frame.
    use_intensity : bool, default=False
        Feed the intensity column to the network. A stereo frame's intensity is the grey level
        of its colours, which a dense frame handed to ``detect`` without colours lacks; off,
        the intensity channel is 0 in training and inference alike.
    """

    x_min_m: float = 0.0
    x_max_m: float = 15.2
    y_half_width_m: float = 11.2
    cell_m: float = 0.1
    z_min_m: float = -3.0
    z_max_m: float = 5.0
    channels: tuple[int, int, int] = (16, 32, 64)
    sigma_min_cells: float = 0.8
    focal_alpha: float = 2.0
    focal_beta: float = 4.0
    offset_weight: float = 1.0
    size_weight: float = 1.0
    score_threshold: float = 0.1
    max_detections: int = 100
    use_intensity: bool = False

    def __post_init__(self) -> None:
        floats = (
            "x_min_m", "x_max_m", "y_half_width_m", "cell_m", "z_min_m", "z_max_m",
            "sigma_min_cells", "focal_alpha", "focal_beta", "offset_weight", "size_weight",
            "score_threshold",
        )  # fmt: skip
        for name in floats:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value)):
                raise ValueError(f"BevConfig: {name} must be a finite number, got {value!r}")
        if self.cell_m <= 0 or self.y_half_width_m <= 0:
            raise ValueError("BevConfig: cell_m and y_half_width_m must be > 0")
        if self.x_max_m <= self.x_min_m or self.z_max_m <= self.z_min_m:
            raise ValueError("BevConfig: x_max_m must exceed x_min_m and z_max_m z_min_m")
        for name, n in (("x", self._cells(self.x_max_m - self.x_min_m)),
                        ("y", self._cells(2 * self.y_half_width_m))):  # fmt: skip
            if n is None or n % 4:
                raise ValueError(
                    f"BevConfig: the {name} extent must be a whole multiple of 4 cells of "
                    f"{self.cell_m} m"
                )
        chans = tuple(self.channels)
        if len(chans) != 3 or not all(isinstance(c, int) and c >= 1 for c in chans):
            raise ValueError(f"BevConfig: channels must be 3 integers >= 1, got {chans}")
        object.__setattr__(self, "channels", chans)
        if self.sigma_min_cells <= 0 or min(self.offset_weight, self.size_weight) < 0:
            raise ValueError("BevConfig: sigma_min_cells must be > 0 and loss weights >= 0")
        if not 0.0 < self.score_threshold < 1.0:
            raise ValueError(
                f"BevConfig: score_threshold must be in (0, 1), got {self.score_threshold}"
            )
        if not isinstance(self.use_intensity, bool):
            raise ValueError("BevConfig: use_intensity must be a bool")
        if not isinstance(self.max_detections, int) or self.max_detections < 1:
            raise ValueError("BevConfig: max_detections must be an integer >= 1")

    def _cells(self, extent_m: float) -> int | None:
        n = extent_m / self.cell_m
        return round(n) if abs(n - round(n)) < 1e-6 else None

    @property
    def grid_shape(self) -> tuple[int, int]:
        """Input grid ``(H, W)``: cells along x, cells along y."""
        return (
            round((self.x_max_m - self.x_min_m) / self.cell_m),
            round(2 * self.y_half_width_m / self.cell_m),
        )

    @property
    def output_shape(self) -> tuple[int, int]:
        """Head grid ``(H / 2, W / 2)``."""
        h, w = self.grid_shape
        return h // OUTPUT_STRIDE, w // OUTPUT_STRIDE

    @property
    def output_cell_m(self) -> float:
        return self.cell_m * OUTPUT_STRIDE

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["channels"] = list(self.channels)
        return out

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> BevConfig:
        """Inverse of :meth:`as_dict`; ``ValueError`` on unknown keys or invalid values."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"BevConfig: unknown keys {unknown}")
        kwargs = dict(values)
        if "channels" in kwargs:
            kwargs["channels"] = tuple(kwargs["channels"])
        return cls(**kwargs)
