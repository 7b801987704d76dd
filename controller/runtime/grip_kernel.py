"""Foot forces from joint efforts, every control cycle, compiled (numba).

For a supporting limb at rest (its own inertia is small against what its servos carry, and at 1e-6 g
gravity is nothing), the joint torques balance the force the foot exerts on what holds it:
tau = J^T f, so f = J^-T tau, with J the limb's 3x3 foot Jacobian in the base frame (closed form, the
same formulas as ``RobotModel.limb_fk``; the tests hold it against Pinocchio's). ``f`` is the pull on
the gripper: the force the robot applies to the rock through that foot.

What the hold-force guard judges is the pull as the simulator's detachment rule has it: a spine
gripper is torn off when it is pulled away from the surface; pressed into it, only the shear along
it can make it slip. So ``pull = |f|`` when ``f . n > 0`` (away from the surface, n the outward
normal), else the part of ``f`` along the surface.

One call does the four limbs: Jacobian, 3x3 solve (Cramer's rule; a singular limb gives a NaN force
that the caller treats as "no evidence"), a first-order low-pass, and the pull. Nothing allocates.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def foot_forces(q, tau, geom, alpha, normals, force_raw, force_filt, pull, primed, jac):  # pragma: no cover
    """Write each limb's raw and filtered foot force (base frame, N) and the filtered pull.

    q, tau (12,) joint angles and efforts in limb order; geom (L, 9) from ``ik_kernel.limb_constants``;
    alpha the low-pass coefficient in (0, 1]; normals (L, 3) outward surface normals in the base frame.
    force_raw, force_filt (L, 3), pull (L,) and jac (L, 3, 3), each limb's foot Jacobian in the base
    frame, are written; ``primed`` (L,) bool: False starts a limb's
    filter at the raw value (then set True). A limb whose Jacobian is singular, or whose inputs are not
    finite, gets NaN and its filter restarts.
    """
    L = geom.shape[0]
    for l in range(L):
        yaw0, ax, ay, L2, L3 = geom[l, 3], geom[l, 4], geom[l, 5], geom[l, 7], geom[l, 8]
        t1, t2, t3 = q[3 * l], q[3 * l + 1], q[3 * l + 2]
        c1, s1 = math.cos(t1), math.sin(t1)
        c2, s2 = math.cos(t2), math.sin(t2)
        c23, s23 = math.cos(t2 + t3), math.sin(t2 + t3)
        r = ax + L2 * c2 + L3 * c23
        dr2, dr3 = -L2 * s2 - L3 * s23, -L3 * s23
        dz2, dz3 = L2 * c2 + L3 * c23, L3 * c23
        cy, sy = math.cos(yaw0), math.sin(yaw0)
        # columns of J in the hip frame, then yawed into the base frame
        hx1, hy1 = -s1 * r - c1 * ay, c1 * r - s1 * ay
        hx2, hy2 = c1 * dr2, s1 * dr2
        hx3, hy3 = c1 * dr3, s1 * dr3
        j00, j10, j20 = cy * hx1 - sy * hy1, sy * hx1 + cy * hy1, 0.0
        j01, j11, j21 = cy * hx2 - sy * hy2, sy * hx2 + cy * hy2, dz2
        j02, j12, j22 = cy * hx3 - sy * hy3, sy * hx3 + cy * hy3, dz3
        jac[l, 0, 0], jac[l, 0, 1], jac[l, 0, 2] = j00, j01, j02
        jac[l, 1, 0], jac[l, 1, 1], jac[l, 1, 2] = j10, j11, j12
        jac[l, 2, 0], jac[l, 2, 1], jac[l, 2, 2] = j20, j21, j22
        # solve J^T f = tau: rows of J^T are the columns of J
        a00, a01, a02 = j00, j10, j20
        a10, a11, a12 = j01, j11, j21
        a20, a21, a22 = j02, j12, j22
        b0, b1, b2 = tau[3 * l], tau[3 * l + 1], tau[3 * l + 2]
        det = a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20) + a02 * (a10 * a21 - a11 * a20)
        scale = abs(L2 * L3 * r) + 1e-300
        if not (abs(det) > 1e-6 * scale) or not (math.isfinite(b0) and math.isfinite(b1) and math.isfinite(b2)):
            for k in range(3):
                force_raw[l, k] = math.nan
                force_filt[l, k] = math.nan
            pull[l] = math.nan
            primed[l] = False
            continue
        inv = 1.0 / det
        f0 = (b0 * (a11 * a22 - a12 * a21) - a01 * (b1 * a22 - a12 * b2) + a02 * (b1 * a21 - a11 * b2)) * inv
        f1 = (a00 * (b1 * a22 - a12 * b2) - b0 * (a10 * a22 - a12 * a20) + a02 * (a10 * b2 - b1 * a20)) * inv
        f2 = (a00 * (a11 * b2 - b1 * a21) - a01 * (a10 * b2 - b1 * a20) + b0 * (a10 * a21 - a11 * a20)) * inv
        force_raw[l, 0], force_raw[l, 1], force_raw[l, 2] = f0, f1, f2
        if primed[l]:
            force_filt[l, 0] += alpha * (f0 - force_filt[l, 0])
            force_filt[l, 1] += alpha * (f1 - force_filt[l, 1])
            force_filt[l, 2] += alpha * (f2 - force_filt[l, 2])
        else:
            force_filt[l, 0], force_filt[l, 1], force_filt[l, 2] = f0, f1, f2
            primed[l] = True
        g0, g1, g2 = force_filt[l, 0], force_filt[l, 1], force_filt[l, 2]
        n0, n1, n2 = normals[l, 0], normals[l, 1], normals[l, 2]
        fn = g0 * n0 + g1 * n1 + g2 * n2
        if fn > 0.0:
            pull[l] = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        else:
            s0, s1_, s2_ = g0 - fn * n0, g1 - fn * n1, g2 - fn * n2
            pull[l] = math.sqrt(s0 * s0 + s1_ * s1_ + s2_ * s2_)


def warm_up() -> None:
    """Load (or compile) the kernel now, so the first control cycle does not pay for it."""
    geom = np.array([[0.05, 0.05, 0.0, 0.8, 0.03, 0.0, 0.02, 0.1, 0.15]] * 4)
    foot_forces(np.full(12, 0.3), np.zeros(12), geom, 0.5, np.tile([0.0, 0.0, 1.0], (4, 1)),
                np.zeros((4, 3)), np.zeros((4, 3)), np.zeros(4), np.zeros(4, np.bool_), np.zeros((4, 3, 3)))
