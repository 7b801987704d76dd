"""Fractal terrain: the requested statistics, determinism, and sane rejection of bad parameters."""

import numpy as np
import pytest

from controller.terrain import HeightMap, TerrainError
from sim.fractal import fractal_heightmap


def _hurst_estimate(z: np.ndarray) -> float:
    """Half the log-log slope of the structure function E[(z(x + r) - z(x))^2] over 1..8 samples."""
    lags = np.array([1, 2, 4, 8])
    sf = [np.mean((z[l:] - z[:-l]) ** 2) for l in lags] 
    return float(np.polyfit(np.log(lags), np.log(sf), 1)[0] / 2)


@pytest.mark.parametrize("sigma_m", [0.01, 0.03])
@pytest.mark.parametrize("hurst", [0.3, 0.8])
def test_elevation_sigma_is_within_10_percent_of_the_request_over_several_seeds(sigma_m, hurst):
    for seed in range(5):
        z = fractal_heightmap(0.64, 0.005, sigma_m, hurst, seed).z_m
        assert np.std(z) == pytest.approx(sigma_m, rel=0.10)
        assert abs(np.mean(z)) < 1e-9


def test_the_same_seed_gives_the_same_map_bit_for_bit_and_another_seed_another_map():
    a = fractal_heightmap(0.64, 0.005, 0.03, 0.8, 7)
    b = fractal_heightmap(0.64, 0.005, 0.03, 0.8, 7)
    c = fractal_heightmap(0.64, 0.005, 0.03, 0.8, 8)
    assert np.array_equal(a.z_m, b.z_m)
    assert a.origin_m == b.origin_m and a.resolution_m == b.resolution_m
    assert np.corrcoef(a.z_m.ravel(), c.z_m.ravel())[0, 1] < 0.5


def test_grid_has_size_over_resolution_samples_a_side_centred_on_the_origin():
    hm = fractal_heightmap(1.28, 0.005, 0.03, 0.8, 1)
    assert hm.z_m.shape == (256, 256)
    x0, x1, y0, y1 = hm.extent_m
    assert x0 == pytest.approx(-x1) and y0 == pytest.approx(-y1)
    assert x1 - x0 == pytest.approx(255 * 0.005)


def test_structure_function_follows_the_requested_hurst_exponent():
    estimates = {}
    for hurst in (0.3, 0.5, 0.8):
        est = [_hurst_estimate(fractal_heightmap(1.28, 0.005, 0.03, hurst, s).z_m) for s in (1, 2)]
        estimates[hurst] = float(np.mean(est))
        assert estimates[hurst] == pytest.approx(hurst, abs=0.15)
    assert estimates[0.3] < estimates[0.5] < estimates[0.8]


def test_lower_hurst_is_rougher_at_short_wavelengths():
    smooth = fractal_heightmap(0.64, 0.005, 0.03, 0.8, 1).z_m
    rough = fractal_heightmap(0.64, 0.005, 0.03, 0.3, 1).z_m
    assert np.std(np.diff(rough, axis=0)) > 3 * np.std(np.diff(smooth, axis=0))


def test_zero_sigma_is_flat():
    assert np.all(fractal_heightmap(0.32, 0.01, 0.0, 0.8, 1).z_m == 0.0)


def test_saved_map_loads_back_identical(tmp_path):
    hm = fractal_heightmap(0.32, 0.005, 0.03, 0.8, 2)
    hm.save(tmp_path / "t.npy")
    back = HeightMap.load(tmp_path / "t.npy")
    assert np.array_equal(back.z_m, hm.z_m) and back.origin_m == hm.origin_m


@pytest.mark.parametrize("kwargs", [dict(sigma_m=-0.01), dict(hurst=0.0), dict(hurst=1.0), dict(seed=-1),
                                    dict(resolution_m=0.0), dict(size_m=0.02), dict(sigma_m=float("nan")),
                                    dict(seed=1.5)])
def test_bad_parameters_raise_terrain_error(kwargs):
    args = dict(size_m=0.32, resolution_m=0.005, sigma_m=0.03, hurst=0.8, seed=1) | kwargs
    with pytest.raises(TerrainError):
        fractal_heightmap(**args)
