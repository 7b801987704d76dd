"""Inertia terms, LRST and momentum distribution, checked against the model (Pinocchio) independently."""

import dataclasses

import numpy as np
import pytest

from controller.errors import PlanningError
from controller.planning.baseline import baseline_swing
from controller.planning.geometry import quat_to_rot
from controller.planning.limbs import RobotTerms
from controller.planning.lrst import GroundProfile, LrstWeights, SwingProblem, optimize_swing, swing_rates
from controller.planning.momentum import AlphaRule, distribute, distribute_reference
from controller.planning.bezier import SwingCurve

MARGIN = np.radians(2.0)


@pytest.fixture(scope="module")
def terms(model):
    return RobotTerms(model)


@pytest.fixture(scope="module")
def stance(model):
    feet = model.nominal_feet_base(0.14, 0.14, 0.11)
    return feet, model.ik(feet)


def test_vectorised_terms_equal_the_models_dynamics(model, terms):
    rng = np.random.default_rng(2)
    q = rng.uniform(model.lower_rad, model.upper_rad, (4, 12))
    kins = terms.kinematics(q)
    H_b = terms.base_inertia(kins)
    com = terms.com_base(kins)
    for n in range(4):
        d = model.dynamics(model.configuration(q[n]))
        np.testing.assert_allclose(H_b[n], d.H_b, atol=1e-12)
        np.testing.assert_allclose(com[n], d.com_base_m, atol=1e-12)
        for i, ch in enumerate(terms.chains):
            np.testing.assert_allclose(ch.coupling(kins[i])[n], d.H_bm[i], atol=1e-12)
            np.testing.assert_allclose(kins[i].J[n], d.J_m[i], atol=1e-12)


def _problem(terms, feet, limb_index, stride=0.08, height=0.04):
    start = feet[limb_index]
    w = LrstWeights(7.0, 1.75, 30.0, height)
    return SwingProblem(terms.chains[limb_index], np.zeros(3), np.eye(3), start, start + [stride, 0, 0], 1.75,
                        0.01, w, MARGIN)


def test_swing_momentum_rates_are_the_derivative_of_h_bm_times_joint_rates(model, terms, stance):
    feet, joints = stance
    i = 1
    pb = _problem(terms, feet, i)
    path = pb.path_world(pb.default_guess()[None])[0]
    f_lin, f_ang = swing_rates(terms.chains[i], path, pb.dt)
    theta, _ = terms.chains[i].ik(path)
    theta_dot = np.gradient(theta, pb.dt, axis=0)
    L = []
    for k in range(len(path)):
        q = joints.copy()
        q[3 * i:3 * i + 3] = theta[k]
        L.append(model.dynamics(model.configuration(q)).H_bm[i] @ theta_dot[k])
    L_dot = np.gradient(np.array(L), pb.dt, axis=0)
    inner = slice(3, -3)
    np.testing.assert_allclose(f_lin[inner], np.linalg.norm(L_dot[:, :3], axis=1)[inner], rtol=0, atol=0.01 * f_lin.max())
    np.testing.assert_allclose(f_ang[inner], np.linalg.norm(L_dot[:, 3:], axis=1)[inner], rtol=0, atol=0.01 * f_ang.max())


@pytest.mark.parametrize("limb", ["lh", "rf"])
def test_lrst_stays_in_limits_reaches_the_step_height_and_beats_the_baseline(model, terms, stance, limb):
    feet, _ = stance
    i = model.limb_index(limb)
    pb = _problem(terms, feet, i)
    res = optimize_swing(pb)
    t = np.linspace(0, 1.75, 876)
    path = SwingCurve(res.points_m, 1.75).position(t)
    _, ok = model.limb_ik_batch(limb, path, MARGIN)
    assert ok.all()
    assert res.swing_height_m == pytest.approx(0.04, abs=2e-3)
    base_path, _ = baseline_swing(feet[i], feet[i] + [0.08, 0, 0], 0.04, 1.75, pb.s * 1.75)
    base_lin, _ = swing_rates(terms.chains[i], base_path, pb.dt)
    assert res.max_dlin_n < base_lin.max()
    assert res.cost <= pb.true_cost(pb.default_guess()) + 1e-12


