"""Synthetic depth-sensor scans of a height map, and writers of the files a real sensor leaves.

:func:`synthetic_scan` samples a :class:`~controller.terrain.HeightMap` the way a depth sensor does, one
effect at a time, so a test can turn each on or off:

- sampling: points on the surface at about ``spacing_m`` apart, jittered (a sensor's samples fall on
  its pixel rays, not on the map's grid);
- occlusion: a point is dropped when the straight segment from the sensor to it passes below the surface
  anywhere (relief hides what is behind it; a slope facing away from the sensor hides itself);
- range noise: each point moves along its ray by Gaussian noise of ``noise_m`` (a depth sensor's error is
  in depth, not across it);
- dropout: a few round blobs with no points, ``hole_fraction`` of the map's area in all (dark, wet or
  specular patches return nothing);
- outliers: ``outliers`` points pushed 0.2-0.5 m further along their ray (multipath, mixed pixels);
- frame: the cloud is expressed in a frame centred on the sensor and rotated by ``tilt_deg`` about x, as
  if the ground were a board tilted by that angle (90 deg: a wall) in front of a level sensor, so its
  plane normal is ``tilt_deg`` from the scan's z. :func:`scan_to_world` undoes it.

:func:`write_pcd` and :func:`write_ply` write a cloud with pypcd4 and plyfile, optionally with the other
fields and the NaN points real clouds have, so a reader is tested on what it will meet.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.terrain import HeightMap, TerrainError

_OCCLUSION_TOL_M = 2e-4  # a segment this far below the surface still counts as above (float rounding)
_SEGMENT_SAMPLES_PER_CHUNK = 4_000_000  # heights evaluated at once in the occlusion test


def tilt_rotation(tilt_deg: float) -> np.ndarray:
    """The rotation about x by ``tilt_deg`` that takes map (world) directions into the scan's frame."""
    a = np.radians(float(tilt_deg))
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def world_to_scan(xyz_world_m: np.ndarray, sensor_pos_m, tilt_deg: float) -> np.ndarray:
    """Map-frame points into the synthetic scan's frame: p_scan = R_x(tilt) (p - sensor)."""
    return (np.asarray(xyz_world_m, dtype=float) - np.asarray(sensor_pos_m, dtype=float)) @ tilt_rotation(tilt_deg).T


def scan_to_world(xyz_scan_m: np.ndarray, sensor_pos_m, tilt_deg: float) -> np.ndarray:
    """The inverse of :func:`world_to_scan`: scan-frame points back into the height map's frame."""
    return np.asarray(xyz_scan_m, dtype=float) @ tilt_rotation(tilt_deg) + np.asarray(sensor_pos_m, dtype=float)


