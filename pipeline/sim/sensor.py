"""The analytic stereo sensor: ray-cast truth, stereo noise, organized point cloud, labels."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.io.sequence.folder import Frame
from pipeline.sim.camera import CameraIntrinsics, pixel_rays
from pipeline.sim.noise import StereoNoiseConfig, apply_stereo_noise
from pipeline.sim.raycast import RayCaster
from pipeline.sim.scene import Scene

_TEXTURE_CONTRAST = 0.12


@dataclass(frozen=True, eq=False)
class SimFrame:
    """One simulated frame (all arrays H x W, image layout).

    Parameters
    ----------
    depth_true_m : ndarray of shape (H, W), float32
        Noise-free depth (forward coordinate), metres; ``inf`` where no surface.
    points : ndarray of shape (H, W, 3), float32
        Measured points in the camera frame (x forward, y left, z up), metres; NaN where no
        depth (sky, beyond ``max_range_m``, dropouts).
    colors : ndarray of shape (H, W, 3), uint8
        RGB of the surface seen in each pixel (sky colour where there is none).
    instance : ndarray of shape (H, W), int32
        Tree id of the trunk or branch in the pixel, -1 otherwise.
    semantic : ndarray of shape (H, W), uint8
        ``SurfaceClass`` of the pixel.
    flying : ndarray of shape (H, W), bool
        Pixels whose depth was mixed across an edge.
    """

    depth_true_m: npt.NDArray[np.float32]
    points: npt.NDArray[np.float32]
    colors: npt.NDArray[np.uint8]
    instance: npt.NDArray[np.int32]
    semantic: npt.NDArray[np.uint8]
    flying: npt.NDArray[np.bool_]

    def to_frame(self, *, colors: bool = True, labels: bool = True) -> Frame:
        """The sequence-folder record (optionally without colours or ground-truth labels)."""
        return Frame(
            points=self.points,
            colors=self.colors if colors else None,
            instance=self.instance if labels else None,
            semantic=self.semantic if labels else None,
        )


class FrameSimulator:
    """Renders frames of a scene with the analytic stereo sensor.

    Parameters
    ----------
    scene : Scene
        What to observe.
    intrinsics : CameraIntrinsics
        Camera.
    noise : StereoNoiseConfig
        Noise model.
    cast_range_m : float, optional
        Ray casting range; default ``1.5 * noise.max_range_m`` (background beyond the sensor
        range still matters for flying pixels).
    """

    def __init__(
        self,
        scene: Scene,
        intrinsics: CameraIntrinsics,
        noise: StereoNoiseConfig,
        *,
        cast_range_m: float | None = None,
    ) -> None:
        self.scene = scene
        self.intrinsics = intrinsics
        self.noise = noise
        cast = 1.5 * noise.max_range_m if cast_range_m is None else cast_range_m
        self.caster = RayCaster(scene, intrinsics, cast_range_m=cast)
        self._rays = pixel_rays(intrinsics)

    def render(self, pose_c2w: npt.ArrayLike, rng: np.random.Generator) -> SimFrame:
        """Simulate the frame seen from ``pose_c2w`` (4 x 4 camera-to-world)."""
        hits = self.caster.cast(pose_c2w)
        noisy = apply_stereo_noise(
            hits.depth_m, self.intrinsics.focal_baseline_px_m, self.noise, rng
        )
        points = (noisy.depth_m[..., None] * self._rays).astype(np.float32)
        lut_index = hits.surface + 1
        shade = 1.0 + _TEXTURE_CONTRAST * (2.0 * rng.random(lut_index.shape, np.float32) - 1.0)
        colors = np.clip(self.caster.color_lut[lut_index] * shade[..., None], 0, 255)
        return SimFrame(
            depth_true_m=hits.depth_m,
            points=points,
            colors=colors.astype(np.uint8),
            instance=self.caster.instance_lut[lut_index],
            semantic=self.caster.semantic_lut[lut_index],
            flying=noisy.flying,
        )
