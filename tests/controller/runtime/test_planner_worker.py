"""Planning off the loop: thread and process workers answer the same requests the same way.

The tests with the process worker start a child process: they are ``slow``.
"""

import functools

import numpy as np
import pytest

from controller.errors import AstroclimbError
from controller.planning.step import StanceState
from controller.runtime.planner_worker import PlannerWorker, ProcessPlannerWorker
from tests.waiting import HANG_GUARD_S

from .fakes import FakePlanner

DT = 0.005
WORKERS = [PlannerWorker, pytest.param(ProcessPlannerWorker, marks=pytest.mark.slow)]
START = StanceState(np.zeros(3), np.array([0, 0, 0, 1.0]), np.linspace(-0.5, 0.5, 12), np.zeros((4, 3)))


class UnknownLimbPlanner(FakePlanner):
    """A planner that fails on one limb: the failure must come back as an outcome, not kill the worker."""

    def plan(self, start, limb):
        if limb == "rf":
            raise AstroclimbError("rf: foothold out of reach")
        return super().plan(start, limb)


@pytest.mark.parametrize("worker_cls", WORKERS)
def test_a_worker_plans_requested_steps_and_reports_failures(worker_cls):
    worker = worker_cls(functools.partial(UnknownLimbPlanner, DT), deterministic=True)
    worker.start()
    try:
        worker.request(0, START, "lh")
        worker.request(1, START, "rf")
        ok, bad = worker.poll(0), worker.poll(1)
    finally:
        worker.close()
    assert ok.plan is not None and ok.plan.limb == "lh"
    np.testing.assert_allclose(ok.plan.swing.joints_rad[0], START.joints_rad)
    assert bad.plan is None and "foothold out of reach" in bad.error
    assert len(worker.planned_wall_s) == 2


def test_a_non_waiting_poll_returns_none_until_the_plan_is_there():
    worker = PlannerWorker(functools.partial(FakePlanner, DT), deterministic=False)
    worker.start()
    try:
        assert worker.poll(5) is None  # never requested: nothing, and no waiting
    finally:
        worker.close()


def test_a_planner_that_cannot_be_built_is_a_clear_error_at_start():
    def broken():
        raise ValueError("no terrain map")

    worker = PlannerWorker(broken)
    with pytest.raises(AstroclimbError, match="no terrain map"):
        worker.start()


def _exit_at_once():
    import os
    os._exit(3)


@pytest.mark.slow
def test_a_planner_process_that_dies_while_starting_is_reported_at_once():
    """Its end is read from its pipe, not waited out: a start-up timeout would say "did not start
    within 60 s"; the death says so, with the process's exit code."""
    worker = ProcessPlannerWorker(_exit_at_once)
    with pytest.raises(AstroclimbError, match=r"planner process died while starting \(exit code 3\)"):
        worker.start(timeout_s=HANG_GUARD_S)


@pytest.mark.parametrize("worker_cls", WORKERS)
def test_waiting_before_the_loop_returns_with_the_plan_or_when_told_to_give_up(worker_cls):
    """A paced walk waits for its first plan before pacing starts (Controller.prepare): the wait ends when
    the answer comes, and at once when a stop is asked for, whatever the timeout."""
    worker = worker_cls(functools.partial(FakePlanner, DT), deterministic=False)
    worker.start()
    try:
        worker.request(0, START, "lh")
        assert worker.wait(0, timeout_s=600.0) and worker.poll(0).plan is not None
        assert worker.wait(7, timeout_s=600.0, give_up=lambda: True) is False  # never asked for, told to give up
    finally:
        worker.close()
