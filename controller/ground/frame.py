"""The terrain frame of a scan: z along the least-squares plane normal of its points, origin at their
centroid, so a scan of a tilted board or of a wall becomes a height map like level ground.

A scan's input frame is usually the sensor's own, so the input origin is where the sensor was, and the
surface it saw faces it: :func:`regression_frame` turns the plane normal towards the input origin. Only
when the origin gives no side (it lies on the fitted plane, or at the centroid) does it fall back to the
input's +z, and, for a vertical plane through the origin, to the input's +y then +x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.terrain import TerrainError

_ORIGIN_SIDE_TOL = 1e-9  # |centroid| and |n . centroid| (metres) below which the origin gives no side
_AXIS_TOL = 1e-6  # a dot product below which a plane counts as vertical / an axis as along the normal


@dataclass(frozen=True, eq=False)  # eq=False: array fields have no single truth value to compare by
class TerrainFrame:
    """A right-handed frame: ``rotation``'s columns are its x, y, z axes written in the input frame,
    ``origin_input_m`` its origin in the input frame; p_input = rotation @ p_terrain + origin."""

    rotation: np.ndarray  # (3, 3)
    origin_input_m: np.ndarray  # (3,)

    def __post_init__(self) -> None:
        r = np.array(self.rotation, dtype=np.float64)
        o = np.array(self.origin_input_m, dtype=np.float64).reshape(-1)
        if r.shape != (3, 3) or not np.all(np.isfinite(r)):
            raise TerrainError(f"terrain frame: rotation must be a finite 3 x 3 matrix, got shape {r.shape}")
        if not np.allclose(r.T @ r, np.eye(3), atol=1e-9) or np.linalg.det(r) < 0:
            raise TerrainError("terrain frame: rotation must be orthonormal and right-handed (det +1)")
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise TerrainError(f"terrain frame: origin must be 3 finite numbers, got {self.origin_input_m!r}")
        r.setflags(write=False)
        o.setflags(write=False)
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "origin_input_m", o)

    @classmethod
    def identity(cls) -> "TerrainFrame":
        """The input frame itself (a height map is already in the terrain frame)."""
        return cls(np.eye(3), np.zeros(3))

    def to_terrain(self, xyz_input: np.ndarray) -> np.ndarray:
        """Points (..., 3) from the input frame into this frame."""
        return (np.asarray(xyz_input, dtype=np.float64) - self.origin_input_m) @ self.rotation

    def to_input(self, xyz_terrain: np.ndarray) -> np.ndarray:
        """Points (..., 3) from this frame back into the input frame."""
        return np.asarray(xyz_terrain, dtype=np.float64) @ self.rotation.T + self.origin_input_m

    @property
    def normal_tilt_deg(self) -> float:
        """Angle between this frame's z (the plane normal) and the input's z, degrees (0 = level)."""
        return float(np.degrees(np.arccos(np.clip(self.rotation[2, 2], -1.0, 1.0))))

    def as_dict(self) -> dict:
        """JSON-able: the rotation by rows, the origin and the normal's tilt from the input z."""
        return {"rotation_rows": self.rotation.tolist(), "origin_input_m": self.origin_input_m.tolist(),
                "normal_tilt_deg": self.normal_tilt_deg}


def regression_frame(xyz_m: np.ndarray) -> TerrainFrame:
    """The frame of the least-squares plane through the points (N, 3), input frame metres.

    - z: the plane normal, the right singular vector of the centred points with the smallest singular
      value (the smallest eigenvector of their covariance, without forming it). Its sign: towards the
      input origin (the sensor) when the origin is off the plane; else towards the input's +z when the
      plane is not vertical (n . z > 1e-6); else towards +y, then +x, for a vertical plane.
    - origin: the centroid (it lies on the least-squares plane).
    - x: the input x projected on the plane and normalised; when the input x is within 1e-6 of the
      normal (its projection shorter than 1e-6), the input y projected instead. y = z cross x.

    Raises TerrainError for fewer than 3 finite points, or points on a line (no plane through them).
    """
    xyz = np.asarray(xyz_m, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise TerrainError(f"terrain frame: points must be an (N, 3) array, got shape {xyz.shape}")
    if len(xyz) < 3 or not np.all(np.isfinite(xyz)):
        raise TerrainError(f"terrain frame: needs at least 3 points, all finite (got {len(xyz)})")
    centroid = xyz.mean(axis=0)
    # QR first: the SVD of the 3 x 3 factor R has the same singular vectors as the (N, 3) points', with
    # no (N, 3) U to allocate for a million-point scan
    r = np.linalg.qr(xyz - centroid, mode="r")
    _, s, vt = np.linalg.svd(r)
    if s[1] <= 1e-12 * max(s[0], 1e-300):
        raise TerrainError("terrain frame: the points lie on a line (or on one point): no plane through them")
    normal = vt[2] / np.linalg.norm(vt[2])
    normal = normal if _side(normal, centroid) > 0 else -normal
    x_axis = _projected(np.array([1.0, 0.0, 0.0]), normal)
    if x_axis is None:
        x_axis = _projected(np.array([0.0, 1.0, 0.0]), normal)
    y_axis = np.cross(normal, x_axis)
    return TerrainFrame(np.column_stack([x_axis, y_axis, normal]), centroid)


def _side(normal: np.ndarray, centroid: np.ndarray) -> float:
    """Positive when ``normal`` is the orientation the frame rule picks, negative for its opposite."""
    to_sensor = -centroid
    if np.linalg.norm(centroid) > _ORIGIN_SIDE_TOL and abs(normal @ to_sensor) > _ORIGIN_SIDE_TOL:
        return float(normal @ to_sensor)
    for axis in (2, 1, 0):  # +z, then +y, then +x
        if abs(normal[axis]) > _AXIS_TOL:
            return float(normal[axis])
    return 1.0  # unreachable for a unit normal: some component exceeds 1/sqrt(3)


def _projected(axis: np.ndarray, normal: np.ndarray) -> np.ndarray | None:
    """``axis`` projected on the plane of ``normal``, normalised; None when it is (nearly) the normal."""
    v = axis - (axis @ normal) * normal
    length = np.linalg.norm(v)
    return None if length < _AXIS_TOL else v / length
