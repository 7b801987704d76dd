"""Geometry for the 3D view: the terrain mesh, the robot's joint transforms, the regression plane.

Pure numpy on plain arrays (no rerun calls), so each piece is testable and the telemetry thread only
turns the results into columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.terrain import HeightMap

MAX_TERRAIN_TRIANGLES = 20_000


@dataclass(frozen=True)
class TerrainMesh:
    """A decimated triangle mesh of a height map (world frame, metres)."""

    vertices_m: np.ndarray  # (V, 3)
    triangles: np.ndarray  # (T, 3) uint32 vertex indices
    colors_rgb: np.ndarray  # (V, 3) uint8, shaded by height
    stride: int  # grid cells per mesh cell


def terrain_mesh(hm: HeightMap, max_triangles: int = MAX_TERRAIN_TRIANGLES) -> TerrainMesh:
    """Every ``stride``-th grid point (stride chosen so the mesh has at most ``max_triangles``), edges kept."""
    nx, ny = hm.z_m.shape
    stride = max(1, math.ceil(math.sqrt(2.0 * (nx - 1) * (ny - 1) / max_triangles)))
    ix = np.unique(np.r_[np.arange(0, nx, stride), nx - 1])
    iy = np.unique(np.r_[np.arange(0, ny, stride), ny - 1])
    while 2 * (len(ix) - 1) * (len(iy) - 1) > max_triangles:  # the kept edges can add a row or column
        stride += 1
        ix = np.unique(np.r_[np.arange(0, nx, stride), nx - 1])
        iy = np.unique(np.r_[np.arange(0, ny, stride), ny - 1])
    x = hm.origin_m[0] + ix * hm.resolution_m
    y = hm.origin_m[1] + iy * hm.resolution_m
    X, Y = np.meshgrid(x, y, indexing="ij")
    Z = hm.z_m[np.ix_(ix, iy)]
    verts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    mx, my = len(ix), len(iy)
    a = (np.arange(mx - 1)[:, None] * my + np.arange(my - 1)[None, :]).ravel()
    b, c, d = a + my, a + 1, a + my + 1
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([c, b, d], 1)]).astype(np.uint32)
    z = Z.ravel()
    span = float(z.max() - z.min())
    s = (z - z.min()) / span if span > 0 else np.full_like(z, 0.5)
    low, high = np.array([70, 60, 55.0]), np.array([190, 180, 165.0])  # dark regolith -> light rock
    colors = (low + s[:, None] * (high - low)).astype(np.uint8)
    return TerrainMesh(verts, tris, colors, stride)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (xyzw), broadcast over leading axes."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF rpy (fixed axes x, y, z) as a quaternion (xyzw)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy])


class RobotPoser:
    """Joint angles -> the per-joint transforms (parent link -> child link) the URDF's frames need."""

    def __init__(self, urdf_path: Path | str, joint_names: tuple[str, ...]) -> None:
        from rerun.urdf import UrdfTree

        tree = UrdfTree.from_file_path(str(urdf_path))
        joints = {j.name: j for j in tree.joints()}
        missing = [n for n in joint_names if n not in joints]
        if missing:
            from controller.telemetry.sinks import TelemetryError
            raise TelemetryError(f"{urdf_path}: joints {missing} not in the URDF")
        js = [joints[n] for n in joint_names]
        self.joint_names = tuple(joint_names)
        self.parent_frames = tuple(j.parent_link for j in js)
        self.child_frames = tuple(j.child_link for j in js)
        self._xyz = np.array([j.origin_xyz for j in js], dtype=float)  # (J, 3)
        self._q_origin = np.array([quat_from_rpy(*j.origin_rpy) for j in js])  # (J, 4)
        axes = np.array([j.axis for j in js], dtype=float)
        self._axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)

    def transforms(self, joints_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(F, J) angles -> translations (F*J, 3) and quaternions (F*J, 4), frame-major order."""
        q = np.asarray(joints_rad, dtype=float)
        F, J = q.shape
        half = 0.5 * np.nan_to_num(q)
        q_axis = np.concatenate([self._axes[None] * np.sin(half)[..., None], np.cos(half)[..., None]], axis=-1)
        quats = quat_mul(np.broadcast_to(self._q_origin, (F, J, 4)), q_axis)
        trans = np.broadcast_to(self._xyz, (F, J, 3))
        return trans.reshape(F * J, 3).copy(), quats.reshape(F * J, 4)


def plane_quad(point_m: np.ndarray, normal: np.ndarray, half_size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A square of the plane through ``point_m`` with ``normal``: 4 vertices and 2 triangles."""
    n = np.asarray(normal, dtype=float)
    n = n / (np.linalg.norm(n) or 1.0)
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, ref)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    p = np.asarray(point_m, dtype=float)
    h = half_size_m
    verts = np.array([p + h * (-u - v), p + h * (u - v), p + h * (u + v), p + h * (-u + v)])
    return verts, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)


