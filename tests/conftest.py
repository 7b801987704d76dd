"""Shared fixtures: one robot model per test session (loading takes ~10 ms, but many tests use it).

The helper processes (planner, telemetry) that tests start stay time-shared instead of going below the
loop (SCHED_IDLE, nice 10): on a host whose cores are all busy such a process gets no CPU, and a test of
what telemetry records would fail for the host, not for what it checks (controller.child_env)."""

import os

import pytest

from controller.child_env import TIME_SHARED_VAR

os.environ[TIME_SHARED_VAR] = "1"  # before any test starts a helper: its children inherit it

from controller.robot.model import RobotModel


@pytest.fixture(scope="session")
def model() -> RobotModel:
    return RobotModel()
