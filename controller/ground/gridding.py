"""Scan points (terrain frame) into a height grid: outliers out, heights interpolated, unseen cells
filled no higher than what the sensor saw around them.

A sensor sees the ground irregularly: dense where it looked straight at it, sparse at grazing angles,
not at all behind relief or where a return was lost. The grid says which cells it saw (``known``); the
others (holes) still need a height for the physics, and the only safe one is a low one: a hole is filled
with the lowest seen height on its rim, so no foot ever rests on a surface the sensor did not see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import Delaunay, cKDTree

from controller.terrain import HeightMap, TerrainError

_QUERY_CHUNK = 1 << 18  # points (or cells) per neighbour query / interpolation call: bounds the memory
_MAX_CELLS = 100_000_000  # 800 MB a float64 grid: a finer grid than this is a mistake, not a request
_ROBUST_SIGMA = 1.4826  # MAD -> standard deviation for Gaussian noise
_HEIGHT_SIGMAS = 6.0
_DISTANCE_FLOOR = 2.0  # x the median mean-neighbour distance: never an outlier below it (see remove_outliers)
_SMALL_TRIANGLE_CELLS = 64  # a triangle whose bounding box holds more cells is scanned cell by wanted cell
_INSIDE_TOL = 1e-9  # barycentric weight below 0 still inside (a cell centre on an edge or the hull)


@dataclass(frozen=True, eq=False)  # eq=False: array fields have no single truth value to compare by
class Gridded:
    """Heights ``z_m[i, j]`` at x = x0 + i * res, y = y0 + j * res (terrain frame, metres), with holes
    filled; ``known[i, j]`` is True where the sensor saw the cell (a point near its centre)."""

    z_m: np.ndarray  # (nx, ny) float64, holes filled
    known: np.ndarray  # (nx, ny) bool
    origin_m: tuple[float, float]  # (x0, y0) of cell [0, 0]
    resolution_m: float

    @property
    def hole_cells(self) -> int:
        """How many cells the sensor did not see."""
        return int(self.known.size - np.count_nonzero(self.known))

    @property
    def hole_fraction(self) -> float:
        """The share of the grid's cells that are holes, 0..1."""
        return self.hole_cells / self.known.size

    def height_map(self) -> HeightMap:
        """The filled heights as the planner's and simulator's :class:`HeightMap`."""
        return HeightMap(self.z_m, self.resolution_m, self.origin_m)


