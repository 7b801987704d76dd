"""Footholds: the palm is a sphere, so on a slope the foot frame rests above the terrain height."""

import math

import numpy as np
import pytest

from controller.planning.foothold import resting_height_m, rest_field_m
from controller.terrain import HeightMap

R = 0.008


def plane_map(slope_deg: float, res: float = 0.001) -> HeightMap:
    n = 201
    x = (np.arange(n) - n // 2) * res
    z = np.tile(math.tan(math.radians(slope_deg)) * x[:, None], (1, n))  # rising along +x
    return HeightMap.centred(z, res)


def test_on_level_ground_the_foot_rests_at_the_terrain_height():
    assert resting_height_m(HeightMap.flat(0.2, 0.002, height_m=0.03), 0.01, -0.02, R) == pytest.approx(0.03)


@pytest.mark.parametrize("slope_deg", [10.0, 25.0, 40.0])
def test_on_a_slope_the_sphere_touches_the_plane_and_the_foot_sits_above_it(slope_deg):
    """A sphere tangent to a plane of slope t has its centre r / cos t above the plane: the foot frame
    (the sphere's bottom) is r (1 / cos t - 1) above the plane's height at (x, y)."""
    hm = plane_map(slope_deg)
    expected = float(hm.height(0.0, 0.0)) + R * (1.0 / math.cos(math.radians(slope_deg)) - 1.0)
    got = resting_height_m(hm, 0.0, 0.0, R)
    assert got == pytest.approx(expected, abs=6e-5)  # the disk is sampled: within 60 um
    assert got > float(hm.height(0.0, 0.0))


def test_a_bump_under_the_palms_edge_lifts_the_foot():
    hm = HeightMap.flat(0.1, 0.001)
    z = hm.z_m.copy()
    centre = z.shape[0] // 2
    z[centre + 6, centre] = 0.004  # 6 mm from the foot, inside the 8 mm palm
    bumped = HeightMap(z, hm.resolution_m, hm.origin_m)
    assert float(bumped.height(0.0, 0.0)) == pytest.approx(0.0)
    assert resting_height_m(bumped, 0.0, 0.0, R) > 0.0005


def test_a_point_foot_is_the_terrain_height():
    hm = plane_map(30.0)
    assert resting_height_m(hm, 0.01, 0.0, 0.0) == pytest.approx(float(hm.height(0.01, 0.0)))


@pytest.mark.parametrize("slope_deg", [0.0, 25.0, 40.0])
def test_the_rest_field_a_swing_must_clear_is_the_sphere_resting_on_a_plane(slope_deg):
    """The grid of rest heights LRST keeps the palm above: on a plane, the closed form at every node."""
    hm = plane_map(slope_deg)
    field = rest_field_m(hm, -0.02, -0.01, 0.0025, 9, 5, R)
    X, Y = np.meshgrid(-0.02 + 0.0025 * np.arange(9), -0.01 + 0.0025 * np.arange(5), indexing="ij")
    expected = hm.height(X, Y) + R * (1.0 / math.cos(math.radians(slope_deg)) - 1.0)
    np.testing.assert_allclose(field, expected, rtol=0, atol=1e-4)


def test_the_rest_field_agrees_with_the_rest_height_of_each_point_on_rough_ground():
    rng = np.random.default_rng(3)
    hm = HeightMap.centred(rng.normal(0.0, 0.004, (81, 81)), 0.005)  # slopes of ~1:1 between grid points
    field = rest_field_m(hm, -0.03, -0.02, 0.0025, 17, 9, R)
    X, Y = np.meshgrid(-0.03 + 0.0025 * np.arange(17), -0.02 + 0.0025 * np.arange(9), indexing="ij")
    each = np.array([resting_height_m(hm, x, y, R) for x, y in zip(X.ravel(), Y.ravel())]).reshape(X.shape)
    np.testing.assert_allclose(field, each, rtol=0, atol=5e-4)
    assert np.all(field >= hm.height(X, Y) - 1e-12)  # never below the ground under the foot