def test_lrst_respects_a_joint_limit_that_the_default_guess_breaks(model, terms, stance):
    """A long stride forward of a front foot pushes the femur: the optimum must stay inside."""
    feet, _ = stance
    i = model.limb_index("lf")
    pb = _problem(terms, feet, i, stride=0.06, height=0.09)
    res = optimize_swing(pb)
    path = SwingCurve(res.points_m, 1.75).position(np.linspace(0, 1.75, 400))
    _, ok = model.limb_ik_batch("lf", path, MARGIN)
    assert ok.all()


def _swing_momentum(model, joints, pos, quat, dt):
    """Centroidal momentum (Pinocchio) along sampled joints and base poses; base twist by differences."""
    import pinocchio as pin
    pm = model.pinocchio_model
    qs = [model.configuration(joints[k], pos[k], quat[k]) for k in range(len(joints))]
    out = []
    for k in range(1, len(qs) - 1):
        v = pin.difference(pm, qs[k - 1], qs[k + 1]) / (2 * dt)
        out.append(model.centroidal_momentum(qs[k], v))
    return np.array(out)


def test_momentum_distribution_lowers_the_total_momentum_of_a_swing(model, terms, stance):
    feet_b, joints = stance
    i = 1
    pb = _problem(terms, feet_b, i)
    curve = SwingCurve(optimize_swing(pb).points_m, 1.75)
    t = np.linspace(0, 1.75, 36)
    feet_w = feet_b.copy()
    results = {}
    for a in (0.0, 0.5):
        md = distribute(terms, i, t, curve.position(t), curve.velocity(t), feet_w, np.zeros(3),
                        np.array([0, 0, 0, 1.0]), AlphaRule("fixed", a, 1.2e-3, 2.5e-3))
        L = _swing_momentum(model, md.joints_rad, md.base_pos_m, md.base_quat_xyzw, t[1] - t[0])
        results[a] = (np.abs(L[:, :3]).max(), md)
    # the paper's equation leaves out the swing limb's own compensation of the base motion, so the
    # reduction at alpha = 0.5 is ~20 % here rather than 50 %
    assert results[0.5][0] < 0.9 * results[0.0][0]
    md = results[0.5][1]
    for k in range(len(t)):  # supporting feet stay put in the world (FK of the planned configuration)
        q = model.configuration(md.joints_rad[k], md.base_pos_m[k], md.base_quat_xyzw[k])
        got = model.feet_in_world(q)
        np.testing.assert_allclose(np.delete(got, i, 0), np.delete(feet_w, i, 0), atol=1e-9)
        np.testing.assert_allclose(got[i], curve.position(t[k:k + 1])[0], atol=1e-9)


@pytest.mark.parametrize("rule", [AlphaRule("auto", 0.3, 1.2e-3, 2.5e-3), AlphaRule("fixed", 0.3, 1.2e-3, 2.5e-3),
                                  AlphaRule("auto", 0.3, 1.2e-3, 2.5e-3, scale=0.25)])
def test_compiled_momentum_distribution_equals_the_numpy_statement_of_it(terms, stance, rule):
    """Base path, twists, alpha and joints of the compiled MD agree with the whole-array numpy version,
    on a tilted, offset base (both passes, every branch of the alpha rule)."""
    feet_b, _ = stance
    i = 2
    curve = SwingCurve(optimize_swing(_problem(terms, feet_b, i)).points_m, 1.75)
    t = np.linspace(0, 1.75, 36)
    ang = 0.2
    quat0 = np.array([np.sin(ang / 2) / np.sqrt(2), np.sin(ang / 2) / np.sqrt(2), 0.0, np.cos(ang / 2)])
    pos0 = np.array([0.01, -0.02, 0.03])
    R0 = quat_to_rot(quat0)
    feet_w = pos0 + feet_b @ R0.T
    path_w = pos0 + curve.position(t) @ R0.T
    vel_w = curve.velocity(t) @ R0.T
    got = distribute(terms, i, t, path_w, vel_w, feet_w, pos0, quat0, rule)
    ref = distribute_reference(terms, i, t, path_w, vel_w, feet_w, pos0, quat0, rule)
    assert np.abs(ref.base_pos_m - pos0).max() > 1e-4  # the base really moves
    np.testing.assert_allclose(got.base_pos_m, ref.base_pos_m, atol=1e-12)
    np.testing.assert_allclose(got.base_quat_xyzw, ref.base_quat_xyzw, atol=1e-12)
    np.testing.assert_allclose(got.twist, ref.twist, atol=1e-12)
    np.testing.assert_allclose(got.alpha, ref.alpha, atol=1e-12)
    np.testing.assert_allclose(got.joints_rad, ref.joints_rad, atol=1e-10)