def visible_from(height_map: HeightMap, sensor_pos_m, xyz_world_m: np.ndarray) -> np.ndarray:
    """Mask (N,) of the surface points the sensor sees: the segment sensor -> point stays above the
    surface, sampled every half map cell, except over the last cell before the point (where the segment
    meets the surface it sits on)."""
    sensor = np.asarray(sensor_pos_m, dtype=float)
    pts = np.asarray(xyz_world_m, dtype=float)
    delta = pts - sensor
    horizontal = np.hypot(delta[:, 0], delta[:, 1])
    res = height_map.resolution_m
    if len(pts) == 0 or horizontal.max() < res:
        return np.ones(len(pts), dtype=bool)
    t = np.linspace(0.0, 1.0, int(np.ceil(horizontal.max() / (0.5 * res))) + 1)[:-1]
    visible = np.empty(len(pts), dtype=bool)
    chunk = max(1, _SEGMENT_SAMPLES_PER_CHUNK // len(t))
    for start in range(0, len(pts), chunk):
        d = delta[start:start + chunk]
        seg = sensor + t[None, :, None] * d[:, None, :]  # (n, samples, 3)
        below = seg[..., 2] < height_map.height(seg[..., 0], seg[..., 1]) - _OCCLUSION_TOL_M
        away = (1.0 - t)[None, :] * horizontal[start:start + chunk, None] >= res  # before the last cell
        visible[start:start + chunk] = ~np.any(below & away, axis=1)
    return visible


def synthetic_scan(height_map: HeightMap, sensor_pos_m, tilt_deg: float, noise_m: float = 0.0005,
                   hole_fraction: float = 0.03, seed: int = 0, spacing_m: float | None = None,
                   outliers: int = 5, holes: int = 3) -> np.ndarray:
    """A synthetic depth scan (N, 3) of ``height_map`` from ``sensor_pos_m`` (map frame), in the scan
    frame (see the module's list of effects; the same seed gives the same cloud).

    Args:
        height_map: the true ground.
        sensor_pos_m: where the sensor is, map frame (above or beside the ground).
        tilt_deg: the angle of the ground's plane from the scan's x-y plane (30-90: a board to a wall).
        noise_m: range noise standard deviation, along each ray.
        hole_fraction: share of the map's area in dropout blobs (0: none).
        seed: random seed of the jitter, noise, blobs and outliers.
        spacing_m: sample spacing on the ground (default: the map's resolution).
        outliers: how many far outliers to add.
        holes: how many dropout blobs share ``hole_fraction``.
    """
    spacing = float(spacing_m) if spacing_m is not None else height_map.resolution_m
    if not (np.isfinite(spacing) and spacing > 0):
        raise TerrainError(f"synthetic scan: spacing must be > 0 m, got {spacing_m!r}")
    if not 0.0 <= hole_fraction < 1.0 or noise_m < 0 or outliers < 0 or holes < 1:
        raise TerrainError("synthetic scan: hole_fraction in [0, 1), noise_m >= 0, outliers >= 0, holes >= 1")
    rng = np.random.default_rng(int(seed))
    sensor = np.asarray(sensor_pos_m, dtype=float)
    x_min, x_max, y_min, y_max = height_map.extent_m
    gx, gy = np.meshgrid(np.arange(x_min, x_max + 1e-12, spacing), np.arange(y_min, y_max + 1e-12, spacing),
                         indexing="ij")
    x = np.clip(gx.ravel() + rng.uniform(-0.3, 0.3, gx.size) * spacing, x_min, x_max)
    y = np.clip(gy.ravel() + rng.uniform(-0.3, 0.3, gy.size) * spacing, y_min, y_max)
    pts = np.column_stack([x, y, height_map.height(x, y)])

    pts = pts[visible_from(height_map, sensor, pts)]

    if hole_fraction > 0:
        radius = np.sqrt(hole_fraction * (x_max - x_min) * (y_max - y_min) / (holes * np.pi))
        centres = np.column_stack([rng.uniform(x_min + 0.2 * (x_max - x_min), x_max - 0.2 * (x_max - x_min), holes),
                                   rng.uniform(y_min + 0.2 * (y_max - y_min), y_max - 0.2 * (y_max - y_min), holes)])
        d2 = ((pts[:, None, :2] - centres[None, :, :]) ** 2).sum(axis=2)
        pts = pts[np.all(d2 > radius ** 2, axis=1)]

    rays = pts - sensor
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    pts = pts + rays * (noise_m * rng.standard_normal(len(pts)))[:, None]

    if outliers > 0 and len(pts):
        which = rng.choice(len(pts), size=min(outliers, len(pts)), replace=False)
        pts[which] += rays[which] * rng.uniform(0.2, 0.5, len(which))[:, None]

    return world_to_scan(pts, sensor, tilt_deg)


def write_pcd(path: Path | str, xyz: np.ndarray, encoding: str = "ascii", extra_fields: bool = True,
              nan_points: int = 0, seed: int = 0) -> None:
    """Write a cloud as a PCD v0.7 file (pypcd4), float32 coordinates.

    ``encoding``: "ascii", "binary" or "binary_compressed" (always compressed, even data LZF cannot
    shrink, as PCL writes it). With ``extra_fields`` the fields are
    ``intensity normal_x normal_y normal_z x y z rgb``, so x, y, z are neither first nor alone (a reader
    must pick them by name); ``nan_points`` NaN points (their other fields finite, as a sensor writes a
    pixel without a return) are put in at random places.
    """
    from pypcd4 import Encoding, PointCloud

    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    if nan_points:
        rng = np.random.default_rng(int(seed))
        at = np.sort(rng.integers(0, len(xyz) + 1, int(nan_points)))
        xyz = np.insert(xyz, at, np.nan, axis=0)
    n = len(xyz)
    if extra_fields:
        fields = ("intensity", "normal_x", "normal_y", "normal_z", "x", "y", "z", "rgb")
        columns = [np.linspace(0.0, 1.0, n, dtype=np.float32), np.zeros(n, np.float32), np.zeros(n, np.float32),
                   np.ones(n, np.float32), xyz[:, 0], xyz[:, 1], xyz[:, 2], np.full(n, 0x808080, np.uint32)]
        types = (np.float32,) * 7 + (np.uint32,)
    else:
        fields, columns, types = ("x", "y", "z"), [xyz[:, 0], xyz[:, 1], xyz[:, 2]], (np.float32,) * 3
    cloud = PointCloud.from_points(columns, fields, types)
    if Encoding(encoding) is not Encoding.BINARY_COMPRESSED or n == 0:
        cloud.save(Path(path), encoding=Encoding(encoding))
        return
    # pypcd4 writes plain binary instead when LZF does not shrink the data (random floats), under a
    # binary_compressed name asked for; PCL compresses whatever it gets. So the body is written here as
    # pypcd4 writes it (its header, each field's column in turn, LZF) with room for data that grows.
    import struct

    import lzf

    raw = b"".join(np.ascontiguousarray(cloud.pc_data[name]).tobytes() for name in cloud.pc_data.dtype.names)
    packed = lzf.compress(raw, len(raw) + len(raw) // 16 + 64)  # LZF's worst case is a little over the input
    with open(path, "wb") as fp:
        fp.write(cloud.metadata.compose_header(data=Encoding.BINARY_COMPRESSED).encode())
        fp.write(struct.pack("II", len(packed), len(raw)))
        fp.write(packed)


def write_ply(path: Path | str, xyz: np.ndarray, binary: bool = True, extra_fields: bool = False) -> None:
    """Write a cloud as a PLY file's vertex element (plyfile), float32 coordinates; with
    ``extra_fields`` the properties are ``intensity z y x`` (x, y, z in another order, among others)."""
    from plyfile import PlyData, PlyElement

    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    names = ("intensity", "z", "y", "x") if extra_fields else ("x", "y", "z")
    vertex = np.empty(len(xyz), dtype=[(name, "f4") for name in names])
    for axis, name in enumerate("xyz"):
        vertex[name] = xyz[:, axis]
    if extra_fields:
        vertex["intensity"] = np.linspace(0.0, 1.0, len(xyz), dtype=np.float32)
    PlyData([PlyElement.describe(vertex, "vertex")], text=not binary).write(str(path))
