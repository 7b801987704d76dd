"""Graspability of every cell of a height grid for a spine gripper, the graspable targets, and a cache.

A cell's score (0..1) says how well the gripper's mask (:mod:`controller.ground.gripper`) fits the
terrain with its palm on the cell's surface point: the share of the mask's SOLID voxels the rock fills,
times the share of its CLEAR voxels the rock leaves free (:mod:`controller.ground.grasp_kernel` gives
the exact definition). A cell is graspable at or above a threshold (the lab's 90 %). Targets are the
graspable cells clustered the way the lab's detector does it (32 mm), one point per cluster.

Input is the terrain frame (z along the regression-plane normal, the plane at z = 0) as a regular
grid: ``z_m[i, j]`` at x = x0 + i res, y = y0 + j res, and ``known`` (False where the sensor saw
nothing: never graspable, and no mask may touch it), as :class:`controller.ground.gridding.Gridded`
holds it.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from controller.ground.grasp_kernel import grasp_scores
from controller.ground.gripper import GripperGeometry, gripper_mask
from controller.terrain import TerrainError

CACHE_FORMAT_VERSION = 1
METHOD = ("voxel mask (solid cone to the closed spine tips, clear finger sweep), scored per cell from exact "
          "column counts: (solid filled / n_solid) x (1 - clear filled / n_clear), no approximation")
_MAX_CELLS = 100_000_000


@dataclass(frozen=True, eq=False)  # eq=False: array fields have no single truth value to compare by
class GraspMap:
    """Scores of a grid's cells for one gripper (read-only arrays).

    ``scores[i, j]`` (float32, 0..1) is the cell at x = x0 + i res, y = y0 + j res; the grid it was
    scored on (``z_m``, ``known``) travels with it, so targets get their heights from it.
    """

    scores: np.ndarray  # (nx, ny) float32
    z_m: np.ndarray  # (nx, ny) float64
    known: np.ndarray  # (nx, ny) bool
    origin_m: tuple[float, float]
    resolution_m: float
    gripper: GripperGeometry
    threshold: float
    method: str = METHOD

    @property
    def graspable_mask(self) -> np.ndarray:
        """(nx, ny) bool: the cells scoring at or above the threshold."""
        return self.scores >= self.threshold

    @property
    def graspable_fraction(self) -> float:
        """The share of the known cells that are graspable."""
        n = int(np.count_nonzero(self.known))
        return float(np.count_nonzero(self.graspable_mask)) / n if n else 0.0

    def _cell_index(self, x_m, y_m) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        x, y = np.broadcast_arrays(x, y)
        fi = (x - self.origin_m[0]) / self.resolution_m
        fj = (y - self.origin_m[1]) / self.resolution_m
        bad = ~(np.isfinite(fi) & np.isfinite(fj))
        ci = np.rint(np.where(bad, -10.0, np.clip(fi, -10.0, self.scores.shape[0] + 10.0))).astype(np.int64)
        cj = np.rint(np.where(bad, -10.0, np.clip(fj, -10.0, self.scores.shape[1] + 10.0))).astype(np.int64)
        return ci.reshape(-1), cj.reshape(-1), x.shape

    def score_at(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> np.ndarray:
        """The best score within one cell of each point (the nearest cell and its 8 neighbours; cells off
        the grid count 0): a foot aimed at a point lands within about a cell of it. Any broadcastable
        shapes; a NaN coordinate scores 0."""
        ci, cj, shape = self._cell_index(x_m, y_m)
        nx, ny = self.scores.shape
        best = np.zeros(ci.shape, dtype=np.float32)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                i, j = ci + di, cj + dj
                inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
                vals = np.zeros(ci.shape, dtype=np.float32)
                vals[inside] = self.scores[i[inside], j[inside]]
                np.maximum(best, vals, out=best)
        best = best.reshape(shape)
        return best if best.ndim else best[()]

    def graspable(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> np.ndarray:
        """score_at(x, y) >= threshold."""
        return np.asarray(self.score_at(x_m, y_m)) >= self.threshold


@dataclass(frozen=True)
class GraspTarget:
    """One cluster of graspable cells: its score-weighted centroid (terrain frame; z from the grid
    there), its best score, and how many cells it has."""

    xyz_m: tuple[float, float, float]
    score: float
    cells: int


def _check_grid(z_m, known, resolution_m, origin_m) -> tuple[np.ndarray, np.ndarray, float, tuple[float, float]]:
    z = np.asarray(z_m)
    if z.ndim != 2 or min(z.shape) < 1:
        raise TerrainError(f"graspability: z_m must be a 2-D grid, got shape {z.shape}")
    if z.size > _MAX_CELLS:
        raise TerrainError(f"graspability: {z.shape[0]} x {z.shape[1]} cells is too large (at most {_MAX_CELLS})")
    if not np.issubdtype(z.dtype, np.number) or np.issubdtype(z.dtype, np.complexfloating):
        raise TerrainError(f"graspability: z_m must hold real numbers, got dtype {z.dtype}")
    k = np.asarray(known)
    if k.shape != z.shape:
        raise TerrainError(f"graspability: known has shape {k.shape}, z_m {z.shape}: they must match")
    if k.dtype != np.bool_:
        raise TerrainError(f"graspability: known must be a boolean grid, got dtype {k.dtype}")
    z = np.array(z, dtype=np.float64, order="C")  # our own copy: the map keeps it
    bad = k & ~np.isfinite(z)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise TerrainError(f"graspability: z_m holds {int(bad.sum())} non-finite heights in known cells "
                           f"(first at [{i}, {j}]: {z[i, j]})")
    try:
        res = float(resolution_m)
        origin = (float(origin_m[0]), float(origin_m[1]))
        extra = len(origin_m) != 2
    except (TypeError, ValueError, IndexError) as exc:
        raise TerrainError(f"graspability: resolution_m must be a number and origin_m two numbers ({exc})") from exc
    if extra or not all(math.isfinite(o) for o in origin):
        raise TerrainError(f"graspability: origin_m must be two finite numbers, got {origin_m!r}")
    if not (math.isfinite(res) and res > 0.0):
        raise TerrainError(f"graspability: resolution_m must be > 0 m, got {resolution_m!r}")
    return z, np.array(k, dtype=bool), res, origin


def score_grid(z_m: np.ndarray, known: np.ndarray, resolution_m: float, origin_m: tuple[float, float],
               gripper: GripperGeometry = GripperGeometry(), threshold: float = 0.9) -> GraspMap:
    """Every cell's score for ``gripper`` on the grid (the mask built at the grid's resolution).

    ``z_m`` may hold anything (NaN too) in unknown cells: those heights are never read as rock. Raises
    TerrainError for a malformed grid (not 2-D, ``known`` of another shape or not boolean, a non-finite
    height in a known cell, a bad resolution or origin), a threshold outside (0, 1], or a resolution
    too coarse for the gripper's mask.
    """
    z, known_b, res, origin = _check_grid(z_m, known, resolution_m, origin_m)
    if not isinstance(gripper, GripperGeometry):
        raise TerrainError(f"graspability: gripper must be a GripperGeometry, got {type(gripper).__name__}")
    try:
        thr = float(threshold)
    except (TypeError, ValueError) as exc:
        raise TerrainError(f"graspability: threshold must be a number in (0, 1], got {threshold!r}") from exc
    if not (0.0 < thr <= 1.0):
        raise TerrainError(f"graspability: threshold must be in (0, 1], got {threshold!r}")
    mask = gripper_mask(gripper, res)
    heights = np.where(known_b, z, 0.0) if not known_b.all() else z  # unknown heights: any finite value
    unknown = np.ascontiguousarray(~known_b, dtype=np.uint8)
    scores = np.empty(z.shape, dtype=np.float32)
    work = np.empty((3,) + z.shape, dtype=np.float64)
    grasp_scores(np.ascontiguousarray(heights), unknown, np.ascontiguousarray(mask.columns), -mask.top_layers,
                 mask.layers, mask.n_solid, mask.n_clear, mask.voxel_m, mask.radius_cells, scores, work)
    del work
    for a in (scores, z, known_b):
        a.setflags(write=False)
    return GraspMap(scores=scores, z_m=z, known=known_b, origin_m=origin, resolution_m=res, gripper=gripper,
                    threshold=thr)


def _height_at(gm: GraspMap, x: float, y: float, fallback_z: float) -> float:
    """Bilinear grid height at (x, y) when its four cells are known, else ``fallback_z``."""
    fi = (x - gm.origin_m[0]) / gm.resolution_m
    fj = (y - gm.origin_m[1]) / gm.resolution_m
    nx, ny = gm.z_m.shape
    i0 = int(min(max(math.floor(fi), 0), max(nx - 2, 0)))
    j0 = int(min(max(math.floor(fj), 0), max(ny - 2, 0)))
    i1, j1 = min(i0 + 1, nx - 1), min(j0 + 1, ny - 1)
    if not gm.known[[i0, i0, i1, i1], [j0, j1, j0, j1]].all():
        return fallback_z
    ti = min(max(fi - i0, 0.0), 1.0)
    tj = min(max(fj - j0, 0.0), 1.0)
    z = gm.z_m
    return float((1 - ti) * (1 - tj) * z[i0, j0] + ti * (1 - tj) * z[i1, j0]
                 + (1 - ti) * tj * z[i0, j1] + ti * tj * z[i1, j1])


def graspable_targets(grasp_map: GraspMap, min_height_m: float = 0.0, cluster_m: float = 0.032) -> list[GraspTarget]:
    """The graspable cells at or above ``min_height_m`` (terrain frame: the regression plane is z = 0,
    so the default keeps what stands above it, as the lab's detector drops its low targets), clustered
    by single linkage at ``cluster_m`` (two cells closer than that are in one cluster, also through a
    chain), one target per cluster: its score-weighted centroid, z from the grid there (the bilinear
    height, or the cluster cell's nearest the centroid where the grid is unknown around it), its best
    score. Best first (score, then size).

    How: 8-connected components (scipy.ndimage.label) are clusters already; two components merge when
    their nearest cells are within ``cluster_m``, and those nearest cells are always on the components'
    edges, so only edge cells go into the k-d tree's pair search.
    """
    try:
        floor_z = float(min_height_m)
        link = float(cluster_m)
    except (TypeError, ValueError) as exc:
        raise TerrainError(f"graspable targets: min_height_m and cluster_m must be numbers ({exc})") from exc
    if math.isnan(floor_z):
        raise TerrainError("graspable targets: min_height_m must be a number, got NaN")
    if not (math.isfinite(link) and link >= 0.0):
        raise TerrainError(f"graspable targets: cluster_m must be >= 0 m, got {cluster_m!r}")
    gm = grasp_map
    cells = gm.graspable_mask & gm.known & (gm.z_m >= floor_z)
    if not cells.any():
        return []
    eight = np.ones((3, 3), dtype=bool)
    labels, n = ndimage.label(cells, structure=eight)
    res = gm.resolution_m
    if n > 1 and link >= res:
        edge = cells & ~ndimage.binary_erosion(cells, structure=eight, border_value=0)
        ei, ej = np.nonzero(edge)
        pts = np.column_stack((ei, ej)).astype(np.float64) * res
        pairs = cKDTree(pts).query_pairs(r=link * (1.0 + 1e-12), output_type="ndarray")
        if len(pairs):
            la = labels[ei[pairs[:, 0]], ej[pairs[:, 0]]] - 1
            lb = labels[ei[pairs[:, 1]], ej[pairs[:, 1]]] - 1
            keep = la != lb
            graph = coo_matrix((np.ones(int(keep.sum())), (la[keep], lb[keep])), shape=(n, n))
            _, comp = connected_components(graph, directed=False)
            remap = np.concatenate(([-1], comp))
            labels = np.where(labels > 0, remap[labels] + 1, 0)
            n = int(comp.max()) + 1
    ci, cj = np.nonzero(labels)
    lab = labels[ci, cj] - 1
    w = gm.scores[ci, cj].astype(np.float64)
    count = np.bincount(lab, minlength=n)
    wsum = np.bincount(lab, weights=w, minlength=n)
    xs = gm.origin_m[0] + ci * res
    ys = gm.origin_m[1] + cj * res
    cx = np.bincount(lab, weights=w * xs, minlength=n) / wsum
    cy = np.bincount(lab, weights=w * ys, minlength=n) / wsum
    best = np.full(n, -np.inf)
    np.maximum.at(best, lab, w)
    targets = []
    for c in range(n):
        if count[c] == 0:
            continue
        members = lab == c
        near = np.argmin((xs[members] - cx[c]) ** 2 + (ys[members] - cy[c]) ** 2)
        fallback = float(gm.z_m[ci[members][near], cj[members][near]])
        z = _height_at(gm, float(cx[c]), float(cy[c]), fallback)
        targets.append(GraspTarget(xyz_m=(float(cx[c]), float(cy[c]), z), score=float(best[c]), cells=int(count[c])))
    targets.sort(key=lambda t: (-t.score, -t.cells))
    return targets


# ---------------------------------------------------------------------------------------------- cache

def default_cache_dir() -> Path:
    """``$ASTROCLIMB_CACHE`` when set, else ``~/.cache/astroclimb/grasp``."""
    env = os.environ.get("ASTROCLIMB_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "astroclimb" / "grasp"


def cache_key(key: str, gripper: GripperGeometry, resolution_m: float, threshold: float) -> str:
    """sha256 (hex) of the caller's key, the gripper's fields, the resolution, the threshold and the cache
    format version: what a cached map depends on besides the terrain the key names."""
    doc = json.dumps({"key": key, "gripper": gripper.as_dict(), "resolution_m": float(resolution_m),
                      "threshold": float(threshold), "format": CACHE_FORMAT_VERSION}, sort_keys=True)
    return hashlib.sha256(doc.encode("utf-8")).hexdigest()


def _save(path: Path, gm: GraspMap, digest: str) -> None:
    meta = json.dumps({"gripper": gm.gripper.as_dict(), "origin_m": list(gm.origin_m),
                       "resolution_m": gm.resolution_m, "threshold": gm.threshold, "method": gm.method,
                       "format": CACHE_FORMAT_VERSION, "digest": digest})
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, scores=gm.scores, z_m=gm.z_m, known=gm.known, meta=np.array(meta))
        os.replace(tmp, path)  # whole or not at all: a reader never sees half a file
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _load(path: Path, digest: str) -> GraspMap | None:
    """The map stored at ``path`` if it is whole and is the one ``digest`` names; else None."""
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"][()]))
            scores = np.array(data["scores"], dtype=np.float32)
            z = np.array(data["z_m"], dtype=np.float64)
            known = np.array(data["known"], dtype=bool)
        if meta.get("format") != CACHE_FORMAT_VERSION or meta.get("digest") != digest:
            return None
        if scores.ndim != 2 or z.shape != scores.shape or known.shape != scores.shape:
            return None
        for a in (scores, z, known):
            a.setflags(write=False)
        return GraspMap(scores=scores, z_m=z, known=known,
                        origin_m=(float(meta["origin_m"][0]), float(meta["origin_m"][1])),
                        resolution_m=float(meta["resolution_m"]), gripper=GripperGeometry(**meta["gripper"]),
                        threshold=float(meta["threshold"]), method=str(meta["method"]))
    except (OSError, ValueError, KeyError, TypeError, IndexError, EOFError, zipfile.BadZipFile, TerrainError):
        return None


def cached_grasp_map(key: str, compute: Callable[[], GraspMap], cache_dir: Path | None = None, *,
                     gripper: GripperGeometry = GripperGeometry(), resolution_m: float = 0.002,
                     threshold: float = 0.9) -> GraspMap:
    """The map ``compute()`` gives, from the cache when it holds it.

    ``key`` names the terrain (e.g. a scan file and its digest); the file is
    ``cache_dir / <sha256>.npz``, the digest of :func:`cache_key` over the key, ``gripper``,
    ``resolution_m`` and ``threshold`` (and the format version), so another gripper, resolution or
    threshold is another entry. A second call loads instead of computing; a missing, corrupt or
    foreign file is computed again and rewritten, never an exception. ``compute`` must give a map of
    that gripper, resolution and threshold (TerrainError otherwise: the entry would be misnamed).
    """
    if not isinstance(key, str):
        raise TerrainError(f"grasp cache: key must be a string, got {type(key).__name__}")
    digest = cache_key(key, gripper, resolution_m, threshold)
    path = Path(cache_dir if cache_dir is not None else default_cache_dir()) / f"{digest}.npz"
    if path.is_file():
        loaded = _load(path, digest)
        if loaded is not None:
            return loaded
    gm = compute()
    if not isinstance(gm, GraspMap):
        raise TerrainError(f"grasp cache: compute() must return a GraspMap, got {type(gm).__name__}")
    if gm.gripper != gripper or not math.isclose(gm.resolution_m, float(resolution_m), rel_tol=1e-12) \
            or not math.isclose(gm.threshold, float(threshold), rel_tol=1e-12):
        raise TerrainError(f"grasp cache: compute() gave a map for another gripper, resolution "
                           f"({gm.resolution_m}) or threshold ({gm.threshold}) than the key's "
                           f"({resolution_m}, {threshold})")
    try:
        _save(path, gm, digest)
    except OSError:
        pass  # a cache that cannot be written is no cache, not an error: the map is still right
    return gm
