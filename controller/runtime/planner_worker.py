"""Plans the next step off the loop's deadline, in a worker that owns its own planner.

The loop asks for step k+1 when step k's base move starts and polls for it when it is needed; it never
waits (a late plan makes the robot hold its stance and say so). Against a lockstep simulator, where
time is virtual, ``deterministic=True`` makes a poll wait for the plan instead, so a run does not depend
on how fast this machine happened to plan, and replays bit for bit.

Two workers share one interface: :class:`PlannerWorker` (a thread: cheap to start, right for lockstep
runs) and :class:`ProcessPlannerWorker` (a process: for a loop paced to wall-clock, where a planning
thread would hold the interpreter lock through long C calls and make the loop wake late). Jobs are
small picklable objects that get the worker's own planner.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Callable, Hashable

import numpy as np

from controller.child_env import background, one_blas_thread
from controller.errors import AstroclimbError
from controller.planning.basemove import refit_base_move
from controller.planning.step import StanceState, StepPlan, StepPlanner


@dataclass(frozen=True)
class PlanOutcome:
    """A finished request: the plan, or the error that prevented it."""

    step: Hashable  # the request's key: a step number, or (kind, step) for other jobs
    plan: StepPlan | None
    error: str = ""
    wall_s: float = 0.0


@dataclass(frozen=True)
class PlanStep:
    """Job: plan the step that swings ``limb`` from ``start``."""

    start: StanceState
    limb: str

    def __call__(self, planner: StepPlanner) -> StepPlan:
        return planner.plan(self.start, self.limb)


@dataclass(frozen=True)
class RefitBaseMove:
    """Job: re-fit ``plan``'s base move to feet measured at ``feet_base_m`` (see planning.basemove)."""

    plan: StepPlan
    feet_base_m: np.ndarray
    margin_rad: float
    start_s: float = 0.0  # where along the base move the base is (a base move stopped by a lost grip)

    def __call__(self, planner: StepPlanner) -> StepPlan:
        return refit_base_move(planner.model, self.plan, self.feet_base_m, margin_rad=self.margin_rad,  # type: ignore[attr-defined]
                               start_s=self.start_s)


Job = Callable[[StepPlanner], StepPlan]


