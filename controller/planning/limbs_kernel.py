"""One limb's kinematics and inertia terms over a stack of postures, compiled (numba).

The planners need J_m, H_bm and the limb's share of H_b at hundreds of postures per step; as whole-array
numpy these were ~40 small operations per limb and call, whose overhead (not arithmetic) dominated.
This is the same algebra as one loop over the samples. :class:`controller.planning.limbs.LimbChain`
holds the constants (read from the Pinocchio model) and the tests hold the results against
``RobotModel.dynamics`` (Pinocchio's CRBA and Jacobians). Cached next to this file (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# the planner kernels' floating-point licence: LLVM may reorder and fuse the arithmetic (the LRST
# kernel's forward-mode sums vectorise: ~15 % faster); not the no-NaN / no-inf assumptions, so a NaN
# input still comes out NaN
FAST_MATH = {"reassoc", "contract", "arcp", "nsz"}


@njit(cache=True, error_model="numpy", fastmath=FAST_MATH)
def chain_terms(theta, place_R, place_t, axis, lever, mass, inertia, foot_t):  # pragma: no cover
    """Per posture of a 3-joint chain hanging from the base (base frame, about the base origin).

    theta (N, 3) joint angles; place_R (3, 3, 3), place_t (3, 3) joint placements in the parent link;
    axis (3, 3) unit joint axes (local); lever (3, 3), mass (3,), inertia (3, 3, 3) link inertias (local,
    about the link CoM); foot_t (3,) the foot point in the last link.

    Returns foot (N, 3), J (N, 3, 3) foot velocity per joint rate [xyz, joint], H_bm (N, 6, 3)
    [linear; angular] momentum per joint rate, H_b share (N, 6, 6) of the links' spatial inertia
    (base twist -> momentum), and mass moment (N, 3) = sum_l m_l c_l.
    """
    n = theta.shape[0]
    foot = np.empty((n, 3))
    J = np.empty((n, 3, 3))
    Hbm = np.zeros((n, 6, 3))
    Hb = np.zeros((n, 6, 6))
    mm = np.zeros((n, 3))
    rot = np.empty((3, 3, 3))  # [link, row, col]
    pos = np.empty((3, 3))
    ax = np.empty((3, 3))
    com = np.empty((3, 3))
    Rj = np.empty((3, 3))
    tmp = np.empty((3, 3))
    Iw = np.empty((3, 3, 3))
    mtot = mass[0] + mass[1] + mass[2]
    for k in range(n):
        Rp = np.eye(3)
        pp = np.zeros(3)
        for j in range(3):
            # origin of joint j, then the rotation up to and including it (Rodrigues about the unit axis)
            for a in range(3):
                pp[a] = pp[a] + Rp[a, 0] * place_t[j, 0] + Rp[a, 1] * place_t[j, 1] + Rp[a, 2] * place_t[j, 2]
            s, c = math.sin(theta[k, j]), math.cos(theta[k, j])
            u0, u1, u2 = axis[j, 0], axis[j, 1], axis[j, 2]
            C = 1.0 - c
            Rj[0, 0], Rj[0, 1], Rj[0, 2] = c + u0 * u0 * C, u0 * u1 * C - u2 * s, u0 * u2 * C + u1 * s
            Rj[1, 0], Rj[1, 1], Rj[1, 2] = u1 * u0 * C + u2 * s, c + u1 * u1 * C, u1 * u2 * C - u0 * s
            Rj[2, 0], Rj[2, 1], Rj[2, 2] = u2 * u0 * C - u1 * s, u2 * u1 * C + u0 * s, c + u2 * u2 * C
            for a in range(3):
                for b in range(3):
                    tmp[a, b] = Rp[a, 0] * place_R[j, 0, b] + Rp[a, 1] * place_R[j, 1, b] + Rp[a, 2] * place_R[j, 2, b]
            for a in range(3):
                for b in range(3):
                    Rp[a, b] = tmp[a, 0] * Rj[0, b] + tmp[a, 1] * Rj[1, b] + tmp[a, 2] * Rj[2, b]
            for a in range(3):
                pos[j, a] = pp[a]
                for b in range(3):
                    rot[j, a, b] = Rp[a, b]
            for a in range(3):
                ax[j, a] = Rp[a, 0] * u0 + Rp[a, 1] * u1 + Rp[a, 2] * u2
                com[j, a] = pp[a] + Rp[a, 0] * lever[j, 0] + Rp[a, 1] * lever[j, 1] + Rp[a, 2] * lever[j, 2]
            # rotational inertia about the link CoM in base axes: R I R^T
            for a in range(3):
                for b in range(3):
                    tmp[a, b] = Rp[a, 0] * inertia[j, 0, b] + Rp[a, 1] * inertia[j, 1, b] + Rp[a, 2] * inertia[j, 2, b]
            for a in range(3):
                for b in range(3):
                    Iw[j, a, b] = tmp[a, 0] * Rp[b, 0] + tmp[a, 1] * Rp[b, 1] + tmp[a, 2] * Rp[b, 2]
        for a in range(3):
            foot[k, a] = pos[2, a] + rot[2, a, 0] * foot_t[0] + rot[2, a, 1] * foot_t[1] + rot[2, a, 2] * foot_t[2]
        for j in range(3):
            d0, d1, d2 = foot[k, 0] - pos[j, 0], foot[k, 1] - pos[j, 1], foot[k, 2] - pos[j, 2]
            J[k, 0, j] = ax[j, 1] * d2 - ax[j, 2] * d1
            J[k, 1, j] = ax[j, 2] * d0 - ax[j, 0] * d2
            J[k, 2, j] = ax[j, 0] * d1 - ax[j, 1] * d0
        for l in range(3):
            m = mass[l]
            c0, c1, c2 = com[l, 0], com[l, 1], com[l, 2]
            mm[k, 0] += m * c0
            mm[k, 1] += m * c1
            mm[k, 2] += m * c2
            for j in range(l + 1):  # link l moves with joints j <= l
                d0, d1, d2 = c0 - pos[j, 0], c1 - pos[j, 1], c2 - pos[j, 2]
                v0 = ax[j, 1] * d2 - ax[j, 2] * d1
                v1 = ax[j, 2] * d0 - ax[j, 0] * d2
                v2 = ax[j, 0] * d1 - ax[j, 1] * d0
                Hbm[k, 0, j] += m * v0
                Hbm[k, 1, j] += m * v1
                Hbm[k, 2, j] += m * v2
                Hbm[k, 3, j] += m * (c1 * v2 - c2 * v1)
                Hbm[k, 4, j] += m * (c2 * v0 - c0 * v2)
                Hbm[k, 5, j] += m * (c0 * v1 - c1 * v0)
                for a in range(3):
                    Hbm[k, 3 + a, j] += Iw[l, a, 0] * ax[j, 0] + Iw[l, a, 1] * ax[j, 1] + Iw[l, a, 2] * ax[j, 2]
            # spatial inertia about the base origin: [[m I, -m [c]x], [m [c]x, I_c - m [c]x [c]x]]
            Hb[k, 0, 4] -= -m * c2
            Hb[k, 0, 5] -= m * c1
            Hb[k, 1, 3] -= m * c2
            Hb[k, 1, 5] -= -m * c0
            Hb[k, 2, 3] -= -m * c1
            Hb[k, 2, 4] -= m * c0
            cc = c0 * c0 + c1 * c1 + c2 * c2
            for a in range(3):
                for b in range(3):
                    # -[c]x[c]x = |c|^2 I - c c^T
                    Hb[k, 3 + a, 3 + b] += Iw[l, a, b] + m * ((cc if a == b else 0.0) - com[l, a] * com[l, b])
        for a in range(3):
            Hb[k, a, a] = mtot
            for b in range(3):
                Hb[k, 3 + a, b] = -Hb[k, a, 3 + b]
    return foot, J, Hbm, Hb, mm


@njit(cache=True)
def rotations(quat):  # pragma: no cover
    """(N, 3, 3) from (N, 4) quaternions (x, y, z, w), normalised first (as geometry.quat_to_rot)."""
    n = quat.shape[0]
    R = np.empty((n, 3, 3))
    for k in range(n):
        s = math.sqrt(quat[k, 0] ** 2 + quat[k, 1] ** 2 + quat[k, 2] ** 2 + quat[k, 3] ** 2)
        x, y, z, w = quat[k, 0] / s, quat[k, 1] / s, quat[k, 2] / s, quat[k, 3] / s
        R[k, 0, 0] = 1 - 2 * (y * y + z * z)
        R[k, 0, 1] = 2 * (x * y - z * w)
        R[k, 0, 2] = 2 * (x * z + y * w)
        R[k, 1, 0] = 2 * (x * y + z * w)
        R[k, 1, 1] = 1 - 2 * (x * x + z * z)
        R[k, 1, 2] = 2 * (y * z - x * w)
        R[k, 2, 0] = 2 * (x * z - y * w)
        R[k, 2, 1] = 2 * (y * z + x * w)
        R[k, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def warm_up() -> None:
    """Load (or compile) the kernel now, so a planner's first step does not pay for it."""
    eye = np.broadcast_to(np.eye(3), (3, 3, 3)).copy()
    chain_terms(np.zeros((2, 3)), eye, np.zeros((3, 3)), eye[0].copy(), np.zeros((3, 3)), np.ones(3), eye.copy(),
                np.zeros(3))
