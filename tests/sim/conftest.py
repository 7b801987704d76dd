"""Shared fixtures of the simulator tests: small terrains keep the whole directory fast."""

import pytest

from sim.fractal import fractal_heightmap


@pytest.fixture(scope="session")
def small_terrain():
    """0.48 m x 0.48 m at 5 mm, the paper's 30 mm sigma: room for the nominal stance (+-0.14 m)."""
    return fractal_heightmap(size_m=0.48, resolution_m=0.005, sigma_m=0.03, hurst=0.8, seed=3)
