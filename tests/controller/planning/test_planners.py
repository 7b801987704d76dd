"""The step planners against the runtime contract: continuity, end stances, fixed feet, figures."""

import numpy as np
import pytest

from controller.errors import PlanningError
from controller.planning.ramp import (BaselinePlanner, PlannerParams, RampPlanner, gia_margins, initial_stance,
                                      next_limb)
from controller.stability import gia_margin
from controller.terrain import HeightMap


def _terrain():
    n = 201
    xs = np.linspace(-1.0, 1.0, n)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    return HeightMap.centred(0.01 * np.sin(4 * X) * np.cos(3 * Y), 0.01)


@pytest.fixture(scope="module")
def plans(model):
    terrain = _terrain()
    params = PlannerParams()
    start = initial_stance(model, terrain, params)
    out = {}
    for cls in (RampPlanner, BaselinePlanner):
        out[cls.name] = (start, cls(model, terrain, params).plan(start, "lh"))
    return out


@pytest.mark.parametrize("name", ["ramp", "baseline"])
def test_plan_starts_at_the_start_and_ends_at_the_end_stance_continuously(plans, name):
    start, plan = plans[name]
    np.testing.assert_allclose(plan.swing.joints_rad[0], start.joints_rad, atol=1e-12)
    np.testing.assert_allclose(plan.swing.base_pos_m[0], start.base_pos_m, atol=1e-12)
    np.testing.assert_allclose(plan.swing.joints_rad[-1], plan.base_move.joints_rad[0], atol=1e-9)
    np.testing.assert_allclose(plan.base_move.joints_rad[-1], plan.end.joints_rad, atol=1e-12)
    np.testing.assert_allclose(plan.base_move.base_pos_m[-1], plan.end.base_pos_m, atol=1e-12)
    for traj in (plan.swing, plan.base_move):
        assert traj.duration_s == pytest.approx(1.75, abs=traj.dt_s)
        assert np.abs(np.diff(traj.joints_rad, axis=0)).max() < 0.01  # no jumps between setpoints (2 ms, 20 ms)
        np.testing.assert_allclose(traj.joint_vel_rad_s[[0, -1]], 0.0)
    j, v = np.zeros(12), np.zeros(12)
    plan.swing.sample_into(plan.swing.duration_s, j, v)
    np.testing.assert_allclose(j, plan.swing.joints_rad[-1])


@pytest.mark.parametrize("name", ["ramp", "baseline"])
def test_supporting_feet_stay_fixed_and_the_swing_lands_on_the_foothold(model, plans, name):
    start, plan = plans[name]
    for traj, lo in ((plan.swing, 1), (plan.base_move, 0)):
        for k in range(0, len(traj.joints_rad), 25):
            q = model.configuration(traj.joints_rad[k], traj.base_pos_m[k], traj.base_quat_xyzw[k])
            feet = model.feet_in_world(q)
            np.testing.assert_allclose(np.delete(feet, lo, 0), np.delete(start.feet_world_m, lo, 0)
                                       if traj is plan.swing else np.delete(plan.end.feet_world_m, lo, 0), atol=1e-6)
    end_feet = model.feet_in_world(model.configuration(plan.end.joints_rad, plan.end.base_pos_m, plan.end.base_quat_xyzw))
    np.testing.assert_allclose(end_feet, plan.end.feet_world_m, atol=1e-6)
    np.testing.assert_allclose(plan.end.feet_world_m[1], plan.foothold_world_m, atol=1e-12)
    assert plan.foothold_world_m[0] == pytest.approx(start.feet_world_m[1][0] + 0.08, abs=1e-12)


