"""The ground from a scan, ready for the planner and the physics: :func:`load_ground` reads a point
cloud (.pcd, .ply) or a height map (.npy) into a :class:`ScannedGround`, a height map in the terrain
frame with the cells the sensor saw marked, and where every figure came from.

A point cloud goes: read (finite points only) -> regression frame (z = the plane normal, towards the
sensor) -> points into that frame -> outliers removed -> gridded (linear over the Delaunay triangulation,
holes filled with the lowest height on their rim). A .npy height map is read as ``astroclimb run
--terrain`` reads it (:meth:`controller.terrain.HeightMap.load`: the resolution and origin from the
``.npy.json`` beside it), or, with no such file, centred on the origin at the requested resolution; its
frame is the identity, and its NaN cells are its holes.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.ground.frame import TerrainFrame, regression_frame
from controller.ground.gridding import Gridded, fill_holes, grid_points, remove_outliers
from controller.ground.scan_io import HEIGHT_MAP_SUFFIXES, file_sha256, read_points
from controller.terrain import HeightMap, TerrainError

NPY_FORMAT = "npy"


@dataclass(frozen=True)
class Provenance:
    """Where a ground came from and how much of it the sensor saw.

    For a point cloud ``points_read`` counts the file's points and ``non_finite_dropped`` its NaN or
    infinite ones; for a .npy height map they count its cells and its non-finite (hole) cells.
    ``extent_m`` is (x_min, x_max, y_min, y_max) of the grid in the terrain frame; ``hole_cells`` and
    ``hole_fraction`` the grid's cells the sensor did not see (filled, see :func:`fill_holes`).
    """

    path: str
    format: str  # "pcd-ascii", "pcd-binary", "pcd-binary_compressed", "ply-ascii", "ply-binary", "npy"
    sha256: str
    points_read: int
    non_finite_dropped: int
    outliers_removed: int
    resolution_m: float
    extent_m: tuple[float, float, float, float]
    hole_cells: int
    hole_fraction: float

    def as_dict(self) -> dict:
        """JSON-able fields."""
        d = dataclasses.asdict(self)
        d["extent_m"] = list(self.extent_m)
        return d


@dataclass(frozen=True, eq=False)  # eq=False: array fields have no single truth value to compare by
class ScannedGround:
    """A scanned ground in its terrain frame: the filled height map, which of its cells were seen
    (``known``, the map's shape), the frame it is in, the kept points (terrain frame; empty for a .npy
    source) to grid again at another resolution, its provenance and the seconds each stage took
    (``read_s``, ``frame_s``, ``outliers_s``, ``grid_s``)."""

    height_map: HeightMap
    known: np.ndarray  # (nx, ny) bool
    frame: TerrainFrame
    points_terrain_m: np.ndarray  # (N, 3)
    provenance: Provenance
    stages_s: dict[str, float]

    def regrid(self, resolution_m: float) -> Gridded:
        """The same source gridded at another resolution (e.g. 2 mm for scoring footholds).

        A scan's kept points are gridded again (same rules, same frame); a .npy height map is resampled
        bilinearly from its filled heights over the same extent, a cell known when the source cell
        nearest to it is.
        """
        res = float(resolution_m)
        if not (np.isfinite(res) and res > 0):
            raise TerrainError(f"regrid: resolution must be > 0 m, got {resolution_m!r}")
        if self.provenance.format != NPY_FORMAT:
            return grid_points(self.points_terrain_m, res)
        return resample(self.height_map, self.known, res)

    def summary(self) -> dict:
        """JSON-able: the frame, the provenance, the stage times and the kept point count."""
        return {"frame": self.frame.as_dict(), "provenance": self.provenance.as_dict(),
                "stages_s": dict(self.stages_s), "points_kept": int(len(self.points_terrain_m))}


def resample(hm: HeightMap, known: np.ndarray | None, resolution_m: float) -> Gridded:
    """``hm`` resampled bilinearly at ``resolution_m`` over its extent; a cell is known when the source cell
    nearest to it is (``known`` of ``hm``'s shape; None: every cell)."""
    res = float(resolution_m)
    x_min, x_max, y_min, y_max = hm.extent_m
    nx = int(np.floor((x_max - x_min) / res + 1e-9)) + 1
    ny = int(np.floor((y_max - y_min) / res + 1e-9)) + 1
    if nx < 2 or ny < 2:
        raise TerrainError(f"regrid: {res} m is coarser than the map's extent allows (need 2 cells a side)")
    gx, gy = np.meshgrid(x_min + res * np.arange(nx), y_min + res * np.arange(ny), indexing="ij")
    z = np.asarray(hm.height(gx, gy), dtype=float)
    if known is None:
        return Gridded(z, np.ones(z.shape, bool), (float(x_min), float(y_min)), res)
    src_nx, src_ny = known.shape
    ix = np.clip(np.rint((gx - hm.origin_m[0]) / hm.resolution_m).astype(int), 0, src_nx - 1)
    iy = np.clip(np.rint((gy - hm.origin_m[1]) / hm.resolution_m).astype(int), 0, src_ny - 1)
    return Gridded(z, known[ix, iy], (float(x_min), float(y_min)), res)


def load_ground(path: Path | str, resolution_m: float = 0.005) -> ScannedGround:
    """Read a scan (.pcd, .ply) or a height map (.npy) into a :class:`ScannedGround`.

    ``resolution_m`` is the grid of a scan, and of a .npy map without its ``.npy.json`` placement (one
    with it keeps its own). Raises TerrainError naming the file for anything wrong with it.
    """
    path = Path(path)
    res = float(resolution_m)
    if not (np.isfinite(res) and res > 0):
        raise TerrainError(f"{path}: resolution must be > 0 m, got {resolution_m!r}")
    if path.suffix.lower() in HEIGHT_MAP_SUFFIXES:
        return _load_height_map(path, res)
    t0 = time.perf_counter()
    scan = read_points(path)  # an unknown extension raises here, naming the supported formats
    t1 = time.perf_counter()
    frame = regression_frame(scan.xyz_m)
    points = frame.to_terrain(scan.xyz_m)
    t2 = time.perf_counter()
    kept = remove_outliers(points)
    points = points[kept]
    t3 = time.perf_counter()
    try:
        grid = grid_points(points, res)
    except TerrainError as exc:
        raise TerrainError(f"{path}: {exc}") from exc
    t4 = time.perf_counter()
    height_map = grid.height_map()
    provenance = Provenance(scan.path, scan.format, scan.sha256, scan.points_read, scan.non_finite_dropped,
                            int(len(kept) - np.count_nonzero(kept)), res, height_map.extent_m,
                            grid.hole_cells, grid.hole_fraction)
    stages = {"read_s": t1 - t0, "frame_s": t2 - t1, "outliers_s": t3 - t2, "grid_s": t4 - t3}
    return ScannedGround(height_map, grid.known, frame, points, provenance, stages)


def _load_height_map(path: Path, resolution_m: float) -> ScannedGround:
    """A .npy grid z[ix, iy] (as HeightMap.save writes it), NaN cells as holes, identity frame."""
    t0 = time.perf_counter()
    if not path.is_file():
        raise TerrainError(f"{path}: no such file")
    try:
        z = np.asarray(np.load(path, allow_pickle=False), dtype=np.float64)
    except (OSError, ValueError, TypeError) as exc:
        raise TerrainError(f"{path}: cannot read it as a .npy height map ({exc})") from exc
    if z.ndim != 2 or min(z.shape) < 2:
        raise TerrainError(f"{path}: a height map must be a 2-D grid of at least 2 x 2, got shape {z.shape}")
    meta_path = Path(str(path) + ".json")
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
            res = float(meta["resolution_m"])
            origin = (float(meta["origin_m"][0]), float(meta["origin_m"][1]))
        except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
            raise TerrainError(f"{meta_path}: cannot read the height map's placement ({exc})") from exc
    else:
        res = resolution_m
        origin = (-(z.shape[0] - 1) * res / 2.0, -(z.shape[1] - 1) * res / 2.0)  # HeightMap.centred's rule
    known = np.isfinite(z)
    if np.count_nonzero(known) < 4:
        raise TerrainError(f"{path}: only {np.count_nonzero(known)} of {z.size} cells are finite (need at least 4)")
    t1 = time.perf_counter()
    try:
        height_map = HeightMap(fill_holes(np.where(known, z, np.nan), known), res, origin)
    except TerrainError as exc:
        raise TerrainError(f"{path}: {exc}") from exc
    t2 = time.perf_counter()
    holes = int(z.size - np.count_nonzero(known))
    provenance = Provenance(str(path), NPY_FORMAT, file_sha256(path), int(z.size), holes, 0, res,
                            height_map.extent_m, holes, holes / z.size)
    stages = {"read_s": t1 - t0, "frame_s": 0.0, "outliers_s": 0.0, "grid_s": t2 - t1}
    return ScannedGround(height_map, known, TerrainFrame.identity(), np.empty((0, 3)), provenance, stages)
