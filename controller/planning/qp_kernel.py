"""A dense, strictly convex QP with many inequality constraints, solved by the dual active-set method of
Goldfarb and Idnani (1983), compiled (numba): the subproblem of :mod:`controller.planning.sqp`.

min 0.5 x'Gx + a'x subject to C x >= b. The dual method starts at the unconstrained minimum and adds
the most violated constraint at a time, so its cost grows with the few constraints that end up active
(at most n, here ~6-9) and only linearly with the many that are checked (one product C x per step).
SciPy's SLSQP, which the LRST used before, pays ~m^2 per iteration for its m constraints: it could
only be given the samples near the rates' peaks, in passes that each restarted its quasi-Newton
matrix. The active set is held as Goldfarb and Idnani's factors, updated by Givens rotations.
Cached next to this file (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

QP_OK = 0
QP_INFEASIBLE = 1  # the constraints admit no point
QP_MAX_ITER = 2
QP_NOT_CONVEX = 3  # G is not (numerically) positive definite


@njit(cache=True)
def cholesky_lower(G, L):  # pragma: no cover
    """G = L L' into ``L`` (lower triangular); False if G is not numerically positive definite."""
    n = G.shape[0]
    L[:, :] = 0.0
    for j in range(n):
        acc = G[j, j]
        for k in range(j):
            acc -= L[j, k] * L[j, k]
        if not acc > 1e-300 or not acc > 1e-14 * abs(G[j, j]):
            return False
        L[j, j] = np.sqrt(acc)
        for i in range(j + 1, n):
            acc = G[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / L[j, j]
    return True


@njit(cache=True)
def _givens(a, b):  # pragma: no cover
    """(c, s, h) with [c s; -s c] (a, b) = (h, 0)."""
    h = np.hypot(a, b)
    if h == 0.0:
        return 1.0, 0.0, 0.0
    return a / h, b / h, h


@njit(cache=True)
def dual_qp(G, a, C, b, x, lam):  # pragma: no cover
    """Solve min 0.5 x'Gx + a'x s.t. C x >= b (G (n, n) symmetric positive definite, C (m, n)).

    Writes the minimiser into ``x`` (n,) and the multipliers into ``lam`` (m,; zero for the inactive
    constraints); returns (status, active count). A constraint counts as met within 1e-10 of its row's
    norm (b's units per unit of x). The active set is kept as J = L^-T Q and upper-triangular R with
    J[:, :q]' N = R (G = L L', N the active normals), updated by Givens rotations when a constraint
    joins or leaves, as Goldfarb and Idnani describe."""
    n = G.shape[0]
    m = C.shape[0]
    lam[:] = 0.0
    L = np.empty((n, n))
    if not cholesky_lower(G, L):
        return QP_NOT_CONVEX, 0
    J = np.zeros((n, n))  # L^-T, column by column: L' J[:, i] = e_i
    for i in range(n):
        for row in range(n - 1, -1, -1):
            acc = 1.0 if row == i else 0.0
            for k in range(row + 1, n):
                acc -= L[k, row] * J[k, i]
            J[row, i] = acc / L[row, row]
    for i in range(n):  # x = -G^-1 a = -J J' a
        acc = 0.0
        for j in range(n):
            acc += J[j, i] * a[j]
        x[i] = acc
    xa = x.copy()
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc -= J[i, j] * xa[j]
        x[i] = acc
    inv_norms = np.empty(m)
    for i in range(m):
        acc = 0.0
        for j in range(n):
            acc += C[i, j] * C[i, j]
        inv_norms[i] = 1.0 / np.sqrt(acc) if acc > 0.0 else 0.0
    R = np.zeros((n, n))
    active = np.empty(n, np.int64)
    u = np.zeros(n + 1)
    is_active = np.zeros(m, np.bool_)
    d = np.empty(n)
    z = np.empty(n)
    r = np.empty(n)
    q = 0
    for _ in range(4 * (m + n) + 50):
        # the most violated constraint (in distance from its plane)
        p = -1
        worst = -1e-10
        for i in range(m):
            if not is_active[i]:
                acc = -b[i]
                for j in range(n):
                    acc += C[i, j] * x[j]
                v = acc * inv_norms[i]
                if v < worst:
                    worst = v
                    p = i
        if p < 0:
            for i in range(m):  # a zero row that is not met cannot be
                if inv_norms[i] == 0.0 and b[i] > 1e-10:
                    return QP_INFEASIBLE, q
            for j in range(q):
                lam[active[j]] = u[j]
            return QP_OK, q
        up = 0.0
        while True:
            for i in range(n):
                acc = 0.0
                for j in range(n):
                    acc += J[j, i] * C[p, j]
                d[i] = acc  # d = J' n_p
            # primal direction z = J2 d2 (keeps the active constraints met), dual r = R^-1 d1
            for i in range(n):
                acc = 0.0
                for j in range(q, n):
                    acc += J[i, j] * d[j]
                z[i] = acc
            for i in range(q - 1, -1, -1):
                acc = d[i]
                for j in range(i + 1, q):
                    acc -= R[i, j] * r[j]
                r[i] = acc / R[i, i]
            t1 = np.inf  # the longest step keeping the active multipliers >= 0
            k = -1
            for j in range(q):
                if r[j] > 1e-14 and u[j] / r[j] < t1:
                    t1 = u[j] / r[j]
                    k = j
            d2 = 0.0
            dd = 0.0
            for j in range(n):
                dd += d[j] * d[j]
                if j >= q:
                    d2 += d[j] * d[j]  # = z' n_p
            t2 = np.inf  # the step that meets constraint p
            if d2 > 1e-20 * max(dd, 1e-300):
                acc = -b[p]
                for j in range(n):
                    acc += C[p, j] * x[j]
                t2 = -acc / d2
            t = min(t1, t2)
            if t == np.inf:
                return QP_INFEASIBLE, q
            for j in range(q):
                u[j] -= t * r[j]
            up += t
            if t2 < np.inf:
                for j in range(n):
                    x[j] += t * z[j]
            if t2 <= t1:  # constraint p joins the active set: rotate d2 onto its first entry
                for i in range(n - 1, q, -1):
                    cg, sg, h = _givens(d[i - 1], d[i])
                    d[i - 1], d[i] = h, 0.0
                    for row in range(n):
                        ja, jb = J[row, i - 1], J[row, i]
                        J[row, i - 1] = cg * ja + sg * jb
                        J[row, i] = -sg * ja + cg * jb
                for i in range(q + 1):
                    R[i, q] = d[i]
                active[q] = p
                u[q] = up
                is_active[p] = True
                q += 1
                break
            # the active constraint k leaves (its multiplier reached zero); p is tried again
            is_active[active[k]] = False
            for j in range(k, q - 1):
                active[j] = active[j + 1]
                u[j] = u[j + 1]
                for i in range(q):
                    R[i, j] = R[i, j + 1]
            for i in range(q):
                R[i, q - 1] = 0.0
            for j in range(k, q - 1):  # back to upper triangular
                cg, sg, h = _givens(R[j, j], R[j + 1, j])
                for col in range(j, q - 1):
                    ra, rb = R[j, col], R[j + 1, col]
                    R[j, col] = cg * ra + sg * rb
                    R[j + 1, col] = -sg * ra + cg * rb
                R[j + 1, j] = 0.0
                for row in range(n):
                    ja, jb = J[row, j], J[row, j + 1]
                    J[row, j] = cg * ja + sg * jb
                    J[row, j + 1] = -sg * ja + cg * jb
            q -= 1
    for j in range(q):
        lam[active[j]] = u[j]
    return QP_MAX_ITER, q


@njit(cache=True)
def damped_bfgs(B, s, y):  # pragma: no cover
    """Powell's damped BFGS update of the Lagrangian's Hessian approximation B (in place), which keeps
    B positive definite when the curvature s'y along the step is small or negative. An update that
    rounding would make indefinite is not applied; returns whether B changed."""
    n = B.shape[0]
    Bs = B @ s
    sBs = np.dot(s, Bs)
    if not sBs > 1e-300:
        return False
    sy = np.dot(s, y)
    if sy < 0.2 * sBs:
        theta = 0.8 * sBs / (sBs - sy)
        y = theta * y + (1.0 - theta) * Bs
        sy = np.dot(s, y)
    new = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            new[i, j] = B[i, j] + y[i] * y[j] / sy - Bs[i] * Bs[j] / sBs
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (new[i, j] + new[j, i])
            new[i, j] = v
            new[j, i] = v
    L = np.empty((n, n))
    if not cholesky_lower(new, L):
        return False
    B[:, :] = new
    return True


def warm_up() -> None:
    """Load (or compile) the kernels now, so a planner's first swing does not pay for it."""
    x, lam = np.zeros(2), np.zeros(1)
    dual_qp(np.eye(2), np.zeros(2), np.ones((1, 2)), np.ones(1), x, lam)
    damped_bfgs(np.eye(2), np.ones(2), np.ones(2))
