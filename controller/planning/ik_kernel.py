"""The four limbs' closed-form IK over a stack of base poses, compiled (numba).

A step's setpoints are joint angles at the control rate: ~900 base poses per phase, four limbs each.
``RobotModel.limb_ik_batch`` (whole-array numpy, the reference the tests hold this against) costs
~0.25 ms per limb and call in per-call overhead; here the same formulas, branch choice and clipping
run as one loop, with the world-to-base transform of the targets folded in. Cached next to this file.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from controller.planning.limbs_kernel import rotations
from controller.robot.model import LimbGeometry

_EPS = 1e-12


def limb_constants(geometries: tuple[LimbGeometry, ...] | list[LimbGeometry]) -> tuple[np.ndarray, np.ndarray,
                                                                                        np.ndarray]:
    """(L, 9) hip x, y, z, hip yaw, coxa x, y, z, femur, tibia; (L, 3) lower and upper limits (rad)."""
    geom = np.array([[*g.hip_m, g.hip_yaw_rad, *g.coxa_m, g.femur_m, g.tibia_m] for g in geometries], float)
    return geom, np.array([g.lower_rad for g in geometries], float), np.array([g.upper_rad for g in geometries], float)


@njit(cache=True)
def _wrap(a):  # pragma: no cover
    if a > math.pi:
        a -= 2.0 * math.pi
    if a < -math.pi:
        a += 2.0 * math.pi
    return a


@njit(cache=True)
def _planar(L2, L3, r, z):  # pragma: no cover
    """Pitch and knee (knee folded down) for a foot at (r, z) in the limb plane, and reachability.

    pitch = atan2(z, r) - atan2(L3 sin knee, L2 + L3 cos knee), as one atan2 of the angle difference
    (cos knee = c3, sin knee = -sqrt(1 - c3^2)): transcendental calls, not loops, set this kernel's cost.
    """
    c3 = (r * r + z * z - (L2 * L2 + L3 * L3)) * (1.0 / (2.0 * L2 * L3))
    reach = c3 >= -1.0 - 1e-12 and c3 <= 1.0 + 1e-12
    ck = min(max(c3, -1.0), 1.0)
    t3 = -math.acos(ck)
    a, b = L3 * -math.sqrt(1.0 - ck * ck), L2 + L3 * ck
    t2 = math.atan2(z * b - r * a, r * b + z * a)
    return t2, t3, reach


@njit(cache=True)
def _within(lo, hi, l, t1, t2, t3, margin):  # pragma: no cover
    m = margin - 1e-12
    return (lo[l, 0] + m <= t1 <= hi[l, 0] - m and lo[l, 1] + m <= t2 <= hi[l, 1] - m
            and lo[l, 2] + m <= t3 <= hi[l, 2] - m)


@njit(cache=True)
def stance_ik(quat, pos, targets, geom, lo, hi, margin, out, ok):  # pragma: no cover
    """Joint angles of all limbs with the base at K poses and each foot at its world target.

    quat (K, 4) base orientations (x, y, z, w; normalised here), pos (K, 3) base positions, targets (L, K, 3) world
    feet, geom/lo/hi from :func:`limb_constants`, margin (rad) shrinks the limits. Writes ``out`` (K, 3 L)
    (limb l in columns 3 l .. 3 l + 2) and ``ok`` (L, K): the same angles and feasibility as
    ``RobotModel.limb_ik_batch`` of each limb's base-frame targets (outward branch unless only the folded
    one is inside the limits; unreachable points get the reach boundary's angles; angles clipped to the
    shrunk limits, infeasible where that clipping or the reach changed anything).
    """
    K = pos.shape[0]
    L = targets.shape[0]
    R = rotations(quat)  # world from base
    for l in range(L):
        hx, hy, hz, yaw0 = geom[l, 0], geom[l, 1], geom[l, 2], geom[l, 3]
        ax, ay, az, L2, L3 = geom[l, 4], geom[l, 5], geom[l, 6], geom[l, 7], geom[l, 8]
        cy, sy = math.cos(yaw0), math.sin(yaw0)
        for k in range(K):
            wx, wy, wz = targets[l, k, 0] - pos[k, 0], targets[l, k, 1] - pos[k, 1], targets[l, k, 2] - pos[k, 2]
            px = R[k, 0, 0] * wx + R[k, 1, 0] * wy + R[k, 2, 0] * wz
            py = R[k, 0, 1] * wx + R[k, 1, 1] * wy + R[k, 2, 1] * wz
            pz = R[k, 0, 2] * wx + R[k, 1, 2] * wy + R[k, 2, 2] * wz
            dx, dy = px - hx, py - hy
            x_h = cy * dx + sy * dy
            y_h = -sy * dx + cy * dy
            rho2 = x_h * x_h + y_h * y_h
            rho = math.sqrt(rho2)
            reach = rho > abs(ay) + 1e-9
            # yaw = atan2(y_h, x_h) - beta, sin beta = a_y / rho (clipped), as one atan2
            sb = min(max(ay / max(rho, _EPS), -1.0), 1.0)
            cb = math.sqrt(1.0 - sb * sb)
            z = pz - hz - az
            t1 = math.atan2(y_h * cb - x_h * sb, x_h * cb + y_h * sb)
            t2, t3, reach_b = _planar(L2, L3, rho * cb - ax, z)
            if not (reach_b and _within(lo, hi, l, t1, t2, t3, 0.0)):
                b1 = _wrap(math.atan2(y_h, x_h) - math.pi + math.asin(sb))
                b2, b3, b_reach = _planar(L2, L3, -rho * cb - ax, z)
                if b_reach and _within(lo, hi, l, b1, b2, b3, 0.0):
                    t1, t2, t3, reach_b = b1, b2, b3, True
            ok[l, k] = reach and reach_b and _within(lo, hi, l, t1, t2, t3, margin)
            out[k, 3 * l] = min(max(t1, lo[l, 0] + margin), hi[l, 0] - margin)
            out[k, 3 * l + 1] = min(max(t2, lo[l, 1] + margin), hi[l, 1] - margin)
            out[k, 3 * l + 2] = min(max(t3, lo[l, 2] + margin), hi[l, 2] - margin)


def warm_up() -> None:
    """Load (or compile) the kernel now, so a planner's first step does not pay for it."""
    geom = np.array([[0.05, 0.05, 0.0, 0.8, 0.02, 0.01, 0.0, 0.07, 0.1]])
    stance_ik(np.array([[0.0, 0.0, 0.0, 1.0]]), np.zeros((1, 3)), np.array([[[0.15, 0.1, -0.08]]]), geom,
              -np.ones((1, 3)), np.ones((1, 3)), 0.0, np.empty((1, 3)), np.empty((1, 1), np.bool_))
