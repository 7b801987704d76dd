"""Planners that break, for the stop and failure tests (module-level: a planning process can build them)."""

from __future__ import annotations

import dataclasses
import math

import os
import signal

import numpy as np
import pytest

from controller.config import Config, load_config

from controller.errors import PlanningError
from controller.planning.step import StanceState, StepPlan

from .fakes import FakePlanner, SlowPlanner

RATE_HZ = 200.0
DT = 1.0 / RATE_HZ


class BreaksAtStep(FakePlanner):
    """Plans like FakePlanner until its ``at``-th plan (0-based), which fails the way ``how`` says:

    - "raise": a planner bug (a plain exception);
    - "infeasible": a PlanningError, the planner's own word that no step exists;
    - "nan": a plan comes back with a NaN setpoint in the middle of the swing;
    - "nan-base": ... in the base move's velocities.
    """

    def __init__(self, dt_s: float, at: int, how: str, **kw) -> None:
        super().__init__(dt_s, **kw)
        self.at, self.how = at, how

    def plan(self, start: StanceState, limb: str) -> StepPlan:
        n = len(self.calls)
        plan = super().plan(start, limb)
        if n != self.at:
            return plan
        if self.how == "raise":
            raise ZeroDivisionError("float division by zero")
        if self.how == "infeasible":
            raise PlanningError(f"{limb}: no foothold within reach")
        if self.how == "nan":
            plan.swing.joints_rad[len(plan.swing.joints_rad) // 2, 4] = np.nan
        elif self.how == "nan-base":
            plan.base_move.joint_vel_rad_s[3, 7] = np.inf
        return plan


class StridePlanner(FakePlanner):
    """FakePlanner whose swing ends a stride away (the swing limb's yaw 0.1 rad further), as a real
    swing does; FakePlanner's swing comes back to where it started."""

    def plan(self, start: StanceState, limb: str) -> StepPlan:
        plan = super().plan(start, limb)
        i = ("lf", "lh", "rh", "rf").index(limb)
        k = len(plan.swing.joints_rad)
        plan.swing.joints_rad[:, 3 * i] += np.linspace(0.0, 0.1, k)
        return plan


def fake_planner() -> FakePlanner:
    """FakePlanner at the tests' rate (picklable, for a planning process)."""
    return FakePlanner(DT)


def fake_planner_with_model() -> FakePlanner:
    """FakePlanner with its own robot model: it can also re-fit a base move to the landed feet."""
    from controller.robot.model import RobotModel

    return FakePlanner(DT, model=RobotModel())


def very_slow_planner() -> SlowPlanner:
    """A planner that takes far longer than any test runs (wall-clock): its plan never comes in time."""
    return SlowPlanner(DT, delay_s=600.0)


def fake_backend_config() -> Config:
    """The shipped config for a walk on the FakeBackend, which reports no joint efforts: its feet could
    never resist a hold check nor carry a swing's reaction, so the grip's load evidence is off (as
    test_controller.make does)."""
    cfg = load_config()
    return dataclasses.replace(cfg, grip=dataclasses.replace(cfg.grip, check_holds=False, suspect_s=math.inf))


@pytest.fixture()
def hang_guard():
    """A timeout guard, never what a test asserts: a walk that waits forever (for a plan that will never
    come) fails the test after a generous wall-clock while, instead of hanging the suite. SIGALRM
    interrupts the wait in the main thread."""

    limit_s = float(os.environ.get("ASTROCLIMB_HANG_GUARD_S", "120"))

    def alarm(signum, frame):
        raise AssertionError(f"the walk still had not ended after {limit_s:g} s of wall-clock: it waits for an "
                             "answer that will never come")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, limit_s)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)
