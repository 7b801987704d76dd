"""Low-Reaction Swing Trajectory (LRST): the swing Bezier's P3, P4 that minimise the swing's reactions.

Cost (the paper's eq. LRST)::

    C1 max_t |dL_lin/dt| + C2 max_t |dL_ang/dt| + C3 |h_sw - max_t h(t)|,  every sample inside the limits

L = H_bm,sw(phi) phi_dot is the swing limb's momentum with the base held still, **in the base frame,
about the base origin** (the base CoM): linear, and angular about that point. h(t) is the foot's height
above the straight start-end chord (vertical, world frame).

How it is solved:
- The path is sampled every ``sample_dt_s``; the IK of all samples is one vectorised closed-form call.
- dL_lin/dt = d^2/dt^2 sum_l m_l c_l and dL_ang/dt = sum_l m_l c_l x c_l'' + d/dt sum_l I_l w_l, which
  is d/dt (H_bm phi_dot) written out per link (exact H_bm at every sample, no interpolation: the limb
  moves in the plane of its yaw, so the link CoMs and rotations have flat closed forms), with central
  differences in time. It agrees with the model's H_bm phi_dot to the discretisation (tested).
- Epigraph form makes the maxima exact: min C1 s1 + C2 s2 + C3 s3 with s1 >= |dL_lin/dt| at the
  largest local peaks, s2 likewise, s3 >= |h_sw - max h| and every joint bound's smallest slack >= 0
  (the knee's as the knee cosine, smooth even out of reach); SLSQP, gradients by forward differences
  of one batched evaluation (7 candidate paths at once); warm start from the previous swing of the
  same limb when it scores better than the default guess.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from controller.errors import PlanningError
from controller.planning.bezier import basis, control_points
from controller.planning.limbs import LimbChain

_PEAK_GAIN = 1.0 / (basis(np.array([0.5]))[0, 3] + basis(np.array([0.5]))[0, 4])  # P3=P4 raise -> peak
_PEAKS = 5  # local maxima of each momentum-rate norm kept as epigraph constraints
_FD_STEP_M = 1e-7


@dataclass(frozen=True)
class LrstWeights:
    """The paper's weights and targets (C1 1/N, C2 1/(N m), C3 1/m)."""

    c1: float
    c2: float
    c3: float
    step_height_m: float


@dataclass(frozen=True)
class LrstResult:
    """The optimized swing and what it achieves (true maxima over the samples)."""

    points_m: np.ndarray  # (8, 3) control points, world frame
    free_m: np.ndarray  # (6,) P3, P4 (world): the warm start of the next swing of this limb
    cost: float
    max_dlin_n: float
    max_dang_nm: float
    swing_height_m: float
    evaluations: int
    iterations: int
    converged: bool
    time_s: float


