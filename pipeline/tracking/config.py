"""Parameters of the tree tracker and the camera's field of view."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.stats import chi2

__all__ = ["FieldOfView", "TrackerConfig"]


def _positive(owner: str, name: str, value: object, *, allow_zero: bool = False) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):  # type: ignore[operator]
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{owner}: {name} must be a number {bound}, got {value!r}")


def _count(owner: str, name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{owner}: {name} must be an integer >= 1, got {value!r}")


def _triple(owner: str, name: str, value: object, *, allow_zero: bool) -> None:
    if not isinstance(value, tuple) or len(value) != 3:
        raise ValueError(f"{owner}: {name} must be a tuple of 3 numbers (x, y, diameter)")
    for part in value:
        _positive(owner, name, part, allow_zero=allow_zero)


@dataclass(frozen=True)
class TrackerConfig:
    """Parameters of the paper's Kalman tracker (section III-C; defaults: the paper's rules).

    Each track's state is ``[x, y, w]``: the trunk centre in the world frame and its diameter
    (metres). Motion is the identity (trees stand still), so a prediction only adds the process
    noise. A detection is measured directly (``H = I``), after moving its bottom centre into the
    world frame with the frame's camera-to-world pose.

    Parameters
    ----------
    measurement_sd_m : tuple of 3 floats, default=(0.15, 0.10, 0.05)
        Standard deviations of a detection's ``x`` (forward, along the camera's view), ``y``
        (left) and diameter, metres, > 0. ``R = diag(sd**2)`` in the camera frame; its position
        block is rotated into the world frame with each frame's pose. Set it from the
        detector's validation errors where they are known.
    process_sd_m : tuple of 3 floats, default=(0.01, 0.01, 0.005)
        Standard deviations of the process noise per frame for ``x``, ``y`` (world) and
        diameter, metres, >= 0 (``Q = diag(sd**2)``).
    gate_probability : float, default=0.95
        A detection can be associated with a track only when its squared Mahalanobis distance
        is below the ``gate_probability`` quantile of the chi-square distribution with
        ``gate_dof`` degrees of freedom: the least likely 5 % are rejected as clutter.
        In (0, 1).
    gate_dof : int, default=3
        Degrees of freedom of the gate, >= 1 (3: the measurement's dimension).
    min_hits : int, default=3
        A track is confirmed once this many detections have been associated with it, >= 1.
    max_age_frames : int, default=100
        A confirmed track is deleted after this many consecutive frames without a detection
        (the paper: 100 frames at 60 fps, 1.67 s), >= 1.
    tentative_max_age_frames : int, default=5
        A track not yet confirmed is deleted after this many consecutive frames without a
        detection, >= 1 (an addition to the paper, which does not say; set it to
        ``max_age_frames`` for a single rule). Keeps one-off false detections from being
        confirmed by chance over many frames.
    min_score : float, default=0.0
        Detections with a lower score are ignored (unitless; ``-inf`` keeps all).
    prefer_confirmed : bool, default=True
        When a detection is inside the gates of several tracks, a confirmed track gets it
        before a tentative one (each tentative pair costs ``gate`` more in the assignment; an
        addition to the paper). Without it a tentative track started by one stray detection
        next to a tree can take that tree's detections and become a duplicate.
    """

    measurement_sd_m: tuple[float, float, float] = (0.15, 0.10, 0.05)
    process_sd_m: tuple[float, float, float] = (0.01, 0.01, 0.005)
    gate_probability: float = 0.95
    gate_dof: int = 3
    min_hits: int = 3
    max_age_frames: int = 100
    tentative_max_age_frames: int = 5
    min_score: float = 0.0
    prefer_confirmed: bool = True

    def __post_init__(self) -> None:
        owner = "TrackerConfig"
        _triple(owner, "measurement_sd_m", self.measurement_sd_m, allow_zero=False)
        _triple(owner, "process_sd_m", self.process_sd_m, allow_zero=True)
        p = self.gate_probability
        if not (isinstance(p, int | float) and not isinstance(p, bool) and 0 < p < 1):
            raise ValueError(f"{owner}: gate_probability must be in (0, 1), got {p!r}")
        for name in ("gate_dof", "min_hits", "max_age_frames", "tentative_max_age_frames"):
            _count(owner, name, getattr(self, name))
        score = self.min_score
        if not (isinstance(score, int | float) and not math.isnan(score) and score < math.inf):
            raise ValueError(f"{owner}: min_score must be a number below inf, got {score!r}")
        if not isinstance(self.prefer_confirmed, bool):
            raise ValueError(f"{owner}: prefer_confirmed must be a bool")

    @property
    def gate(self) -> float:
        """The gate on the squared Mahalanobis distance (unitless)."""
        return float(chi2.ppf(self.gate_probability, self.gate_dof))


@dataclass(frozen=True)
class FieldOfView:
    """The part of the ground a camera sees: a horizontal wedge in front of it.

    A point of the camera frame (x forward, y left) is in view when it lies in front of the
    camera, within ``horizontal_fov_deg / 2`` of the optical axis (bearing ``atan2(y, x)``) and
    no farther than ``max_range_m`` (horizontally). A trunk of diameter ``w`` is in view while
    any part of it is: its bearing may exceed the half angle by ``atan2(w / 2, range)``.

    Parameters
    ----------
    horizontal_fov_deg : float, default=100.9
        Full horizontal angle of view, degrees, in (0, 180). The default is the ZED 2 at HD720
        (``2 * atan(640 / 528)``); :meth:`from_intrinsics` computes it from a calibration.
    max_range_m : float, default=15.0
        Largest horizontal range, metres, > 0 (the paper's evaluation range).
    """

    horizontal_fov_deg: float = 100.9
    max_range_m: float = 15.0

    def __post_init__(self) -> None:
        fov = self.horizontal_fov_deg
        if not (isinstance(fov, int | float) and not isinstance(fov, bool) and 0 < fov < 180):
            raise ValueError(f"FieldOfView: horizontal_fov_deg must be in (0, 180), got {fov!r}")
        _positive("FieldOfView", "max_range_m", self.max_range_m)

    @classmethod
    def from_intrinsics(cls, fx_px: float, width_px: int, max_range_m: float = 15.0) -> FieldOfView:
        """The view of a pinhole camera: ``2 * atan(width_px / (2 * fx_px))``.

        Parameters
        ----------
        fx_px : float
            Horizontal focal length, pixels, > 0.
        width_px : int
            Image width, pixels, > 0.
        max_range_m : float, default=15.0
            Largest horizontal range, metres, > 0.
        """
        _positive("FieldOfView", "fx_px", fx_px)
        _positive("FieldOfView", "width_px", width_px)
        fov = math.degrees(2 * math.atan(width_px / (2 * fx_px)))
        return cls(horizontal_fov_deg=fov, max_range_m=max_range_m)

    def contains(
        self, x_m: npt.ArrayLike, y_m: npt.ArrayLike, diameter_m: npt.ArrayLike = 0.0
    ) -> npt.NDArray[np.bool_]:
        """Mask of the trunks in view; arrays of camera-frame ``x``, ``y`` and diameter (m)."""
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        r = np.hypot(x, y)
        half = np.radians(self.horizontal_fov_deg) / 2 + np.arctan2(np.asarray(diameter_m) / 2, r)
        return np.asarray((x > 0) & (r <= self.max_range_m) & (np.abs(np.arctan2(y, x)) <= half))
