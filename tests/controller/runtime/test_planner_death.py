"""The planning process dies mid-walk (killed, out of memory, a crash in compiled code): the walk holds,
says why, and does not wait for it.

On a paced walk (a real robot) plans come from a separate process, and the loop never waits for them.
Once that process is gone, every plan still owed, and every plan asked for later, is a failed outcome
"planner process died (exit code -9, killed by SIGKILL)", and the controller's own paths turn it into
HOLD with every gripper closed, on the first cycle that needs the plan:

- waiting for the next step's plan: HOLD "no plan for step k: planner process died ...";
- in GRASP, waiting for the base move to be re-fitted to the landed feet: HOLD "base move after the
  grasp: planner process died ...";
- the plan of step k+1 is asked for as step k's base move starts: the base move completes, then HOLD.

The kill is sent at a chosen cycle, and the test waits until the OS has closed the process's sentinel
(the wait's generous timeout is a guard only); from there on the bound is in cycles.
"""

from __future__ import annotations

import os
import signal
from multiprocessing.connection import wait

import numpy as np
import pytest

from controller.backend import GripperCommand
from controller.planning.step import StanceState
from controller.runtime.gait import Phase
from controller.runtime.planner_worker import PlanOutcome, PlanStep, ProcessPlannerWorker

from .stop_fakes import DT, fake_planner, fake_planner_with_model, very_slow_planner
from .test_controller import assert_every_command_safe, assert_holding_everything, make, run

pytestmark = pytest.mark.slow  # each test kills a planner process mid-walk

DIED = "planner process died (exit code -9, killed by SIGKILL)"


def walk_with_planner_process(model, make_planner, *, deterministic, steps=4, refit=False):
    """The test_controller set-up, with plans from a planning process. Not ``deterministic``: the loop
    never waits for a plan (as a paced walk has it). ``deterministic``: it waits for each (as a
    lockstep run does), so a walk reaches its swing however loaded this machine is."""
    ctrl, backend, thread_worker, params = make(model, steps=steps, refit=refit, deterministic=deterministic)
    thread_worker.close()  # replaced before the first cycle
    worker = ProcessPlannerWorker(make_planner, deterministic=deterministic)
    worker.start()
    ctrl.worker = worker
    return ctrl, backend, worker, params


class KillPlanner:
    """on_cycle: at the first cycle ``when(k, ctrl)`` holds, SIGKILL the planning process and wait
    until it is gone. Records that cycle and each cycle's phase."""

    def __init__(self, ctrl, worker, when) -> None:
        self.ctrl, self.worker, self.when = ctrl, worker, when
        self.killed_at: int | None = None
        self.phases: list[Phase] = []

    def __call__(self, k, state, command) -> None:
        self.phases.append(self.ctrl.phase)
        if self.killed_at is None and self.when(k, self.ctrl):
            proc = self.worker.process
            os.kill(proc.pid, signal.SIGKILL)
            # gone once the OS closes its sentinel; the wait's timeout is a guard only
            assert wait([proc.sentinel], timeout=30.0), "the planner process outlived SIGKILL"
            self.killed_at = k


def hold_cycle(ctrl, killer) -> int:
    """The cycle on which the walk went to HOLD."""
    t_hold = next(t.t_s for t in ctrl.machine.transitions if t.target is Phase.HOLD)
    return int(round(t_hold / DT))


def test_the_planner_dying_while_the_walk_waits_for_its_first_plan_holds_the_next_cycle(model):
    """The loop does not wait for plans (a paced walk): it polls each cycle, and the first poll after the
    process is gone answers with the reason."""
    ctrl, backend, worker, params = walk_with_planner_process(model, very_slow_planner, deterministic=False,
                                                              steps=2)
    killer = KillPlanner(ctrl, worker, lambda k, c: k == 5 and c.phase is Phase.WAIT)
    run(ctrl, backend, worker, seconds=5.0, on_cycle=killer)  # the bound: 1000 cycles
    assert killer.killed_at == 5, killer.phases[:8]
    assert_holding_everything(ctrl, backend)
    assert ctrl.machine.hold_reason == f"no plan for step 0: {DIED}"
    assert ctrl.plan_errors == [DIED]
    assert hold_cycle(ctrl, killer) == killer.killed_at + 1  # the first poll after the death answers
    assert ctrl.finished  # ended by itself, well inside the bound
    assert all(g is not GripperCommand.OPEN for c in backend.commands for g in c.grippers)


