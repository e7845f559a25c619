"""The textured stereo sensor: render a left and a right image, then match them with SGBM.

Both cameras of the rectified pair are ray cast with :class:`~pipeline.sim.raycast.RayCaster`.
The left camera is the reference (the pose); the right one is displaced by the baseline along
the camera's -y axis (to the right). Each hit is shaded by a procedural texture of the 3-D hit
point (:mod:`pipeline.sim.texture`: bark, foliage, leaf litter; a smooth sky gradient where
nothing is hit), so both views see the same surface pattern. Shading is Lambert with a fixed
sun plus ambient (no shadows); Gaussian image noise is drawn independently for each view.

Depth then comes from :func:`~pipeline.io.formats.stereo.disparity_sgbm` on the pair, so the points
carry genuine matching artefacts: edges smeared into the background, holes, pixel locking and
noise growing with range. A texture confidence filter (as in stereo camera SDKs) removes the
disparities that semi-global matching propagates into textureless regions such as the sky.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from pipeline.io.formats.stereo import StereoParams, disparity_sgbm, disparity_to_points
from pipeline.io.sequence.folder import Frame
from pipeline.sim.camera import CameraIntrinsics, pixel_rays
from pipeline.sim.raycast import RayCaster, RayHits
from pipeline.sim.scene import Scene
from pipeline.sim.sensor import SimFrame
from pipeline.sim.texture import bark_albedo, foliage_albedo, litter_albedo, sky_rgb

__all__ = [
    "StereoFrameSimulator",
    "StereoRenderConfig",
    "StereoRenderer",
    "StereoSimFrame",
    "default_stereo_params",
    "right_camera_pose",
]

_MIN_COS = 0.25  # footprint widening on oblique surfaces is capped at 4x


@dataclass(frozen=True)
class StereoRenderConfig:
    """Appearance of the rendered images.

    Parameters
    ----------
    image_noise_sigma : float, default=2.0
        Standard deviation of the Gaussian image noise, grey levels, >= 0.
    sun_azimuth_deg, sun_elevation_deg : float, default=35.0, 50.0
        Direction towards the sun in the world frame (azimuth counter-clockwise from +x).
    ambient : float, default=0.45
        Ambient share of the illumination, in [0, 1]; the sun gives ``1 - ambient`` at normal
        incidence.
    exposure : float, default=1.3
        Overall gain, > 0.
    texture_seed : int, default=0
        Seed of the texture lattice (fixed for a scene, so every frame sees the same surfaces).
    """

    image_noise_sigma: float = 2.0
    sun_azimuth_deg: float = 35.0
    sun_elevation_deg: float = 50.0
    ambient: float = 0.45
    exposure: float = 1.3
    texture_seed: int = 0

    def __post_init__(self) -> None:
        values = (self.image_noise_sigma, self.sun_azimuth_deg, self.sun_elevation_deg)
        if not all(math.isfinite(v) for v in (*values, self.ambient, self.exposure)):
            raise ValueError("StereoRenderConfig: values must be finite")
        if self.image_noise_sigma < 0:
            raise ValueError("StereoRenderConfig: image_noise_sigma must be >= 0")
        if not 0 <= self.ambient <= 1:
            raise ValueError(f"StereoRenderConfig: ambient must be in [0, 1], got {self.ambient}")
        if self.exposure <= 0:
            raise ValueError(f"StereoRenderConfig: exposure must be > 0, got {self.exposure}")
        seed = self.texture_seed
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(
                f"StereoRenderConfig: texture_seed must be an integer >= 0, got {seed!r}"
            )

    @property
    def sun(self) -> npt.NDArray[np.float32]:
        """Unit vector towards the sun, world frame."""
        az, el = math.radians(self.sun_azimuth_deg), math.radians(self.sun_elevation_deg)
        return np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)], np.float32
        )


def default_stereo_params(
    intrinsics: CameraIntrinsics, *, min_depth_m: float = 0.5, max_depth_m: float | None = 20.0
) -> StereoParams:
    """SGBM parameters for a camera: a disparity range reaching down to ``min_depth_m``.

    ``num_disparities`` is ``fx * baseline / min_depth_m`` rounded up to a multiple of 16
    (128 at 1280 x 720, 32 at 320 x 180), at most half the image width; other fields are the
    :class:`~pipeline.io.formats.stereo.StereoParams` defaults.
    """
    if not (math.isfinite(min_depth_m) and min_depth_m > 0):
        raise ValueError(f"min_depth_m must be > 0, got {min_depth_m!r}")
    needed = math.ceil(intrinsics.focal_baseline_px_m / min_depth_m / 16.0) * 16
    cap = max(16, (intrinsics.width_px // 2) // 16 * 16)
    return StereoParams(num_disparities=min(max(needed, 16), cap), max_depth_m=max_depth_m)


def right_camera_pose(pose_c2w: npt.ArrayLike, baseline_m: float) -> npt.NDArray[np.float64]:
    """Pose of the right camera: the left pose moved by ``baseline_m`` along its -y axis."""
    pose = np.array(pose_c2w, dtype=np.float64)
    if pose.shape != (4, 4):
        raise ValueError(f"pose_c2w must have shape (4, 4), got {pose.shape}")
    pose[:3, 3] -= baseline_m * pose[:3, 1]
    return pose


def _rows_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


def _unit(v: np.ndarray) -> np.ndarray:
    norm = np.sqrt(_rows_dot(v, v))[:, None]
    return v / np.maximum(norm, np.asarray(1e-12, dtype=v.dtype))


def _block_std(image: npt.NDArray[np.uint8], block: int) -> npt.NDArray[np.float32]:
    """Standard deviation of the grey image in the ``block x block`` window of each pixel."""
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    mean = cv2.boxFilter(grey, -1, (block, block), borderType=cv2.BORDER_REFLECT)
    mean_sq = cv2.boxFilter(grey * grey, -1, (block, block), borderType=cv2.BORDER_REFLECT)
    return np.sqrt(np.maximum(mean_sq - mean * mean, 0)).astype(np.float32)


class StereoRenderer:
    """Ray casts and shades views of a scene (see the module docstring).

    Parameters
    ----------
    scene : Scene
        What to render.
    intrinsics : CameraIntrinsics
        Camera of both views.
    config : StereoRenderConfig, optional
        Appearance.
    cast_range_m : float, default=30.0
        Ray casting range; farther surfaces show as sky or haze.
    """

    def __init__(
        self,
        scene: Scene,
        intrinsics: CameraIntrinsics,
        config: StereoRenderConfig | None = None,
        *,
        cast_range_m: float = 30.0,
    ) -> None:
        self.scene = scene
        self.intrinsics = intrinsics
        self.config = StereoRenderConfig() if config is None else config
        self.caster = RayCaster(scene, intrinsics, cast_range_m=cast_range_m)
        self._rays = pixel_rays(intrinsics)
        cones, ells = scene.cones, scene.ellipsoids
        ref = np.where(np.abs(cones.axis[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
        e1 = _unit(np.cross(cones.axis, ref)) if len(cones) else np.zeros((0, 3))
        f32 = np.float32
        # Per-primitive float32 copies: shading runs in float32 (hit points are world metres).
        self._cone_start = cones.start.astype(f32)
        self._cone_axis = cones.axis.astype(f32)
        self._cone_e1 = e1.astype(f32)
        self._cone_e2 = np.cross(cones.axis, e1).astype(f32)
        taper = (cones.radius_end_m - cones.radius_start_m) / cones.length_m  # dr / ds
        self._cone_taper = taper.astype(f32)
        self._ell_center = ells.center.astype(f32)
        self._ell_inv_sq = (1.0 / ells.radii_m**2).astype(f32)

    def shade(self, pose_c2w: npt.ArrayLike, hits: RayHits) -> npt.NDArray[np.float32]:
        """Noise-free RGB image (H, W, 3), float32 grey levels, of ``hits`` cast from the pose."""
        pose = np.asarray(pose_c2w, dtype=np.float64)
        dirs = (self._rays @ pose[:3, :3].T.astype(np.float32)).reshape(-1, 3)
        surface = hits.surface.ravel()
        hit = surface >= 0
        image = np.empty(dirs.shape, dtype=np.float32)
        image[~hit] = sky_rgb(dirs[~hit])
        if hit.any():
            depth = hits.depth_m.ravel()[hit]
            image[hit] = self._shade_hits(pose[:3, 3], dirs[hit], depth, surface[hit])
        return image.reshape(*hits.surface.shape, 3)

    def _ground_normals(self, points: np.ndarray) -> np.ndarray:
        """Upward (unnormalised) normals of the height field at world points (N, 3)."""
        ground = self.scene.ground
        x, y = points[:, 0], points[:, 1]
        hx = np.full(len(points), ground.gradient[0])
        hy = np.full(len(points), ground.gradient[1])
        waves = zip(
            ground.wave_vectors_rad_per_m, ground.phases_rad, ground.amplitudes_m, strict=True
        )
        for (kx, ky), phase, amp in waves:
            slope = amp * np.cos(kx * x + ky * y + phase)
            hx, hy = hx + kx * slope, hy + ky * slope
        return np.column_stack([-hx, -hy, np.ones(len(points))]).astype(np.float32)

    def _cone_frame(self, points: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cone-local coordinates ``(e1, e2, along axis)`` and outward normals of cone hits."""
        q = points - self._cone_start[index]
        axis = self._cone_axis[index]
        along = _rows_dot(q, axis)
        local = np.column_stack(
            [_rows_dot(q, self._cone_e1[index]), _rows_dot(q, self._cone_e2[index]), along]
        )
        radial = _unit(q - along[:, None] * axis)
        return local, radial - self._cone_taper[index][:, None] * axis

    def _shade_hits(
        self, origin: np.ndarray, dirs: np.ndarray, depth: np.ndarray, surface: np.ndarray
    ) -> np.ndarray:
        points = origin.astype(np.float32) + depth[:, None] * dirs  # float32, metres
        n_cones = len(self.scene.cones)
        g = np.flatnonzero(surface == 0)
        c = np.flatnonzero((surface >= 1) & (surface <= n_cones))
        e = np.flatnonzero(surface > n_cones)
        normals = np.zeros_like(points)
        normals[g] = self._ground_normals(points[g])
        cone_local, normals[c] = self._cone_frame(points[c], surface[c] - 1)
        j = surface[e] - 1 - n_cones
        normals[e] = (points[e] - self._ell_center[j]) * self._ell_inv_sq[j]
        normals = _unit(normals)
        cos_view = _rows_dot(normals, _unit(dirs))
        normals[cos_view > 0] *= -1.0  # face the camera
        footprint = depth / np.float32(self.intrinsics.fx_px)
        footprint /= np.maximum(np.abs(cos_view), np.float32(_MIN_COS))

        base = self.caster.color_lut[surface + 1].astype(np.float32) / np.float32(255.0)
        albedo = np.empty_like(base)
        seed = self.config.texture_seed
        albedo[g] = litter_albedo(points[g], footprint[g], base[g], seed)
        albedo[c] = bark_albedo(cone_local, footprint[c], base[c], seed)
        albedo[e] = foliage_albedo(points[e], footprint[e], base[e], seed)

        cfg = self.config
        lambert = np.clip(normals @ cfg.sun, 0, None)
        light = np.float32(cfg.ambient) + np.float32(1.0 - cfg.ambient) * lambert
        return albedo * (np.float32(255.0 * cfg.exposure) * light)[:, None]

    def render_view(self, pose_c2w: npt.ArrayLike) -> tuple[npt.NDArray[np.float32], RayHits]:
        """Noise-free image (H, W, 3) float32 RGB and the ray hits of one view."""
        hits = self.caster.cast(pose_c2w)
        return self.shade(pose_c2w, hits), hits

    def render_pair(
        self, pose_c2w: npt.ArrayLike, rng: np.random.Generator
    ) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8], RayHits]:
        """Left and right 8-bit RGB images (with image noise) and the left ray hits."""
        left, hits = self.render_view(pose_c2w)
        right, _ = self.render_view(right_camera_pose(pose_c2w, self.intrinsics.baseline_m))
        sigma = np.float32(self.config.image_noise_sigma)
        out = []
        for image in (left, right):
            if sigma > 0:
                image = image + sigma * rng.standard_normal(image.shape, dtype=np.float32)
            out.append(np.clip(np.rint(image), 0, 255).astype(np.uint8))
        return out[0], out[1], hits


