"""Sequential quadratic programming for small dense problems with many smooth inequality constraints.

min f(z) subject to c(z) >= 0, with z of a dozen variables and a few hundred constraints of which ~n
end up active (the LRST epigraph: every sample's momentum rate under its bound). This is the method
of Han and Powell that SciPy's SLSQP implements too: each iteration solves the QP of a quasi-Newton
model of the Lagrangian, backtracks along its step on an L1 penalty function with one weight per
constraint (Powell's rule: a weight follows its multiplier down as well as up, so a constraint of
small multiplier does not block a long step), and updates the model by Powell's damped BFGS.

What differs from calling SLSQP: the QP is solved by the dual active-set method
(:func:`controller.planning.qp_kernel.dual_qp`), whose cost follows the few constraints that become
active rather than all of them, so every sample can stay in the problem and one run replaces
SLSQP's passes over growing row sets (each of which restarted its quasi-Newton matrix); the
linearised constraints are relaxed by one elastic variable when they contradict each other; and an
optional box caps each step of the first variables (a guard against the long first steps of an
identity model, which on a nonconvex problem can jump to a poorer basin).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from controller.errors import PlanningError
from controller.planning.qp_kernel import QP_INFEASIBLE, QP_OK, damped_bfgs, dual_qp

# f, grad f (n,), c (m,), dc/dz (m, n) at z
Evaluation = tuple[float, np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class SqpResult:
    """Where the SQP stopped and why."""

    z: np.ndarray
    f: float
    max_violation: float  # the largest -c_i at z (<= 0: feasible)
    iterations: int
    evaluations: int
    converged: bool
    message: str


def sqp(evaluate: Callable[[np.ndarray], Evaluation], z0: np.ndarray, max_iter: int = 60, ftol: float = 1e-7,
        ctol: float = 1e-7, max_step: float = np.inf, step_dims: int = 0, elastic_weight: float = 1e4) -> SqpResult:
    """Minimise f subject to c >= 0 from z0 (``evaluate`` gives f, its gradient, c and its Jacobian).

    Converged when a full step changes f by less than ``ftol`` (relative to 1 + |f|), or the QP sees
    no descent, at a point whose largest violation is under ``ctol``. Each step of the first
    ``step_dims`` variables stays within +-``max_step``. ``elastic_weight`` prices the elastic variable
    per unit of violation, relative to the objective's gradient (it must exceed the multipliers).
    Raises PlanningError for a non-finite z0 or evaluation there.
    """
    z = np.asarray(z0, float).copy()
    n = z.size
    f, g, c, J = evaluate(z)
    if not (np.all(np.isfinite(z)) and np.isfinite(f) and np.all(np.isfinite(c)) and np.all(np.isfinite(J))):
        raise PlanningError("sqp: the starting point or its evaluation is not finite")
    m = c.size
    nb = int(step_dims) if np.isfinite(max_step) else 0
    C = np.zeros((m + 2 * nb, n))  # the linearised constraints, then the step box
    C[m:m + nb, :nb] = np.eye(nb)
    C[m + nb:, :nb] = -np.eye(nb)
    b = np.full(m + 2 * nb, -float(max_step))
    B = np.eye(n)
    d = np.zeros(n)
    lam = np.zeros(m + 2 * nb)
    mu = np.zeros(m)  # the merit function's weight of each constraint
    evaluations, it, message, converged = 1, 0, "iteration limit", False
    for it in range(1, max_iter + 1):
        C[:m] = J
        b[:m] = -c
        status, _ = dual_qp(B, g, C, b, d, lam)
        if status == QP_INFEASIBLE:
            status = _elastic_qp(B, g, C, b, m, d, lam, elastic_weight)
        if status != QP_OK or not np.all(np.isfinite(d)):  # an unfinished dual QP is no step either
            message = "quadratic subproblem failed"
            break
        multipliers = lam[:m]
        mu = np.maximum(multipliers, 0.5 * (mu + multipliers))
        viol = np.maximum(-c, 0.0)
        phi = f + float(mu @ viol)
        slope = float(g @ d) - float(mu @ viol)  # a bound on the merit's directional derivative
        if slope > -ftol * (1.0 + abs(f)) * 1e-3 and float(viol.max(initial=0.0)) <= ctol:
            message, converged = "converged", True  # the model sees nothing left to gain
            break
        step, accepted = 1.0, False
        for _ in range(12):
            z_new = z + step * d
            f_new, g_new, c_new, J_new = evaluate(z_new)
            evaluations += 1
            phi_new = f_new + float(mu @ np.maximum(-c_new, 0.0))
            finite = np.isfinite(phi_new) and np.all(np.isfinite(g_new)) and np.all(np.isfinite(J_new))
            if finite and phi_new <= phi + 1e-4 * step * min(slope, 0.0):
                accepted = True
                break
            # backtrack to the minimiser of the quadratic through phi, slope and phi_new, within [0.1, 0.5]
            denom = 2.0 * (phi_new - phi - step * slope)
            shrink = -slope * step / denom if finite and denom > 0.0 else 0.1
            step *= min(max(shrink, 0.1), 0.5)
        if not accepted:
            message = "line search failed"
            break
        damped_bfgs(B, z_new - z, (g_new - J_new.T @ multipliers) - (g - J.T @ multipliers))
        df = abs(f_new - f)
        z, f, g, c, J = z_new, f_new, g_new, c_new, J_new
        if step == 1.0 and df <= ftol * (1.0 + abs(f)) and float(np.max(-c, initial=-np.inf)) <= ctol:
            message, converged = "converged", True
            break
    return SqpResult(z=z, f=float(f), max_violation=float(np.max(-c, initial=-np.inf)), iterations=it,
                     evaluations=evaluations, converged=converged, message=message)


def _elastic_qp(B: np.ndarray, g: np.ndarray, C: np.ndarray, b: np.ndarray, m: int, d: np.ndarray,
                lam: np.ndarray, weight: float) -> int:
    """The QP with its first ``m`` constraints (the linearised ones, not the step box) relaxed by one
    variable v >= 0 priced at ``weight`` (relative to the objective's gradient): the least relaxation
    when the linearised constraints contradict each other. Writes d and the multipliers; returns the
    QP status."""
    n, rows = B.shape[0], C.shape[0]
    G = np.zeros((n + 1, n + 1))
    G[:n, :n] = B
    G[n, n] = float(np.abs(np.diag(B)).max())
    a = np.zeros(n + 1)
    a[:n] = g
    a[n] = weight * max(1.0, float(np.abs(g).max()))
    Ce = np.zeros((rows + 1, n + 1))
    Ce[:rows, :n] = C
    Ce[:m, n] = 1.0  # the linearised rows are relaxed by v ...
    Ce[rows, n] = 1.0  # ... and v >= 0
    be = np.zeros(rows + 1)
    be[:rows] = b
    dv, lv = np.zeros(n + 1), np.zeros(rows + 1)
    status, _ = dual_qp(G, a, Ce, be, dv, lv)
    d[:] = dv[:n]
    lam[:] = lv[:rows]
    return status
