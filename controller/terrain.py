"""The planner's terrain knowledge: a regular height grid with bilinear height and normal queries.

The paper assumes the planner knows the terrain; the simulator builds its heightfield from the same
:class:`HeightMap`, so what the planner queries is what the robot walks on.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numba import njit

from controller.errors import AstroclimbError
from controller.kernel_arrays import kernel_array


class TerrainError(AstroclimbError):
    """A height map is malformed or cannot be read."""


class Terrain(Protocol):
    """What the planner may ask of the ground (world frame, metres)."""

    def height(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> np.ndarray:
        """Ground height at (x, y)."""
        ...

    def normal(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> np.ndarray:
        """Unit upward surface normal at (x, y), shape (..., 3)."""
        ...


@dataclass(frozen=True)
class HeightMap:
    """Heights ``z[ix, iy]`` at x = x0 + ix * res, y = y0 + iy * res (metres).

    Outside the grid the edge values continue (the grid should be larger than the walk).
    """

    z_m: np.ndarray  # (nx, ny)
    resolution_m: float
    origin_m: tuple[float, float]  # (x0, y0): world position of z_m[0, 0]

    def __post_init__(self) -> None:
        z = np.asarray(self.z_m)
        if z.ndim != 2 or min(z.shape) < 2:
            raise TerrainError(f"height map must be a 2-D grid of at least 2 x 2, got shape {z.shape}")
        if not np.all(np.isfinite(z)):
            raise TerrainError("height map holds non-finite heights")
        if not (np.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise TerrainError(f"height map resolution must be > 0 m, got {self.resolution_m}")
        object.__setattr__(self, "z_m", kernel_array(z))  # as the height kernel takes it (a copy only if needed)

    @classmethod
    def centred(cls, z_m: np.ndarray, resolution_m: float) -> "HeightMap":
        """A map whose centre is at the world origin."""
        nx, ny = np.shape(z_m)
        return cls(np.asarray(z_m, dtype=float), float(resolution_m),
                   (-(nx - 1) * resolution_m / 2.0, -(ny - 1) * resolution_m / 2.0))

    @classmethod
    def flat(cls, size_m: float = 1.0, resolution_m: float = 0.01, height_m: float = 0.0) -> "HeightMap":
        """A level plane, for tests and bring-up."""
        n = int(round(size_m / resolution_m)) + 1
        return cls.centred(np.full((n, n), float(height_m)), resolution_m)

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) covered by the grid."""
        nx, ny = self.z_m.shape
        x0, y0 = self.origin_m
        return x0, x0 + (nx - 1) * self.resolution_m, y0, y0 + (ny - 1) * self.resolution_m

    def _cell(self, x_m: np.ndarray | float, y_m: np.ndarray | float):
        nx, ny = self.z_m.shape
        fx = np.clip((np.asarray(x_m, dtype=float) - self.origin_m[0]) / self.resolution_m, 0.0, nx - 1.0)
        fy = np.clip((np.asarray(y_m, dtype=float) - self.origin_m[1]) / self.resolution_m, 0.0, ny - 1.0)
        ix = np.minimum(np.floor(fx).astype(int), nx - 2)
        iy = np.minimum(np.floor(fy).astype(int), ny - 2)
        return ix, iy, fx - ix, fy - iy

    def height(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> np.ndarray:
        """Bilinear height at (x, y) (any broadcastable shapes; compiled: the planner asks for ~10^4
        points per step, where numpy's dozen whole-array passes cost ~0.3 ms a call)."""
        x, y = np.broadcast_arrays(np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float))
        out = np.empty(x.shape)
        _bilinear(self.z_m, float(self.origin_m[0]), float(self.origin_m[1]), float(self.resolution_m),
                  kernel_array(x).reshape(-1), kernel_array(y).reshape(-1), out.reshape(-1))
        return out if out.ndim else out[()]

    def normal(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> np.ndarray:
        """Unit upward normal of the bilinear surface at (x, y)."""
        ix, iy, tx, ty = self._cell(x_m, y_m)
        z, r = self.z_m, self.resolution_m
        dzdx = ((1 - ty) * (z[ix + 1, iy] - z[ix, iy]) + ty * (z[ix + 1, iy + 1] - z[ix, iy + 1])) / r
        dzdy = ((1 - tx) * (z[ix, iy + 1] - z[ix, iy]) + tx * (z[ix + 1, iy + 1] - z[ix + 1, iy])) / r
        n = np.stack([-dzdx, -dzdy, np.ones_like(dzdx)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def save(self, path: Path | str) -> None:
        """Write the grid to ``path`` (.npy) and its placement to ``path`` + ``.json`` beside it."""
        path = Path(path)
        np.save(path, self.z_m)
        meta = {"resolution_m": self.resolution_m, "origin_m": list(self.origin_m)}
        Path(str(path) + ".json").write_text(json.dumps(meta))

    @classmethod
    def load(cls, path: Path | str) -> "HeightMap":
        """Read a map written by :meth:`save`; raises TerrainError naming the file on any problem."""
        path = Path(path)
        try:
            z = np.load(path, allow_pickle=False)
            meta = json.loads(Path(str(path) + ".json").read_text())
            return cls(np.asarray(z, dtype=float), float(meta["resolution_m"]),
                       (float(meta["origin_m"][0]), float(meta["origin_m"][1])))
        except TerrainError as exc:
            raise TerrainError(f"{path}: {exc}") from exc
        except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
            raise TerrainError(f"{path}: cannot read height map ({exc})") from exc


@njit(cache=True)
def _bilinear(z, x0, y0, res, xs, ys, out):  # pragma: no cover
    """out[k] = the bilinear interpolation of grid z at (xs[k], ys[k]), clamped to the grid's edge."""
    nx, ny = z.shape
    for k in range(xs.shape[0]):
        fx = min(max((xs[k] - x0) / res, 0.0), nx - 1.0)
        fy = min(max((ys[k] - y0) / res, 0.0), ny - 1.0)
        ix = min(int(np.floor(fx)), nx - 2)
        iy = min(int(np.floor(fy)), ny - 2)
        tx, ty = fx - ix, fy - iy
        out[k] = ((1.0 - tx) * (1.0 - ty) * z[ix, iy] + tx * (1.0 - ty) * z[ix + 1, iy]
                  + (1.0 - tx) * ty * z[ix, iy + 1] + tx * ty * z[ix + 1, iy + 1])
