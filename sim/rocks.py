"""Rocks on a terrain: spherical caps scattered on a height map, for a world where a spine gripper has
something to hold.

A fractal surface at the robot's scale is gentle slopes: HubRobo's gripper (a 32 mm palm, fingers that
sweep out to 37 mm) finds almost nothing on one to embrace (controller.ground.graspability: on a Hurst
0.3 map of sigma 30 mm no cell reaches the lab's 90 %). Test fields for spine grippers are boulders and
holds; this adds them: caps of a sphere of radius ``radius_m`` (each drawn +- ``spread``), ``height_m``
tall, their centres at least ``spacing_m`` apart (dart throwing), each resting on the ground under it
(its rim at the lowest terrain height under its footprint, so it never floats over a dip).
"""

from __future__ import annotations

import math

import numpy as np

from controller.terrain import HeightMap, TerrainError


def scatter_rocks(hm: HeightMap, per_m2: float, radius_m: float = 0.022, height_m: float = 0.02,
                  spread: float = 0.2, spacing_m: float = 0.07, seed: int = 1,
                  keep_clear_xy_m: tuple[float, float] | None = None, keep_clear_m: float = 0.0) -> HeightMap:
    """``hm`` with rocks on it (the same grid); deterministic per seed. ``keep_clear_xy_m``: no rock
    centre within ``keep_clear_m`` of this point."""
    for name, v in (("per_m2", per_m2), ("radius_m", radius_m), ("height_m", height_m), ("spread", spread),
                    ("spacing_m", spacing_m)):
        if not (math.isfinite(v) and v >= 0):
            raise TerrainError(f"rocks: {name} must be a finite number >= 0, got {v!r}")
    if per_m2 == 0:
        return hm
    if not (0 < height_m <= radius_m * (1 + spread) and spread < 1):
        raise TerrainError(f"rocks: height_m ({height_m}) must be in (0, radius) and spread ({spread}) below 1")
    x0, x1, y0, y1 = hm.extent_m
    rng = np.random.default_rng(int(seed) + 7919)
    wanted = int(round(per_m2 * (x1 - x0) * (y1 - y0)))
    centres: list[tuple[float, float]] = []
    for _ in range(wanted * 30):  # dart throwing: a rock whose centre is too near another's is thrown again
        if len(centres) >= wanted:
            break
        c = (rng.uniform(x0, x1), rng.uniform(y0, y1))
        if keep_clear_xy_m is not None and math.dist(c, keep_clear_xy_m) < keep_clear_m:
            continue
        if all(math.dist(c, o) >= spacing_m for o in centres):
            centres.append(c)
    z = np.array(hm.z_m, dtype=float)
    nx, ny = z.shape
    res = hm.resolution_m
    X = hm.origin_m[0] + res * np.arange(nx)
    Y = hm.origin_m[1] + res * np.arange(ny)
    for cx, cy in centres:
        R = radius_m * (1.0 + spread * rng.uniform(-1.0, 1.0))
        h = min(height_m, R)
        base_r = math.sqrt(max(R * R - (R - h) ** 2, 0.0))  # the cap's footprint radius
        i0, i1 = np.searchsorted(X, cx - base_r), np.searchsorted(X, cx + base_r, side="right")
        j0, j1 = np.searchsorted(Y, cy - base_r), np.searchsorted(Y, cy + base_r, side="right")
        if i0 >= i1 or j0 >= j1:
            continue
        dx = X[i0:i1, None] - cx
        dy = Y[None, j0:j1] - cy
        d2 = dx * dx + dy * dy
        inside = d2 <= base_r * base_r
        if not inside.any():
            continue
        rim = float(z[i0:i1, j0:j1][inside].min())
        cap = rim + np.sqrt(np.maximum(R * R - d2, 0.0)) - (R - h)
        patch = z[i0:i1, j0:j1]
        z[i0:i1, j0:j1] = np.where(inside, np.maximum(patch, cap), patch)
    return HeightMap(z, hm.resolution_m, hm.origin_m)
