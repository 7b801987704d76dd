"""The goal flags: a signed value is a value, a goal off the map is refused before anything moves."""

from __future__ import annotations

import argparse

import pytest

from controller.cli import join_signed_values
from controller.cli.goal_args import check_goals_on_map, goal_request
from controller.errors import ConfigError
from controller.terrain import HeightMap


def test_a_goal_or_start_that_starts_with_a_minus_sign_is_the_flags_value():
    assert join_signed_values(["sim", "--goal", "-0.3,0.0", "--start", "-1,-2,-90", "--goal", "0.1,0.2"]) == \
        ["sim", "--goal=-0.3,0.0", "--start=-1,-2,-90", "--goal", "0.1,0.2"]
    assert join_signed_values(["sim", "--goal", "--json"]) == ["sim", "--goal", "--json"]


def test_goals_and_start_are_parsed_with_the_step_limit():
    req = goal_request(argparse.Namespace(goal=["0.3,0.2", "0,0.3,90"], max_steps=40, start="0.1,-0.1,30"))
    assert [g.as_list() for g in req.goals] == [[0.3, 0.2], [0.0, 0.3, 90.0]]
    assert req.max_steps == 40 and req.start_xy_m == (0.1, -0.1) and req.start_yaw_deg == 30.0
    with pytest.raises(ConfigError, match="--max-steps"):
        goal_request(argparse.Namespace(goal=["0.3,0.2"], max_steps=0, start=None))
    with pytest.raises(ConfigError, match="--start"):
        goal_request(argparse.Namespace(goal=None, max_steps=10, start="x"))


def test_a_goal_whose_stance_leaves_the_map_is_refused_naming_the_map():
    req = goal_request(argparse.Namespace(goal=["0.5,0.0"], max_steps=10, start=None))
    with pytest.raises(ConfigError, match="off the map"):
        check_goals_on_map(req, HeightMap.flat(1.28, 0.005), 0.14, 0.14)
    ok = goal_request(argparse.Namespace(goal=["0.3,0.2"], max_steps=10, start=None))
    check_goals_on_map(ok, HeightMap.flat(1.28, 0.005), 0.14, 0.14)