def test_automatic_alpha_falls_to_zero_as_a_leg_stretches(model):
    rule = AlphaRule("auto", 0.3, 1.2e-3, 2.5e-3)
    q = model.ik(model.nominal_feet_base(0.14, 0.14, 0.11))
    alphas = []
    for knee in np.linspace(q[2], 0.0, 12):  # straighten the lf knee: the leg goes singular
        qq = q.copy()
        qq[2] = knee
        alphas.append(float(rule(model.dynamics(model.configuration(qq)).manipulability.min())))
    assert alphas[0] > 0.3
    assert alphas[-1] == 0.0
    assert alphas[-2] < alphas[0]
    assert AlphaRule("fixed", 0.3, 1.2e-3, 2.5e-3)(np.array([0.0, 1.0])).tolist() == [0.3, 0.3]


def _ridge_ground(pb, ridge_m=0.05, clearance_m=0.005):
    """A palm-rest field with a ridge across the stride's middle (a smooth bump ``ridge_m`` high)."""
    lo = np.minimum(pb.start[:2], pb.end[:2]) - 0.02
    n = 60
    step = (np.maximum(pb.start[:2], pb.end[:2]) + 0.02 - lo).max() / (n - 1)
    X, Y = np.meshgrid(lo[0] + step * np.arange(n), lo[1] + step * np.arange(n), indexing="ij")
    mid = 0.5 * (pb.start + pb.end)
    rest = pb.start[2] + ridge_m * np.exp(-((X - mid[0]) / 0.012) ** 2)
    return GroundProfile(float(lo[0]), float(lo[1]), float(step), rest, clearance_m,
                         np.array([pb.start[:2], pb.end[:2]]), 0.004)


def test_lrst_analytic_gradients_equal_central_differences(terms, stance):
    """The forward-mode derivatives of every sampled figure agree with differences of the values."""
    feet, _ = stance
    for i in (0, 2):
        pb = _problem(terms, feet, i)
        # a leaning tibia at both ends: the palm centre beside and above the foot point
        pb.ground = dataclasses.replace(_ridge_ground(pb), palm_radius_m=0.008, sunk_m=(0.0005, 0.001),
                                        palm_offsets_m=np.array([[0.002, 0.001, 0.0075], [-0.002, 0.0015, 0.007]]))
        x = pb.default_guess() + np.random.default_rng(i).normal(0, 0.005, 6)
        f_lin, f_ang, h, slack, clear, *grads = pb.evaluate(x)
        v = pb.values(x[None])
        for got, name in zip((f_lin, f_ang, h, slack, clear), ("f_lin", "f_ang", "h", "slack", "clear")):
            np.testing.assert_allclose(got, v[name][0], rtol=0, atol=1e-12)
        eps = 1e-6
        # the rest field is bilinear: its slope jumps at cell edges, where differences straddle the kink
        path = pb.path_world(x[None])[0]
        u = pb._height(path[None])[1][0][1:-1, None]
        e = pb.ground.palm_offsets_m
        p = path[1:-1, :2] + (1 - u) * e[0, :2] + u * e[1, :2]  # where the field is read
        cell = (p - [pb.ground.x0_m, pb.ground.y0_m]) / pb.ground.step_m
        smooth = np.all(np.abs(cell - np.round(cell)) > 5 * eps / pb.ground.step_m, axis=1)
        for j in range(6):
            e = np.zeros(6)
            e[j] = eps
            plus, minus = pb.evaluate(x + e, jacobian=False), pb.evaluate(x - e, jacobian=False)
            for k, (g, a, b) in enumerate(zip(grads, plus, minus)):
                fd = (a - b) / (2 * eps)
                keep = smooth if k == 4 else slice(None)
                np.testing.assert_allclose(g[j][..., keep], fd[..., keep], rtol=0, atol=1e-5 * np.abs(fd).max() + 1e-12)


