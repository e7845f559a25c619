"""Robust circle fitting on the short, noisy arcs a stereo camera sees of a trunk."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.geometry.circle import fit_circle

CENTRE = np.array([1.0, 2.0])


def _arc(
    n: int, arc_deg: float, radius_m: float, sigma_m: float, seed: int, start_deg: float = 0.0
) -> np.ndarray:
    rng = np.random.default_rng(seed)
    angle = np.radians(start_deg + rng.uniform(0.0, arc_deg, n))
    r = radius_m + rng.normal(0.0, sigma_m, n)
    return CENTRE + np.column_stack([r * np.cos(angle), r * np.sin(angle)])


def test_full_circle_is_exact() -> None:
    angle = np.linspace(0.0, 2 * np.pi, 36, endpoint=False)
    xy = CENTRE + 0.2 * np.column_stack([np.cos(angle), np.sin(angle)])
    for method in ("robust", "geometric", "taubin", "kasa"):
        fit = fit_circle(xy, method=method)
        np.testing.assert_allclose(fit.centre_xy, CENTRE, atol=1e-9)
        assert fit.radius_m == pytest.approx(0.2, abs=1e-9)
        assert fit.rms_residual_m < 1e-9
        assert fit.inlier_mask.all()
        assert fit.arc_deg == pytest.approx(350.0)  # 360 minus one 10-degree gap


def test_90_degree_arc_beats_kasa() -> None:
    ours, kasa = [], []
    for seed in range(5):
        xy = _arc(200, 90.0, 0.2, 0.003, seed)
        fit = fit_circle(xy)
        assert abs(fit.radius_m - 0.2) < 0.1 * 0.2
        assert np.linalg.norm(fit.centre_xy - CENTRE) < 0.02
        assert fit.arc_deg == pytest.approx(90.0, abs=5.0)
        assert fit.rms_residual_m == pytest.approx(0.003, rel=0.3)
        ours.append(fit.radius_m - 0.2)
        kasa.append(fit_circle(xy, method="kasa").radius_m - 0.2)
    # Kasa shrinks the circle on a short arc; ours is (nearly) unbiased and closer every time.
    assert np.mean(kasa) < -0.003
    assert abs(np.mean(ours)) < 0.25 * abs(np.mean(kasa))
    assert np.all(np.abs(ours) < np.abs(kasa))


def test_trunk_like_arc_where_kasa_fails() -> None:
    # r = 0.15 m seen over 90 degrees with 1 cm noise: Kasa is off by ~30 %, ours within 10 %.
    ours, kasa = [], []
    for seed in range(5):
        xy = _arc(200, 90.0, 0.15, 0.01, seed)
        ours.append(fit_circle(xy, inlier_m=0.03).radius_m / 0.15 - 1)
        kasa.append(fit_circle(xy, method="kasa").radius_m / 0.15 - 1)
    assert np.mean(np.abs(ours)) < 0.1
    assert np.all(np.array(kasa) < -0.2)


def test_30_percent_outliers() -> None:
    rng = np.random.default_rng(3)
    arc = _arc(140, 120.0, 0.2, 0.003, seed=3)
    outliers = CENTRE + rng.uniform(-0.5, 0.5, (60, 2))
    xy = np.vstack([arc, outliers])
    fit = fit_circle(xy)
    assert fit.radius_m == pytest.approx(0.2, rel=0.05)
    assert np.linalg.norm(fit.centre_xy - CENTRE) < 0.01
    assert fit.inlier_mask[:140].mean() > 0.95
    assert fit.inlier_mask[140:].mean() < 0.15  # only outliers that happen to lie on the ring
    # Without RANSAC the outliers wreck the fit.
    plain = fit_circle(xy, method="geometric", max_radius_m=10.0)
    assert abs(plain.radius_m - 0.2) > 0.03


def test_collinear_points_raise() -> None:
    t = np.linspace(0.0, 1.0, 20)
    line = np.column_stack([t, 2 * t + 1])
    for method in ("robust", "taubin", "kasa"):
        with pytest.raises(ValueError, match="collinear"):
            fit_circle(line, method=method)
    rng = np.random.default_rng(0)
    noisy_line = line + rng.normal(0.0, 1e-4, line.shape)
    with pytest.raises(ValueError, match="radius"):
        fit_circle(noisy_line)


def test_deterministic_with_seed() -> None:
    rng = np.random.default_rng(5)
    xy = np.vstack([_arc(80, 100.0, 0.25, 0.005, 5), CENTRE + rng.uniform(-0.6, 0.6, (40, 2))])
    a, b = fit_circle(xy, seed=7), fit_circle(xy, seed=7)
    np.testing.assert_array_equal(a.centre_xy, b.centre_xy)
    assert a.radius_m == b.radius_m
    np.testing.assert_array_equal(a.inlier_mask, b.inlier_mask)


def test_validation() -> None:
    xy = _arc(30, 90.0, 0.2, 0.0, 0)
    with pytest.raises(ValueError, match="at least 10"):
        fit_circle(xy[:9])
    with pytest.raises(ValueError, match="shape"):
        fit_circle(np.zeros((20, 3)))
    bad = xy.copy()
    bad[3, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        fit_circle(bad)
    with pytest.raises(ValueError, match="exceeds max_radius_m"):
        fit_circle(xy, method="taubin", max_radius_m=0.1)
    with pytest.raises(ValueError, match=r"radius <= 0\.1"):
        fit_circle(xy, max_radius_m=0.1)
    with pytest.raises(ValueError, match="method"):
        fit_circle(xy, method="hough")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="inlier_m"):
        fit_circle(xy, inlier_m=0.0)


def test_far_from_origin_is_conditioned() -> None:
    xy = _arc(100, 90.0, 0.2, 0.003, 1) + np.array([5000.0, -3000.0])
    fit = fit_circle(xy)
    np.testing.assert_allclose(fit.centre_xy, CENTRE + np.array([5000.0, -3000.0]), atol=0.02)
    assert fit.radius_m == pytest.approx(0.2, rel=0.1)
