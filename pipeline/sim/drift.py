"""Drifted pose estimates, as a visual-inertial SLAM would report them.

Translation and yaw errors follow random walks (standard deviation growing with the square
root of time), plus white translation jitter. The yaw error rotates the trajectory about its
first position, so later motion is misdirected as with a real heading drift::

    R_est = Rz(psi_k) @ R_true
    p_est = p_0 + Rz(psi_k) @ (p_true - p_0) + delta_k + jitter_k
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class DriftConfig:
    """Parameters of the pose drift.

    Parameters
    ----------
    translation_walk_m_per_sqrt_s : float, default=0.02
        Random-walk intensity of the horizontal position error, metres per sqrt(second).
    vertical_walk_m_per_sqrt_s : float, default=0.01
        Random-walk intensity of the vertical position error, metres per sqrt(second).
    yaw_walk_deg_per_sqrt_s : float, default=0.2
        Random-walk intensity of the heading error, degrees per sqrt(second).
    jitter_m : float, default=0.002
        Standard deviation of white position noise per frame, metres.
    """

    translation_walk_m_per_sqrt_s: float = 0.02
    vertical_walk_m_per_sqrt_s: float = 0.01
    yaw_walk_deg_per_sqrt_s: float = 0.2
    jitter_m: float = 0.002

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"DriftConfig: {name} must be finite and >= 0, got {value!r}")


def drifted_poses(
    timestamps_s: npt.ArrayLike,
    poses_true_c2w: npt.ArrayLike,
    config: DriftConfig,
    rng: np.random.Generator,
) -> npt.NDArray[np.float64]:
    """Drifted estimates of camera-to-world poses.

    Parameters
    ----------
    timestamps_s : array-like of shape (N,)
        Seconds, strictly increasing.
    poses_true_c2w : array-like of shape (N, 4, 4)
        True poses.
    config : DriftConfig
        Drift intensities.
    rng : numpy.random.Generator
        Source of randomness.

    Returns
    -------
    ndarray of shape (N, 4, 4), float64
        Estimated poses; the first equals the true one up to jitter.
    """
    times = np.asarray(timestamps_s, dtype=np.float64)
    poses = np.asarray(poses_true_c2w, dtype=np.float64)
    if poses.shape != (len(times), 4, 4) or len(times) == 0:
        raise ValueError(
            f"need timestamps (N,) and poses (N, 4, 4) with N >= 1, got "
            f"{times.shape} and {poses.shape}"
        )
    dt = np.diff(times, prepend=times[0])
    if np.any(dt[1:] <= 0):
        raise ValueError("timestamps must be strictly increasing")
    root_dt = np.sqrt(dt)
    sigma = np.array(
        [config.translation_walk_m_per_sqrt_s] * 2 + [config.vertical_walk_m_per_sqrt_s]
    )
    delta = np.cumsum(rng.standard_normal((len(times), 3)) * sigma * root_dt[:, None], axis=0)
    yaw = np.cumsum(
        rng.standard_normal(len(times)) * math.radians(config.yaw_walk_deg_per_sqrt_s) * root_dt
    )
    jitter = rng.standard_normal((len(times), 3)) * config.jitter_m
    rz = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    origin = poses[0, :3, 3]
    out = poses.copy()
    out[:, :3, :3] = rz @ poses[:, :3, :3]
    rel = (poses[:, :3, 3] - origin)[:, :, None]
    out[:, :3, 3] = origin + (rz @ rel)[:, :, 0] + delta + jitter
    return out
