"""Where to put a foot on the terrain: the palm is a sphere, not a point.

The foot frame is the palm's lowest point when the tibia stands vertical. Aiming that point at the
terrain height is right only on level ground: on a slope the sphere meets the ground first, a few
millimetres early and while still moving, and a foot pressed 2 mm into a 4000 N/m contact pulls 8 N.
So a foothold is the foot-frame position at which the palm sphere (tibia vertical) rests tangent on
the terrain.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import njit

from controller.terrain import Terrain


@lru_cache(maxsize=8)
def _disk_offsets(radius_m: float, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample offsets (N, 2) on a square grid covering a disk, and the sphere's rise above its bottom
    (read-only: shared between calls)."""
    n = max(2, int(np.ceil(radius_m / spacing_m)))
    u = np.linspace(-radius_m, radius_m, 2 * n + 1)
    X, Y = np.meshgrid(u, u, indexing="ij")
    inside = X * X + Y * Y <= radius_m * radius_m * (1.0 + 1e-12)
    xy = np.stack([X[inside], Y[inside]], axis=1)
    d2 = np.sum(xy * xy, axis=1)
    lift = radius_m - np.sqrt(np.maximum(radius_m * radius_m - d2, 0.0))
    xy.flags.writeable = False
    lift.flags.writeable = False
    return xy, lift


def resting_heights_m(terrain: Terrain, xy_m: np.ndarray, palm_radius_m: float) -> np.ndarray:
    """Height of the foot frame when the palm sphere, centred above each (x, y) of (K, 2), rests on the terrain.

    Each terrain point under the sphere pushes the sphere up to at least its height minus the sphere's
    rise above its bottom there; the highest such push wins. The disk is sampled at a twelfth of the
    map's resolution (or of the radius, whichever is finer): on rough ground (Hurst 0.3, slopes of 5:1
    between grid points) a quarter left the palm up to 3 mm low.
    """
    xy_m = np.atleast_2d(np.asarray(xy_m, float))
    if palm_radius_m <= 0.0:
        return np.asarray(terrain.height(xy_m[:, 0], xy_m[:, 1]), float)
    spacing = min(getattr(terrain, "resolution_m", palm_radius_m), palm_radius_m) / 12.0
    off, lift = _disk_offsets(palm_radius_m, spacing)
    heights = terrain.height(xy_m[:, 0, None] + off[None, :, 0], xy_m[:, 1, None] + off[None, :, 1])
    return np.max(heights - lift[None, :], axis=1)


def resting_height_m(terrain: Terrain, x_m: float, y_m: float, palm_radius_m: float) -> float:
    """:func:`resting_heights_m` of one point."""
    return float(resting_heights_m(terrain, np.array([[x_m, y_m]]), palm_radius_m)[0])


def rest_field_m(terrain: Terrain, x0_m: float, y0_m: float, step_m: float, nx: int, ny: int,
                 palm_radius_m: float, oversample: int = 3) -> np.ndarray:
    """:func:`resting_heights_m` on the regular grid x0 + i step, y0 + j step ((nx, ny)), at once.

    The terrain is sampled once on a lattice ``oversample`` times finer than the grid; each node takes
    the highest push of the sphere's disk over that lattice.
    """
    fine = step_m / oversample
    r = int(np.ceil(palm_radius_m / fine))
    ix = np.arange(-r, (nx - 1) * oversample + r + 1)
    iy = np.arange(-r, (ny - 1) * oversample + r + 1)
    X, Y = np.meshgrid(x0_m + fine * ix, y0_m + fine * iy, indexing="ij")
    z = np.asarray(terrain.height(X, Y), float)
    a, b = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    d2 = (a * fine) ** 2 + (b * fine) ** 2
    inside = d2 <= palm_radius_m ** 2 * (1.0 + 1e-12)
    lift = palm_radius_m - np.sqrt(np.maximum(palm_radius_m ** 2 - d2[inside], 0.0))
    return _highest_push(z, r + a[inside], r + b[inside], lift, oversample, nx, ny)


@njit(cache=True)
def _highest_push(z, ia, ib, lift, oversample, nx, ny):  # pragma: no cover
    """out[i, j] = max_m z[i oversample + ia[m], j oversample + ib[m]] - lift[m] (compiled: ~500 disk
    offsets over a few hundred nodes were as many whole-grid numpy maxima)."""
    out = np.full((nx, ny), -np.inf)
    for i in range(nx):
        for j in range(ny):
            best = -np.inf
            for m in range(ia.shape[0]):
                v = z[i * oversample + ia[m], j * oversample + ib[m]] - lift[m]
                if v > best:
                    best = v
            out[i, j] = best
    return out


def warm_up() -> None:
    """Load (or compile) the kernel now, so a planner's first step does not pay for it."""
    _highest_push(np.zeros((3, 3)), np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1), 1, 2, 2)
