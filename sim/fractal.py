"""Fractal terrain: spectral fractional Brownian motion (fBm) height maps, deterministic per seed.

A 2-D fBm surface with Hurst exponent H has a power spectrum falling as |k|^-(2H + 2), so its
structure function grows as E[(z(x + r) - z(x))^2] ~ r^(2H) at scales well below the map size:
H near 1 is smooth (long gentle undulations), H near 0 rough at short wavelengths. White Gaussian
noise is shaped in the Fourier domain, transformed back, and scaled to exactly the requested
elevation standard deviation (zero mean), so ``sigma_m`` is what the map has, not an expectation.
"""

from __future__ import annotations

import numpy as np

from controller.terrain import HeightMap, TerrainError


def fractal_heightmap(size_m: float = 1.28, resolution_m: float = 0.005, sigma_m: float = 0.03,
                      hurst: float = 0.8, seed: int = 1) -> HeightMap:
    """A square fBm height map centred on the world origin.

    Args:
        size_m: side length; the grid has ``round(size_m / resolution_m)`` samples per side.
        resolution_m: grid spacing.
        sigma_m: elevation standard deviation of the result (0 gives a flat map).
        hurst: roughness, 0 < H < 1 (lower is rougher at short wavelengths).
        seed: the same seed gives the same map, bit for bit.
    """
    for name, value in (("size_m", size_m), ("resolution_m", resolution_m), ("sigma_m", sigma_m),
                        ("hurst", hurst)):
        if not np.isfinite(value):
            raise TerrainError(f"fractal terrain: {name} must be finite, got {value!r}")
    if resolution_m <= 0 or size_m <= 0:
        raise TerrainError(f"fractal terrain: size_m and resolution_m must be > 0, got {size_m}, {resolution_m}")
    if sigma_m < 0:
        raise TerrainError(f"fractal terrain: sigma_m must be >= 0, got {sigma_m}")
    if not 0.0 < hurst < 1.0:
        raise TerrainError(f"fractal terrain: hurst must be in (0, 1), got {hurst}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise TerrainError(f"fractal terrain: seed must be a whole number >= 0, got {seed!r}")
    n = int(round(size_m / resolution_m))
    if n < 8:
        raise TerrainError(f"fractal terrain: {size_m} m at {resolution_m} m is only {n} samples a side (need >= 8)")
    if n > 8192:
        raise TerrainError(f"fractal terrain: {n} x {n} samples is too large (at most 8192 a side)")
    if sigma_m == 0.0:
        return HeightMap.centred(np.zeros((n, n)), resolution_m)
    rng = np.random.default_rng(int(seed))
    noise = rng.standard_normal((n, n))
    kx = np.fft.fftfreq(n)[:, None]
    ky = np.fft.rfftfreq(n)[None, :]
    k = np.hypot(kx, ky)
    k[0, 0] = 1.0
    amplitude = k ** -(hurst + 1.0)  # power ~ k^-(2H + 2)
    amplitude[0, 0] = 0.0  # no mean
    z = np.fft.irfft2(np.fft.rfft2(noise) * amplitude, s=(n, n))
    z -= z.mean()
    z *= sigma_m / z.std()
    return HeightMap.centred(z, resolution_m)