def test_lrst_with_the_ground_lifts_the_palm_over_a_ridge_the_papers_lrst_cuts_through(model, terms, stance):
    """A 50 mm ridge across an 80 mm stride (higher than the 40 mm step): the paper's LRST (height over
    the chord only) drives the palm through it; with the ground profile every point of the swing, checked
    on a fine time grid against the rest field, clears it, and lift-off and touchdown come steeply."""
    feet, _ = stance
    i = model.limb_index("lh")
    plain = _problem(terms, feet, i)
    ground = _ridge_ground(plain)
    aware = _problem(terms, feet, i)
    aware.ground = ground
    t = np.linspace(0.0, 1.75, 2000)
    u = np.linspace(0.0, 1.0, 2000)  # only the (zero) sunk terms use u
    for pb, clears in ((plain, False), (aware, True)):
        res = optimize_swing(pb)
        path = SwingCurve(res.points_m, 1.75).position(t)
        need = ground.need(path[:, :2], u)[0]
        rest = need - ground.clearance_m * np.minimum(1.0, np.min(np.linalg.norm(
            path[:, None, :2] - ground.ends_xy_m[None], axis=2), axis=1) / ground.ramp_m)
        if clears:
            assert res.min_clearance_m > -1e-4
            assert (path[:, 2] - need).min() > -5e-4  # between the optimizer's samples too
            assert (path[:, 2] - rest).max() > 0.004
        else:
            assert (path[:, 2] - rest).min() < -0.005  # through the ridge


def test_a_swing_that_cannot_clear_the_ground_comes_as_close_as_it_can(model, terms, stance):
    """A wall of 0.3 m is out of reach: no PlanningError for the ground (joint limits still hold), and
    the result says by how much it fails."""
    feet, _ = stance
    i = model.limb_index("lh")
    pb = _problem(terms, feet, i)
    pb.ground = _ridge_ground(pb, ridge_m=0.3)
    res = optimize_swing(pb)
    assert res.min_clearance_m < -0.1
    path = SwingCurve(res.points_m, 1.75).position(np.linspace(0, 1.75, 400))
    _, ok = model.limb_ik_batch("lh", path, MARGIN)
    assert ok.all()


def _rates_reference(pl, theta, dt):
    """dL/dt of one limb link by link, written plainly (I_l w_l rotated per link, cross products)."""
    t0, t1, t2 = theta[:, 0], theta[:, 1], theta[:, 2]
    psi = pl.hip_yaw + t0
    Rz = np.array([[np.cos(psi), -np.sin(psi), 0 * psi], [np.sin(psi), np.cos(psi), 0 * psi],
                   [0 * psi, 0 * psi, 1 + 0 * psi]]).transpose(2, 0, 1)
    def Ry(a):  # the pitch joints turn about -y
        c, s = np.cos(a), np.sin(a)
        z, o = 0 * a, 1 + 0 * a
        return np.array([[c, z, -s], [z, o, z], [s, z, c]]).transpose(2, 0, 1)
    rots = [Rz, Rz @ Ry(t1), Rz @ Ry(t1 + t2)]
    origins = [np.zeros((len(t0), 3)), Rz @ pl.a, None]
    origins[2] = origins[1] + (rots[1] @ np.array([pl.L2, 0, 0]))
    com = np.array([pl.hip + origins[l] + rots[l] @ pl.lever[l] for l in range(3)])  # (3, N, 3)
    wd = np.gradient(theta, dt, axis=0)
    wd[[0, -1]] = 0.0
    z = np.array([0, 0, 1.0])
    y = np.array([0, -1.0, 0])
    # link angular velocities in the base frame
    ax_pitch = np.einsum("nab,b->na", Rz, y)
    omega = [wd[:, :1] * z, wd[:, :1] * z + wd[:, 1:2] * ax_pitch, wd[:, :1] * z + (wd[:, 1:2] + wd[:, 2:3]) * ax_pitch]
    hrot = sum(np.einsum("nab,bc,ndc,nd->na", rots[l], pl.inertia[l], rots[l], omega[l]) for l in range(3))
    cdd = (com[:, 2:] - 2 * com[:, 1:-1] + com[:, :-2]) / dt ** 2
    lin = np.einsum("l,lna->na", pl.mass, cdd)
    ang = np.einsum("l,lna->na", pl.mass, np.cross(com[:, 1:-1], cdd)) + (hrot[2:] - hrot[:-2]) / (2 * dt)
    return lin.T, ang.T


