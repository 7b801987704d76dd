"""The LRST cost's inner loop compiled (numba): one swing candidate's sampled figures and their derivatives.

:meth:`controller.planning.lrst.SwingProblem.evaluate` is what the SQP calls ~14 times per swing; written
as whole-array numpy it is ~150 small operations over (6, 3, 3, N) tangents, and numpy's per-call
overhead, not arithmetic, set its ~0.9 ms. Here the same formulas run as one loop over the samples
(forward mode by hand: every value followed by its 6 tangents d/dx_j). The batched numpy evaluation
(:meth:`SwingProblem.values`, :class:`controller.planning.lrst.PlanarLimb`) stays the reference the
tests hold this against, with central differences for the tangents.

Compiled on first use and cached next to this file (``cache=True``), so a new process loads it in
~0.1 s instead of compiling again.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from controller.planning.limbs_kernel import FAST_MATH


@njit(cache=True, error_model="numpy", fastmath=FAST_MATH)
def swing_figures(p, tx_h, ty_h, tz, geom, KX, KZ, x0, z0, ycom, mass, Krot, dt, bounds, jac):  # pragma: no cover
    """Per-sample figures of one foot path and (with ``jac``) their tangents.

    p (3, N): foot samples in the base frame; tx_h, ty_h, tz (6, N): tangents of the hip-frame x, y and
    of z w.r.t. the 6 free coordinates (constant: the path is linear in them). geom: hip x, y, z, hip
    yaw, coxa x, y, z, femur, tibia. KX, KZ (3, 4), x0, z0, ycom (3,): the links' planar CoM forms (see
    PlanarLimb); mass (3,); Krot (3, 15) rotational momentum features; bounds: yaw lo, hi, pitch lo,
    hi, knee cosine max, min.

    Returns f_lin, f_ang (N-2,), slack (6, N-2), Tf_lin, Tf_ang (6, N-2), Ts (6, 6, N-2) (tangent,
    bound, sample); the tangents are zeros when not asked for.
    """
    n = p.shape[1]
    ni = n - 2
    hx, hy, hz, hip_yaw, ax, ay, az, L2, L3 = (geom[0], geom[1], geom[2], geom[3], geom[4], geom[5],
                                               geom[6], geom[7], geom[8])
    cy, sy = math.cos(hip_yaw), math.sin(hip_yaw)
    nt = 6 if jac else 0
    com = np.empty((n, 3, 3))  # [sample, xyz, link]
    Tcom = np.zeros((n, 6, 3, 3))
    th = np.empty((n, 3))  # yaw (unwrapped), pitch, knee
    Tth = np.zeros((n, 6, 3))
    trig = np.empty((n, 6))  # c1, s1, c12, s12, cos psi, sin psi
    c3s = np.empty(n)
    Tc3s = np.zeros((n, 6))
    F = np.empty(4)
    TF = np.empty(4)
    for k in range(n):
        dx, dy = p[0, k] - hx, p[1, k] - hy
        x_h, y_h = cy * dx + sy * dy, cy * dy - sy * dx
        rho2 = x_h * x_h + y_h * y_h
        rr = math.sqrt(max(rho2 - ay * ay, 1e-12))
        yaw = math.atan2(y_h, x_h) - math.atan2(ay, rr)
        r = rr - ax
        z = p[2, k] - hz - az
        c3 = (r * r + z * z - L2 * L2 - L3 * L3) / (2.0 * L2 * L3)
        ck = min(max(c3, -1.0), 1.0)
        sk = -math.sqrt(1.0 - ck * ck)
        knee = -math.acos(ck)
        pitch = math.atan2(z, r) - math.atan2(L3 * sk, L2 + L3 * ck)
        psi = hip_yaw + yaw
        cp, sp = math.cos(psi), math.sin(psi)
        c1, s1 = math.cos(pitch), math.sin(pitch)
        c12, s12 = c1 * ck - s1 * sk, s1 * ck + c1 * sk
        th[k, 0], th[k, 1], th[k, 2] = yaw, pitch, knee
        trig[k, 0], trig[k, 1], trig[k, 2], trig[k, 3], trig[k, 4], trig[k, 5] = c1, s1, c12, s12, cp, sp
        c3s[k] = c3
        F[0], F[1], F[2], F[3] = c1, s1, c12, s12
        for l in range(3):
            X = x0[l] + KX[l, 0] * F[0] + KX[l, 1] * F[1] + KX[l, 2] * F[2] + KX[l, 3] * F[3]
            Z = z0[l] + KZ[l, 0] * F[0] + KZ[l, 1] * F[1] + KZ[l, 2] * F[2] + KZ[l, 3] * F[3]
            Y = ycom[l]
            com[k, 0, l] = X * cp - Y * sp + hx
            com[k, 1, l] = X * sp + Y * cp + hy
            com[k, 2, l] = Z
        if nt == 0:
            continue
        reach = abs(c3) < 1.0
        dknee = 1.0 / math.sqrt(1.0 - c3 * c3) if reach else 0.0
        den = L2 * L2 + L3 * L3 + 2.0 * L2 * L3 * ck
        kp = L3 * (L2 * ck + L3) / den
        for j in range(6):
            Trr = (x_h * tx_h[j, k] + y_h * ty_h[j, k]) / rr
            Tyaw = (x_h * ty_h[j, k] - y_h * tx_h[j, k] + ay * Trr) / rho2
            Tc3 = (r * Trr + z * tz[j, k]) / (L2 * L3)
            Tknee = Tc3 * dknee
            Tpitch = (r * tz[j, k] - z * Trr) / (r * r + z * z) - kp * Tknee
            Tth[k, j, 0], Tth[k, j, 1], Tth[k, j, 2] = Tyaw, Tpitch, Tknee
            Tc3s[k, j] = Tc3
            T12 = Tpitch + Tknee
            TF[0], TF[1], TF[2], TF[3] = -s1 * Tpitch, c1 * Tpitch, -s12 * T12, c12 * T12
            Tcp, Tsp = -sp * Tyaw, cp * Tyaw
            for l in range(3):
                X = x0[l] + KX[l, 0] * F[0] + KX[l, 1] * F[1] + KX[l, 2] * F[2] + KX[l, 3] * F[3]
                TX = KX[l, 0] * TF[0] + KX[l, 1] * TF[1] + KX[l, 2] * TF[2] + KX[l, 3] * TF[3]
                TZ = KZ[l, 0] * TF[0] + KZ[l, 1] * TF[1] + KZ[l, 2] * TF[2] + KZ[l, 3] * TF[3]
                Y = ycom[l]
                Tcom[k, j, 0, l] = TX * cp + X * Tcp - Y * Tsp
                Tcom[k, j, 1, l] = TX * sp + X * Tsp + Y * Tcp
                Tcom[k, j, 2, l] = TZ
    # rotational momentum of the links (base axes) from the joint rates; zero at the ends (at rest)
    hb = np.zeros((n, 3))
    Thb = np.zeros((n, 6, 3))
    feats = np.empty(15)
    Tfe = np.empty(15)
    inv2dt = 0.5 / dt
    for k in range(1, n - 1):
        w0 = (th[k + 1, 0] - th[k - 1, 0]) * inv2dt
        w1 = (th[k + 1, 1] - th[k - 1, 1]) * inv2dt
        w12 = w1 + (th[k + 1, 2] - th[k - 1, 2]) * inv2dt
        c1, s1, c12, s12, cp, sp = trig[k, 0], trig[k, 1], trig[k, 2], trig[k, 3], trig[k, 4], trig[k, 5]
        feats[0] = w0
        for m in range(2):
            c, s, wy = (c1, s1, w1) if m == 0 else (c12, s12, w12)
            wc, ws = w0 * c, w0 * s
            b = 1 + 7 * m
            feats[b], feats[b + 1], feats[b + 2], feats[b + 3] = wc * c - ws * s, 2.0 * ws * c, ws, wc
            feats[b + 4], feats[b + 5], feats[b + 6] = -wy * c, -wy * s, -wy
        hy0 = hy1 = hy2 = 0.0
        for f in range(15):
            hy0 += Krot[0, f] * feats[f]
            hy1 += Krot[1, f] * feats[f]
            hy2 += Krot[2, f] * feats[f]
        hb[k, 0], hb[k, 1], hb[k, 2] = hy0 * cp - hy1 * sp, hy0 * sp + hy1 * cp, hy2
        for j in range(nt):
            Tw0 = (Tth[k + 1, j, 0] - Tth[k - 1, j, 0]) * inv2dt
            Tw1 = (Tth[k + 1, j, 1] - Tth[k - 1, j, 1]) * inv2dt
            Tw12 = Tw1 + (Tth[k + 1, j, 2] - Tth[k - 1, j, 2]) * inv2dt
            T1, T12 = Tth[k, j, 1], Tth[k, j, 1] + Tth[k, j, 2]
            Tyaw = Tth[k, j, 0]
            Tfe[0] = Tw0
            for m in range(2):
                if m == 0:
                    c, s, wy, Twy, Tc, Ts_ = c1, s1, w1, Tw1, -s1 * T1, c1 * T1
                else:
                    c, s, wy, Twy, Tc, Ts_ = c12, s12, w12, Tw12, -s12 * T12, c12 * T12
                wc, ws = w0 * c, w0 * s
                Twc, Tws = Tw0 * c + w0 * Tc, Tw0 * s + w0 * Ts_
                b = 1 + 7 * m
                Tfe[b] = Twc * c + wc * Tc - Tws * s - ws * Ts_
                Tfe[b + 1] = 2.0 * (Tws * c + ws * Tc)
                Tfe[b + 2], Tfe[b + 3] = Tws, Twc
                Tfe[b + 4] = -(Twy * c + wy * Tc)
                Tfe[b + 5] = -(Twy * s + wy * Ts_)
                Tfe[b + 6] = -Twy
            Thy0 = Thy1 = Thy2 = 0.0
            for f in range(15):
                Thy0 += Krot[0, f] * Tfe[f]
                Thy1 += Krot[1, f] * Tfe[f]
                Thy2 += Krot[2, f] * Tfe[f]
            Tcp, Tsp = -sp * Tyaw, cp * Tyaw
            Thb[k, j, 0] = Thy0 * cp + hy0 * Tcp - Thy1 * sp - hy1 * Tsp
            Thb[k, j, 1] = Thy0 * sp + hy0 * Tsp + Thy1 * cp + hy1 * Tcp
            Thb[k, j, 2] = Thy2
    f_lin = np.empty(ni)
    f_ang = np.empty(ni)
    slack = np.empty((6, ni))
    Tf_lin = np.zeros((6, ni))
    Tf_ang = np.zeros((6, ni))
    Ts = np.zeros((6, 6, ni))
    inv_dt2 = 1.0 / (dt * dt)
    cdd = np.empty((3, 3))
    for i in range(ni):
        k = i + 1
        lin0 = lin1 = lin2 = 0.0
        ang0 = (hb[k + 1, 0] - hb[k - 1, 0]) * inv2dt
        ang1 = (hb[k + 1, 1] - hb[k - 1, 1]) * inv2dt
        ang2 = (hb[k + 1, 2] - hb[k - 1, 2]) * inv2dt
        for l in range(3):
            mk = mass[l] * inv_dt2
            for a in range(3):
                cdd[a, l] = (com[k + 1, a, l] + com[k - 1, a, l] - 2.0 * com[k, a, l]) * mk
            lin0 += cdd[0, l]
            lin1 += cdd[1, l]
            lin2 += cdd[2, l]
            ang0 += com[k, 1, l] * cdd[2, l] - com[k, 2, l] * cdd[1, l]
            ang1 += com[k, 2, l] * cdd[0, l] - com[k, 0, l] * cdd[2, l]
            ang2 += com[k, 0, l] * cdd[1, l] - com[k, 1, l] * cdd[0, l]
        fl = math.sqrt(lin0 * lin0 + lin1 * lin1 + lin2 * lin2)
        fa = math.sqrt(ang0 * ang0 + ang1 * ang1 + ang2 * ang2)
        f_lin[i], f_ang[i] = fl, fa
        yw = (th[k, 0] + math.pi) % (2.0 * math.pi) - math.pi
        slack[0, i] = yw - bounds[0]
        slack[1, i] = bounds[1] - yw
        slack[2, i] = th[k, 1] - bounds[2]
        slack[3, i] = bounds[3] - th[k, 1]
        slack[4, i] = bounds[4] - c3s[k]
        slack[5, i] = c3s[k] - bounds[5]
        fl = max(fl, 1e-300)
        fa = max(fa, 1e-300)
        for j in range(nt):
            Tl0 = Tl1 = Tl2 = 0.0
            Ta0 = (Thb[k + 1, j, 0] - Thb[k - 1, j, 0]) * inv2dt
            Ta1 = (Thb[k + 1, j, 1] - Thb[k - 1, j, 1]) * inv2dt
            Ta2 = (Thb[k + 1, j, 2] - Thb[k - 1, j, 2]) * inv2dt
            for l in range(3):
                mk = mass[l] * inv_dt2
                t0 = (Tcom[k + 1, j, 0, l] + Tcom[k - 1, j, 0, l] - 2.0 * Tcom[k, j, 0, l]) * mk
                t1 = (Tcom[k + 1, j, 1, l] + Tcom[k - 1, j, 1, l] - 2.0 * Tcom[k, j, 1, l]) * mk
                t2 = (Tcom[k + 1, j, 2, l] + Tcom[k - 1, j, 2, l] - 2.0 * Tcom[k, j, 2, l]) * mk
                Tl0 += t0
                Tl1 += t1
                Tl2 += t2
                c0, c1_, c2 = com[k, 0, l], com[k, 1, l], com[k, 2, l]
                e0, e1, e2 = Tcom[k, j, 0, l], Tcom[k, j, 1, l], Tcom[k, j, 2, l]
                Ta0 += e1 * cdd[2, l] + c1_ * t2 - e2 * cdd[1, l] - c2 * t1
                Ta1 += e2 * cdd[0, l] + c2 * t0 - e0 * cdd[2, l] - c0 * t2
                Ta2 += e0 * cdd[1, l] + c0 * t1 - e1 * cdd[0, l] - c1_ * t0
            Tf_lin[j, i] = (lin0 * Tl0 + lin1 * Tl1 + lin2 * Tl2) / fl
            Tf_ang[j, i] = (ang0 * Ta0 + ang1 * Ta1 + ang2 * Ta2) / fa
            Ty, Tp, Tc = Tth[k, j, 0], Tth[k, j, 1], Tc3s[k, j]
            Ts[j, 0, i], Ts[j, 1, i], Ts[j, 2, i] = Ty, -Ty, Tp
            Ts[j, 3, i], Ts[j, 4, i], Ts[j, 5, i] = -Tp, -Tc, Tc
    return f_lin, f_ang, slack, Tf_lin, Tf_ang, Ts


@njit(cache=True, error_model="numpy")
def ground_need(xy, u, x0, y0, step, rest, clearance, ends, ramp, sunk0, sunk1, palm_r, offsets):  # pragma: no cover
    """:meth:`controller.planning.lrst.GroundProfile.need` as one loop: least foot height at (N, 2)
    points at stride fractions u (N,), its gradient in x, y (N, 2) and its derivative in u (N,).
    ``offsets`` (2, 3): the palm centre from the foot point at the start and end postures."""
    n = xy.shape[0]
    nx, ny = rest.shape
    need = np.empty(n)
    grad = np.empty((n, 2))
    du = np.empty(n)
    de0, de1, de2 = offsets[1, 0] - offsets[0, 0], offsets[1, 1] - offsets[0, 1], offsets[1, 2] - offsets[0, 2]
    for k in range(n):
        w = u[k]
        ax = xy[k, 0] + (1.0 - w) * offsets[0, 0] + w * offsets[1, 0]
        ay = xy[k, 1] + (1.0 - w) * offsets[0, 1] + w * offsets[1, 1]
        ez = (1.0 - w) * offsets[0, 2] + w * offsets[1, 2]
        fx = min(max((ax - x0) / step, 0.0), nx - 1.000001)
        fy = min(max((ay - y0) / step, 0.0), ny - 1.000001)
        ix, iy = int(fx), int(fy)
        tx, ty = fx - ix, fy - iy
        z00, z10, z01, z11 = rest[ix, iy], rest[ix + 1, iy], rest[ix, iy + 1], rest[ix + 1, iy + 1]
        r = (z00 * (1 - tx) + z10 * tx) * (1 - ty) + (z01 * (1 - tx) + z11 * tx) * ty
        gx = ((z10 - z00) * (1 - ty) + (z11 - z01) * ty) / step
        gy = ((z01 - z00) * (1 - tx) + (z11 - z10) * tx) / step
        # clearance ramps in with the horizontal distance from the nearer end foot
        d0x, d0y = xy[k, 0] - ends[0, 0], xy[k, 1] - ends[0, 1]
        d1x, d1y = xy[k, 0] - ends[1, 0], xy[k, 1] - ends[1, 1]
        da, db = math.sqrt(d0x * d0x + d0y * d0y), math.sqrt(d1x * d1x + d1y * d1y)
        if db < da:
            d, ddx, ddy = db, d1x, d1y
        else:
            d, ddx, ddy = da, d0x, d0y
        margin = clearance
        mgx = mgy = 0.0
        if d < ramp:
            margin = clearance * d / ramp
            if d > 1e-12:
                mgx, mgy = clearance / ramp * ddx / d, clearance / ramp * ddy / d
        need[k] = r + palm_r - ez + margin - ((1.0 - w) * sunk0 + w * sunk1)
        grad[k, 0], grad[k, 1] = gx + mgx, gy + mgy
        du[k] = (sunk0 - sunk1) - de2 + gx * de0 + gy * de1
    return need, grad, du


@njit(cache=True, error_model="numpy")
def path_terms(x, fixed, Wf, start, d, dxy2, s, has_ground, x0, y0, step, rest, clearance, ends, ramp, sunk0,
               sunk1, palm_r, offsets, Th_in, Th_out, Tw, Tu, jac):  # pragma: no cover
    """One candidate's heights above the start-end chord (N,) and ground clearances (N-2,), and with
    ``jac`` their tangents (6, N) and (6, N-2): what :meth:`controller.planning.lrst.SwingProblem.evaluate`
    adds to :func:`swing_figures` (numpy's per-call overhead again set its cost).

    x (6,) free points; fixed (N, 3) and Wf (2, N) the path's fixed part and the free points' weights
    (world); start, d = end - start, dxy2 = |d_xy|^2, s (N,) normalised time; the ground profile's
    fields (has_ground False: clearance +inf); Th_in / Th_out (6, N) the height tangents where the chord
    is interior / clamped, Tw (6, 3, N) d p_world / d x, Tu (6, N) d u / d x.
    """
    n = fixed.shape[0]
    ni = n - 2
    p_w = np.empty((n, 3))
    u = np.empty(n)
    inside = np.zeros(n, np.bool_)
    h = np.empty(n)
    for k in range(n):
        for a in range(3):
            p_w[k, a] = fixed[k, a] + Wf[0, k] * x[a] + Wf[1, k] * x[3 + a]
        if dxy2 > 1e-12:
            w = ((p_w[k, 0] - start[0]) * d[0] + (p_w[k, 1] - start[1]) * d[1]) / dxy2
            inside[k] = w > 0.0 and w < 1.0
            u[k] = min(max(w, 0.0), 1.0)
        else:
            u[k] = s[k]
        h[k] = p_w[k, 2] - (start[2] + u[k] * d[2])
    clear = np.full(ni, np.inf)
    Th = np.zeros((6, n))
    Tclear = np.zeros((6, ni))
    if has_ground:
        xy = np.ascontiguousarray(p_w[1:n - 1, :2])
        need, grad, du = ground_need(xy, u[1:n - 1].copy(), x0, y0, step, rest, clearance, ends, ramp, sunk0, sunk1,
                                     palm_r, offsets)
        for i in range(ni):
            clear[i] = p_w[i + 1, 2] - need[i]
    if not jac:
        return h, clear, Th, Tclear
    for j in range(6):
        for k in range(n):
            Th[j, k] = Th_in[j, k] if inside[k] else Th_out[j, k]
    if has_ground:
        for j in range(6):
            for i in range(ni):
                k = i + 1
                tu = Tu[j, k] if inside[k] else 0.0
                Tclear[j, i] = Tw[j, 2, k] - grad[i, 0] * Tw[j, 0, k] - grad[i, 1] * Tw[j, 1, k] - du[i] * tu
    return h, clear, Th, Tclear


@njit(cache=True, error_model="numpy")
def epigraph_rows(f_lin, f_ang, h, slack, clear, Tl, Ta, Th, Ts, Tc, scale, step_height, clear_scale):  # pragma: no cover
    """The LRST epigraph's constraint values (m,) and gradients (m, 6) from one evaluation: |dL_lin/dt|,
    |dL_ang/dt| (N-2 each, over their scales), the height error twice (+, -), each joint bound's smallest
    slack (6), the clearance of every interior sample (N-2, mm, capped at 1 m). See
    :meth:`controller.planning.lrst.SwingProblem._parts`."""
    ni = f_lin.shape[0]
    m = 3 * ni + 8
    vals = np.empty(m)
    G = np.empty((m, 6))
    i_h = 0
    for k in range(1, h.shape[0]):
        if h[k] > h[i_h]:
            i_h = k
    e = (step_height - h[i_h]) / scale[2]
    for r in range(ni):
        vals[r] = f_lin[r] / scale[0]
        vals[ni + r] = f_ang[r] / scale[1]
        vals[2 * ni + 8 + r] = min(clear[r], 1.0) * clear_scale
        for j in range(6):
            G[r, j] = Tl[j, r] / scale[0]
            G[ni + r, j] = Ta[j, r] / scale[1]
            G[2 * ni + 8 + r, j] = Tc[j, r] * clear_scale
    vals[2 * ni], vals[2 * ni + 1] = e, -e
    for j in range(6):
        G[2 * ni, j] = -Th[j, i_h] / scale[2]
        G[2 * ni + 1, j] = Th[j, i_h] / scale[2]
    for b in range(6):
        lo = 0
        for r in range(1, ni):
            if slack[b, r] < slack[b, lo]:
                lo = r
        vals[2 * ni + 2 + b] = slack[b, lo]
        for j in range(6):
            G[2 * ni + 2 + b, j] = Ts[j, b, lo]
    return vals, G


def warm_up() -> None:
    """Load (or compile) the kernel now, so a planner's first swing does not pay for it."""
    n = 8
    p = np.tile(np.array([[0.15], [0.1], [-0.08]]), (1, n))
    t = np.full((6, n), 0.1)
    swing_figures(p, t, t.copy(), t.copy(), np.array([0.05, 0.05, 0.0, 0.8, 0.02, 0.01, 0.0, 0.07, 0.1]),
                  np.ones((3, 4)), np.ones((3, 4)), np.zeros(3), np.zeros(3), np.zeros(3), np.ones(3),
                  np.ones((3, 15)), 0.02, np.zeros(6), True)
    ground_need(np.zeros((3, 2)), np.linspace(0.0, 1.0, 3), 0.0, 0.0, 0.01, np.zeros((3, 3)), 0.005,
                np.zeros((2, 2)), 0.004, 0.0, 0.0, 0.008, np.tile([0.0, 0.0, 0.008], (2, 1)))
    path_terms(np.zeros(6), np.zeros((n, 3)), np.ones((2, n)), np.zeros(3), np.array([0.08, 0.0, 0.0]), 0.0064,
               np.linspace(0.0, 1.0, n), True, 0.0, 0.0, 0.01, np.zeros((3, 3)), 0.005, np.zeros((2, 2)), 0.004,
               0.0, 0.0, 0.008, np.tile([0.0, 0.0, 0.008], (2, 1)), t, t, np.zeros((6, 3, n)), t, True)
    ni = n - 2
    z6 = np.zeros((6, ni))
    epigraph_rows(np.ones(ni), np.ones(ni), np.zeros(n), np.zeros((6, ni)), np.ones(ni), z6, z6, np.zeros((6, n)),
                  np.zeros((6, 6, ni)), z6, np.ones(3), 0.04, 1e3)
