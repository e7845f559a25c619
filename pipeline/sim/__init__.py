"""Analytic forest simulator: procedural plots, a handheld stereo camera walk, ray-cast depth
with a stereo noise model (or textured stereo images matched by SGBM), and streaming generation
of sequence folders.

Typical use::

    from pipeline.sim import SimConfig, generate_sequence
    result = generate_sequence(Path("out/seq0"), SimConfig(seed=1, n_frames=600))
"""

from pipeline.sim.camera import CameraIntrinsics, pixel_rays, project_points, zed2_hd720
from pipeline.sim.drift import DriftConfig, drifted_poses
from pipeline.sim.generate import (
    SimConfig,
    SimResult,
    build_scene,
    build_simulator,
    build_trajectory,
    generate_sequence,
    render_camera_frame,
)
from pipeline.sim.ground import HeightField
from pipeline.sim.intersect import ray_cone_t, ray_ellipsoid_t, ray_heightfield_t
from pipeline.sim.noise import NoisyDepth, StereoNoiseConfig, apply_stereo_noise
from pipeline.sim.primitives import ConeSet, EllipsoidSet, SurfaceClass
from pipeline.sim.raycast import RayCaster, RayHits
from pipeline.sim.scene import BREAST_HEIGHT_M, Scene, Tree, generate_scene
from pipeline.sim.scene_config import SceneConfig
from pipeline.sim.sensor import FrameSimulator, SimFrame
from pipeline.sim.stereo_render import (
    StereoFrameSimulator,
    StereoRenderConfig,
    StereoRenderer,
    StereoSimFrame,
    default_stereo_params,
)
from pipeline.sim.trajectory import Trajectory, TrajectoryConfig, walk_trajectory

__all__ = [
    "BREAST_HEIGHT_M",
    "CameraIntrinsics",
    "ConeSet",
    "DriftConfig",
    "EllipsoidSet",
    "FrameSimulator",
    "HeightField",
    "NoisyDepth",
    "RayCaster",
    "RayHits",
    "Scene",
    "SceneConfig",
    "SimConfig",
    "SimFrame",
    "SimResult",
    "StereoFrameSimulator",
    "StereoNoiseConfig",
    "StereoRenderConfig",
    "StereoRenderer",
    "StereoSimFrame",
    "SurfaceClass",
    "Trajectory",
    "TrajectoryConfig",
    "Tree",
    "apply_stereo_noise",
    "build_scene",
    "build_simulator",
    "build_trajectory",
    "default_stereo_params",
    "drifted_poses",
    "generate_scene",
    "generate_sequence",
    "pixel_rays",
    "project_points",
    "ray_cone_t",
    "ray_ellipsoid_t",
    "ray_heightfield_t",
    "render_camera_frame",
    "walk_trajectory",
    "zed2_hd720",
]
