"""Drifted pose estimates, as a visual-inertial SLAM would report them.

Translation and yaw errors follow random walks (standard deviation growing with the square
root of time), plus white translation jitter. The translation error is smooth, as an odometry's is
(it integrates a velocity error that wanders slowly): it is the integral of an Ornstein-Uhlenbeck
velocity error with correlation time ``translation_correlation_s``, scaled so that over times well
beyond it the error spreads exactly like a random walk of ``translation_walk_m_per_sqrt_s``. Over
the few seconds a tree is in view it then changes by about ``walk * t / sqrt(2 tau)`` instead of
``walk * sqrt(t)`` (1.4 cm rather than 3.5 cm over 3 s); ``translation_correlation_s=0`` gives the
plain random walk, whose frame-to-frame steps (6 mm at 12 Hz) no odometry makes. The heading error
misdirects the motion, in one of two ways (``DriftConfig.heading``):

``"increments"`` (default): each step of the walk is turned by the heading error of its time, as
a real odometry integrates its motion with the heading it believes::

    R_est_k = Rz(psi_k) @ R_true_k
    p_est_k = p_0 + sum_{j <= k} Rz(psi_j) @ (p_true_j - p_true_{j-1}) + delta_k + jitter_k

A heading error that changes by ``d psi`` over a stretch of the walk moves what is mapped along
that stretch by about ``d psi`` times the length of the stretch (a few centimetres over the few
seconds a tree is in view).

``"about_start"``: the whole trajectory is turned about its first position by the current
heading error, ``p_est_k = p_0 + Rz(psi_k) @ (p_true_k - p_0) + delta_k + jitter_k``. A change of
the heading error then moves the current camera by ``d psi`` times its distance from the start --
30 m into a walk, a tenth of a degree is 5 cm from one frame to the next, which no odometry does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class DriftConfig:
    """Parameters of the pose drift.

    Parameters
    ----------
    translation_walk_m_per_sqrt_s : float, default=0.02
        Random-walk intensity of the horizontal position error, metres per sqrt(second): its
        spread over times well beyond ``translation_correlation_s``.
    vertical_walk_m_per_sqrt_s : float, default=0.01
        The same for the vertical position error, metres per sqrt(second).
    yaw_walk_deg_per_sqrt_s : float, default=0.2
        Random-walk intensity of the heading error, degrees per sqrt(second).
    jitter_m : float, default=0.002
        Standard deviation of white position noise per frame, metres.
    translation_correlation_s : float, default=10.0
        Correlation time of the velocity error behind the translation drift, seconds; 0 for a
        plain random walk (module docstring).
    heading : {"increments", "about_start"}, default="increments"
        How the heading error misdirects the motion (module docstring).
    """

    translation_walk_m_per_sqrt_s: float = 0.02
    vertical_walk_m_per_sqrt_s: float = 0.01
    yaw_walk_deg_per_sqrt_s: float = 0.2
    jitter_m: float = 0.002
    translation_correlation_s: float = 10.0
    heading: Literal["increments", "about_start"] = "increments"

    def __post_init__(self) -> None:
        if self.heading not in ("increments", "about_start"):
            raise ValueError(f"DriftConfig: unknown heading {self.heading!r}")
        for name in self.__dataclass_fields__:
            if name == "heading":
                continue
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"DriftConfig: {name} must be finite and >= 0, got {value!r}")


def _integrated_ou(
    noise: npt.NDArray[np.float64],
    dt: npt.NDArray[np.float64],
    walk: npt.NDArray[np.float64],
    tau_s: float,
) -> npt.NDArray[np.float64]:
    """Position error: the integral of a stationary OU velocity error of std ``walk / sqrt(2 tau)``
    (long-run position variance ``walk^2 t``); zero at the first sample."""
    sigma_v = walk / math.sqrt(2.0 * tau_s)
    velocity = np.empty_like(noise)
    velocity[0] = noise[0] * sigma_v
    for k in range(1, len(noise)):
        a = math.exp(-dt[k] / tau_s)
        velocity[k] = a * velocity[k - 1] + math.sqrt(1.0 - a * a) * sigma_v * noise[k]
    return np.cumsum(velocity * dt[:, None], axis=0)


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
    noise = rng.standard_normal((len(times), 3))
    if config.translation_correlation_s > 0:
        delta = _integrated_ou(noise, dt, sigma, config.translation_correlation_s)
    else:
        delta = np.cumsum(noise * sigma * root_dt[:, None], axis=0)
    yaw = np.cumsum(
        rng.standard_normal(len(times)) * math.radians(config.yaw_walk_deg_per_sqrt_s) * root_dt
    )
    jitter = rng.standard_normal((len(times), 3)) * config.jitter_m
    rz = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    origin = poses[0, :3, 3]
    out = poses.copy()
    out[:, :3, :3] = rz @ poses[:, :3, :3]
    if config.heading == "about_start":
        rel = (poses[:, :3, 3] - origin)[:, :, None]
        moved = (rz @ rel)[:, :, 0]
    else:
        steps = np.diff(poses[:, :3, 3], axis=0, prepend=poses[:1, :3, 3])[:, :, None]
        moved = np.cumsum((rz @ steps)[:, :, 0], axis=0)
    out[:, :3, 3] = origin + moved + delta + jitter
    return out
