r"""A spine gripper as a 3-D voxel mask: where the rock must be for it to hold, where it must not be.

The lab's detector (Zheng, Okawara, Uno, Ringeval-Meusnier) matches a voxel mask built from the
gripper's dimensions against the voxelised terrain. This module builds this project's mask from the
same dimensions (:class:`GripperGeometry`, HubRobo's by default); the exact shape is ours and is
written down here. :mod:`controller.ground.grasp_kernel` scores it against a height grid.

The mask's frame
----------------
Its origin is the candidate's surface point, where the palm's underside rests; r is the distance from
the palm's axis, d the depth below the origin (into the rock). A voxel (di, dj, k) has its centre at
x = di v, y = dj v, d = (k + 1/2) v, v the voxel size (the grid's resolution, so a mask column falls on
a grid cell). Layers k = 0 .. K-1 (K = round(H / v), H the closing height) are below the palm; layers
k = -A .. -1 (A = round(palm_clearance / v)) are the palm's own height above the origin.

Side view, one half (the mask is a body of revolution, sampled at the voxel centres; HubRobo's numbers)::

             palm: PALM CLEARANCE (clear), r <= P, A layers above the origin
     d<0   +-----------------+
     d=0 --o=================+  .                            open fingers, theta_o from the axis:
           |\                |  `  .   .   .   .   .   .   * open tip (R_o = 37, d_o = 5.6)
           | \               |   \         CLEAR:          /
           |  \   SOLID:     |    \        the fingers'   /  tips' path: the chord
           |   \  the cone   |     \       sweep         /   open tip -> closed tip
           |    \            |      \ closed fingers    /
           |     \           |       \ + m_t, theta_c  /
     d=H --+------+----------+--------*---------------+
           0     r_b = 23.2  P = 16    closed tip (P + H tan theta_c = 25.2, H = 16)

Lines in (r, d), with P = palm/2, theta_o / theta_c the opening / closing angles (from the palm's axis,
as the reference's "closing height x tan(closing angle)" reads them) and H the closing height:

- closed fingers: r_c(d) = P + d tan(theta_c); the closed spine tips at (r_c(H), H);
- open fingers:   r_o(d) = P + d tan(theta_o); the open spine tips where that reaches the opening spine
  radius R_o, at d_o = (R_o - P) / tan(theta_o) (5.6 mm for HubRobo: the reference's measured "opening
  spine depth" of 5 mm, which is therefore not a parameter here).

SOLID (the rock the closed spines hold: it must be there): the cone r <= r_b d / H, 0 <= d < H, from
the candidate point (its apex) to a disk of radius r_b = P + H tan(theta_c) - m_b at the spine tips'
depth; m_b = bottom_void_margin: the rock may end up to m_b inside the closed tips and still be bitten.
Why a cone: a convex hold that reaches r_b at the tips' depth contains the convex hull of its top point
and that disk, which is this cone, so every such hold fills it wholly, a rounded dome included. Why not
a flat disk of rock right under the palm: only a flat top fills one, and a flat top is a plane to the
fingers. Why nothing that narrows with depth (rock overhanging the spines): in a height field the rock
under a filled voxel is always filled, so an overhang cannot be told from a plain column.

CLEAR (free space the gripper needs: the rock must not be there), two parts:

- the fingers' sweep from open to closed: r > P + m_t + d tan(theta_c) (outside the closed fingers moved
  out by m_t = top_solid_margin: a hold's top may be up to m_t wider than the palm before the fingers'
  roots touch it), r <= P + d tan(theta_o) (inside the opening cone), r <= R_o and within the mask's
  half size, 0 <= d < H, and on the palm's side of the chord from the open tip to the closed tip (the
  tips reach no further; the lab's mask voids that corner too);
- the palm's clearance: r <= P, -A v <= d < 0: rock higher than the candidate under the palm would
  hold the palm off it (the candidate is a top point, or scores less); the lab's detector likewise adds
  sheets above its mask. ``palm_clearance_m = 0`` leaves it out.

SOLID voxels are taken out of CLEAR, so the two are disjoint (for a valid geometry they already are:
the cone stays inside the closed-finger line). Outside both the rock may or may not be: the band
between the cone and the closed fingers (where a hold's flank lies), and what the fingers never reach.

Sizes: the half size (the xy extent) is finger_joint_circle/2 + finger + spine/2, the reference's
(36.5 mm for HubRobo; the farthest voxel centre is a little inside it, the sweep's outer corner being
thin); below the origin the mask is H deep, above it A layers. At HubRobo's 2 mm: K = 8, A = 3,
columns up to 18 cells from the axis, 1128 SOLID and 2479 CLEAR voxels.

Columns. The terrain is a height field: a voxel is filled iff its centre is at or below the surface of
its column, so what the mask needs of one column (di, dj) is where its voxels lie in depth: in this
geometry each column holds at most one run of SOLID layers and one run of CLEAR layers (the cone widens
with depth; the sweep's lower edge deepens outwards; the palm's clearance is all above the origin), and
a run [k0, k1) has as many filled voxels as the layers from the column's first filled layer to k1.
:attr:`GripperMask.columns` stores the runs; the kernel scores a cell from them, exactly.

``spine_depth_m`` is kept with the gripper's dimensions (the reference lists it) but the mask does not
use it: how deep the rock must reach under the tips is ``bottom_void_margin_m``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields

import numpy as np

from controller.terrain import TerrainError

COLUMN_FIELDS = ("di", "dj", "solid_k0", "solid_k1", "clear_k0", "clear_k1")
_MAY_BE_ZERO = ("palm_clearance_m",)


@dataclass(frozen=True)
class GripperGeometry:
    """A spine gripper's dimensions (metres, degrees); the defaults are HubRobo's (the reference's mm).

    Angles are from the palm's axis: the fingers at ``opening_deg`` when open, at ``closing_deg`` when
    closed on a hold. ``palm_clearance_m`` (not a dimension of the reference's list) is how far above
    the candidate the mask looks for rock under the palm.
    """

    palm_diameter_m: float = 0.032
    finger_joint_circle_m: float = 0.028  # diameter of the circle of the finger joints
    finger_m: float = 0.015
    spine_m: float = 0.015
    spine_depth_m: float = 0.005
    opening_deg: float = 75.0
    closing_deg: float = 30.0
    opening_spine_radius_m: float = 0.037  # palm axis to the farthest spine point, open
    closing_height_m: float = 0.016  # palm underside to the spine tips, closed
    top_solid_margin_m: float = 0.004
    bottom_void_margin_m: float = 0.002
    palm_clearance_m: float = 0.006

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise TerrainError(f"gripper: {f.name} must be a number, got {value!r}")
            value = float(value)
            if f.name.endswith("_deg"):
                if not (math.isfinite(value) and 0.0 < value < 90.0):
                    raise TerrainError(f"gripper: {f.name} must be in (0, 90) degrees, got {value}")
            elif f.name in _MAY_BE_ZERO:
                if not (math.isfinite(value) and value >= 0.0):
                    raise TerrainError(f"gripper: {f.name} must be >= 0 m, got {value}")
            elif not (math.isfinite(value) and value > 0.0):
                raise TerrainError(f"gripper: {f.name} must be > 0 m, got {value}")
            object.__setattr__(self, f.name, value)
        if self.opening_deg <= self.closing_deg:
            raise TerrainError(f"gripper: opening_deg ({self.opening_deg}) must be larger than closing_deg "
                               f"({self.closing_deg}): the fingers open wider than they close")
        if self.opening_spine_radius_m <= self.palm_radius_m + self.top_solid_margin_m:
            raise TerrainError(f"gripper: opening_spine_radius_m ({self.opening_spine_radius_m}) must be larger "
                               f"than palm_diameter_m / 2 + top_solid_margin_m: the open fingers would sweep nothing")
        if self.bite_radius_m <= 0.0:
            raise TerrainError(f"gripper: bottom_void_margin_m ({self.bottom_void_margin_m}) leaves no rock to "
                               f"bite: it must be below palm_diameter_m / 2 + closing_height_m x tan(closing_deg)")

    @property
    def palm_radius_m(self) -> float:
        return self.palm_diameter_m / 2.0

    @property
    def closed_tip_radius_m(self) -> float:
        """r_c(H): the closed spine tips' distance from the palm axis."""
        return self.palm_radius_m + self.closing_height_m * math.tan(math.radians(self.closing_deg))

    @property
    def bite_radius_m(self) -> float:
        """r_b: the SOLID cone's radius at the tips' depth (the closed tips less the bottom-void margin)."""
        return self.closed_tip_radius_m - self.bottom_void_margin_m

    @property
    def open_tip_depth_m(self) -> float:
        """d_o: the open spine tips' depth below the palm."""
        return (self.opening_spine_radius_m - self.palm_radius_m) / math.tan(math.radians(self.opening_deg))

    @property
    def half_size_m(self) -> float:
        """The mask's xy extent from its axis: finger joint circle / 2 + finger + spine / 2."""
        return self.finger_joint_circle_m / 2.0 + self.finger_m + self.spine_m / 2.0

    def as_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True, eq=False)  # eq=False: array fields have no single truth value to compare by
class GripperMask:
    """The mask at one voxel size, as 3-D voxel sets and as columns (read-only arrays).

    ``solid[a, b, l]`` / ``clear[a, b, l]``: the voxel at xy offset (a - radius, b - radius) cells and
    layer k = l - top_layers (centre depth (k + 1/2) v; ``depth_m[l]``). ``columns`` (n, 6) int32 rows
    (di, dj, solid_k0, solid_k1, clear_k0, clear_k1): the column's SOLID voxels are the layers k in
    [solid_k0, solid_k1), its CLEAR ones [clear_k0, clear_k1) (k0 == k1: none); one row per column that
    holds any mask voxel (the footprint).
    """

    geometry: GripperGeometry
    voxel_m: float
    top_layers: int  # A: layers above the origin
    solid: np.ndarray  # (2 radius + 1, 2 radius + 1, A + K) bool
    clear: np.ndarray  # same shape, disjoint from solid
    columns: np.ndarray  # (n, 6) int32

    @property
    def radius_cells(self) -> int:
        return (self.solid.shape[0] - 1) // 2

    @property
    def layers(self) -> int:
        """K: the layers below the origin."""
        return self.solid.shape[2] - self.top_layers

    @property
    def depth_m(self) -> np.ndarray:
        """(A + K,) the layers' centre depths below the origin, (k + 1/2) v for k = -A .. K-1."""
        return (np.arange(-self.top_layers, self.layers, dtype=np.float64) + 0.5) * self.voxel_m

    @property
    def n_solid(self) -> int:
        return int(np.count_nonzero(self.solid))

    @property
    def n_clear(self) -> int:
        return int(np.count_nonzero(self.clear))

    @property
    def height_m(self) -> float:
        """The depth the layers below the origin span: K voxels (the closing height, to a voxel)."""
        return self.layers * self.voxel_m

    @property
    def footprint(self) -> np.ndarray:
        """(2 radius + 1, 2 radius + 1) bool: the columns holding any mask voxel."""
        return self.solid.any(axis=2) | self.clear.any(axis=2)

    def column_intervals_m(self) -> list[tuple[float, float, tuple[float, float], tuple[float, float]]]:
        """Per column: (x, y, (solid d0, d1), (clear d0, d1)) in metres from the origin (d down, negative
        above it): the depths the run's voxels span (layer k spans [k v, (k + 1) v))."""
        v = self.voxel_m
        return [(int(di) * v, int(dj) * v, (int(s0) * v, int(s1) * v), (int(c0) * v, int(c1) * v))
                for di, dj, s0, s1, c0, c1 in self.columns]


def _column_runs(voxels: np.ndarray, empty: int) -> np.ndarray:
    """(n, n, 2): each column's run [l0, l1) of True voxels (array layer indices), (empty, empty) where it
    has none. TerrainError if a column holds more than one run (the columns format has one of each)."""
    n_layers = voxels.shape[2]
    has = voxels.any(axis=2)
    l0 = np.argmax(voxels, axis=2)
    l1 = n_layers - np.argmax(voxels[:, :, ::-1], axis=2)
    if np.any(has & (voxels.sum(axis=2) != l1 - l0)):  # cannot happen for a valid geometry: a guard on the claim
        raise TerrainError("gripper mask: a column holds more than one run of solid or of clear voxels")
    return np.stack((np.where(has, l0, empty), np.where(has, l1, empty)), axis=2)


def gripper_mask(geom: GripperGeometry, voxel_m: float) -> GripperMask:
    """The mask of ``geom`` at voxel size ``voxel_m`` (the module docstring gives its shape and why).

    Raises TerrainError for a voxel size that is not a positive number, or one so coarse that the mask
    has no SOLID or no CLEAR voxel. Masks are kept (16 of them): the second call is free.
    """
    if isinstance(voxel_m, bool) or not isinstance(voxel_m, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(float(voxel_m)) and float(voxel_m) > 0.0):
        raise TerrainError(f"gripper mask: voxel_m must be a number > 0 m, got {voxel_m!r}")
    if not isinstance(geom, GripperGeometry):
        raise TerrainError(f"gripper mask: geom must be a GripperGeometry, got {type(geom).__name__}")
    return _build_mask(geom, float(voxel_m))


@functools.lru_cache(maxsize=16)
def _build_mask(geom: GripperGeometry, v: float) -> GripperMask:
    p = geom.palm_radius_m
    h = geom.closing_height_m
    tan_c = math.tan(math.radians(geom.closing_deg))
    tan_o = math.tan(math.radians(geom.opening_deg))
    half = geom.half_size_m
    eps = 1e-9 * max(half, h)  # a centre on a boundary by arithmetic is on it, not lost to rounding
    radius = int(math.floor(half / v + 1e-9))
    below = max(1, int(round(h / v)))
    above = int(round(geom.palm_clearance_m / v))
    if radius > 1000 or below + above > 1000:
        raise TerrainError(f"gripper mask: voxel_m {v} m is too fine for the gripper "
                           f"({radius} cells, {below + above} layers)")

    offs = np.arange(-radius, radius + 1, dtype=np.float64) * v
    x, y = np.meshgrid(offs, offs, indexing="ij")
    r = np.hypot(x, y)[:, :, None]
    d = ((np.arange(-above, below, dtype=np.float64) + 0.5) * v)[None, None, :]
    under = d > 0.0

    in_footprint = r <= half + eps
    solid = in_footprint & under & (r <= geom.bite_radius_m * d / h + eps)

    # the tips' path: the chord from the open tip (R_o, d_o) to the closed tip (r_c(H), H); the palm's
    # side of it is where f has the sign it has at the palm's rim (P, 0)
    ro, do = geom.opening_spine_radius_m, geom.open_tip_depth_m
    rc, dc = geom.closed_tip_radius_m, h
    f = (r - ro) * (dc - do) - (d - do) * (rc - ro)
    f_rim = (p - ro) * (dc - do) - (0.0 - do) * (rc - ro)
    reach = f * math.copysign(1.0, f_rim) >= -eps
    sweep = (in_footprint & under
             & (r > p + geom.top_solid_margin_m + d * tan_c + eps)
             & (r <= p + d * tan_o + eps)
             & (r <= ro + eps)
             & reach)
    palm = (r <= p + eps) & ~under & np.ones_like(solid)
    clear = (sweep | palm) & ~solid
    if not solid.any() or not sweep.any():
        raise TerrainError(f"gripper mask: voxel_m {v} m is too coarse for the gripper "
                           f"({int(solid.sum())} solid voxels, {int(sweep.sum())} in the fingers' sweep)")

    runs = np.concatenate([_column_runs(solid, empty=above + below), _column_runs(clear, empty=0)], axis=2)
    used = solid.any(axis=2) | clear.any(axis=2)
    ii, jj = np.nonzero(used)
    columns = np.column_stack((ii - radius, jj - radius, runs[ii, jj] - above)).astype(np.int32)
    for a in (solid, clear, columns):
        a.setflags(write=False)
    return GripperMask(geometry=geom, voxel_m=v, top_layers=above, solid=solid, clear=clear, columns=columns)
