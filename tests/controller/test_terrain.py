"""The planner's height map: bilinear heights, exact on a plane, held at the grid's edge beyond it."""

import numpy as np
import pytest

from controller.terrain import HeightMap, TerrainError


def _plane(a=0.3, b=-0.2, c=0.01, n=41, res=0.01):
    hm = HeightMap.centred(np.zeros((n, n)), res)
    x0, y0 = hm.origin_m
    X, Y = np.meshgrid(x0 + res * np.arange(n), y0 + res * np.arange(n), indexing="ij")
    return HeightMap(a * X + b * Y + c, res, hm.origin_m), (a, b, c)


def test_bilinear_heights_are_exact_on_a_tilted_plane_at_any_shape_of_query():
    hm, (a, b, c) = _plane()
    rng = np.random.default_rng(4)
    x, y = rng.uniform(-0.19, 0.19, (30, 7)), rng.uniform(-0.19, 0.19, (30, 7))
    np.testing.assert_allclose(hm.height(x, y), a * x + b * y + c, atol=1e-15)
    assert hm.height(x[0], 0.05).shape == (7,)  # broadcasting
    z = hm.height(0.05, -0.02)
    assert isinstance(z, float) and z == pytest.approx(a * 0.05 + b * -0.02 + c)


def test_heights_within_a_cell_blend_its_four_corners():
    z = np.array([[0.0, 1.0], [2.0, 4.0]])
    hm = HeightMap(z, 1.0, (0.0, 0.0))
    assert hm.height(0.5, 0.5) == pytest.approx((0.0 + 1.0 + 2.0 + 4.0) / 4.0)
    assert hm.height(0.25, 0.0) == pytest.approx(0.5)
    assert hm.height(1.0, 1.0) == pytest.approx(4.0)


def test_beyond_the_grid_the_edge_height_continues():
    hm, (a, b, c) = _plane()
    edge = hm.extent_m
    assert hm.height(edge[1] + 5.0, 0.0) == pytest.approx(hm.height(edge[1], 0.0))
    assert hm.height(0.0, edge[2] - 1.0) == pytest.approx(hm.height(0.0, edge[2]))


def test_a_malformed_map_is_refused_by_name():
    with pytest.raises(TerrainError, match="non-finite"):
        HeightMap(np.array([[0.0, np.nan], [0.0, 0.0]]), 0.01, (0.0, 0.0))
    with pytest.raises(TerrainError, match="2-D grid"):
        HeightMap(np.zeros(5), 0.01, (0.0, 0.0))