# ---------------------------------------------------------------------- goals and graspability
MAX_GRASP_POINTS = 50_000
SURFACE_LIFT_M = 0.002  # markers on the ground sit this far above it, so the decimated mesh hides none
GOAL_RING_RADIUS_M = 0.03
GOAL_ARROW_M = 0.08
_BELOW = np.array([230, 60, 50], dtype=float)  # below the threshold: red
_LOW = np.array([250, 200, 40], dtype=float)  # at the threshold: amber
_HIGH = np.array([40, 200, 90], dtype=float)  # a perfect grasp: green


def score_colors(scores: np.ndarray, threshold: float | None) -> np.ndarray:
    """(N, 3) uint8 colours of graspability scores: amber at ``threshold`` to green at 1, red below it
    (``threshold`` None: the whole range 0..1 from amber to green)."""
    s = np.nan_to_num(np.asarray(scores, dtype=float).reshape(-1), nan=0.0)
    thr = 0.0 if threshold is None else float(threshold)
    t = np.clip((s - thr) / (1.0 - thr), 0.0, 1.0) if thr < 1.0 else (s >= thr).astype(float)
    out = _LOW + t[:, None] * (_HIGH - _LOW)
    out[s < thr] = _BELOW
    return out.astype(np.uint8)


@dataclass(frozen=True)
class GraspCloud:
    """The graspable cells of a graspability map as points on its surface, at most ``MAX_GRASP_POINTS``:
    with ``stride`` > 1 each ``stride`` x ``stride`` block of cells is one point, its best graspable
    cell. Plain arrays: it pickles small (what crosses to the telemetry process instead of the map)."""

    positions_m: np.ndarray  # (N, 3) float32
    scores: np.ndarray  # (N,) float32
    colors_rgb: np.ndarray  # (N, 3) uint8, by score
    threshold: float
    resolution_m: float
    stride: int
    graspable_cells: int  # before decimation

    @property
    def radius_m(self) -> float:
        """A point's radius: half the side of the block it stands for."""
        return 0.5 * self.resolution_m * self.stride


def grasp_cloud(grasp: object, max_points: int = MAX_GRASP_POINTS) -> GraspCloud:
    """The :class:`GraspCloud` of a :class:`controller.ground.graspability.GraspMap` (cells scoring at or
    above its threshold, known ones only), z the map's own surface height plus ``SURFACE_LIFT_M``."""
    scores = np.asarray(grasp.scores, dtype=np.float32)  # type: ignore[attr-defined]
    z = np.asarray(grasp.z_m, dtype=float)  # type: ignore[attr-defined]
    known = getattr(grasp, "known", None)
    thr = float(grasp.threshold)  # type: ignore[attr-defined]
    res = float(grasp.resolution_m)  # type: ignore[attr-defined]
    x0, y0 = (float(v) for v in grasp.origin_m)  # type: ignore[attr-defined]
    ok = (scores >= thr) & np.isfinite(z)
    if known is not None:
        ok &= np.asarray(known, dtype=bool)
    ii, jj = np.nonzero(ok)
    ss = scores[ii, jj]
    n = len(ii)
    stride = 1
    if n > max_points:
        stride = max(2, math.ceil(math.sqrt(n / max_points)))
        while True:
            ny_blocks = -(-scores.shape[1] // stride)
            key = (ii // stride) * ny_blocks + jj // stride
            order = np.lexsort((-ss, key))  # blocks in order, the best cell first in each
            first = np.r_[True, key[order][1:] != key[order][:-1]]
            if first.sum() <= max_points:
                break
            stride += 1
        keep = order[first]
        ii, jj, ss = ii[keep], jj[keep], ss[keep]
    pos = np.stack([x0 + ii * res, y0 + jj * res, z[ii, jj] + SURFACE_LIFT_M], axis=1).astype(np.float32)
    return GraspCloud(pos, ss.astype(np.float32), score_colors(ss, thr), thr, res, stride, n)


def ground_z(terrain: HeightMap | None, xy_m: np.ndarray, fallback_z: float = 0.0) -> np.ndarray:
    """(N,) heights of the terrain under the (N, 2) points (``fallback_z`` without a terrain)."""
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    if terrain is None or len(xy) == 0:
        return np.full(len(xy), float(fallback_z))
    z = np.asarray(terrain.height(xy[:, 0], xy[:, 1]), dtype=float).reshape(-1)
    return np.where(np.isfinite(z), z, fallback_z)


def ring_xy(center_xy: np.ndarray, radius_m: float, n: int = 48) -> np.ndarray:
    """(n + 1, 2) a closed circle about ``center_xy``."""
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    return np.asarray(center_xy, dtype=float)[None, :2] + radius_m * np.stack([np.cos(a), np.sin(a)], axis=1)


@dataclass(frozen=True)
class StaticScene:
    """What the goal-directed gait adds to the static scene: the goals (``Goal``: ``x_m``, ``y_m``,
    ``yaw_deg`` or None) and the graspability map's cloud (None: grasp anywhere). Pickles small."""

    goals: tuple = ()
    grasp: GraspCloud | None = None
