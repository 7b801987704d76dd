"""How a walk stops: a broken plan, the e-stop, SIGTERM. Each scenario drives the real controller (state
machine, worker, Ruckig, monitor, guards) cycle by cycle in lockstep against the kinematic fake backend.

- A plan that cannot be made (the planner raises) or must not be executed (a NaN or an infinity in its
  setpoints) ends the walk in HOLD, every gripper closed and holding, with a ``hold_reason`` that says
  which step had no plan and why. A broken plan is caught before its step starts: the swing limb's
  gripper never opens for it.
- The e-stop turns the torque off on the very next command after the request, whatever the phase,
  and never opens a gripper.
- SIGTERM (a supervisor stopping the walk) is a controlled stop: the step in progress is finished and
  grasped, then the robot holds, grippers closed.
"""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from controller.backend import GripperCommand, GripperState
from controller.cli.walk import run_walk, walk_summary
from controller.planning.step import StanceState
from controller.runtime.gait import Phase
from controller.runtime.safety import StopRequests

from .fakes import FakeBackend
from .stop_fakes import DT, RATE_HZ, BreaksAtStep, StridePlanner, fake_backend_config, fake_planner_with_model, hang_guard  # noqa: F401
from .test_controller import assert_every_command_safe, assert_holding_everything, make, run


def swings(ctrl) -> list[int]:
    """The steps whose swing started."""
    return [t.step for t in ctrl.machine.transitions if t.target is Phase.SWING]


# ---------------------------------------------------------------------------------- broken plans
@pytest.mark.parametrize("how, error", [
    ("raise", "planner crashed: ZeroDivisionError: float division by zero"),
    ("infeasible", "PlanningError: lh: no foothold within reach"),
    ("nan", "plan refused: the swing has a non-finite joints_rad (nan) at t = 0.100 s, lh_pitch"),
    ("nan-base", "plan refused: the base move has a non-finite joint_vel_rad_s (inf) at t = 0.015 s, rh_pitch"),
])
def test_a_broken_first_plan_holds_before_any_gripper_opens_and_says_why(model, how, error, hang_guard):
    ctrl, backend, worker, params = make(model, steps=2, planner=BreaksAtStep(DT, at=0, how=how))
    run(ctrl, backend, worker)
    assert_holding_everything(ctrl, backend)
    assert ctrl.machine.hold_reason == f"no plan for step 0: {error}"
    assert ctrl.plan_errors == [error]
    assert swings(ctrl) == [] and ctrl.machine.step == 0
    assert all(g is not GripperCommand.OPEN for c in backend.commands for g in c.grippers)
    assert_every_command_safe(backend, params)


@pytest.mark.parametrize("how", ["raise", "nan"])
def test_a_broken_plan_mid_walk_finishes_the_step_in_progress_then_holds(model, how, hang_guard):
    """Step 1's plan is made during step 0's base move; it breaks: step 0 ends normally (its base
    move completes, all four feet hold), step 1 never starts."""
    ctrl, backend, worker, params = make(model, steps=4, planner=BreaksAtStep(DT, at=1, how=how))
    run(ctrl, backend, worker)
    assert_holding_everything(ctrl, backend)
    assert ctrl.machine.step == 1 and swings(ctrl) == [0]
    assert ctrl.machine.hold_reason.startswith("no plan for step 1: ")
    assert ctrl.machine.hold_reason.endswith(ctrl.plan_errors[-1])
    assert ("planner crashed" if how == "raise" else "non-finite") in ctrl.machine.hold_reason
    assert_every_command_safe(backend, params)


def test_a_broken_plan_holds_in_bounded_cycles_even_when_the_loop_waits_for_plans(model, hang_guard):
    """A lockstep run waits for each plan (deterministic). A failed plan is an answer too: the walk
    must not then wait for another answer that will never come."""
    ctrl, backend, worker, _ = make(model, steps=2, planner=BreaksAtStep(DT, at=0, how="raise"),
                                    deterministic=True)
    run(ctrl, backend, worker, seconds=2.0)  # the bound: 400 cycles
    assert ctrl.phase is Phase.HOLD and ctrl.finished


# ---------------------------------------------------------------------------------- the e-stop
@pytest.mark.parametrize("phase", [Phase.RELEASE, Phase.SWING, Phase.GRASP, Phase.BASE_MOVE])
def test_the_e_stop_turns_torque_off_on_the_first_command_after_the_request(model, phase):
    stop = StopRequests()
    ctrl, backend, worker, _ = make(model, steps=4, stop=stop)
    at = []

    def on_cycle(k, state, cmd):  # after cycle k's command was written
        if not at and ctrl.phase is phase:
            at.append(k)
            at.append(tuple(state.grippers))
            stop.emergency_stop("button")

    run(ctrl, backend, worker, on_cycle=on_cycle)
    k, grippers_at_request = at
    assert ctrl.phase is Phase.ESTOP and ctrl.machine.hold_reason == "e-stop input"
    assert all(c.torque_on for c in backend.commands[:k + 1])  # torque was on up to the request
    assert backend.commands[k + 1].torque_on is False  # the very next command: off
    assert all(c.torque_on is False for c in backend.commands[k + 1:])  # and it stays off
    assert all(g is not GripperCommand.OPEN for c in backend.commands[k + 1:] for g in c.grippers)
    holding = [i for i, g in enumerate(grippers_at_request) if g is GripperState.HOLDING]
    assert len(holding) >= 3 and all(backend.grippers[i] is GripperState.HOLDING for i in holding)