def chord_height(p_w: np.ndarray, start_m: np.ndarray, end_m: np.ndarray, s: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Height of points above the straight start-end line at the same horizontal position.

    Returns (h (N,), dh/dp (N, 3)); where the stride is (nearly) vertical the chord is parametrised by
    the normalised time ``s`` instead, and the gradient is then that of p_z alone.
    """
    d = np.asarray(end_m, float) - np.asarray(start_m, float)
    dxy2 = float(d[0] ** 2 + d[1] ** 2)
    grad = np.zeros((p_w.shape[0], 3))
    grad[:, 2] = 1.0
    if dxy2 < 1e-12:
        return p_w[:, 2] - (start_m[2] + s * d[2]), grad
    u_raw = ((p_w[:, 0] - start_m[0]) * d[0] + (p_w[:, 1] - start_m[1]) * d[1]) / dxy2
    u = np.clip(u_raw, 0.0, 1.0)
    inside = (u_raw > 0.0) & (u_raw < 1.0)
    grad[inside, 0] = -d[2] * d[0] / dxy2
    grad[inside, 1] = -d[2] * d[1] / dxy2
    return p_w[:, 2] - (start_m[2] + u * d[2]), grad



class PlanarLimb:
    """One limb's momentum rates over stacks of foot paths, in flat closed form (fast in numpy).

    The limb is a yaw joint about the base z followed by a pitch-knee pair with parallel axes, so in
    the yaw-rotated frame every link moves in one plane. All arrays are (..., N) along the time
    samples; a leading batch axis evaluates several candidate paths at once.
    """

    def __init__(self, chain: LimbChain) -> None:
        g = chain.geometry
        if not (np.allclose(chain.local_axes[0], [0, 0, 1]) and np.allclose(chain.local_axes[1:], [0, -1, 0])):
            raise PlanningError(f"{chain.limb}: LRST expects a yaw joint then two pitch joints about -y")
        self.chain = chain
        self.hip = g.hip_m
        self.hip_yaw = g.hip_yaw_rad
        self.a = g.coxa_m
        self.L2 = g.femur_m
        self.lever = chain.lever
        self.mass = chain.mass
        self.inertia = chain.local_inertia

    def link_coms(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Link CoMs in the base frame as (3 links, 3 xyz, ...) and the yaw angle's cos, sin."""
        t0, t1, t2 = theta[..., 0], theta[..., 1], theta[..., 2]
        psi = self.hip_yaw + t0
        cp, sp = np.cos(psi), np.sin(psi)
        c1, s1 = np.cos(t1), np.sin(t1)
        c12, s12 = np.cos(t1 + t2), np.sin(t1 + t2)
        a, (l0, l1, l2), L2 = self.a, self.lever, self.L2
        one = np.ones_like(t0)
        X = [l0[0] * one, a[0] + l1[0] * c1 - l1[2] * s1, a[0] + L2 * c1 + l2[0] * c12 - l2[2] * s12]
        Y = [l0[1] * one, (a[1] + l1[1]) * one, (a[1] + l2[1]) * one]
        Z = [l0[2] * one, a[2] + l1[0] * s1 + l1[2] * c1, a[2] + L2 * s1 + l2[0] * s12 + l2[2] * c12]
        X, Y, Z = np.stack(X), np.stack(Y), np.stack(Z)
        com = np.stack([self.hip[0] + X * cp - Y * sp, self.hip[1] + X * sp + Y * cp, self.hip[2] + Z], axis=1)
        return com, (c1, s1, c12, s12), (cp, sp)

    def rates(self, theta: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """dL_lin/dt and dL_ang/dt (base frame, about the base origin) at the interior samples.

        ``theta`` is (..., N, 3) joint angles every ``dt_s`` of a swing that starts and ends at rest;
        returns two (3, ..., N - 2) arrays (xyz first). L = H_bm phi_dot, differentiated as
        d/dt sum_l m_l c_l' (linear) and sum_l m_l c_l x c_l'' + d/dt sum_l I_l w_l (angular), with
        central differences (joint rates too), second order in dt.
        """
        com, (c1, s1, c12, s12), (cp, sp) = self.link_coms(theta)  # com: (3, 3, ..., N)
        m = self.mass
        cdd = (com[..., 2:] - 2.0 * com[..., 1:-1] + com[..., :-2]) / dt_s ** 2
        lin = np.tensordot(m, cdd, axes=(0, 0))
        ci = com[..., 1:-1]
        cross = np.stack([ci[:, 1] * cdd[:, 2] - ci[:, 2] * cdd[:, 1],
                          ci[:, 2] * cdd[:, 0] - ci[:, 0] * cdd[:, 2],
                          ci[:, 0] * cdd[:, 1] - ci[:, 1] * cdd[:, 0]], axis=1)
        ang = np.tensordot(m, cross, axes=(0, 0))
        # rotational part: link angular velocities in the yaw frame, then I_l w_l
        th_dot = np.zeros(theta.shape)
        th_dot[..., 1:-1, :] = (theta[..., 2:, :] - theta[..., :-2, :]) / (2.0 * dt_s)
        w0, w1, w2 = th_dot[..., 0], th_dot[..., 1], th_dot[..., 2]
        zero = np.zeros_like(w0)
        h = [0.0, 0.0, 0.0]
        for l, (wy, c, s) in enumerate(((zero, None, None), (-w1, c1, s1), (-(w1 + w2), c12, s12))):
            I = self.inertia[l]
            if c is None:  # coxa: its frame is the yaw frame
                vx, vy, vz = zero, zero, w0
            else:  # into the link frame: R_y(phi)
                vx, vy, vz = s * w0, wy, c * w0
            ux = I[0, 0] * vx + I[0, 1] * vy + I[0, 2] * vz
            uy = I[1, 0] * vx + I[1, 1] * vy + I[1, 2] * vz
            uz = I[2, 0] * vx + I[2, 1] * vy + I[2, 2] * vz
            if c is not None:  # back to the yaw frame: R_y(-phi)
                ux, uz = c * ux - s * uz, s * ux + c * uz
            h = [h[0] + ux, h[1] + uy, h[2] + uz]
        hx, hy, hz = h[0] * cp - h[1] * sp, h[0] * sp + h[1] * cp, h[2]
        h_rot = np.stack([hx, hy, hz], axis=0)
        ang = ang + (h_rot[..., 2:] - h_rot[..., :-2]) / (2.0 * dt_s)
        return lin, ang


def swing_rates(chain: LimbChain, feet_base_m: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """|dL_lin/dt| (N,) and |dL_ang/dt| (N,) of one limb swinging with the base still, for foot samples
    every ``dt_s`` (base frame, about the base origin); zero at the two end samples (at rest). The same
    discretisation as the LRST cost, so the figures of different swings compare."""
    theta, _ = chain.ik(np.asarray(feet_base_m, float))
    lin, ang = PlanarLimb(chain).rates(theta, dt_s)
    pad = lambda f: np.concatenate([[0.0], np.sqrt((f * f).sum(axis=0)), [0.0]])
    return pad(lin), pad(ang)


class SwingProblem:
    """The LRST problem of one swing: fixed base pose, start and end feet, sampling, weights, limits.

    Solved in epigraph form, which makes the max terms exact: minimise C1 s1 + C2 s2 + C3 s3 subject
    to s1 >= |dL_lin/dt| at the largest local peaks, s2 likewise for the angular rate,
    s3 >= |h_sw - max h|, and the smallest joint-limit slack of each bound >= 0. Gradients are forward
    differences of one batched evaluation (7 candidate paths at once).
    """

    def __init__(self, chain: LimbChain, base_pos_m: np.ndarray, base_rot: np.ndarray, start_m: np.ndarray,
                 end_m: np.ndarray, duration_s: float, sample_dt_s: float, weights: LrstWeights,
                 margin_rad: float) -> None:
        self.chain = chain
        self.planar = PlanarLimb(chain)
        self.base_pos = np.asarray(base_pos_m, float)
        self.R = np.asarray(base_rot, float)
        self.start = np.asarray(start_m, float)
        self.end = np.asarray(end_m, float)
        self.T = float(duration_s)
        n = max(8, int(round(self.T / sample_dt_s)) + 1)
        self.dt = self.T / (n - 1)
        self.s = np.linspace(0.0, 1.0, n)
        self.W0 = basis(self.s, 0)
        self.w = weights
        g = chain.geometry
        self.lo = g.lower_rad + margin_rad
        self.hi = g.upper_rad - margin_rad
        self.c3_max = np.cos(margin_rad - g.upper_rad[2])  # knee <= hi  (knee = -arccos(c3))
        self.c3_min = np.cos(-(g.lower_rad[2] + margin_rad))  # knee >= lo
        self.fixed = self.W0[:, :3].sum(axis=1)[:, None] * self.start + self.W0[:, 5:].sum(axis=1)[:, None] * self.end
        self.scale = np.ones(3)  # s1, s2, s3 in units of these (set from the first guess)
        self.evaluations = 0
        self._key: bytes | None = None
        self._val: dict | None = None

    # ------------------------------------------------------------------ paths
    def default_guess(self) -> np.ndarray:
        """Both free points at the start-end midpoint, raised so the curve peaks at the step height."""
        mid = 0.5 * (self.start + self.end)
        up = np.array([0.0, 0.0, self.w.step_height_m * _PEAK_GAIN])
        return np.concatenate([mid + up, mid + up])

    def points(self, x: np.ndarray) -> np.ndarray:
        return control_points(self.start, self.end, x[:3], x[3:])

    def path_world(self, X: np.ndarray) -> np.ndarray:
        """(B, N, 3) world foot samples for (B, 6) free points."""
        return self.fixed + self.W0[:, 3, None] * X[:, None, :3] + self.W0[:, 4, None] * X[:, None, 3:]

    # ------------------------------------------------------------------ evaluation
    def values(self, X: np.ndarray) -> dict:
        """Per-sample figures of (B, 6) candidates: momentum-rate norms, heights, joint-limit slacks."""
        self.evaluations += len(X)
        p_w = self.path_world(X)
        p_b = (p_w - self.base_pos) @ self.R
        B, n = p_b.shape[:2]
        theta, c3 = self.chain.ik(p_b.reshape(-1, 3))
        theta = theta.reshape(B, n, 3)
        c3 = c3.reshape(B, n)
        lin, ang = self.planar.rates(theta, self.dt)
        f_lin = np.sqrt((lin * lin).sum(axis=0))
        f_ang = np.sqrt((ang * ang).sum(axis=0))
        d = self.end - self.start
        dxy2 = d[0] ** 2 + d[1] ** 2
        if dxy2 > 1e-12:
            u = np.clip(((p_w[..., 0] - self.start[0]) * d[0] + (p_w[..., 1] - self.start[1]) * d[1]) / dxy2, 0, 1)
        else:
            u = np.broadcast_to(self.s, p_w.shape[:2])
        h = p_w[..., 2] - (self.start[2] + u * d[2])
        th = theta[:, 1:-1]
        slack = np.stack([th[..., 0] - self.lo[0], self.hi[0] - th[..., 0], th[..., 1] - self.lo[1],
                          self.hi[1] - th[..., 1], self.c3_max - c3[:, 1:-1], c3[:, 1:-1] - self.c3_min], axis=1)
        return {"f_lin": f_lin, "f_ang": f_ang, "h": h, "slack": slack}

    def _evaluate(self, x: np.ndarray) -> dict:
        """x and its six forward-difference neighbours in one batch (cached on x)."""
        key = x.tobytes()
        if key != self._key:
            X = np.vstack([x, x + _FD_STEP_M * np.eye(6)])
            self._key, self._val = key, self.values(X)
        return self._val

    def _constraint_parts(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Constraint functions of x (without the s terms) and their gradients w.r.t. x."""
        v = self._evaluate(x)
        cols = []
        for name, scale in (("f_lin", self.scale[0]), ("f_ang", self.scale[1])):
            f = v[name]
            cols.append(f[:, _peaks(f[0])] / scale)
        h = v["h"]
        i = int(np.argmax(h[0]))
        e = (self.w.step_height_m - h[:, i]) / self.scale[2]
        cols.append(np.stack([e, -e], axis=1))
        slack = v["slack"]
        j = np.argmin(slack[0], axis=1)
        cols.append(slack[:, np.arange(6), j])
        vals = np.concatenate(cols, axis=1)  # (7, m)
        return vals[0], ((vals[1:] - vals[0]) / _FD_STEP_M).T

    def cons(self, z: np.ndarray) -> np.ndarray:
        g, _ = self._constraint_parts(z[:6])
        s = np.concatenate([np.full(_PEAKS, z[6]), np.full(_PEAKS, z[7]), [z[8], z[8]], np.zeros(6)])
        sign = np.concatenate([-np.ones(2 * _PEAKS + 2), np.ones(6)])
        return s + sign * g

    def cons_jac(self, z: np.ndarray) -> np.ndarray:
        _, G = self._constraint_parts(z[:6])
        m = G.shape[0]
        J = np.zeros((m, 9))
        sign = np.concatenate([-np.ones(2 * _PEAKS + 2), np.ones(6)])
        J[:, :6] = sign[:, None] * G
        J[:_PEAKS, 6] = 1.0
        J[_PEAKS:2 * _PEAKS, 7] = 1.0
        J[2 * _PEAKS:2 * _PEAKS + 2, 8] = 1.0
        return J

    def figures(self, x: np.ndarray) -> tuple[float, float, float, bool]:
        """True max |dL_lin/dt|, max |dL_ang/dt|, swing height, and whether every sample is in limits."""
        v = self.values(np.asarray(x, float)[None, :])
        return (float(v["f_lin"][0].max()), float(v["f_ang"][0].max()), float(v["h"][0].max()),
                bool(np.all(v["slack"][0] >= -1e-9)))

    def true_cost(self, x: np.ndarray) -> float:
        """The paper's cost with true maxima (what a swing is judged by)."""
        f_lin, f_ang, h, _ = self.figures(x)
        return self.w.c1 * f_lin + self.w.c2 * f_ang + self.w.c3 * abs(self.w.step_height_m - h)


def _peaks(f: np.ndarray) -> np.ndarray:
    """Indices of the ``_PEAKS`` largest local maxima of f (padded with the global max)."""
    inner = np.flatnonzero((f[1:-1] >= f[:-2]) & (f[1:-1] >= f[2:])) + 1
    cand = np.concatenate([inner, [int(np.argmax(f))]])
    cand = cand[np.argsort(-f[cand])][:_PEAKS]
    return np.pad(cand, (0, _PEAKS - len(cand)), mode="edge")


def optimize_swing(problem: SwingProblem, warm_start: np.ndarray | None = None, max_iter: int = 40,
                   ftol: float = 1e-6) -> LrstResult:
    """Solve the LRST problem; raises PlanningError if no sampled swing stays inside the joint limits."""
    t0 = time.perf_counter()
    problem.evaluations = 0
    guesses = [problem.default_guess()]
    if warm_start is not None and np.all(np.isfinite(warm_start)):
        guesses.append(np.asarray(warm_start, float))
    scored = [(not fig[3], problem.w.c1 * fig[0] + problem.w.c2 * fig[1]
               + problem.w.c3 * abs(problem.w.step_height_m - fig[2]), k, fig)
              for k, fig in enumerate(problem.figures(x) for x in guesses)]
    _, _, k0, fig0 = min(scored)
    x0 = guesses[k0]
    problem.scale = np.array([max(fig0[0], 1e-9), max(fig0[1], 1e-12), max(problem.w.step_height_m, 1e-6) * 0.01])
    v0 = problem._constraint_parts(x0)[0]
    z0 = np.concatenate([x0, [v0[:_PEAKS].max(), v0[_PEAKS:2 * _PEAKS].max(), abs(v0[2 * _PEAKS]) + 1e-3]])
    w = np.array([problem.w.c1 * problem.scale[0], problem.w.c2 * problem.scale[1], problem.w.c3 * problem.scale[2]])
    grad = np.concatenate([np.zeros(6), w])
    res = minimize(lambda z: float(w @ z[6:]), z0, jac=lambda z: grad, method="SLSQP",
                   constraints=[{"type": "ineq", "fun": problem.cons, "jac": problem.cons_jac}],
                   options={"maxiter": max_iter, "ftol": ftol})
    candidates = [np.asarray(res.x[:6], float), x0]
    scored = []
    for x in candidates:
        if not np.all(np.isfinite(x)):
            continue
        f_lin, f_ang, h, ok = problem.figures(x)
        if ok:
            cost = problem.w.c1 * f_lin + problem.w.c2 * f_ang + problem.w.c3 * abs(problem.w.step_height_m - h)
            scored.append((cost, f_lin, f_ang, h, x))
    if not scored:
        raise PlanningError(f"{problem.chain.limb}: no swing from {np.round(problem.start, 4).tolist()} to "
                            f"{np.round(problem.end, 4).tolist()} m stays inside the joint limits")
    cost, f_lin, f_ang, h, best = min(scored, key=lambda r: r[0])
    return LrstResult(points_m=problem.points(best), free_m=best, cost=cost, max_dlin_n=f_lin, max_dang_nm=f_ang,
                      swing_height_m=h, evaluations=problem.evaluations, iterations=int(getattr(res, "nit", 0)),
                      converged=bool(res.success), time_s=time.perf_counter() - t0)
