"""The base move re-fitted to the measured feet keeps those feet where they are."""

import numpy as np
import pytest

from controller.errors import PlanningError
from controller.planning.basemove import refit_base_move
from controller.planning.ramp import BaselinePlanner, PlannerParams, initial_stance
from controller.terrain import HeightMap

DT = 0.002


@pytest.fixture(scope="module")
def plan(model):
    terrain = HeightMap.flat(1.0, 0.005)
    params = PlannerParams(dt_s=DT)
    start = initial_stance(model, terrain, params)
    return BaselinePlanner(model, terrain, params).plan(start, "lh")


def feet_world_along(model, traj, k):
    q = model.configuration(traj.joints_rad[k], traj.base_pos_m[k], traj.base_quat_xyzw[k])
    return model.feet_in_world(q)


def test_feet_stay_at_the_measured_anchors_all_along_the_refitted_move(model, plan):
    feet0 = model.feet_in_base(plan.base_move.joints_rad[0])
    measured = feet0 + np.array([[0.0, 0.0, 0.0], [0.0008, -0.0005, 0.0009], [0.0, 0.0, 0.0], [0.0, 0.0, -0.0004]])
    refit = refit_base_move(model, plan, measured, margin_rad=np.radians(2))
    bm = refit.base_move
    anchors = refit.end.feet_world_m
    # every IK grid sample of the move puts all four feet on their measured anchors (Pinocchio FK)
    worst = max(float(np.abs(feet_world_along(model, bm, k) - anchors).max()) for k in range(len(bm.joints_rad)))
    assert worst < 1e-9
    # the refit starts exactly at the measured posture: no jump when the base move begins
    np.testing.assert_allclose(model.feet_in_base(bm.joints_rad[0]), measured, atol=1e-9)


def test_interpolation_between_grid_points_keeps_the_feet_within_a_tenth_of_a_millimetre(model, plan):
    refit = refit_base_move(model, plan, model.feet_in_base(plan.base_move.joints_rad[0]), margin_rad=0.0)
    bm = refit.base_move
    joints, vel = np.zeros(12), np.zeros(12)
    worst = 0.0
    for k in range(len(bm.joints_rad) - 1):
        t = (k + 0.5) * bm.dt_s
        bm.sample_into(t, joints, vel)
        pos = 0.5 * (bm.base_pos_m[k] + bm.base_pos_m[k + 1])
        quat = bm.base_quat_xyzw[k] + bm.base_quat_xyzw[k + 1]
        feet = model.feet_in_world(model.configuration(joints, pos, quat / np.linalg.norm(quat)))
        worst = max(worst, float(np.abs(feet - refit.end.feet_world_m).max()))
    assert worst < 1e-4


def test_with_the_feet_where_planned_the_refit_matches_the_plan(model, plan):
    feet0 = model.feet_in_base(plan.base_move.joints_rad[0])
    refit = refit_base_move(model, plan, feet0, margin_rad=0.0)
    np.testing.assert_allclose(refit.end.joints_rad, plan.end.joints_rad, atol=1e-6)
    assert refit.base_move.duration_s == pytest.approx(plan.base_move.duration_s)


def test_feet_out_of_reach_are_a_planning_error(model, plan):
    far = model.feet_in_base(plan.base_move.joints_rad[0])
    far[0] += [0.2, 0.2, 0.0]
    with pytest.raises(PlanningError, match="lf"):
        refit_base_move(model, plan, far, margin_rad=0.0)