def test_ramp_moves_the_base_during_the_swing_and_baseline_does_not(plans):
    _, ramp = plans["ramp"]
    _, base = plans["baseline"]
    assert np.ptp(ramp.swing.base_pos_m, axis=0).max() > 1e-5
    assert np.ptp(base.swing.base_pos_m, axis=0).max() == 0.0
    assert ramp.figures.swing_height_m == pytest.approx(0.04, abs=2e-3)
    assert ramp.figures.max_dlin_n < base.figures.max_dlin_n
    assert 0.0 < ramp.figures.min_gia_margin
    assert np.all((ramp.figures.alpha >= 0) & (ramp.figures.alpha <= 1))


@pytest.mark.parametrize("name", ["ramp", "baseline"])
def test_the_base_move_on_its_coarse_grid_interpolates_to_fixed_feet_at_the_control_rate(model, plans, name):
    """The base move is planned every ~20 ms; the controller interpolates its setpoints at 2 ms. Between
    grid points the feet stay where they are to a few micrometres (the quintic is that smooth)."""
    from controller.planning.geometry import quat_to_rot

    _, plan = plans[name]
    bm = plan.base_move
    assert bm.dt_s > 0.015 and bm.joint_acc_rad_s2 is not None
    np.testing.assert_allclose(bm.joint_acc_rad_s2[[0, -1]], 0.0)
    j, v = np.zeros(12), np.zeros(12)
    worst = 0.0
    for t in np.arange(0.001, bm.duration_s, 0.002):
        bm.sample_into(t, j, v)
        k = min(int(t / bm.dt_s), len(bm.joints_rad) - 2)
        w = t / bm.dt_s - k
        pos = (1 - w) * bm.base_pos_m[k] + w * bm.base_pos_m[k + 1]
        quat = (1 - w) * bm.base_quat_xyzw[k] + w * bm.base_quat_xyzw[k + 1]
        feet = pos + model.feet_in_base(j) @ quat_to_rot(quat / np.linalg.norm(quat)).T
        worst = max(worst, float(np.abs(feet - plan.end.feet_world_m).max()))
    assert worst < 5e-6


def test_unreachable_foothold_is_a_planning_error(model):
    terrain = _terrain()
    params = PlannerParams(stride_m=0.2)
    start = initial_stance(model, terrain, params)
    with pytest.raises(PlanningError):
        BaselinePlanner(model, terrain, params).plan(start, "lf")


def test_next_limb_follows_the_gait_order():
    order = ("lh", "rh", "lf", "rf")
    assert [next_limb(order, l) for l in (None, "lh", "rh", "lf", "rf")] == ["lh", "rh", "lf", "rf", "lh"]
    with pytest.raises(PlanningError):
        next_limb(("lh", "rh"), "lf")


def test_batched_gia_margin_equals_the_reference(model):
    rng = np.random.default_rng(5)
    feet = np.array([[0.14, 0.14, 0.0], [-0.14, 0.14, 0.01], [-0.14, -0.14, 0.0], [0.14, -0.14, -0.01]])
    com = rng.normal(0, 0.02, (20, 3)) + [0, 0, 0.11]
    acc = rng.normal(0, 0.05, (20, 3))
    g = np.array([0, 0, -9.81e-6])
    for grasp in ([1, 1, 1, 1], [1, 0, 1, 1], [1, 1, 0, 0], [0, 0, 1, 0]):
        grasp = np.array(grasp, bool)
        got = gia_margins(feet, grasp, com, acc, g, 2.25, 0.9)
        ref = [gia_margin(feet, grasp, com[k], acc[k], g, 2.25, 0.9) for k in range(20)]
        np.testing.assert_allclose(got, ref, atol=1e-12)


def test_batched_rotation_log_equals_the_reference():
    from scipy.spatial.transform import Rotation

    from controller.planning.geometry import rot_log
    from controller.planning.ramp import _rot_log_batch
    R = Rotation.from_rotvec(Rotation.random(30, random_state=3).as_rotvec() * 0.5).as_matrix()
    R = np.concatenate([R, np.eye(3)[None]])
    np.testing.assert_allclose(_rot_log_batch(R), np.array([rot_log(r) for r in R]), atol=1e-12)


