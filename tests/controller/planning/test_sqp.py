"""The LRST's optimizer: a dual active-set QP held to the KKT conditions and closed forms, and an SQP
held to problems with known solutions."""

import numpy as np
import pytest

from controller.errors import PlanningError
from controller.planning.qp_kernel import QP_INFEASIBLE, QP_NOT_CONVEX, QP_OK, damped_bfgs, dual_qp
from controller.planning.sqp import sqp


def _qp(G, a, C, b):
    x, lam = np.zeros(len(a)), np.zeros(len(b))
    status, active = dual_qp(G, a, C, b, x, lam)
    return status, active, x, lam


def test_qp_solutions_meet_the_kkt_conditions_on_random_problems():
    """Stationarity G x + a = C' lam, C x >= b, lam >= 0, lam_i (C x - b)_i = 0: the optimality
    certificate of a convex QP, independent of how it was found (up to 300 constraints, up to 12
    variables, many more constraints than can be active)."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        n, m = int(rng.integers(2, 13)), int(rng.integers(1, 300))
        A = rng.normal(size=(n, n))
        G = A @ A.T + 0.1 * np.eye(n)
        a, C = rng.normal(size=n), rng.normal(size=(m, n))
        b = C @ rng.normal(size=n) - rng.uniform(0.0, 1.0, m)  # a feasible point exists
        status, active, x, lam = _qp(G, a, C, b)
        assert status == QP_OK
        slack = C @ x - b
        np.testing.assert_allclose(G @ x + a, C.T @ lam, atol=1e-9)
        assert slack.min() > -1e-9 and lam.min() >= 0.0
        assert np.abs(lam * slack).max() < 1e-9
        assert active == np.count_nonzero(lam) <= n


def test_qp_projection_onto_a_half_space_is_the_closed_form():
    """min |x - p|^2 / 2 s.t. n'x >= beta is x = p + max(0, beta - n'p) n / |n|^2."""
    p, nrm, beta = np.array([1.0, -2.0, 0.5]), np.array([1.0, 2.0, -1.0]), 1.0
    status, _, x, lam = _qp(np.eye(3), -p, nrm[None, :], np.array([beta]))
    assert status == QP_OK
    np.testing.assert_allclose(x, p + (beta - nrm @ p) / (nrm @ nrm) * nrm, atol=1e-14)
    assert lam[0] == pytest.approx((beta - nrm @ p) / (nrm @ nrm))
    # a constraint already met changes nothing and has no multiplier
    status, active, x, lam = _qp(np.eye(3), -p, nrm[None, :], np.array([-10.0]))
    assert status == QP_OK and active == 0 and lam[0] == 0.0
    np.testing.assert_allclose(x, p)


def test_qp_reports_contradicting_constraints_and_a_non_convex_objective():
    status, *_ = _qp(np.eye(1), np.zeros(1), np.array([[1.0], [-1.0]]), np.array([1.0, 0.0]))  # x>=1, x<=0
    assert status == QP_INFEASIBLE
    status, *_ = _qp(np.eye(2), np.zeros(2), np.zeros((1, 2)), np.array([1.0]))  # 0 >= 1
    assert status == QP_INFEASIBLE
    status, *_ = _qp(np.diag([1.0, -1.0]), np.zeros(2), np.ones((1, 2)), np.zeros(1))
    assert status == QP_NOT_CONVEX


def test_damped_bfgs_meets_the_secant_equation_and_stays_positive_definite():
    B = np.eye(3)
    s, y = np.array([1.0, 0.0, 0.5]), np.array([2.0, 0.3, 1.0])  # positive curvature: B s = y after
    assert damped_bfgs(B, s, y)
    np.testing.assert_allclose(B @ s, y, atol=1e-12)
    B = np.eye(3)
    assert damped_bfgs(B, s, -y)  # negative curvature is damped, not taken
    assert np.linalg.eigvalsh(B).min() > 0.0
    np.testing.assert_allclose(B, B.T)


def _problem(f, grad, cons, jac):
    return lambda z: (float(f(z)), np.asarray(grad(z), float), np.asarray(cons(z), float), np.asarray(jac(z), float))


def test_sqp_finds_the_closed_form_optimum_of_a_linear_objective_on_a_disc():
    """min x + y s.t. x^2 + y^2 <= 1: at (-1, -1)/sqrt(2), f = -sqrt(2)."""
    ev = _problem(lambda z: z[0] + z[1], lambda z: [1.0, 1.0], lambda z: [1.0 - z @ z], lambda z: [-2.0 * z])
    res = sqp(ev, np.array([0.3, -0.1]))
    assert res.converged and res.max_violation < 1e-7
    np.testing.assert_allclose(res.z, -np.ones(2) / np.sqrt(2.0), atol=1e-5)
    assert res.f == pytest.approx(-np.sqrt(2.0), abs=1e-7)


def test_sqp_solves_a_textbook_problem_with_a_curved_and_a_straight_constraint():
    """min (x-2)^2 + (y-1)^2 s.t. y >= x^2, x + y <= 2: both active at (1, 1), f = 1."""
    ev = _problem(lambda z: (z[0] - 2.0) ** 2 + (z[1] - 1.0) ** 2, lambda z: [2.0 * (z[0] - 2.0), 2.0 * (z[1] - 1.0)],
                  lambda z: [z[1] - z[0] ** 2, 2.0 - z[0] - z[1]], lambda z: [[-2.0 * z[0], 1.0], [-1.0, -1.0]])
    res = sqp(ev, np.array([0.0, 0.0]))
    assert res.converged
    np.testing.assert_allclose(res.z, [1.0, 1.0], atol=1e-6)
    assert res.f == pytest.approx(1.0, abs=1e-6)


def test_sqp_in_epigraph_form_finds_the_minimax_point():
    """min t s.t. t >= |x - a_i| for many a_i: x is the midpoint of the extremes, t half their spread
    (the LRST's form: one bound over many samples, two of them active)."""
    pts = np.random.default_rng(3).uniform(-1.0, 2.0, 200)
    m = 2 * pts.size
    cons = lambda z: np.concatenate([z[1] - (z[0] - pts), z[1] + (z[0] - pts)])
    jac = lambda z: np.block([[-np.ones((pts.size, 1)), np.ones((pts.size, 1))],
                              [np.ones((pts.size, 1)), np.ones((pts.size, 1))]])
    ev = _problem(lambda z: z[1], lambda z: [0.0, 1.0], cons, jac)
    res = sqp(ev, np.array([pts[0], 5.0]))
    assert res.converged and jac(res.z).shape == (m, 2)
    assert res.z[0] == pytest.approx(0.5 * (pts.min() + pts.max()), abs=1e-7)
    assert res.z[1] == pytest.approx(0.5 * (pts.max() - pts.min()), abs=1e-7)


def test_sqp_step_box_limits_every_step_but_not_the_answer():
    """Each step of the boxed variable moves at most max_step; the optimum 1.0 away is still reached."""
    seen = []

    def ev(z):
        seen.append(z.copy())
        return float((z[0] - 1.0) ** 2), np.array([2.0 * (z[0] - 1.0)]), np.array([10.0]), np.zeros((1, 1))

    res = sqp(ev, np.zeros(1), max_step=0.1, step_dims=1)
    assert res.converged and res.z[0] == pytest.approx(1.0, abs=1e-6)
    assert np.abs(np.diff(np.array(seen)[:, 0])).max() <= 0.1 + 1e-12


def test_sqp_on_an_infeasible_problem_stops_unconverged_and_says_how_far_off():
    """x >= 1 and x <= 0 cannot both hold: the elastic QP keeps the iteration going, and the result
    reports its violation instead of claiming convergence."""
    ev = _problem(lambda z: z[0] ** 2, lambda z: [2.0 * z[0]], lambda z: [z[0] - 1.0, -z[0]],
                  lambda z: [[1.0], [-1.0]])
    res = sqp(ev, np.array([0.5]), max_iter=20)
    assert not res.converged and res.max_violation >= 0.5 - 1e-9


def test_sqp_refuses_a_non_finite_start():
    ev = _problem(lambda z: z[0], lambda z: [1.0], lambda z: [z[0]], lambda z: [[1.0]])
    with pytest.raises(PlanningError, match="not finite"):
        sqp(ev, np.array([np.nan]))
