"""Stereo depth noise: disparity-domain Gaussian noise and flying pixels at depth edges.

Model (per pixel, in this order):

1. True disparity ``d = fx * B / z`` (``0`` where there is no surface).
2. Flying pixels: where the disparities inside a ``(2 h + 1)^2`` window differ by more than
   ``edge_threshold_disparity_px`` the pixel is an edge pixel; block matching mixes the
   foreground and background there, so its disparity is replaced by
   ``d_min + u (d_max - d_min)``, ``u ~ U(0, 1)``, with ``d_min``/``d_max`` the window
   extremes. Trunks smear sideways into the background and sky pixels next to a trunk can
   receive depth.
3. Noise: ``d' = d + n``, ``n ~ N(0, sigma_disparity_px^2)`` (optionally spatially correlated
   by a Gaussian blur rescaled to keep the standard deviation). To first order the depth error
   is ``sigma_z = sigma_disparity_px * z^2 / (fx * B)``, i.e. it grows with ``z^2``.
4. ``z' = fx * B / d'``; NaN where there was no surface and no flying mix, where ``d' <= 0``,
   or where ``z'`` is outside ``[min_range_m, max_range_m]``; plus random dropouts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class StereoNoiseConfig:
    """Parameters of the stereo noise model (see the module docstring).

    Parameters
    ----------
    sigma_disparity_px : float, default=0.3
        Standard deviation of the disparity noise, pixels, >= 0.
    noise_correlation_px : float, default=0.0
        Gaussian blur sigma (pixels) of the noise field; 0 for independent pixels.
    flying_halfwidth_px : int, default=2
        Half width ``h`` of the matching window that mixes depths at edges, pixels;
        0 disables flying pixels.
    edge_threshold_disparity_px : float, default=1.0
        Disparity jump inside the window that makes a pixel an edge pixel, pixels, > 0.
    max_range_m : float, default=20.0
        No depth beyond this, metres.
    min_range_m : float, default=0.3
        No depth closer than this, metres.
    dropout_fraction : float, default=0.0
        Fraction of valid pixels randomly set to NaN, in [0, 1).
    """

    sigma_disparity_px: float = 0.3
    noise_correlation_px: float = 0.0
    flying_halfwidth_px: int = 2
    edge_threshold_disparity_px: float = 1.0
    max_range_m: float = 20.0
    min_range_m: float = 0.3
    dropout_fraction: float = 0.0

    def __post_init__(self) -> None:
        values = (
            self.sigma_disparity_px,
            self.noise_correlation_px,
            self.edge_threshold_disparity_px,
            self.max_range_m,
            self.min_range_m,
            self.dropout_fraction,
        )
        if not all(math.isfinite(v) for v in values):
            raise ValueError("StereoNoiseConfig: values must be finite")
        if self.sigma_disparity_px < 0 or self.noise_correlation_px < 0:
            raise ValueError(
                "StereoNoiseConfig: sigma_disparity_px and noise_correlation_px must be >= 0"
            )
        hw = self.flying_halfwidth_px
        if isinstance(hw, bool) or not isinstance(hw, int) or hw < 0:
            raise ValueError(
                f"StereoNoiseConfig: flying_halfwidth_px must be an integer >= 0, got {hw!r}"
            )
        if self.edge_threshold_disparity_px <= 0:
            raise ValueError("StereoNoiseConfig: edge_threshold_disparity_px must be > 0")
        if not 0 < self.min_range_m < self.max_range_m:
            raise ValueError(
                "StereoNoiseConfig: need 0 < min_range_m < max_range_m, got "
                f"{self.min_range_m}, {self.max_range_m}"
            )
        if not 0 <= self.dropout_fraction < 1:
            raise ValueError("StereoNoiseConfig: dropout_fraction must be in [0, 1)")


@dataclass(frozen=True, eq=False)
class NoisyDepth:
    """Output of ``apply_stereo_noise``.

    Parameters
    ----------
    depth_m : ndarray of shape (H, W), float32
        Measured depth (forward camera coordinate), metres, NaN where none.
    flying : ndarray of shape (H, W), bool
        Edge pixels whose disparity was mixed (flying pixels).
    """

    depth_m: npt.NDArray[np.float32]
    flying: npt.NDArray[np.bool_]


def _correlated_noise(
    rng: np.random.Generator, shape: tuple[int, int], sigma_blur_px: float
) -> npt.NDArray[np.float32]:
    """Unit-variance Gaussian noise, blurred by a Gaussian of ``sigma_blur_px`` when > 0."""
    noise = rng.standard_normal(shape, dtype=np.float32)
    if sigma_blur_px <= 0:
        return noise
    ksize = 2 * math.ceil(3.0 * sigma_blur_px) + 1
    kernel = cv2.getGaussianKernel(ksize, sigma_blur_px).astype(np.float64).ravel()
    blurred = cv2.sepFilter2D(noise, -1, kernel, kernel, borderType=cv2.BORDER_REFLECT)
    # Blurring white noise scales its standard deviation by sum(k^2) (separable kernel).
    return np.asarray(blurred / np.float32(np.sum(kernel**2)), dtype=np.float32)


def apply_stereo_noise(
    depth_true_m: npt.NDArray[np.float32],
    focal_baseline_px_m: float,
    config: StereoNoiseConfig,
    rng: np.random.Generator,
) -> NoisyDepth:
    """Turn true depth into a stereo measurement.

    Parameters
    ----------
    depth_true_m : ndarray of shape (H, W), float32
        True depth, metres; ``inf`` (or NaN) where there is no surface.
    focal_baseline_px_m : float
        ``fx * baseline`` (pixel-metres), > 0.
    config : StereoNoiseConfig
        Noise parameters.
    rng : numpy.random.Generator
        Source of randomness.

    Returns
    -------
    NoisyDepth
    """
    if focal_baseline_px_m <= 0:
        raise ValueError(f"focal_baseline_px_m must be > 0, got {focal_baseline_px_m}")
    depth = np.asarray(depth_true_m, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"depth_true_m must have shape (H, W), got {depth.shape}")
    fb = np.float32(focal_baseline_px_m)
    surface = np.isfinite(depth) & (depth > 0)
    with np.errstate(divide="ignore"):
        disparity = np.where(surface, fb / np.where(surface, depth, 1.0), 0.0).astype(np.float32)
    flying = np.zeros(depth.shape, dtype=bool)
    if config.flying_halfwidth_px > 0:
        size = 2 * config.flying_halfwidth_px + 1
        kernel = np.ones((size, size), dtype=np.uint8)
        d_max = cv2.dilate(disparity, kernel, borderType=cv2.BORDER_REPLICATE)
        d_min = cv2.erode(disparity, kernel, borderType=cv2.BORDER_REPLICATE)
        flying = (d_max - d_min) > config.edge_threshold_disparity_px
        mix = rng.random(depth.shape, dtype=np.float32)
        disparity = np.where(flying, d_min + mix * (d_max - d_min), disparity)
    valid = surface | flying
    if config.sigma_disparity_px > 0:
        noise = _correlated_noise(rng, depth.shape, config.noise_correlation_px)
        disparity = disparity + np.float32(config.sigma_disparity_px) * noise
    with np.errstate(divide="ignore", invalid="ignore"):
        measured = fb / disparity
    valid &= (disparity > 0) & (measured >= config.min_range_m) & (measured <= config.max_range_m)
    if config.dropout_fraction > 0:
        valid &= rng.random(depth.shape, dtype=np.float32) >= config.dropout_fraction
    out = np.where(valid, measured, np.float32(np.nan)).astype(np.float32)
    return NoisyDepth(out, flying)
