"""Smooth ground height field: a sloped plane plus a few low-frequency sinusoidal bumps.

``h(x, y) = base + gx * x + gy * y + sum_i a_i * sin(kx_i * x + ky_i * y + phase_i)``,
world frame (z up), metres. The bumps stay within ``plane +- bump_bound_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True, eq=False)
class HeightField:
    """Ground height ``z = h(x, y)`` in the world frame.

    Parameters
    ----------
    base_height_m : float
        Plane height at the world origin, metres.
    gradient : tuple of float
        ``(dz/dx, dz/dy)`` of the plane (dimensionless).
    wave_vectors_rad_per_m : ndarray of shape (K, 2)
        Bump wave vectors, radians per metre.
    phases_rad : ndarray of shape (K,)
        Bump phases, radians.
    amplitudes_m : ndarray of shape (K,)
        Bump amplitudes, metres, >= 0.
    """

    base_height_m: float
    gradient: tuple[float, float]
    wave_vectors_rad_per_m: npt.NDArray[np.float64]
    phases_rad: npt.NDArray[np.float64]
    amplitudes_m: npt.NDArray[np.float64]

    def __post_init__(self) -> None:
        k = np.asarray(self.wave_vectors_rad_per_m, dtype=np.float64).reshape(-1, 2)
        phases = np.asarray(self.phases_rad, dtype=np.float64).reshape(-1)
        amps = np.asarray(self.amplitudes_m, dtype=np.float64).reshape(-1)
        if not (len(k) == len(phases) == len(amps)):
            raise ValueError("wave vectors, phases and amplitudes must have the same length")
        if np.any(amps < 0) or not np.all(np.isfinite(np.concatenate([k.ravel(), phases, amps]))):
            raise ValueError("bump amplitudes must be finite and >= 0")
        for name, arr in (("wave_vectors_rad_per_m", k), ("phases_rad", phases)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        amps.setflags(write=False)
        object.__setattr__(self, "amplitudes_m", amps)

    @property
    def bump_bound_m(self) -> float:
        """Upper bound of ``|h - plane|`` in metres."""
        return float(np.sum(self.amplitudes_m))

    def plane_height_m(self, x: npt.ArrayLike, y: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Height of the sloped plane without bumps, metres."""
        gx, gy = self.gradient
        return self.base_height_m + gx * np.asarray(x, float) + gy * np.asarray(y, float)

    def height_m(self, x: npt.ArrayLike, y: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Ground height at world ``(x, y)`` (broadcast), metres."""
        x_arr, y_arr = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        h = self.plane_height_m(x_arr, y_arr)
        for (kx, ky), phase, amp in zip(
            self.wave_vectors_rad_per_m, self.phases_rad, self.amplitudes_m, strict=True
        ):
            h = h + amp * np.sin(kx * x_arr + ky * y_arr + phase)
        return h


def random_height_field(
    rng: np.random.Generator,
    *,
    slope_deg: float,
    slope_azimuth_deg: float | None,
    bump_amplitude_m: float,
    bump_wavelength_range_m: tuple[float, float],
    n_bump_waves: int,
) -> HeightField:
    """Draw a height field.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness.
    slope_deg : float
        Plane slope from horizontal, degrees, in [0, 45).
    slope_azimuth_deg : float or None
        Uphill direction, degrees counter-clockwise from +x; random when None.
    bump_amplitude_m : float
        Bound of the bumps around the plane, metres (amplitudes sum to it).
    bump_wavelength_range_m : tuple of float
        Range of bump wavelengths, metres.
    n_bump_waves : int
        Number of sinusoids.
    """
    azimuth = rng.uniform(0.0, 360.0) if slope_azimuth_deg is None else float(slope_azimuth_deg)
    grade = math.tan(math.radians(slope_deg))
    gradient = (grade * math.cos(math.radians(azimuth)), grade * math.sin(math.radians(azimuth)))
    lo, hi = bump_wavelength_range_m
    wavelengths = np.exp(rng.uniform(math.log(lo), math.log(hi), n_bump_waves))
    directions = rng.uniform(0.0, 2.0 * math.pi, n_bump_waves)
    k = (2.0 * math.pi / wavelengths)[:, None] * np.column_stack(
        [np.cos(directions), np.sin(directions)]
    )
    weights = rng.uniform(0.5, 1.0, n_bump_waves)
    amps = bump_amplitude_m * weights / max(float(weights.sum()), 1e-12)
    phases = rng.uniform(0.0, 2.0 * math.pi, n_bump_waves)
    return HeightField(0.0, gradient, k, phases, amps)
