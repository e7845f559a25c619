"""Seeded augmentation of labelled frames: points and trees move together.

Each transform is applied to the frame's (N, 4) points and to its trunks in the same way, in this
order: mirror (``y -> -y``), rotation about the camera's z axis, uniform scale about the camera
(positions, diameters and heights; ``z_bottom`` scales too, as the camera is the origin), point
dropout, and range-dependent noise (Gaussian on x y z with a standard deviation of
``noise_m_per_m2 * r**2`` at horizontal range ``r``: stereo depth error grows with the square of
the range). Intensity is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.detectors.base import TreeDetection
from pipeline.detectors.family import TrainingFrame

__all__ = ["AugmentConfig", "augment_frame"]


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation parameters (all off with :meth:`none`).

    Parameters
    ----------
    mirror_probability : float, default=0.5
        Probability of mirroring a frame left-right (``y -> -y``), in [0, 1].
    max_rotation_deg : float, default=10.0
        Rotation about z drawn uniformly from ``[-max, max]`` (deg), in [0, 180].
    scale_range : tuple of float, default=(0.95, 1.05)
        Uniform scale factor range, ``0 < lo <= hi``.
    max_dropout : float, default=0.2
        Fraction of points dropped, drawn uniformly from ``[0, max_dropout]``, in [0, 1).
    noise_m_per_m2 : float, default=0.0005
        Range-dependent noise coefficient (m per m^2; 0.05 m at 10 m), >= 0.
    """

    mirror_probability: float = 0.5
    max_rotation_deg: float = 10.0
    scale_range: tuple[float, float] = (0.95, 1.05)
    max_dropout: float = 0.2
    noise_m_per_m2: float = 0.0005

    def __post_init__(self) -> None:
        checks = (
            (0.0 <= self.mirror_probability <= 1.0, "mirror_probability must be in [0, 1]"),
            (0.0 <= self.max_rotation_deg <= 180.0, "max_rotation_deg must be in [0, 180]"),
            (len(self.scale_range) == 2, "scale_range must be (lo, hi)"),
            (0.0 <= self.max_dropout < 1.0, "max_dropout must be in [0, 1)"),
            (
                math.isfinite(self.noise_m_per_m2) and self.noise_m_per_m2 >= 0.0,
                "noise_m_per_m2 must be >= 0",
            ),
        )
        for ok, message in checks:
            if not ok:
                raise ValueError(f"AugmentConfig: {message}")
        lo, hi = (float(v) for v in self.scale_range)
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
            raise ValueError(f"AugmentConfig: scale_range must satisfy 0 < lo <= hi, got {lo, hi}")
        object.__setattr__(self, "scale_range", (lo, hi))

    @classmethod
    def none(cls) -> AugmentConfig:
        """No augmentation at all (the identity)."""
        return cls(0.0, 0.0, (1.0, 1.0), 0.0, 0.0)


def augment_frame(
    frame: TrainingFrame, config: AugmentConfig, rng: np.random.Generator
) -> TrainingFrame:
    """One augmented copy of ``frame`` (module docstring); ``rng`` supplies every draw."""
    pts = frame.points.astype(np.float64, copy=True)
    trees = np.array(
        [[t.x_m, t.y_m, t.z_bottom_m, t.diameter_m, t.height_m] for t in frame.trees]
    ).reshape(-1, 5)
    if rng.random() < config.mirror_probability:
        pts[:, 1] *= -1.0
        trees[:, 1] *= -1.0
    angle = math.radians(rng.uniform(-config.max_rotation_deg, config.max_rotation_deg))
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    pts[:, :2] = pts[:, :2] @ rot.T
    trees[:, :2] = trees[:, :2] @ rot.T
    scale = rng.uniform(*config.scale_range)
    pts[:, :3] *= scale
    trees *= scale
    if config.max_dropout > 0 and len(pts):
        keep = rng.random(len(pts)) >= rng.uniform(0.0, config.max_dropout)
        pts = pts[keep]
    if config.noise_m_per_m2 > 0 and len(pts):
        sigma = config.noise_m_per_m2 * (pts[:, 0] ** 2 + pts[:, 1] ** 2)
        pts[:, :3] += rng.standard_normal((len(pts), 3)) * sigma[:, None]
    out = tuple(
        TreeDetection(float(x), float(y), float(z), float(d), float(h)) for x, y, z, d, h in trees
    )
    return TrainingFrame(frame.sequence, frame.frame_id, pts.astype(np.float32), out)