@dataclass(frozen=True, eq=False)
class StereoSimFrame:
    """A frame of the textured stereo sensor.

    Parameters
    ----------
    frame : SimFrame
        Points from SGBM, ``colors`` = the left image, labels and true depth of the left view;
        ``flying`` marks measured pixels whose disparity is more than 1 px off the truth (gross
        matching errors, edge smear included).
    left, right : ndarray of shape (H, W, 3), uint8
        The rectified RGB pair.
    disparity : ndarray of shape (H, W), float32
        SGBM disparity, pixels (``u_right = u_left - d``); NaN where there is no match or too
        little texture.
    """

    frame: SimFrame
    left: npt.NDArray[np.uint8]
    right: npt.NDArray[np.uint8]
    disparity: npt.NDArray[np.float32]

    def to_frame(self, *, colors: bool = True, labels: bool = True) -> Frame:
        """The sequence-folder record, as :meth:`SimFrame.to_frame`."""
        return self.frame.to_frame(colors=colors, labels=labels)


class StereoFrameSimulator:
    """Renders frames with the textured stereo sensor (render pair, SGBM, organized points).

    Parameters
    ----------
    scene : Scene
        What to observe.
    intrinsics : CameraIntrinsics
        Camera of both views.
    params : StereoParams, optional
        Matcher; default :func:`default_stereo_params` of ``intrinsics``.
    render_config : StereoRenderConfig, optional
        Appearance.
    texture_threshold : float, default=3.0
        Texture confidence filter, as in stereo camera SDKs: disparities where the standard
        deviation of the left grey image inside the matching block is below this (grey levels)
        are discarded. Semi-global matching propagates disparities from textured edges deep
        into textureless regions such as the sky; this removes them. 0 disables the filter.
    cast_range_m : float, default=30.0
        Ray casting range, metres.
    """

    def __init__(
        self,
        scene: Scene,
        intrinsics: CameraIntrinsics,
        params: StereoParams | None = None,
        *,
        render_config: StereoRenderConfig | None = None,
        texture_threshold: float = 3.0,
        cast_range_m: float = 30.0,
    ) -> None:
        if not (math.isfinite(texture_threshold) and texture_threshold >= 0):
            raise ValueError(f"texture_threshold must be >= 0, got {texture_threshold!r}")
        params = default_stereo_params(intrinsics) if params is None else params
        if params.min_disparity + params.num_disparities >= intrinsics.width_px:
            raise ValueError(
                f"stereo disparity range {params.min_disparity} + {params.num_disparities} px "
                f"must be below the image width {intrinsics.width_px} px"
            )
        self.scene = scene
        self.intrinsics = intrinsics
        self.params = params
        self.texture_threshold = float(texture_threshold)
        self.renderer = StereoRenderer(scene, intrinsics, render_config, cast_range_m=cast_range_m)
        self._calibration = intrinsics.to_calibration()

    def render(self, pose_c2w: npt.ArrayLike, rng: np.random.Generator) -> StereoSimFrame:
        """Simulate the frame seen from ``pose_c2w`` (4 x 4 camera-to-world, left camera)."""
        left, right, hits = self.renderer.render_pair(pose_c2w, rng)
        disparity = disparity_sgbm(left, right, self.params)
        if self.texture_threshold > 0:
            weak = _block_std(left, self.params.block_size) < self.texture_threshold
            disparity[weak] = np.nan
        points = disparity_to_points(
            disparity,
            self._calibration,
            min_disparity_px=self.params.min_disparity_px,
            max_depth_m=self.params.max_depth_m,
        )
        with np.errstate(divide="ignore"):
            true_disparity = np.float32(self.intrinsics.focal_baseline_px_m) / hits.depth_m
        measured = np.isfinite(points[..., 0])
        gross = measured & ~(np.abs(disparity - true_disparity) <= 1.0)
        caster = self.renderer.caster
        lut_index = hits.surface + 1
        frame = SimFrame(
            depth_true_m=hits.depth_m,
            points=points,
            colors=left,
            instance=caster.instance_lut[lut_index],
            semantic=caster.semantic_lut[lut_index],
            flying=gross,
        )
        return StereoSimFrame(frame, left, right, disparity)
