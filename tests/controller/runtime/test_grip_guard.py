"""The hold-force guard in the loop: a pull near the holding force pauses the motion (the trajectory's
clock slows to a stop within ``[monitor] clock_ramp_s``), the pause lifts when the pull falls, and a
pause that lasts holds the robot."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from controller.backend import GripperState, RobotState
from controller.config import load_config
from controller.planning.step import StanceState
from controller.robot.model import RobotModel
from controller.runtime.controller import Controller
from controller.runtime.gait import Phase
from controller.runtime.grip import GripParams
from controller.runtime.loop import FixedRateLoop
from controller.runtime.params import controller_params
from controller.runtime.planner_worker import PlannerWorker

from .fakes import FakeBackend, FakePlanner

RATE_HZ = 200.0
DT = 1.0 / RATE_HZ


class PulledBackend(FakeBackend):
    """The fake robot, with rf pulled straight away from the surface (0.8 N) from ``t0`` to ``t1``: the
    joint efforts its servos would report holding that (tau = J^T f, Pinocchio's Jacobian)."""

    def __init__(self, *a, model: RobotModel, t0: float, t1: float, **kw) -> None:
        super().__init__(*a, **kw)
        self.model, self.t0, self.t1 = model, t0, t1

    def read(self) -> RobotState:
        s = super().read()
        if not self.t0 <= s.t_s < self.t1:
            return s
        J = self.model.dynamics(self.model.configuration(s.joint_pos_rad)).J_m
        tau = np.zeros(12)
        tau[9:12] = J[3].T @ np.array([0.0, 0.0, 0.8])
        return dataclasses.replace(s, joint_effort_nm=tau)


def walk(t0: float, t1: float, pause_max_s: float):
    model = RobotModel()
    params = controller_params(load_config(), model, 1, rate_hz=RATE_HZ)
    params = dataclasses.replace(params, grip=GripParams(check_holds=False, suspect_s=math.inf, filter_hz=200.0,
                                                         pause_max_s=pause_max_s, hold_s=0.1))
    backend = PulledBackend(params.init_joints_rad, DT, model=model, t0=t0, t1=t1)
    worker = PlannerWorker(lambda: FakePlanner(DT, swing_s=1.0, base_move_s=1.0, model=model), deterministic=True)
    worker.start()
    initial = StanceState(np.zeros(3), np.array([0, 0, 0, 1.0]), params.init_joints_rad.copy(), np.zeros((4, 3)))
    ctrl = Controller(params, worker, initial, model=model)
    taus = []
    try:
        FixedRateLoop(RATE_HZ, paced=False).run(
            backend, ctrl, max_cycles=int(8.0 * RATE_HZ),
            on_cycle=lambda k, st, cmd: taus.append((st.t_s, ctrl.phase, ctrl.tau_s)))
    finally:
        worker.close()
    return ctrl, taus


def test_a_pull_past_the_stop_level_pauses_the_swing_until_it_falls():
    ctrl, taus = walk(t0=0.5, t1=1.0, pause_max_s=3.0)
    stops = [e for e in ctrl.grip.events if e.level.name == "STOP"]
    assert stops and stops[0].limb == "rf" and 0.72 <= stops[0].pull_n <= 0.8 + 1e-6  # past 0.8 x 0.9 N
    ramp_s = ctrl.p.clock_ramp_s
    assert ramp_s == load_config().monitor.clock_ramp_s > 0
    # the clock slows to rest within the ramp (its steps never grow: no jolt), then stands still
    slowing = [tau for t, ph, tau in taus if stops[0].t_s <= t <= stops[0].t_s + ramp_s + DT and ph is Phase.SWING]
    assert np.all(np.diff(np.diff(slowing)) <= 1e-12) and slowing[1] > slowing[0]
    still = [tau for t, ph, tau in taus if stops[0].t_s + ramp_s + DT < t < 1.0 and ph is Phase.SWING]
    assert len(still) > 10 and max(still) - min(still) < 1e-9
    assert ctrl.phase is Phase.DONE  # it lifted and the step finished
    assert ctrl.grip.losses == []


def test_a_pause_longer_than_pause_max_s_holds():
    ctrl, _ = walk(t0=0.5, t1=99.0, pause_max_s=0.5)
    assert ctrl.phase is Phase.HOLD
    assert ctrl.machine.hold_reason.startswith("hold-force guard: paused") and "rf pulled 0.8" in ctrl.machine.hold_reason
    assert all(g is GripperState.HOLDING for g in ctrl._grippers_now)
