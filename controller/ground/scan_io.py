"""Point clouds read from a file: a PCD (v0.7: ascii, binary, binary_compressed) with pypcd4, a PLY
(ascii, binary) with plyfile; no hand-written parser for either.

Real clouds differ in their fields (``x y z rgb``, ``x y z rgb normal_x normal_y normal_z curvature``,
``intensity curvature normal_x normal_y normal_z x y z``...): x, y and z are taken by name wherever they
sit, every other field is ignored. Real clouds also hold NaN points (an organised cloud marks each pixel
without a return that way): non-finite points are dropped and counted. Every failure is a
:class:`~controller.terrain.TerrainError` naming the file and what is wrong with it, never a library's
own exception.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.terrain import TerrainError

POINT_CLOUD_SUFFIXES = (".pcd", ".ply")
HEIGHT_MAP_SUFFIXES = (".npy",)
SUPPORTED_SUFFIXES = POINT_CLOUD_SUFFIXES + HEIGHT_MAP_SUFFIXES
MIN_POINTS = 3  # a plane (the terrain frame) needs three points


@dataclass(frozen=True, eq=False)  # eq=False: an array field has no single truth value to compare by
class ScanPoints:
    """The finite points of one scan file, in the file's own frame (metres).

    ``format`` is one of "pcd-ascii", "pcd-binary", "pcd-binary_compressed", "ply-ascii", "ply-binary";
    ``points_read`` counts every point the file holds, ``non_finite_dropped`` those with a NaN or
    infinite coordinate (so ``len(xyz_m) == points_read - non_finite_dropped``); ``sha256`` is the hex
    digest of the file's bytes, so a result can be traced to the exact file it came from.
    """

    xyz_m: np.ndarray  # (N, 3) float64
    path: str
    format: str
    points_read: int
    non_finite_dropped: int
    sha256: str


def file_sha256(path: Path | str) -> str:
    """Hex SHA-256 of the file's bytes (read in 1 MiB blocks: a scan may be hundreds of MB)."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as fp:
            for block in iter(lambda: fp.read(1 << 20), b""):
                digest.update(block)
    except OSError as exc:
        raise TerrainError(f"{path}: cannot read the file ({exc})") from exc
    return digest.hexdigest()


def read_points(path: Path | str) -> ScanPoints:
    """The finite x, y, z points of a .pcd or .ply point cloud, as float64.

    Raises TerrainError naming the file when it is missing, of another format (naming the supported
    ones), unreadable by its library (with the library's message), without x, y and z fields, or
    left with fewer than three finite points (an empty or all-NaN cloud).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in HEIGHT_MAP_SUFFIXES:
        raise TerrainError(f"{path}: a .npy file is a height map, not a point cloud "
                           "(controller.ground.scanned.load_ground reads both)")
    if suffix not in POINT_CLOUD_SUFFIXES:
        raise TerrainError(f"{path}: unsupported terrain file {suffix or '(no extension)'!r}; supported: "
                           ".pcd and .ply point clouds, .npy height maps")
    if not path.is_file():
        raise TerrainError(f"{path}: no such file")
    xyz, fmt = _read_pcd(path) if suffix == ".pcd" else _read_ply(path)
    finite = np.all(np.isfinite(xyz), axis=1)
    points_read, kept = int(len(xyz)), int(np.count_nonzero(finite))
    if points_read == 0:
        raise TerrainError(f"{path}: the point cloud is empty (0 points)")
    if kept == 0:
        raise TerrainError(f"{path}: all {points_read} points are NaN or infinite (no finite point)")
    if kept < MIN_POINTS:
        raise TerrainError(f"{path}: only {kept} finite point(s) of {points_read}; a terrain needs at "
                           f"least {MIN_POINTS}")
    xyz = xyz if kept == points_read else xyz[finite]
    return ScanPoints(np.ascontiguousarray(xyz, dtype=np.float64), str(path), fmt, points_read,
                      points_read - kept, file_sha256(path))


def _library_message(exc: BaseException) -> str:
    """The library's message on one line (pydantic's run over several), at most 300 characters."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return f"{type(exc).__name__}: {text[:300]}"


def _xyz_by_name(path: Path, names: tuple[str, ...], columns, what: str) -> np.ndarray:
    """Stack the x, y, z columns of a structured record array, found by (case-insensitive) name."""
    lower = {name.lower(): name for name in names}
    missing = [axis for axis in "xyz" if axis not in lower]
    if missing:
        raise TerrainError(f"{path}: the {what} has no {', '.join(missing)} field "
                           f"(fields: {' '.join(names) or 'none'})")
    return np.stack([np.asarray(columns[lower[axis]], dtype=np.float64).reshape(-1) for axis in "xyz"],
                    axis=1)


def _read_pcd(path: Path) -> tuple[np.ndarray, str]:
    from pypcd4 import PointCloud

    try:
        cloud = PointCloud.from_path(path)
        data = np.atleast_1d(cloud.pc_data)  # an ascii cloud of one point loads as a 0-d record
        encoding = str(cloud.metadata.data.value)
        declared = int(cloud.metadata.points)
    except Exception as exc:  # noqa: BLE001 - any failure of the parser is the file's fault
        raise TerrainError(f"{path}: pypcd4 cannot read it as a PCD file ({_library_message(exc)})") from exc
    if len(data) != declared:  # an ascii body cut short still parses, one row a point
        raise TerrainError(f"{path}: the header declares {declared} points but the data holds {len(data)}")
    encoding = "binary_compressed" if encoding == "binaryscompressed" else encoding
    return _xyz_by_name(path, tuple(data.dtype.names or ()), data, "PCD cloud"), f"pcd-{encoding}"


def _read_ply(path: Path) -> tuple[np.ndarray, str]:
    from plyfile import PlyData

    try:
        with open(path, "rb") as fp:
            ply = PlyData.read(fp, mmap=False)  # no mapping left open on the file
        elements = {element.name: element for element in ply.elements}
        text = bool(ply.text)
    except Exception as exc:  # noqa: BLE001 - any failure of the parser is the file's fault
        raise TerrainError(f"{path}: plyfile cannot read it as a PLY file ({_library_message(exc)})") from exc
    if "vertex" not in elements:
        raise TerrainError(f"{path}: the PLY file has no vertex element "
                           f"(elements: {' '.join(elements) or 'none'})")
    vertices = elements["vertex"].data
    xyz = _xyz_by_name(path, tuple(vertices.dtype.names or ()), vertices, "PLY vertex element")
    return xyz, "ply-ascii" if text else "ply-binary"