def test_the_e_stop_command_holds_the_measured_joints_not_a_jump(model):
    """With torque off the position is moot, but it is finite and where the joints are: a servo that
    comes back on does not leap."""
    stop = StopRequests()
    ctrl, backend, worker, _ = make(model, steps=4, stop=stop)
    measured = []

    def on_cycle(k, state, cmd):
        if k == 60:
            stop.emergency_stop("button")
        if k == 61:
            measured.append(state.joint_pos_rad.copy())

    run(ctrl, backend, worker, on_cycle=on_cycle)
    first_off = backend.commands[61]
    assert first_off.torque_on is False
    np.testing.assert_allclose(first_off.joint_pos_rad, measured[0], atol=1e-12)


# ---------------------------------------------------------------------------------- a release called off
def test_a_release_called_off_closes_the_gripper_where_the_foot_is(model):
    """A controlled stop while the swing limb's gripper opens: the foot never left the rock, so its
    gripper closes again where it is, and the limb does not move toward the swing's end (a stride away)
    while it closes, or the hold is dragged along the rock."""
    stop = StopRequests()
    ctrl, backend, worker, _ = make(model, steps=2, planner=StridePlanner(DT), stop=stop)
    record = []

    def on_cycle(k, state, cmd):
        record.append((ctrl.phase, cmd.joint_pos_rad[3:6].copy()))
        if cmd.grippers[1] is GripperCommand.OPEN:  # lh told to open: call the release off
            stop.request_stop("SIGINT")

    run(ctrl, backend, worker, on_cycle=on_cycle)
    assert ctrl.phase is Phase.HOLD and ctrl.machine.hold_reason == "controlled stop (SIGINT); lh grasped"
    assert swings(ctrl) == []
    released = [q for ph, q in record if ph is Phase.RELEASE][-1]  # the relaxed limb as the gripper opened
    moved = max(np.abs(q - released).max() for ph, q in record if ph in (Phase.GRASP, Phase.HOLD))
    assert moved < 1e-3, f"the held lh limb moved {moved:.4f} rad while its gripper closed again"


# ---------------------------------------------------------------------------------- SIGTERM
class SignalAt:
    """Rides along as the walk's telemetry: records each cycle's phase, and sends this process
    ``signum`` after the first cycle of ``phase``."""

    def __init__(self, controller, signum: int, phase: Phase) -> None:
        self.controller, self.signum, self.phase = controller, signum, phase
        self.phases: list[Phase] = []
        self.sent_at: int | None = None

    def on_cycle(self, k, state, command) -> None:
        self.phases.append(self.controller.phase)
        if self.sent_at is None and self.controller.phase is self.phase:
            self.sent_at = k
            os.kill(os.getpid(), self.signum)

    def close(self) -> None:
        return None


def test_sigterm_mid_swing_finishes_the_step_grasps_and_holds(model):
    """A supervisor's `kill PID` during the first swing: run_walk's handlers turn it into a controlled
    stop; the swing is finished and its gripper grasps, the base does not move, the robot holds; the
    old handler is back once the walk returns."""
    from controller.runtime.params import controller_params

    cfg = fake_backend_config()
    before = signal.getsignal(signal.SIGTERM)
    backend = FakeBackend(controller_params(cfg, model, 4, rate_hz=RATE_HZ).init_joints_rad, DT)
    initial = StanceState(np.zeros(3), np.array([0, 0, 0, 1.0]), backend.joints.copy(), np.zeros((4, 3)))
    made: list[SignalAt] = []

    def watcher(controller, loop):
        made.append(SignalAt(controller, signal.SIGTERM, Phase.SWING))
        return made[0]

    result = run_walk(cfg, backend, initial, fake_planner_with_model, steps=4, rate_hz=RATE_HZ, paced=False,
                      max_s=20.0, progress=False, make_telemetry=watcher)
    w, ctrl = made[0], result.controller
    s = walk_summary(result, "fake")
    assert w.sent_at is not None, "the walk never swung"
    assert s["final_phase"] == "hold" and s["hold_reason"] == "controlled stop (SIGTERM); lh grasped"
    assert s["steps_completed"] == 0 and Phase.BASE_MOVE not in w.phases  # grasped, then held
    assert all(g is GripperState.HOLDING for g in backend.grippers)
    # the swing went on to its end after the signal: the stop did not freeze the foot in the air
    after = w.phases[w.sent_at + 1:]
    assert after[:after.index(Phase.GRASP)] == [Phase.SWING] * after.index(Phase.GRASP)
    causes = [(t.source, t.target, t.cause) for t in ctrl.machine.transitions]
    assert (Phase.SWING, Phase.GRASP, "lh swing finished") in causes
    assert result.loop.cycles < 20.0 * RATE_HZ  # it ended by holding, not by the cycle limit
    assert signal.getsignal(signal.SIGTERM) is before