def test_the_planner_dying_mid_swing_holds_at_the_grasp_that_needs_the_base_move_refitted(model):
    ctrl, backend, worker, params = walk_with_planner_process(model, fake_planner_with_model, deterministic=True, refit=True)
    killer = KillPlanner(ctrl, worker, lambda k, c: c.phase is Phase.SWING)
    run(ctrl, backend, worker, seconds=10.0, on_cycle=killer)
    assert killer.killed_at is not None
    assert_holding_everything(ctrl, backend)  # the swing foot landed and grasped first
    assert ctrl.machine.hold_reason == f"base move after the grasp: {DIED}"
    assert ctrl.machine.step == 0 and Phase.BASE_MOVE not in killer.phases
    # it held on the cycle the grasp held: no waiting on a dead planner
    grasped = next(k for k, ph in enumerate(killer.phases) if ph is Phase.GRASP) + 1
    assert grasped <= hold_cycle(ctrl, killer) <= len(killer.phases)
    assert killer.phases[hold_cycle(ctrl, killer) - 1] is Phase.GRASP
    assert ctrl.finished
    assert_every_command_safe(backend, params)


def test_the_planner_dying_mid_swing_without_a_refit_holds_after_the_base_move(model):
    """Step 1's plan is asked for as step 0's base move starts; the planner is already dead, so the
    answer is the failure: step 0 completes (its base move needs no plan), then the walk holds."""
    ctrl, backend, worker, params = walk_with_planner_process(model, fake_planner, deterministic=True)
    killer = KillPlanner(ctrl, worker, lambda k, c: c.phase is Phase.SWING)
    run(ctrl, backend, worker, seconds=10.0, on_cycle=killer)
    assert_holding_everything(ctrl, backend)
    assert ctrl.machine.step == 1
    assert ctrl.machine.hold_reason == f"no plan for step 1: {DIED}"
    end_of_base_move = max(k for k, ph in enumerate(killer.phases) if ph is Phase.BASE_MOVE)
    assert hold_cycle(ctrl, killer) <= end_of_base_move + 2  # WAIT for one cycle at most, then HOLD
    assert ctrl.finished
    assert_every_command_safe(backend, params)


def test_a_dead_planner_answers_every_later_request_at_once_with_the_reason():
    worker = ProcessPlannerWorker(fake_planner, deterministic=True)
    worker.start()
    try:
        start = StanceState(np.zeros(3), np.array([0, 0, 0, 1.0]), np.zeros(12), np.zeros((4, 3)))
        worker.request(0, start, "lh")
        assert worker.poll(0).plan is not None  # alive: it plans
        proc = worker.process
        os.kill(proc.pid, signal.SIGKILL)
        assert wait([proc.sentinel], timeout=30.0)  # guard only
        worker.request(1, start, "rh")  # owed when it died (or asked just after): failed
        outcome = worker.poll(1)  # deterministic: it would wait for ever for a live answer
        assert outcome is not None and outcome.plan is None and outcome.error == DIED
        assert worker.failure == DIED
        worker.submit(("refit", 1), PlanStep(start, "rf"))  # asked later: failed at once, sent nowhere
        assert worker.poll(("refit", 1)) == PlanOutcome(("refit", 1), None, DIED)
    finally:
        worker.close()


def test_a_ctrl_c_at_the_terminal_does_not_kill_the_planner():
    """SIGINT reaches the whole foreground process group; the walk's controlled stop still plans (the
    re-fit of the step it finishes), so the planning process ignores it."""
    worker = ProcessPlannerWorker(fake_planner, deterministic=True)
    worker.start()
    try:
        os.kill(worker.pid, signal.SIGINT)
        start = StanceState(np.zeros(3), np.array([0, 0, 0, 1.0]), np.zeros(12), np.zeros((4, 3)))
        worker.request(0, start, "lh")
        outcome = worker.poll(0)
        assert outcome.error == "" and outcome.plan is not None
        assert worker.process.exitcode is None and worker.failure == ""
    finally:
        worker.close()
    assert worker.failure == ""  # an orderly close is not a death