def remove_outliers(xyz_terrain_m: np.ndarray, k: int = 16, std_ratio: float = 3.0) -> np.ndarray:
    """A mask (N,) of the points to keep: False for the points either rule calls an outlier.

    - distance (statistical outlier removal): a point whose mean distance to its k nearest neighbours
      is above the mean + ``std_ratio`` standard deviations of that figure over all points (a stray
      return far from the surface has far neighbours), and above twice its median: on a clean, even
      scan the deviation is nearly 0, and the scan's own edge (whose points have neighbours on one side
      only, 1.3 to 1.8 times as far) would otherwise go as outliers;
    - height: a point whose z is more than 6 robust sigmas from the median z of its k neighbours, the
      sigma being 1.4826 x the neighbours' median absolute deviation, but at least 5 % of the point's
      mean neighbour distance (on exact, noise-free points the deviation is 0 and would make every
      rounding error an outlier). This catches a spike close to the surface that the distance rule lets
      through because its neighbours are near.
    """
    xyz = np.asarray(xyz_terrain_m, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise TerrainError(f"outlier removal: points must be an (N, 3) array, got shape {xyz.shape}")
    n = len(xyz)
    k = min(int(k), n - 1)
    if k < 2:
        return np.ones(n, dtype=bool)  # too few points to call any of them an outlier
    tree = cKDTree(xyz)
    mean_d = np.empty(n)
    height_out = np.empty(n, dtype=bool)
    z = xyz[:, 2]
    for start in range(0, n, _QUERY_CHUNK):
        stop = min(start + _QUERY_CHUNK, n)
        d, idx = tree.query(xyz[start:stop], k=k + 1, workers=-1)
        d, idx = d[:, 1:], idx[:, 1:]  # the first neighbour is the point itself
        mean_d[start:stop] = d.mean(axis=1)
        z_nbr = z[idx]
        med = np.median(z_nbr, axis=1)
        mad = np.median(np.abs(z_nbr - med[:, None]), axis=1)
        sigma = np.maximum(_ROBUST_SIGMA * mad, 0.05 * mean_d[start:stop])
        height_out[start:stop] = np.abs(z[start:stop] - med) > _HEIGHT_SIGMAS * sigma
    threshold = max(mean_d.mean() + std_ratio * mean_d.std(), _DISTANCE_FLOOR * float(np.median(mean_d)))
    distance_out = mean_d > threshold
    return ~(distance_out | height_out)


def median_spacing_m(xy_m: np.ndarray, tree: cKDTree | None = None) -> float:
    """The median distance from a point to its nearest other point in the plane (the scan's spacing);
    ``tree``: a cKDTree of these x-y points, if one is at hand."""
    xy = np.asarray(xy_m, dtype=np.float64)[:, :2]
    tree = cKDTree(xy) if tree is None else tree
    nearest = np.concatenate([tree.query(xy[s:s + _QUERY_CHUNK], k=2, workers=-1)[0][:, 1]
                              for s in range(0, len(xy), _QUERY_CHUNK)])
    return float(np.median(nearest))


def grid_points(xyz_terrain_m: np.ndarray, resolution_m: float,
                hole_radius_m: float | None = None) -> Gridded:
    """Grid the points (N, 3, terrain frame) at ``resolution_m`` over their x-y bounding box.

    Heights are the linear interpolation over the Delaunay triangulation of the points' x-y
    (:func:`linear_on_grid`). A cell is known when some point lies within ``hole_radius_m`` of its centre
    (default: the larger of 2 cells and 2.5 x the scan's median nearest-neighbour spacing) and it is
    inside the points' convex hull; every other cell is a hole, filled by :func:`fill_holes`. Memory
    grows with the points plus the cells, never with their product (the near-point test runs a block
    of rows at a time, the interpolation a block of triangles).

    Raises TerrainError when the points span less than two cells a side, the grid would be absurdly
    large, or fewer than 4 cells are known.
    """
    xyz = np.asarray(xyz_terrain_m, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) < 3 or not np.all(np.isfinite(xyz)):
        raise TerrainError(f"gridding: needs an (N >= 3, 3) array of finite points, got shape {xyz.shape}")
    res = float(resolution_m)
    if not (np.isfinite(res) and res > 0):
        raise TerrainError(f"gridding: resolution must be > 0 m, got {resolution_m!r}")
    xy, z = xyz[:, :2], xyz[:, 2]
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    nx, ny = (np.floor((hi - lo) / res + 1e-9).astype(int) + 1).tolist()
    if nx < 2 or ny < 2:
        raise TerrainError(f"gridding: the points span {hi[0] - lo[0]:.4g} m x {hi[1] - lo[1]:.4g} m, less "
                           f"than two {res} m cells a side")
    if nx * ny > _MAX_CELLS:
        raise TerrainError(f"gridding: {nx} x {ny} cells at {res} m is too many (at most {_MAX_CELLS:.0e})")
    tree = cKDTree(xy)
    if hole_radius_m is None:
        hole_radius_m = max(2.0 * res, 2.5 * median_spacing_m(xy, tree))
    if not (np.isfinite(hole_radius_m) and hole_radius_m > 0):
        raise TerrainError(f"gridding: hole radius must be > 0 m, got {hole_radius_m!r}")

    near = np.zeros((nx, ny), dtype=bool)
    gy = lo[1] + res * np.arange(ny)
    rows = max(1, _QUERY_CHUNK // ny)
    for i0 in range(0, nx, rows):  # a block of rows at a time: all cell centres would be 16 nx ny bytes
        i1 = min(i0 + rows, nx)
        cells = np.column_stack([np.repeat(lo[0] + res * np.arange(i0, i1), ny), np.tile(gy, i1 - i0)])
        d, _ = tree.query(cells, k=1, distance_upper_bound=hole_radius_m, workers=-1)
        near[i0:i1] = np.isfinite(d).reshape(i1 - i0, ny)
    del tree
    heights = linear_on_grid(xy, z, (float(lo[0]), float(lo[1])), res, near)
    known = near & np.isfinite(heights)  # outside the convex hull the interpolation gives NaN
    if np.count_nonzero(known) < 4:
        raise TerrainError(f"gridding: only {np.count_nonzero(known)} of {nx * ny} cells have a point "
                           f"within {hole_radius_m:.4g} m (need at least 4)")
    return Gridded(fill_holes(heights, known), known, (float(lo[0]), float(lo[1])), res)


def linear_on_grid(xy_m: np.ndarray, z_m: np.ndarray, origin_m: tuple[float, float], resolution_m: float,
                   wanted: np.ndarray) -> np.ndarray:
    """Heights (nx, ny) of the piecewise-linear surface over the Delaunay triangulation of ``xy_m``
    (values ``z_m``) at the cell centres x0 + i res, y0 + j res where ``wanted`` is True; NaN elsewhere
    and outside the convex hull.

    The same surface as ``scipy.interpolate.LinearNDInterpolator`` (the test checks it against it), got
    by scanning each triangle onto the cells of its bounding box instead of locating each cell in the
    triangulation: the interpolator's barycentric set-up runs LAPACK one triangle at a time, and with a
    multi-threaded OpenBLAS on a busy two-core host that took 3 to 8 s for 80 000 triangles instead of
    0.2 s. Here all of it is whole-array numpy, a block of triangles at a time.
    """
    xy = np.asarray(xy_m, dtype=np.float64)
    z = np.asarray(z_m, dtype=np.float64)
    wanted = np.asarray(wanted, dtype=bool)
    nx, ny = wanted.shape
    heights = np.full((nx, ny), np.nan)
    try:
        simplices = Delaunay(xy).simplices
    except Exception as exc:  # noqa: BLE001 - qhull's errors (all points on a line...) are the scan's
        raise TerrainError(f"gridding: no triangulation of the points' x-y ({_first_line(exc)})") from exc
    x0, y0 = origin_m
    corners = xy[simplices]  # (T, 3, 2)
    fmin = (corners.min(axis=1) - (x0, y0)) / resolution_m
    fmax = (corners.max(axis=1) - (x0, y0)) / resolution_m
    imin = np.clip(np.ceil(fmin[:, 0] - 1e-9), 0, nx).astype(np.int64)
    imax = np.clip(np.floor(fmax[:, 0] + 1e-9), -1, nx - 1).astype(np.int64)
    jmin = np.clip(np.ceil(fmin[:, 1] - 1e-9), 0, ny).astype(np.int64)
    jmax = np.clip(np.floor(fmax[:, 1] + 1e-9), -1, ny - 1).astype(np.int64)
    wi, wj = np.maximum(imax - imin + 1, 0), np.maximum(jmax - jmin + 1, 0)
    counts = wi * wj  # candidate cells of each triangle (its bounding box)
    small = np.flatnonzero((counts > 0) & (counts <= _SMALL_TRIANGLE_CELLS))
    # most triangles of a scan cover a few cells: enumerate their boxes' cells all at once, in blocks
    ends = np.cumsum(counts[small])
    start = 0
    while start < len(small):
        base = ends[start - 1] if start else 0
        stop = max(start + 1, int(np.searchsorted(ends, base + _QUERY_CHUNK * 4, side="right")))
        block = small[start:stop]
        c = counts[block]
        tri = np.repeat(block, c)
        local = np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
        i = imin[tri] + local // wj[tri]
        j = jmin[tri] + local % wj[tri]
        _barycentric_into(heights, wanted, xy, z, simplices, tri, i, j, origin_m, resolution_m)
        start = stop
    # the few long ones (slivers along the hull, across a concave gap): only their wanted cells
    for t in np.flatnonzero(counts > _SMALL_TRIANGLE_CELLS):
        di, dj = np.nonzero(wanted[imin[t]:imax[t] + 1, jmin[t]:jmax[t] + 1])
        if len(di):
            _barycentric_into(heights, wanted, xy, z, simplices, np.full(len(di), t), imin[t] + di,
                              jmin[t] + dj, origin_m, resolution_m)
    return heights


def _barycentric_into(heights: np.ndarray, wanted: np.ndarray, xy: np.ndarray, z: np.ndarray,
                      simplices: np.ndarray, tri: np.ndarray, i: np.ndarray, j: np.ndarray,
                      origin_m: tuple[float, float], resolution_m: float) -> None:
    """Write into ``heights[i, j]`` the linear interpolation of triangle ``tri`` at the cell centres
    that are wanted and inside it (a cell on an edge shared by two triangles gets the same height from
    either, up to rounding)."""
    keep = wanted[i, j]
    tri, i, j = tri[keep], i[keep], j[keep]
    a, b, c = (simplices[tri, k] for k in range(3))
    px = origin_m[0] + resolution_m * i - xy[a, 0]
    py = origin_m[1] + resolution_m * j - xy[a, 1]
    ux, uy = xy[b, 0] - xy[a, 0], xy[b, 1] - xy[a, 1]
    vx, vy = xy[c, 0] - xy[a, 0], xy[c, 1] - xy[a, 1]
    with np.errstate(divide="ignore", invalid="ignore"):  # a degenerate sliver: NaN weights, not inside
        det = ux * vy - vx * uy
        lb = (px * vy - vx * py) / det
        lc = (ux * py - px * uy) / det
    la = 1.0 - lb - lc
    inside = (la >= -_INSIDE_TOL) & (lb >= -_INSIDE_TOL) & (lc >= -_INSIDE_TOL)
    heights[i[inside], j[inside]] = (la * z[a] + lb * z[b] + lc * z[c])[inside]


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"[:300]


def fill_holes(z_m: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Heights with every hole cell set to the lowest known height on its hole's rim.

    A hole is a connected component (8-neighbour) of cells not known; its rim is the known cells that
    touch it (the component dilated by one cell, less the component). All its cells get the rim's
    minimum, so the filled surface is nowhere above what the sensor saw around the hole: conservative
    for a foot (it may find no ground where there is some, never ground where there is none). The rims
    of all holes are found at once, from the eight one-cell shifts of the label image.
    """
    z = np.array(z_m, dtype=np.float64)
    known = np.asarray(known, dtype=bool)
    holes = ~known
    labels, count = ndimage.label(holes, structure=np.ones((3, 3), dtype=bool))
    if count == 0:
        return z
    if not np.any(known):
        raise TerrainError("hole filling: no known cell to fill the holes from")
    rim_min = np.full(count + 1, np.inf)
    padded = np.pad(labels, 1)
    nx, ny = labels.shape
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di == 0 and dj == 0:
                continue
            neighbour = padded[1 + di:1 + di + nx, 1 + dj:1 + dj + ny]  # label of the cell at (i+di, j+dj)
            rim = known & (neighbour > 0)
            np.minimum.at(rim_min, neighbour[rim], z[rim])
    z[holes] = rim_min[labels[holes]]
    return z
