"""Where to put a foot on the terrain: the palm is a sphere, not a point.

The foot frame is the palm's lowest point when the tibia stands vertical. Aiming that point at the
terrain height is right only on level ground: on a slope the sphere meets the ground first, a few
millimetres early and while still moving, and a foot pressed 2 mm into a 4000 N/m contact pulls 8 N.
So a foothold is the foot-frame position at which the palm sphere (tibia vertical) rests tangent on
the terrain.
"""

from __future__ import annotations

import numpy as np

from controller.terrain import Terrain

def _disk_offsets(radius_m: float, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample offsets (N, 2) on a square grid covering a disk, and the sphere's rise above its bottom."""
    n = max(2, int(np.ceil(radius_m / spacing_m)))
    u = np.linspace(-radius_m, radius_m, 2 * n + 1)
    X, Y = np.meshgrid(u, u, indexing="ij")
    inside = X * X + Y * Y <= radius_m * radius_m * (1.0 + 1e-12)
    xy = np.stack([X[inside], Y[inside]], axis=1)
    d2 = np.sum(xy * xy, axis=1)
    lift = radius_m - np.sqrt(np.maximum(radius_m * radius_m - d2, 0.0))
    return xy, lift


def resting_height_m(terrain: Terrain, x_m: float, y_m: float, palm_radius_m: float) -> float:
    """Height of the foot frame when the palm sphere, centred above (x, y), rests on the terrain.

    Each terrain point under the sphere pushes the sphere up to at least its height minus the sphere's
    rise above its bottom there; the highest such push wins. The disk is sampled at a quarter of the
    map's resolution (or of the radius, whichever is finer), so no grid feature slips between samples.
    """
    if palm_radius_m <= 0.0:
        return float(terrain.height(x_m, y_m))
    spacing = min(getattr(terrain, "resolution_m", palm_radius_m), palm_radius_m) / 4.0
    xy, lift = _disk_offsets(palm_radius_m, spacing)
    heights = terrain.height(x_m + xy[:, 0], y_m + xy[:, 1])
    return float(np.max(heights - lift))
