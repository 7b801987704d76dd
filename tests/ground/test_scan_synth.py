"""Synthetic depth scans: each effect a real sensor has, one at a time: relief hides what is behind it,
noise is along the ray, dropout leaves holes, a few points fly off, and the tilt turns the plane."""

from __future__ import annotations

import numpy as np
import pytest

from controller.ground.frame import regression_frame
from controller.terrain import HeightMap
from sim.fractal import fractal_heightmap
from sim.scan_synth import scan_to_world, synthetic_scan, visible_from, world_to_scan

CLEAN = dict(noise_m=0.0, hole_fraction=0.0, outliers=0)


def _ridge() -> HeightMap:
    """Level ground 0.6 m square with a 0.1 m ridge across it at x in [-0.05, 0.05]."""
    hm = HeightMap.flat(size_m=0.6, resolution_m=0.01)
    x = hm.origin_m[0] + hm.resolution_m * np.arange(hm.z_m.shape[0])
    return HeightMap(np.where(np.abs(x) <= 0.05, 0.1, 0.0)[:, None] * np.ones(hm.z_m.shape[1]),
                     hm.resolution_m, hm.origin_m)


def test_a_tall_ridge_hides_the_ground_behind_it_from_a_low_sensor():
    ridge, low, high = _ridge(), (-0.8, 0.0, 0.05), (0.0, 0.0, 3.0)
    seen_low = scan_to_world(synthetic_scan(ridge, low, 0.0, spacing_m=0.005, **CLEAN), low, 0.0)
    seen_high = scan_to_world(synthetic_scan(ridge, high, 0.0, spacing_m=0.005, **CLEAN), high, 0.0)
    behind = lambda p: p[:, 0] > 0.07  # noqa: E731
    assert np.count_nonzero(behind(seen_high)) > 5000  # from above, all of it
    assert np.count_nonzero(behind(seen_low)) == 0  # from low in front, none of it
    assert np.count_nonzero(seen_low[:, 0] < -0.07) == np.count_nonzero(seen_high[:, 0] < -0.07)  # the front


def test_ground_sloping_away_beyond_a_crest_is_hidden():
    ramp = HeightMap(np.array([[0.0, 0.0], [-0.5, -0.5]]) * np.ones((2, 2)), 1.0, (0.0, 0.0))  # falls along x
    pts = np.array([[0.5, 0.5, ramp.height(0.5, 0.5)]])
    assert not visible_from(ramp, (-1.0, 0.5, 0.1), pts)[0]  # low on the high side: behind the crest
    assert visible_from(ramp, (2.0, 0.5, 0.1), pts)[0]  # from the low side it faces the sensor


@pytest.mark.parametrize("tilt_deg", [30.0, 60.0, 90.0])
def test_the_tilt_turns_the_planes_normal_by_the_tilt(tilt_deg):
    flat = HeightMap.flat(size_m=0.4, resolution_m=0.01)
    sensor = (0.0, -0.3, 0.5)
    scan = synthetic_scan(flat, sensor, tilt_deg, spacing_m=0.01, **CLEAN)
    frame = regression_frame(scan)
    assert frame.normal_tilt_deg == pytest.approx(tilt_deg, abs=1e-6)
    np.testing.assert_allclose(np.linalg.norm(scan, axis=1).min(), np.linalg.norm(
        scan_to_world(scan, sensor, tilt_deg) - sensor, axis=1).min())  # rigid: ranges kept
    np.testing.assert_allclose(world_to_scan(scan_to_world(scan, sensor, tilt_deg), sensor, tilt_deg), scan,
                               atol=1e-12)


def test_range_noise_moves_each_point_along_its_ray():
    ground, sensor = fractal_heightmap(size_m=0.32, resolution_m=0.01, sigma_m=0.01, seed=2), (0.0, -0.4, 0.4)
    exact = scan_to_world(synthetic_scan(ground, sensor, 45.0, seed=4, **CLEAN), sensor, 45.0)
    noisy = scan_to_world(synthetic_scan(ground, sensor, 45.0, seed=4, **{**CLEAN, "noise_m": 0.002}),
                          sensor, 45.0)
    move = noisy - exact
    ray = (exact - sensor) / np.linalg.norm(exact - sensor, axis=1, keepdims=True)
    along = np.einsum("ij,ij->i", move, ray)
    np.testing.assert_allclose(move, along[:, None] * ray, atol=1e-12)  # nothing across the ray
    assert np.std(along) == pytest.approx(0.002, rel=0.1)


def test_dropout_blobs_and_far_outliers():
    flat, sensor = HeightMap.flat(size_m=0.5, resolution_m=0.005), (0.0, 0.0, 1.0)
    full = synthetic_scan(flat, sensor, 0.0, **CLEAN)
    holed = synthetic_scan(flat, sensor, 0.0, **{**CLEAN, "hole_fraction": 0.05})
    assert 1.0 - len(holed) / len(full) == pytest.approx(0.05, abs=0.01)  # 3 blobs: 5 % of the area
    flown = scan_to_world(synthetic_scan(flat, sensor, 0.0, **{**CLEAN, "outliers": 7}), sensor, 0.0)
    off = np.abs(flown[:, 2])
    assert np.count_nonzero(off > 0.15) == 7 and np.count_nonzero(off > 1e-12) == 7


def test_the_same_seed_gives_the_same_scan():
    ground = fractal_heightmap(size_m=0.32, resolution_m=0.01, seed=5)
    a, b = (synthetic_scan(ground, (0.0, -0.3, 0.3), 60.0, seed=8) for _ in range(2))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, synthetic_scan(ground, (0.0, -0.3, 0.3), 60.0, seed=9))