def test_closed_form_rates_equal_the_link_by_link_formula(terms, stance):
    from controller.planning.lrst import PlanarLimb
    feet, _ = stance
    for i in range(4):
        pb = _problem(terms, feet, i)
        theta, _ = terms.chains[i].ik(pb.path_world(pb.default_guess()[None])[0])
        lin, ang = PlanarLimb(terms.chains[i]).rates(theta, pb.dt)
        ref_lin, ref_ang = _rates_reference(PlanarLimb(terms.chains[i]), theta, pb.dt)
        np.testing.assert_allclose(lin, ref_lin, rtol=0, atol=1e-9 * np.abs(ref_lin).max())
        np.testing.assert_allclose(ang, ref_ang, rtol=0, atol=1e-9 * np.abs(ref_ang).max())


@pytest.mark.parametrize("limb", ["lf", "rh"])
def test_lrst_at_the_configured_sampling_finds_the_optimum_of_twice_as_fine_a_grid(model, terms, stance, limb):
    """The config samples the swing every 20 ms (88 samples, half the public C++ code's 176) for speed:
    both optimum swings, judged on a 2.5 ms grid, cost the same to within 0.5 %."""
    from controller.config import load_config

    feet, _ = stance
    i = model.limb_index(limb)
    dt = load_config().ramp.sample_dt_s
    w = LrstWeights(7.0, 1.75, 30.0, 0.04)
    make = lambda sample_dt: SwingProblem(terms.chains[i], np.zeros(3), np.eye(3), feet[i], feet[i] + [0.08, 0, 0],
                                          1.75, sample_dt, w, MARGIN)
    fine = make(0.0025)
    coarse, ref = optimize_swing(make(dt)), optimize_swing(make(dt / 2))
    assert dt >= 0.02
    assert fine.true_cost(coarse.free_m) == pytest.approx(fine.true_cost(ref.free_m), rel=5e-3)
    assert fine.figures(coarse.free_m)[2] == pytest.approx(0.04, abs=2e-3)


@pytest.mark.parametrize("limb", ["lh", "rf"])
def test_no_derivative_free_search_improves_the_lrst_optimum(model, terms, stance, limb):
    """Nelder-Mead on the paper's cost itself (true maxima over the samples, a swing out of limits
    priced out), started at the LRST's answer, finds nothing more than 0.1 % lower nearby: the SQP
    on the epigraph form stops at a real local minimum of the cost it stands for."""
    from scipy.optimize import minimize

    feet, _ = stance
    pb = _problem(terms, feet, model.limb_index(limb))
    res = optimize_swing(pb)

    def cost(x):
        f_lin, f_ang, h, in_limits, _ = pb.figures(x)
        return pb.w.c1 * f_lin + pb.w.c2 * f_ang + pb.w.c3 * abs(pb.w.step_height_m - h) + (0.0 if in_limits else 1e3)

    simplex = res.free_m + np.vstack([np.zeros(6), 2e-3 * np.eye(6)])  # 2 mm moves of each coordinate
    nm = minimize(cost, res.free_m, method="Nelder-Mead",
                  options={"initial_simplex": simplex, "maxfev": 3000, "xatol": 1e-7, "fatol": 1e-9})
    assert res.cost == pytest.approx(cost(res.free_m))
    assert nm.fun >= res.cost * (1.0 - 1e-3)


def test_a_swing_problem_with_a_non_finite_foothold_is_refused_naming_the_limb(model, terms, stance):
    feet, _ = stance
    i = model.limb_index("rh")
    w = LrstWeights(7.0, 1.75, 30.0, 0.04)
    pb = SwingProblem(terms.chains[i], np.zeros(3), np.eye(3), feet[i], np.array([np.nan, 0.0, 0.0]), 1.75, 0.02,
                      w, MARGIN)
    with pytest.raises(PlanningError, match="rh: LRST from"):
        optimize_swing(pb)
