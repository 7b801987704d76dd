"""Shared fixtures: one robot model per test session (loading takes ~10 ms, but many tests use it)."""

import pytest

from controller.robot.model import RobotModel


@pytest.fixture(scope="session")
def model() -> RobotModel:
    return RobotModel()
