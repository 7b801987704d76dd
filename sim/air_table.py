"""The seed paper's second world: a robot on an air-floating table, its pinching grippers grasping fixed bars.

A platform on air bearings floats on a flat table, so nothing resists its motion in the table's plane (an
in-plane microgravity); two planar arms on it are its limbs, and their pinching grippers close on fixed
bars laid in a line, ``bar_spacing_m`` apart. This module holds the world's three rules; :class:`sim.world.World`
applies them when it is given an :class:`AirTable` (``[sim] world = "air_table"``, mapped by
``controller.cli.sim_setup``).

The frame (fixed): the world frame is the CLIMBING frame, the one the controller plans in.

- x runs along the bar line;
- z is the bar line's normal in the table's plane, pointing from the bars toward the robot: the
  controller's "up" (the robot stands "on" the bar line as a robot on a wall stands on the wall);
- y is the table's normal (up in the lab); each bar's axis is along y.

So the base moves in x and z and turns about y only, and a planar arm's joints turn about y. Lab gravity
(along -y) is carried by the table: the air table's config sets ``[sim] gravity_m_s2 = [0, 0, 0]``.

The rules:

- The terrain is a flat :class:`controller.terrain.HeightMap` at z = 0 (:meth:`AirTable.height_map`): the
  plane of the bars' faces, where a palm touches, so the controller's terrain queries and the world's
  ground contact work as on the asteroid.
- :class:`PlanarConstraint`: after every physics step the base's out-of-plane motion is removed (its
  centre of mass back in its plane y = y0, its rotation about x and z removed, its v_y, w_x, w_z zeroed):
  the table's normal force and the bearings' stiffness. In the plane nothing acts: no friction.
- :func:`pinch_verdict`: a closing pinch holds only on a bar, and only with its jaws across it: its end
  effector within ``capture_m`` (along x) of a bar's axis and its approach direction (the last link's x
  axis: the tibia's, pointing toward the tip) within ``capture_angle_deg`` of -z (into the bar line).
  Otherwise the close ends EMPTY (closed on nothing), and a :class:`PinchMiss` says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from controller.terrain import HeightMap
from sim.world_params import SimError

INTO_BARS = (0.0, 0.0, -1.0)
"""The direction a square pinch approaches its bar: -z, from the robot into the bar line."""


@dataclass(frozen=True)
class AirTable:
    """The air table's bars and its pinch rule, in the climbing frame (SI units; picklable).

    ``bars_x_m``: the bars' axes along x, increasing (the config's: ``[sim.air_table]`` from
    ``stance.foot_x_m``, ``bar_spacing_m``, ``bar_count``); ``bar_diameter_m``: each bar's; ``capture_m``:
    how far off a bar's axis (along x) a closing pinch still centres on it and holds; ``capture_angle_deg``:
    how far the jaws may be turned from square to the bar line; ``table_length_m``: the table along x,
    centred on x = 0.
    """

    bars_x_m: tuple[float, ...]
    bar_diameter_m: float = 0.02
    capture_m: float = 0.01
    capture_angle_deg: float = 60.0
    table_length_m: float = 1.2
    # a holding pinch clamps the post between its jaws: it resists a turn about the post's axis (y) too, as
    # a torsional spring-damper, up to its jaws' friction torque, past which they slip round the post (it
    # stays gripped, the spring's rest following the slip)
    pinch_torque_nm: float = 0.1
    pinch_stiffness_nm_rad: float = 20.0
    pinch_damping_nms_rad: float = 0.1

    def __post_init__(self) -> None:
        bars = tuple(float(x) for x in self.bars_x_m)
        if not bars or not all(math.isfinite(x) for x in bars) or any(b <= a for a, b in zip(bars, bars[1:])):
            raise SimError(f"sim: air table: bars_x_m must be finite positions in increasing order, got {self.bars_x_m!r}")
        object.__setattr__(self, "bars_x_m", bars)
        for name in ("bar_diameter_m", "capture_m", "capture_angle_deg", "table_length_m", "pinch_torque_nm",
                     "pinch_stiffness_nm_rad", "pinch_damping_nms_rad"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise SimError(f"sim: air table: {name} must be a finite number >= 0, got {v!r}")
        if self.table_length_m <= 0 or max(abs(bars[0]), abs(bars[-1])) > 0.5 * self.table_length_m:
            raise SimError(f"sim: air table: the bars at x = {bars[0]:g} .. {bars[-1]:g} m must lie on the "
                           f"{self.table_length_m:g} m table (centred on x = 0)")

    def height_map(self, resolution_m: float = 0.005) -> HeightMap:
        """The table as the world's terrain: a flat map at z = 0 (the bars' faces), ``table_length_m`` on a
        side, centred on the origin. Along y (the lab's vertical) it need only span the robot's plane; a
        square keeps every spawn and terrain query of the controller on the map."""
        if not (math.isfinite(resolution_m) and resolution_m > 0):
            raise SimError(f"sim: air table: the map's resolution must be > 0 m, got {resolution_m!r}")
        return HeightMap.flat(self.table_length_m, resolution_m)

    def nearest_bar_m(self, x_m: float) -> float:
        """The axis (x) of the bar nearest ``x_m``."""
        return min(self.bars_x_m, key=lambda b: (abs(b - x_m), b))


@dataclass(frozen=True)
class PinchVerdict:
    """Whether a pinch closing here holds: the nearest bar, how far off its axis (along x) and how far from
    square (the approach from -z) the jaws are, and, when it does not hold, why (one phrase)."""

    holds: bool
    bar_x_m: float
    off_m: float
    turned_deg: float
    reason: str = ""


@dataclass(frozen=True)
class PinchMiss:
    """A pinch closed on no bar (the close ended EMPTY): when, which limb, and why (the verdict's phrase)."""

    t_s: float
    limb: str
    reason: str
    bar_x_m: float
    off_m: float
    turned_deg: float


def approach_angle_deg(approach: "np.ndarray | tuple[float, float, float]") -> float:
    """The angle (deg) between an approach direction and -z (:data:`INTO_BARS`): 0 for jaws square to the
    bar line. SimError for a zero or non-finite direction."""
    ax, ay, az = (float(v) for v in approach)
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if not (math.isfinite(n) and n > 0):
        raise SimError(f"sim: air table: an approach direction must be a finite non-zero vector, got {approach!r}")
    return math.degrees(math.acos(max(-1.0, min(1.0, -az / n))))


def pinch_verdict(table: AirTable, point_m: "np.ndarray | tuple[float, float, float]",
                  approach: "np.ndarray | tuple[float, float, float]") -> PinchVerdict:
    """The pinch rule: a closing pinch at end-effector point ``point_m`` (world) with approach direction
    ``approach`` (the last link's x axis in the world, toward the tip) holds when the point is within
    ``capture_m`` of the nearest bar's axis along x and the approach within ``capture_angle_deg`` of -z.

    Why along x only: a bar's axis is along y (the table's normal), and the palm's height above the bar
    line (z) is the ground contact's concern (the world's grasp distance), so only x places the jaws
    around the bar. Why the angle: jaws turned away from square close on the bar's side, not around it.
    The offset is checked first: a pinch off the bar holds nothing however it is turned.
    """
    x = float(point_m[0])
    bar = table.nearest_bar_m(x)
    off = abs(x - bar)
    turned = approach_angle_deg(approach)
    if off > table.capture_m:
        return PinchVerdict(False, bar, off, turned, f"off the bar by {off * 1e3:.1f} mm (the bar at x = {bar:.3f} m; "
                                                     f"capture {table.capture_m * 1e3:.1f} mm)")
    if turned > table.capture_angle_deg:
        return PinchVerdict(False, bar, off, turned, f"jaws turned {turned:.1f} deg from square to the bar line "
                                                     f"(capture {table.capture_angle_deg:.1f} deg)")
    return PinchVerdict(True, bar, off, turned)


# ---------------------------------------------------------------------------------------------- quaternions
def _qmul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    """a b, quaternions as (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def angle_about_y(q: tuple[float, ...]) -> float:
    """The heading (rad) about the world's +y of a frame turned by ``q`` (x, y, z, w): the angle of its x axis
    in the x-z plane, atan2(-x_z, x_x), whose rate is the frame's angular velocity about +y.

    A frame of a planar link keeps its y axis along +-y, and its x axis in the plane. The angle of the
    rotation's own twist about y (2 atan2(q_y, q_w)) is not this: a frame turned half a turn about z first
    (the rear arm's, whose y axis is -y) has no twist about y at all, and that angle is then rounding noise.
    """
    x, y, z, w = q
    return math.atan2(-2.0 * (x * z - w * y), 1.0 - 2.0 * (y * y + z * z))


def twist_about_y(q: tuple[float, ...]) -> tuple[float, float, float, float]:
    """The rotation about y nearest ``q`` (x, y, z, w): its swing-twist decomposition's twist, (0, y, 0, w)
    normalised (the identity for a half turn about an axis in the x-z plane, which has no twist)."""
    _, y, _, w = q
    n = math.sqrt(y * y + w * w)
    if n < 1e-12:
        return (0.0, 0.0, 0.0, 1.0)
    return (0.0, y / n, 0.0, w / n)


class PlanarConstraint:
    """The table under the base: after every physics step, the base's out-of-plane motion removed.

    The base's centre of mass is put back in its plane (y = ``plane_y_m``), its orientation replaced by its
    rotation about y (the base link's, whatever its inertial frame's placement), and its velocity's v_y,
    w_x and w_z zeroed: the table's normal force and the air bearings' stiffness, both far stiffer than
    anything the arms do. In-plane, nothing is touched (no friction). Four pybullet calls a step (two reads,
    two resets); a pure function of the state, so as deterministic as the physics.
    """

    def __init__(self, cid: int, body: int, plane_y_m: float,
                 inertial_local_quat_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)) -> None:
        """``inertial_local_quat_xyzw``: the base's inertial frame in its link frame (pybullet's reads and
        resets are of the inertial frame; the rotation kept is the link's)."""
        self._cid, self._body, self.plane_y_m = cid, body, float(plane_y_m)
        lx, ly, lz, lw = (float(v) for v in inertial_local_quat_xyzw)
        self._local = (lx, ly, lz, lw)
        self._local_inv = (-lx, -ly, -lz, lw)
        self._identity = max(abs(lx), abs(ly), abs(lz)) < 1e-15

    def apply(self) -> None:
        """Project the base's state onto the table's plane (run after each pybullet step)."""
        cid, body = self._cid, self._body
        pos, q = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        v, w = p.getBaseVelocity(body, physicsClientId=cid)
        if self._identity:
            q_in = twist_about_y(q)
        else:
            q_in = _qmul(twist_about_y(_qmul(q, self._local_inv)), self._local)
        p.resetBasePositionAndOrientation(body, (pos[0], self.plane_y_m, pos[2]), q_in, physicsClientId=cid)
        p.resetBaseVelocity(body, (v[0], 0.0, v[2]), (0.0, w[1], 0.0), physicsClientId=cid)
