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

_RINGS = 4
_PER_RING = 12


def _disk_offsets(radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample offsets (N, 2) covering a disk, and the sphere's height above its bottom at each."""
    pts = [np.zeros(2)]
    for k in range(1, _RINGS + 1):
        rho = radius_m * k / _RINGS
        ang = np.linspace(0.0, 2 * np.pi, _PER_RING, endpoint=False) + k * 0.3
        pts.extend(rho * np.stack([np.cos(ang), np.sin(ang)], axis=1))
    xy = np.vstack(pts)
    d2 = np.sum(xy * xy, axis=1)
    lift = radius_m - np.sqrt(np.maximum(radius_m * radius_m - d2, 0.0))
    return xy, lift


def resting_height_m(terrain: Terrain, x_m: float, y_m: float, palm_radius_m: float) -> float:
    """Height of the foot frame when the palm sphere, centred above (x, y), rests on the terrain.

    Each terrain point under the sphere pushes the sphere up to at least its height minus the sphere's
    rise above its bottom there; the highest such push wins.
    """
    if palm_radius_m <= 0.0:
        return float(terrain.height(x_m, y_m))
    xy, lift = _disk_offsets(palm_radius_m)
    heights = terrain.height(x_m + xy[:, 0], y_m + xy[:, 1])
    return float(np.max(heights - lift))
