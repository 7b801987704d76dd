"""Controller.update(state) -> Command: gait + plans + smoothing + monitor + safety, once per cycle.

The controller is backend-agnostic: it sees only `RobotState` and produces only `Command`. Plans are
made ahead by a `PlannerWorker`; the controller samples them, passes the setpoint through Ruckig, then
through the command guard (limits, rate limit, NaN), so what reaches the motors is always jerk-limited,
inside the limits, and finite.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from controller.backend import Command, GripperCommand, GripperState, RobotState
from controller.planning.geometry import quat_to_rot
from controller.planning.step import StanceState, StepPlan, Trajectory
from controller.robot.model import RobotModel
from controller.runtime.gait import GaitInputs, GaitStateMachine, GaitTimeouts, Phase, TERMINAL
from controller.runtime.monitor import MonitorLimits, Reaction, ReactionMonitor
from controller.runtime.planner_worker import PlannerWorker, ProcessPlannerWorker, RefitBaseMove
from controller.runtime.safety import CommandGuard, ReadWatchdog, SafetyLimits, StopRequests
from controller.runtime.smoothing import JointSmoother, SmoothingError, SmoothingLimits


@dataclass(frozen=True)
class ControllerParams:
    """Everything the controller needs, already validated (built from the config by the CLI)."""

    period_s: float
    limbs: tuple[str, ...]
    order: tuple[str, ...]
    steps_total: int
    lower_rad: np.ndarray  # joint limits shrunk by the margin
    upper_rad: np.ndarray
    smoothing: SmoothingLimits
    monitor: MonitorLimits
    slow_factor: float
    timeouts: GaitTimeouts
    max_step_rad: float
    max_missed_reads: int
    init_joints_rad: np.ndarray  # stance INIT reaches when the robot does not already hold
    limit_margin_rad: float = 0.0  # the planners' joint-limit margin (re-fits use it too)
    grasp_probe_m: float = 0.0  # each grasp retry lowers the swing foot this much (world down) ...
    probe_contact_n: float = 0.1  # ... unless its servos already push on something this hard
    init_tolerance_rad: float = 0.01
    settle_s: float = 0.5  # time a terminal phase is held before the run counts as finished


class Controller:
    """One robot, one gait: call :meth:`update` once per control period."""

    def __init__(self, params: ControllerParams, worker: PlannerWorker | ProcessPlannerWorker, initial: StanceState,
                 stop: StopRequests | None = None, model: RobotModel | None = None) -> None:
        self.p = params
        self.model = model  # for re-fitting the base move to the measured feet; None: follow the plan as is
        self.worker = worker
        self.initial = initial
        self.stop = stop or StopRequests()
        n = len(params.lower_rad)
        self.machine = GaitStateMachine(params.order, params.limbs, params.steps_total, params.timeouts)
        self.smoother = JointSmoother(n, params.period_s, params.smoothing)
        self.guard = CommandGuard(SafetyLimits(params.lower_rad, params.upper_rad, params.max_step_rad,
                                               params.max_missed_reads))
        self.watchdog = ReadWatchdog(params.max_missed_reads)
        self.monitor = ReactionMonitor(params.monitor, params.period_s)
        self.plan: StepPlan | None = None  # the step being executed
        self.next_plan: StepPlan | None = None
        self.plan_errors: list[str] = []
        self.tau_s = 0.0  # time along the current trajectory (slows with the monitor)
        self.wait_s = 0.0  # this cycle's time spent waiting for a plan (deterministic runs only)
        self.time_scale = 1.0
        self.t_s = 0.0
        self.cycles = 0
        self._target = np.zeros(n)
        self._target_vel = np.zeros(n)
        self._target_acc = np.zeros(n)
        self._started = False
        self._init_closed = False
        self._measured: np.ndarray | None = None
        self._relaxed = np.zeros(n)  # RELEASE: where the swing limb was relaxed (held until the swing)
        self._relaxed_set = False
        self._swing_offset = np.zeros(n)  # SWING: relaxed - planned start, faded out over the swing
        self._refit: StepPlan | None = None  # GRASP: the base move fitted to the measured feet
        self._refit_asked = False
        self._probe_for = 0
        self._probe_depth = 0
        self._probe_joints = np.zeros(3)
        self._effort: np.ndarray | None = None
        self._grippers_out = [GripperCommand.KEEP] * len(params.limbs)
        self._inputs = GaitInputs(t_s=0.0, grippers=())

    # ------------------------------------------------------------------ the cycle
    @property
    def phase(self) -> Phase:
        return self.machine.phase

    @property
    def finished(self) -> bool:
        m = self.machine
        return m.phase in TERMINAL and self.t_s - m.since_s >= self.p.settle_s

    def update(self, state: RobotState) -> Command:
        t = state.t_s
        dt = self.p.period_s
        self.t_s = t
        self.cycles += 1
        self.wait_s = 0.0
        if not self._started:
            self._start(state)
        tripped = self.watchdog.update(state)
        fatal = next((f"{f.device}: {f.kind}: {f.message}" for f in state.faults if f.fatal), "")
        level = self.monitor.update(t, state.imu) if state.valid else self.monitor.level
        self.time_scale = self.p.slow_factor if level >= Reaction.SLOW else 1.0
        self._fetch_next_plan()
        phase = self.machine.phase
        if phase in (Phase.SWING, Phase.BASE_MOVE):
            self.tau_s += dt * self.time_scale
        traj = self._trajectory(phase)
        inputs = self._inputs  # one record, refilled every cycle (the loop allocates little)
        inputs.t_s = t
        inputs.grippers = state.grippers
        inputs.init_reached = self._init_reached(state) if phase is Phase.INIT else False
        inputs.plan_ready = self.next_plan is not None
        inputs.trajectory_done = traj is not None and self.tau_s >= traj.duration_s - 1e-9
        inputs.base_move_ready = self._base_move_ready(state) if phase is Phase.GRASP else True
        inputs.estop = self.stop.emergency.is_set()
        inputs.fatal_fault = fatal
        inputs.watchdog_tripped = tripped
        inputs.stop_requested = self.stop.reason if self.stop.controlled.is_set() else ""
        inputs.monitor_stop = level >= Reaction.STOP
        if phase is Phase.WAIT and self.plan_errors and self.next_plan is None:
            self.machine.go(t, Phase.HOLD, f"no plan for step {self.machine.step}: {self.plan_errors[-1]}")
        new_phase = self.machine.tick(inputs)
        if new_phase is not phase:
            self._enter(new_phase, phase, state)
            new_phase = self.machine.phase
        self._grippers_out[:] = self.machine.gripper_commands
        if new_phase is Phase.INIT and inputs.init_reached and not self._init_closed:
            self._init_closed = True
            for i, s in enumerate(state.grippers):
                if s is not GripperState.HOLDING:
                    self._grippers_out[i] = GripperCommand.CLOSE
        self._measured = state.joint_pos_rad if state.valid else None
        self._effort = state.joint_effort_nm if state.valid else None
        self._set_target(new_phase)
        if new_phase is Phase.ESTOP:
            self.smoother.reset(state.joint_pos_rad)
            self.guard.reset(state.joint_pos_rad)
            return Command(self.guard.last_rad.copy(), None, tuple(self._grippers_out), torque_on=False)
        try:
            smoothed = self.smoother.update(self._target, self._target_vel, self._target_acc)
        except SmoothingError as exc:
            self.machine.go(t, Phase.HOLD, f"smoothing failed: {exc}")
            self.smoother.reset(self.guard.last_rad)
            smoothed = self.smoother.position_rad
        joints = self.guard.safe(smoothed)
        return Command(joints.copy(), self.smoother.velocity_rad_s.copy(), tuple(self._grippers_out))

    # ------------------------------------------------------------------ helpers
    def _start(self, state: RobotState) -> None:
        self._started = True
        measured = np.asarray(state.joint_pos_rad, dtype=float)
        self.smoother.reset(measured)
        self.guard.reset(measured)
        holding = all(s is GripperState.HOLDING for s in state.grippers)
        # a robot that already holds keeps its stance: moving the joints would drag the feet
        self._init_target = measured.copy() if holding else np.asarray(self.p.init_joints_rad, dtype=float)
        self._target[:] = np.clip(self._init_target, self.p.lower_rad, self.p.upper_rad)
        if self.p.steps_total > 0:
            self.worker.request(0, self.initial, self.machine.limb)

    def _init_reached(self, state: RobotState) -> bool:
        return bool(np.max(np.abs(self.smoother.position_rad - self._target)) < self.p.init_tolerance_rad
                    and np.max(np.abs(self.smoother.velocity_rad_s)) < 1e-3)

    def _fetch_next_plan(self) -> None:
        if self.next_plan is not None or self.machine.phase in TERMINAL:
            return
        step = self.machine.step if self.machine.phase in (Phase.INIT, Phase.WAIT) else self.machine.step + 1
        if step >= self.p.steps_total:
            return
        if self.machine.phase not in (Phase.INIT, Phase.WAIT, Phase.BASE_MOVE):
            return  # the next plan is only needed at the end of the base move; don't block earlier
        t0 = time.perf_counter()
        outcome = self.worker.poll(step)
        self.wait_s += time.perf_counter() - t0 if self.worker.deterministic else 0.0
        if outcome is None:
            return
        self.worker.discard(step)
        if outcome.plan is None:
            self.plan_errors.append(outcome.error)
        else:
            self.next_plan = outcome.plan

    def _trajectory(self, phase: Phase) -> Trajectory | None:
        if self.plan is None:
            return None
        if phase is Phase.SWING:
            return self.plan.swing
        if phase is Phase.BASE_MOVE:
            return self.plan.base_move
        return None

    def _enter(self, new: Phase, old: Phase, state: RobotState) -> None:
        if new is Phase.RELEASE:
            self._relaxed[:] = 0.0
            self._relaxed_set = False
        if new is Phase.RELEASE and self.next_plan is not None:
            self.plan, self.next_plan = self.next_plan, None
        if new is Phase.BASE_MOVE and self.plan is not None:
            if self._refit is not None:
                self.plan = self._refit
            self._refit = None
            self._refit_asked = False
            # the next step starts where this one really ends: plan it now, from the fitted base move
            nxt = self.machine.step + 1
            if nxt < self.p.steps_total:
                self.worker.request(nxt, self.plan.end, self.p.order[nxt % len(self.p.order)])
        if new is Phase.SWING and self.plan is not None:
            # start the swing from where the limb really is, not with a jump to the plan's first sample
            self._swing_offset[:] = 0.0
            i = self.machine.limb_index
            sl = slice(3 * i, 3 * i + 3)
            self._swing_offset[sl] = self._relaxed[sl] - self.plan.swing.joints_rad[0, sl]
        if new is Phase.GRASP:
            self._probe_for = 0
            self._probe_depth = 0
        if new in (Phase.SWING, Phase.BASE_MOVE):
            self.tau_s = 0.0
        if new in TERMINAL or new is Phase.WAIT:
            # freeze where the smoothed command is: Ruckig brings the joints to rest, jerk-limited
            self._target[:] = self.smoother.position_rad

    def _probe(self, attempt: int) -> np.ndarray:
        """The swing limb's joints with its foot lowered for grasp retry ``attempt``.

        A palm that closed on nothing usually hovers a millimetre or two above the ground (its contact
        model is a sphere, the tibia is not quite vertical, the ground is triangles): lower it one probe
        step, then close again. Force-guarded: where the limb's servos already push on something (foot
        force from the joint efforts, F = J^-T tau, above ``probe_contact_n``) the foot goes no lower —
        pressing a resting palm into the rock would pull the other grippers off. Computed once per
        retry, never per cycle.
        """
        if self._probe_for != attempt:
            i = self.machine.limb_index
            limb = self.p.limbs[i]
            sl = slice(3 * i, 3 * i + 3)
            if self._measured is not None and not self._foot_loaded(i):
                self._probe_depth += 1
            joints = self.plan.swing.joints_rad[-1]
            R = quat_to_rot(self.plan.swing.base_quat_xyzw[-1])
            down_world = np.array([0.0, 0.0, -self._probe_depth * self.p.grasp_probe_m])
            foot = self.model.limb_fk(limb, joints[sl]) + R.T @ down_world
            self._probe_joints = self.model.limb_ik(limb, foot, margin_rad=self.p.limit_margin_rad, nearest=True)
            self._probe_for = attempt
        return self._probe_joints

    def _foot_loaded(self, i: int) -> bool:
        """Whether limb ``i``'s servos push its foot against something (|F| > probe_contact_n)."""
        effort = self._effort
        if effort is None or not np.all(np.isfinite(effort)):
            return True  # unknown: assume the worst and do not press further
        q = self.model.configuration(self._measured)
        J = self.model.dynamics(q).J_m[i]
        try:
            force = np.linalg.solve(J.T, effort[3 * i:3 * i + 3])
        except np.linalg.LinAlgError:
            return True
        return bool(np.linalg.norm(force) > self.p.probe_contact_n)

    def _base_move_ready(self, state: RobotState) -> bool:
        """GRASP: once the foot holds, fit the base move to the feet as measured (in the worker, off the
        deadline); the base move may start when that fit is back."""
        if self.model is None or self.plan is None:
            return True
        if self._refit is not None:
            return True
        key = ("refit", self.machine.step)
        if not self._refit_asked:
            if state.grippers[self.machine.limb_index] is not GripperState.HOLDING:
                return False
            feet = self.model.feet_in_base(state.joint_pos_rad)  # FK: ~15 us, fine in the loop
            self.worker.submit(key, RefitBaseMove(self.plan, feet, self.p.limit_margin_rad))
            self._refit_asked = True
        outcome = self.worker.poll(key)
        if outcome is None:
            return False
        self.worker.discard(key)
        if outcome.plan is None:
            self.machine.go(state.t_s, Phase.HOLD, f"base move after the grasp: {outcome.error}")
            return False
        self._refit = outcome.plan
        return True

    def _add_swing_offset(self, duration_s: float) -> None:
        """Fade the start offset out over the swing (quintic: no velocity or acceleration steps)."""
        if not np.any(self._swing_offset):
            return
        u = min(max(self.tau_s / duration_s, 0.0), 1.0)
        keep = 1.0 - u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
        dkeep = -30.0 * u * u * (1.0 - u) ** 2 / duration_s
        ddkeep = -60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / duration_s ** 2
        self._target += keep * self._swing_offset
        self._target_vel += dkeep * self._swing_offset
        self._target_acc += ddkeep * self._swing_offset

    def _set_target(self, phase: Phase) -> None:
        traj = self._trajectory(phase)
        if traj is not None:
            traj.sample_into(min(self.tau_s, traj.duration_s), self._target, self._target_vel, self._target_acc)
            if phase is Phase.SWING:
                self._add_swing_offset(traj.duration_s)
            self._target_vel *= self.time_scale
            self._target_acc *= self.time_scale * self.time_scale
            if self.tau_s >= traj.duration_s:
                self._target_vel[:] = 0.0
                self._target_acc[:] = 0.0
            return
        self._target_vel[:] = 0.0
        self._target_acc[:] = 0.0
        if phase is Phase.INIT:
            return
        if phase is Phase.GRASP and self.plan is not None:
            self._target[:] = self.plan.swing.joints_rad[-1]
            attempt = self.machine.grasp_attempt
            if attempt and self.model is not None and self.p.grasp_probe_m > 0.0:
                self._target[3 * self.machine.limb_index:3 * self.machine.limb_index + 3] = self._probe(attempt)
        elif phase is Phase.RELEASE and self.plan is not None:
            self._target[:] = self.plan.swing.joints_rad[0]
            i = self.machine.limb_index
            sl = slice(3 * i, 3 * i + 3)
            if self.machine.unloading and self._measured is not None:
                # relax the swing limb where it stands: its servo stops pushing, so the hold it is about
                # to let go of carries nothing and the release does not jolt the other grippers
                self._relaxed[sl] = self._measured[sl]
                self._relaxed_set = True
            elif not self._relaxed_set:  # no unload phase (unload_s = 0): start from the plan
                self._relaxed[sl] = self._target[sl]
                self._relaxed_set = True
            self._target[sl] = self._relaxed[sl]
