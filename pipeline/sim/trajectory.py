"""Handheld walk along the scene's path: smooth motion with step bob, sway and heading wander.

The camera position follows the path polyline at constant speed, at ``camera_height_m`` above
the local ground plus a vertical bob at the step frequency. The orientation is
``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (camera x forward, y left, z up; positive pitch tilts the
view down): yaw is the path heading plus a sway at half the step frequency (one oscillation per
stride) and a slow random wander; roll sways at half the step frequency; pitch is a constant
downward tilt plus a small nod at the step frequency.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from pipeline.sim.scene import Scene


@dataclass(frozen=True)
class TrajectoryConfig:
    """Parameters of the handheld walk.

    Parameters
    ----------
    speed_m_s : float, default=1.0
        Walking speed along the path, metres per second, > 0.
    camera_height_m : float, default=1.35
        Camera height above the local ground, metres, > 0.
    step_frequency_hz : float, default=1.8
        Steps per second (bob and nod frequency), > 0.
    bob_amplitude_m : float, default=0.02
        Vertical bob amplitude, metres, >= 0.
    sway_yaw_deg, sway_roll_deg : float, default=1.5, 1.0
        Yaw and roll sway amplitudes (one oscillation per stride), degrees, >= 0.
    nod_pitch_deg : float, default=0.5
        Pitch nod amplitude at the step frequency, degrees, >= 0.
    pitch_down_deg : float, default=5.0
        Constant downward tilt of the view, degrees, in (-45, 45).
    wander_yaw_deg : float, default=2.0
        Amplitude of the slow random heading wander, degrees, >= 0.
    wander_period_s : float, default=8.0
        Typical period of the wander, seconds, > 0.
    heading_window_m : float, default=1.0
        Path length over which the heading (path tangent) is taken, metres, > 0.
    """

    speed_m_s: float = 1.0
    camera_height_m: float = 1.35
    step_frequency_hz: float = 1.8
    bob_amplitude_m: float = 0.02
    sway_yaw_deg: float = 1.5
    sway_roll_deg: float = 1.0
    nod_pitch_deg: float = 0.5
    pitch_down_deg: float = 5.0
    wander_yaw_deg: float = 2.0
    wander_period_s: float = 8.0
    heading_window_m: float = 1.0

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"TrajectoryConfig: {name} must be finite, got {value!r}")
        for name in (
            "speed_m_s",
            "camera_height_m",
            "step_frequency_hz",
            "wander_period_s",
            "heading_window_m",
        ):
            if getattr(self, name) <= 0:
                raise ValueError(f"TrajectoryConfig: {name} must be > 0")
        for name in (
            "bob_amplitude_m",
            "sway_yaw_deg",
            "sway_roll_deg",
            "nod_pitch_deg",
            "wander_yaw_deg",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"TrajectoryConfig: {name} must be >= 0")
        if not -45.0 < self.pitch_down_deg < 45.0:
            raise ValueError("TrajectoryConfig: pitch_down_deg must be in (-45, 45)")


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Timed camera poses.

    Parameters
    ----------
    timestamps_s : ndarray of shape (N,), float64
        Seconds from the start, strictly increasing.
    poses_c2w : ndarray of shape (N, 4, 4), float64
        Camera-to-world transforms.
    """

    timestamps_s: npt.NDArray[np.float64]
    poses_c2w: npt.NDArray[np.float64]

    def __post_init__(self) -> None:
        times = np.asarray(self.timestamps_s, dtype=np.float64)
        poses = np.asarray(self.poses_c2w, dtype=np.float64)
        if times.ndim != 1 or poses.shape != (len(times), 4, 4):
            raise ValueError(
                f"need timestamps (N,) and poses (N, 4, 4), got {times.shape} and {poses.shape}"
            )
        if np.any(np.diff(times) <= 0):
            raise ValueError("timestamps must be strictly increasing")
        for name, arr in (("timestamps_s", times), ("poses_c2w", poses)):
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return len(self.timestamps_s)


def path_length_m(scene: Scene) -> float:
    """Length of the scene's walking path, metres."""
    return float(np.sum(np.linalg.norm(np.diff(scene.path_xy_m, axis=0), axis=1)))


def max_frames(scene: Scene, config: TrajectoryConfig, fps_hz: float) -> int:
    """Number of frames that a walk over the whole path takes at ``fps_hz``."""
    duration_s = path_length_m(scene) / config.speed_m_s
    return math.floor(duration_s * fps_hz) + 1


def walk_trajectory(
    scene: Scene,
    config: TrajectoryConfig,
    fps_hz: float,
    rng: np.random.Generator,
    *,
    n_frames: int | None = None,
) -> Trajectory:
    """Handheld walk along ``scene.path_xy_m`` sampled at ``fps_hz``.

    Parameters
    ----------
    scene : Scene
        Provides the path and the ground.
    config : TrajectoryConfig
        Walk parameters.
    fps_hz : float
        Frame rate, frames per second.
    rng : numpy.random.Generator
        Draws the phases of bob, sway and wander.
    n_frames : int, optional
        Frames to produce (default: the whole path); at most ``max_frames(...)``.

    Returns
    -------
    Trajectory
        Timestamps ``k / fps_hz`` and camera-to-world poses.
    """
    available = max_frames(scene, config, fps_hz)
    count = available if n_frames is None else n_frames
    if not 1 <= count <= available:
        raise ValueError(f"n_frames must be in 1..{available} for this path, got {n_frames}")
    times = np.arange(count, dtype=np.float64) / fps_hz
    path = scene.path_xy_m
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    dist = np.minimum(times * config.speed_m_s, arc[-1])

    def at(d: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        d = np.clip(d, 0.0, arc[-1])
        return np.column_stack([np.interp(d, arc, path[:, 0]), np.interp(d, arc, path[:, 1])])

    xy = at(dist)
    half = config.heading_window_m / 2.0
    tangent = at(dist + half) - at(dist - half)
    heading = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    phases = rng.uniform(0.0, 2.0 * math.pi, 7)
    step = 2.0 * math.pi * config.step_frequency_hz * times
    stride = step / 2.0
    wander_w = 2.0 * math.pi / config.wander_period_s
    wander = 0.7 * np.sin(wander_w * times + phases[0]) + 0.3 * np.sin(
        2.3 * wander_w * times + phases[1]
    )
    yaw = heading + np.radians(
        config.sway_yaw_deg * np.sin(stride + phases[2]) + config.wander_yaw_deg * wander
    )
    pitch = np.radians(config.pitch_down_deg + config.nod_pitch_deg * np.sin(step + phases[3]))
    roll = np.radians(config.sway_roll_deg * np.sin(stride + phases[4]))
    z = (
        scene.ground.height_m(xy[:, 0], xy[:, 1])
        + config.camera_height_m
        + config.bob_amplitude_m * np.sin(step + phases[5])
    )
    poses = np.tile(np.eye(4), (count, 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll])).as_matrix()
    poses[:, :3, 3] = np.column_stack([xy, z])
    return Trajectory(times, poses)
