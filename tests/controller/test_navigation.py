"""The goal-directed gait, planned without walking: which limb swings, where it lands, when it stops.

The planner is the paper's baseline on level ground (real kinematics, a few ms a step); the route is
every step planned from the last one's planned end (:func:`controller.planning.navigation.plan_route`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.cli.walk import navigator_for
from controller.config import DEFAULT_CONFIG, load_config
from controller.errors import ConfigError
from controller.planning.navigation import (Goal, GoalReached, NavParams, NavigationError, base_yaw_rad,
                                            feet_yaw_rad, plan_route, wrap_rad)
from controller.planning.ramp import BaselinePlanner, PlannerParams, initial_stance
from controller.robot.model import RobotModel
from controller.terrain import HeightMap


@pytest.fixture(scope="module")
def world():
    cfg = load_config(DEFAULT_CONFIG)
    model = RobotModel(cfg.urdf_path)
    terrain = HeightMap.flat(2.0, 0.01)
    params = PlannerParams.from_config(cfg)
    planner = BaselinePlanner(model, terrain, params)
    start = initial_stance(model, terrain, params, cfg.stance.foot_x_m, cfg.stance.foot_y_m)
    return cfg, model, planner, start


def nav_params(cfg, *goals: Goal, **kw) -> NavParams:
    from controller.cli.walk import navigation_params
    from dataclasses import replace

    return replace(navigation_params(cfg, goals), **kw)


def route(world, *goals: Goal, grasp=None, max_steps: int = 60, **kw):
    cfg, model, planner, start = world
    nav = navigator_for(model, nav_params(cfg, *goals, **kw), grasp)
    return nav, plan_route(nav, planner.plan, start, max_steps)


def test_a_goal_is_parsed_from_x_y_and_an_optional_yaw():
    assert Goal.parse("0.3,0.2") == Goal(0.3, 0.2, None)
    assert Goal.parse("-0.3, 0, 90") == Goal(-0.3, 0.0, 90.0)
    for bad in ("0.3", "a,b", "1,2,3,4", "nan,0"):
        with pytest.raises(ConfigError, match="--goal"):
            Goal.parse(bad)


def test_the_walk_to_a_goal_ahead_ends_within_the_tolerance_with_every_stride_within_the_limit(world):
    cfg = world[0]
    nav, r = route(world, Goal(0.3, 0.2))
    assert r.reached, r.reason
    end = r.plans[-1].end
    assert np.linalg.norm(end.base_pos_m[:2] - [0.3, 0.2]) <= cfg.gait.goal_tolerance_m
    for prev, plan in zip([world[3]] + [p.end for p in r.plans], r.plans):
        i = world[1].limb_index(plan.limb)
        stride = np.linalg.norm(plan.foothold_world_m[:2] - prev.feet_world_m[i][:2])
        assert stride <= cfg.gait.stride_m + 1e-9
    assert 8 <= len(r.plans) <= 30


def test_no_limb_swings_twice_in_a_row_while_another_one_gains(world):
    _, r = route(world, Goal(0.3, 0.0))
    limbs = [p.limb for p in r.plans]
    assert all(a != b for a, b in zip(limbs, limbs[1:])), limbs
    assert set(limbs) == {"lf", "lh", "rh", "rf"}


def test_the_first_step_from_the_nominal_stance_swings_a_foot_the_lead_toward_the_goal(world):
    """The feet aim at the nominal stance 0.625 strides ahead: from a stance standing still, the first foot
    goes exactly that far, straight toward the goal."""
    cfg = world[0]
    _, r = route(world, Goal(0.3, 0.0), max_steps=1)
    first = r.plans[0]
    lead = 0.625 * cfg.gait.stride_m
    assert first.choice is not None and first.choice.gain_m == pytest.approx(lead, abs=1e-9)
    i = world[1].limb_index(first.limb)
    moved = first.foothold_world_m[:2] - world[3].feet_world_m[i][:2]
    np.testing.assert_allclose(moved, [lead, 0.0], atol=1e-9)


def test_a_goal_behind_is_reached_and_the_body_turns_toward_the_way_it_walks(world):
    _, r = route(world, Goal(-0.3, 0.0))
    assert r.reached, r.reason
    yaws = [math.degrees(base_yaw_rad(p.end.base_quat_xyzw)) for p in r.plans]
    assert max(abs(y) for y in yaws) > 10.0  # it turned (toward 180 deg, either way round)


def test_a_goal_with_a_yaw_is_reached_within_the_yaw_tolerance(world):
    cfg = world[0]
    _, r = route(world, Goal(0.0, 0.3, 90.0))
    assert r.reached, r.reason
    yaw = math.degrees(base_yaw_rad(r.plans[-1].end.base_quat_xyzw))
    assert abs(yaw - 90.0) <= cfg.gait.goal_yaw_tolerance_deg


def test_waypoints_are_passed_in_order(world):
    nav, r = route(world, Goal(0.15, 0.0), Goal(0.15, 0.15))
    assert r.reached, r.reason
    indices = [p.choice.goal_index for p in r.plans]
    assert indices == sorted(indices) and indices[0] == 0 and indices[-1] == 1


def test_a_stance_already_at_the_goal_asks_for_no_step(world):
    cfg, model, planner, start = world
    nav = navigator_for(model, nav_params(cfg, Goal(0.0, 0.0)))
    with pytest.raises(GoalReached, match="goal reached"):
        nav.plan_step(planner.plan, start, 0)


class Cells:
    """A graspability map with a chosen few graspable cells (the rest score 0)."""

    def __init__(self, cells_xy, res=0.005, size=2.0):
        n = int(size / res) + 1
        self.scores = np.zeros((n, n), np.float32)
        self.origin_m = (-size / 2, -size / 2)
        self.resolution_m = res
        self.threshold = 0.9
        for x, y in cells_xy:
            self.scores[int(round((x + size / 2) / res)), int(round((y + size / 2) / res))] = 0.95


def test_with_a_graspability_map_a_foot_lands_only_on_a_graspable_cell(world):
    cfg, model, planner, start = world
    feet = start.feet_world_m
    cells = [(f[0] + 0.06, f[1] + 0.01) for f in feet] + [(f[0] + 0.03, f[1] - 0.02) for f in feet]
    grasp = Cells(cells)
    nav = navigator_for(model, nav_params(cfg, Goal(0.3, 0.0)), grasp)
    plan = nav.plan_step(planner.plan, start, 0)
    xy = plan.foothold_world_m[:2]
    assert min(np.linalg.norm(xy - np.array(c)) for c in cells) < 1e-9
    assert plan.choice.score == pytest.approx(0.95)


def test_with_no_graspable_cell_within_reach_the_step_fails_naming_why(world):
    cfg, model, planner, start = world
    nav = navigator_for(model, nav_params(cfg, Goal(0.3, 0.0)), Cells([]))
    with pytest.raises(NavigationError, match="no graspable foothold within reach"):
        nav.plan_step(planner.plan, start, 0)


def test_a_choice_the_stability_rule_refuses_is_not_taken(world):
    cfg, model, planner, start = world
    nav = navigator_for(model, nav_params(cfg, Goal(0.3, 0.0), min_gia_margin=1e9))
    with pytest.raises(NavigationError, match="GIA margin"):
        nav.plan_step(planner.plan, start, 0)


def test_the_heading_that_fits_the_feet_is_the_rotation_of_the_nominal_offsets():
    nominal = np.array([[0.14, 0.14], [-0.14, 0.14], [-0.14, -0.14], [0.14, -0.14]])
    for yaw in (0.0, 0.3, -1.2, 3.0):
        c, s = math.cos(yaw), math.sin(yaw)
        feet = nominal @ np.array([[c, -s], [s, c]]).T + [0.5, -0.2]
        assert wrap_rad(feet_yaw_rad(feet, nominal) - yaw) == pytest.approx(0.0, abs=1e-12)


def test_a_lost_foot_is_sent_to_the_best_graspable_cell_near_its_hold_but_not_onto_it():
    from controller.planning.navigation import best_graspable_near

    grasp = Cells([(0.0, 0.0), (0.02, 0.0), (0.05, 0.0)])
    xy, score = best_graspable_near(grasp, np.array([0.0, 0.0]), 0.03, 0.01)
    np.testing.assert_allclose(xy, [0.02, 0.0], atol=1e-9)  # not the cell it lost, not beyond 3 cm
    assert best_graspable_near(grasp, np.array([0.3, 0.3]), 0.03, 0.01) is None


def test_where_holds_are_sparser_than_the_stride_the_longest_stride_toward_the_goal_is_taken(world):
    """The only hold is past the foot's target (it would land no nearer its target than it stands): ClimbLab's
    rule takes it, as the cell of longest stride toward the goal within reach."""
    cfg, model, planner, start = world
    feet = start.feet_world_m
    cells = [(feet[0][0] + 0.10, feet[0][1])]  # lf's target is 0.05 ahead; this is 0.10 ahead
    nav = navigator_for(model, nav_params(cfg, Goal(0.5, 0.0), max_stride_m=0.12), Cells(cells))
    plan = nav.plan_step(planner.plan, start, 0)
    assert plan.limb == "lf"
    np.testing.assert_allclose(plan.foothold_world_m[:2], cells[0], atol=1e-9)
    assert plan.choice.gain_m == pytest.approx(0.10, abs=1e-9)  # progress toward the goal


def test_a_choice_whose_end_stance_is_near_a_singularity_is_not_taken(world):
    cfg, model, planner, start = world
    nav = navigator_for(model, nav_params(cfg, Goal(0.3, 0.0), min_manipulability=1.0))  # no stance has this
    with pytest.raises(NavigationError, match="manipulability"):
        nav.plan_step(planner.plan, start, 0)