def test_compiled_phase_momentum_rates_equal_the_numpy_statement_of_them(model, plans):
    """The planned swing's momentum rates and CoM, on an uneven grid with a moving, turning base."""
    from controller.planning.limbs import RobotTerms
    from controller.planning.ramp import phase_rates, phase_rates_reference

    terms = RobotTerms(model)
    sw = plans["ramp"][1].swing
    idx = np.unique(np.concatenate([np.arange(0, len(sw.joints_rad), 10), [len(sw.joints_rad) - 1]]))
    args = (sw.joints_rad[idx], sw.base_pos_m[idx], sw.base_quat_xyzw[idx], idx * sw.dt_s)
    assert np.ptp(sw.base_quat_xyzw[idx], axis=0).max() > 1e-4  # the base turns during RAMP's swing
    for got, ref in zip(phase_rates(terms, *args), phase_rates_reference(terms, *args)):
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)


def test_predicted_momentum_rates_and_com_agree_with_pinocchio(model, plans):
    """Independently of the planner's own algebra: Pinocchio's CoM of each planned configuration, and the
    time derivative of its centroidal momentum (configuration velocity by central differences on the
    Lie group), give the planned swing's CoM and momentum rates (interior samples)."""
    import pinocchio as pin

    from controller.planning.limbs import RobotTerms
    from controller.planning.ramp import phase_rates

    sw = plans["ramp"][1].swing
    idx = np.arange(0, len(sw.joints_rad), 10)
    t = idx * sw.dt_s
    dlin, dang, com = phase_rates(RobotTerms(model), sw.joints_rad[idx], sw.base_pos_m[idx], sw.base_quat_xyzw[idx], t)
    qs = [model.configuration(sw.joints_rad[k], sw.base_pos_m[k], sw.base_quat_xyzw[k]) for k in idx]
    np.testing.assert_allclose(com, [model.com_in_world(q) for q in qs], atol=1e-12)
    h = np.array([model.centroidal_momentum(qs[k], pin.difference(model.pinocchio_model, qs[k - 1], qs[k + 1])
                                            / (t[k + 1] - t[k - 1])) for k in range(1, len(qs) - 1)])
    inner = slice(2, -2)  # np.gradient is first order at the ends of either series
    for got, ref in ((dlin, h[:, :3]), (dang, h[:, 3:])):
        ref_rate = np.gradient(ref, t[1:-1], axis=0)
        np.testing.assert_allclose(got[1:-1][inner], ref_rate[inner], atol=1e-4 * np.abs(got).max())


def test_on_rough_ground_rams_swing_clears_the_terrain_where_the_baselines_cuts_into_it(model):
    """A Hurst 0.3 fractal terrain (sim's generator, the walk's world): at every control-rate sample of
    the first swing, RAMP's palm is above where it would rest on the terrain, by the configured 5 mm
    once 4 mm away from the feet; the baseline's polynomial swing, which knows only the stride, goes into
    a slope there."""
    from controller.planning.foothold import resting_heights_m
    from sim.fractal import fractal_heightmap

    terrain = fractal_heightmap(1.28, 0.005, 0.03, 0.3, 2)
    params = PlannerParams()
    start = initial_stance(model, terrain, params)
    clear = {}
    for planner in (RampPlanner(model, terrain, params), BaselinePlanner(model, terrain, params)):
        path = planner.plan(start, "lh").swing_path_world_m
        c = path[:, 2] - resting_heights_m(terrain, path[:, :2], model.palm_radius_m)
        away = np.minimum(np.linalg.norm(path[:, :2] - path[0, :2], axis=1),
                          np.linalg.norm(path[:, :2] - path[-1, :2], axis=1)) > 0.004
        clear[planner.name] = (float(c.min()), float(c[away].min()))
    assert clear["ramp"][0] > -2e-4
    assert clear["ramp"][1] > params.swing_clearance_m - 1e-3
    assert clear["baseline"][0] < -5e-4