def _run_job(planner: StepPlanner, key: Hashable, job: Job) -> PlanOutcome:
    t0 = time.perf_counter()
    try:
        return PlanOutcome(key, job(planner), wall_s=time.perf_counter() - t0)
    except AstroclimbError as exc:
        return PlanOutcome(key, None, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001 - a planner bug must hold the robot, not kill the worker
        return PlanOutcome(key, None, f"planner crashed: {type(exc).__name__}: {exc}", time.perf_counter() - t0)


class _Outcomes:
    """Finished outcomes by key, with the waiting rule both workers share."""

    def __init__(self, deterministic: bool) -> None:
        self.deterministic = deterministic
        self._done: dict[Hashable, PlanOutcome] = {}
        self._cond = threading.Condition()
        self.alive = True
        self.planned_wall_s: list[float] = []

    def put(self, outcome: PlanOutcome) -> None:
        with self._cond:
            self._done[outcome.step] = outcome
            if isinstance(outcome.step, int):
                self.planned_wall_s.append(outcome.wall_s)
            self._cond.notify_all()

    def stop(self) -> None:
        with self._cond:
            self.alive = False
            self._cond.notify_all()

    def poll(self, key: Hashable) -> PlanOutcome | None:
        with self._cond:
            if self.deterministic:
                self._cond.wait_for(lambda: key in self._done or not self.alive)
            return self._done.get(key)

    def discard(self, key: Hashable) -> None:
        with self._cond:
            self._done.pop(key, None)


class _Worker:
    """The request side both workers share: jobs go into ``_requests``, outcomes come back in ``_out``."""

    _requests: "queue.Queue | mp.Queue"
    _out: _Outcomes

    @property
    def planned_wall_s(self) -> list[float]:
        return self._out.planned_wall_s

    def request(self, step: int, start: StanceState, limb: str) -> None:
        """Ask for the plan of ``step`` (swinging ``limb`` from ``start``); returns at once."""
        self.submit(step, PlanStep(start, limb))

    def submit(self, key: Hashable, job: Job) -> None:
        """Queue any planning job (it gets the worker's own planner); poll ``key`` for its outcome."""
        self._requests.put((key, job))

    def poll(self, key: Hashable) -> PlanOutcome | None:
        """The outcome for ``key`` if it is finished (waits for it only when deterministic)."""
        return self._out.poll(key)

    def discard(self, key: Hashable) -> None:
        self._out.discard(key)


class PlannerWorker(_Worker):
    """One background planning thread; requests are served in order."""

    def __init__(self, make_planner: Callable[[], StepPlanner], *, deterministic: bool = False) -> None:
        self._make = make_planner
        self.deterministic = deterministic
        self._requests: queue.Queue[tuple[Hashable, Job] | None] = queue.Queue()
        self._out = _Outcomes(deterministic)
        self._thread: threading.Thread | None = None
        self._startup_error = ""

    def start(self) -> None:
        ready = threading.Event()
        self._thread = threading.Thread(target=self._serve, args=(ready,), name="astroclimb-planner", daemon=True)
        self._thread.start()
        ready.wait()
        if self._startup_error:
            raise AstroclimbError(f"planner could not start: {self._startup_error}")

    def close(self) -> None:
        if self._thread is not None:
            self._requests.put(None)
            self._thread.join(timeout=5.0)
            self._thread = None
        self._out.stop()

    def _serve(self, ready: threading.Event) -> None:
        try:
            planner = self._make()
        except Exception as exc:  # noqa: BLE001 - reported to the caller of start()
            self._startup_error = f"{type(exc).__name__}: {exc}"
            ready.set()
            self._out.stop()
            return
        ready.set()
        while True:
            item = self._requests.get()
            if item is None:
                return
            self._out.put(_run_job(planner, *item))


def _process_main(make_planner: Callable[[], StepPlanner], requests: mp.Queue, results: mp.Queue,
                  niceness: int = 10) -> None:
    """The planning process: build the planner once, then serve jobs until told to stop.

    It runs below the loop's priority (``niceness``): planning is background work, and on a machine
    with few cores the loop must win the CPU whenever both want it.
    """
    background(niceness)
    try:
        planner = make_planner()
    except Exception as exc:  # noqa: BLE001 - reported to the parent's start()
        results.put(("startup", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"))
        return
    results.put(("startup", ""))
    while True:
        item = requests.get()
        if item is None:
            return
        results.put(("outcome", _run_job(planner, *item)))


class ProcessPlannerWorker(_Worker):
    """The same worker in its own process: planning never competes with the loop for the interpreter.

    ``make_planner`` and the jobs must be picklable (a module-level class or function, not a closure).
    """

    def __init__(self, make_planner: Callable[[], StepPlanner], *, deterministic: bool = False,
                 start_method: str = "spawn") -> None:
        self._make = make_planner
        self.deterministic = deterministic
        self._ctx = mp.get_context(start_method)
        self._requests: mp.Queue = self._ctx.Queue()
        self._results: mp.Queue = self._ctx.Queue()
        self._out = _Outcomes(deterministic)
        self._proc: mp.process.BaseProcess | None = None
        self._receiver: threading.Thread | None = None

    def start(self, timeout_s: float = 120.0) -> None:
        self._proc = self._ctx.Process(target=_process_main, args=(self._make, self._requests, self._results),
                                       name="astroclimb-planner", daemon=True)
        with one_blas_thread():
            self._proc.start()
        deadline = time.monotonic() + timeout_s
        while True:  # wait for its word, but notice at once if it died instead
            try:
                kind, error = self._results.get(timeout=0.2)
                break
            except queue.Empty:
                if not self._proc.is_alive():
                    code = self._proc.exitcode
                    self.close()
                    raise AstroclimbError(f"planner process died while starting (exit code {code})") from None
                if time.monotonic() > deadline:
                    self.close()
                    raise AstroclimbError(f"planner process did not start within {timeout_s:.0f} s") from None
        if error:
            self.close()
            raise AstroclimbError(f"planner could not start: {error}")
        self._receiver = threading.Thread(target=self._receive, name="astroclimb-planner-results", daemon=True)
        self._receiver.start()

    def _receive(self) -> None:
        while True:
            try:
                item = self._results.get(timeout=0.5)
            except queue.Empty:
                if self._proc is None or not self._proc.is_alive():
                    break
                continue
            except (EOFError, OSError):
                break
            if item is None:
                break
            self._out.put(item[1])
        self._out.stop()

    def close(self) -> None:
        if self._proc is not None:
            self._requests.put(None)
            self._proc.join(timeout=5.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=2.0)
            self._proc = None
        if self._receiver is not None:
            self._results.put(None)
            self._receiver.join(timeout=2.0)
            self._receiver = None
        self._out.stop()
