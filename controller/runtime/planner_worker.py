"""Plans the next step off the loop's deadline, in a worker thread that owns its own planner.

The loop asks for step k+1 when step k starts and polls for it when it is needed; it never waits
(a late plan makes the robot hold its stance and say so). Against a lockstep simulator, where time is
virtual, ``deterministic=True`` makes a poll wait for the plan instead, so a run does not depend on how
fast this machine happened to plan, and replays bit for bit.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass
from typing import Callable, Hashable

from controller.errors import AstroclimbError
from controller.planning.step import StanceState, StepPlan, StepPlanner


@dataclass(frozen=True)
class PlanOutcome:
    """A finished request: the plan, or the error that prevented it."""

    step: Hashable  # the request's key: a step number, or (kind, step) for other jobs
    plan: StepPlan | None
    error: str = ""
    wall_s: float = 0.0


class PlannerWorker:
    """One background planning thread; requests are served in order."""

    def __init__(self, make_planner: Callable[[], StepPlanner], *, deterministic: bool = False) -> None:
        self._make = make_planner
        self.deterministic = deterministic
        self._requests: queue.Queue[tuple[Hashable, Callable[[StepPlanner], StepPlan]] | None] = queue.Queue()
        self._done: dict[Hashable, PlanOutcome] = {}
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._startup_error = ""
        self.planned_wall_s: list[float] = []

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

    def request(self, step: int, start: StanceState, limb: str) -> None:
        """Ask for the plan of ``step`` (swinging ``limb`` from ``start``); returns at once."""
        self.submit(step, lambda planner: planner.plan(start, limb))

    def submit(self, key: Hashable, job: Callable[[StepPlanner], StepPlan]) -> None:
        """Queue any planning job (it gets the worker's own planner); poll ``key`` for its outcome."""
        self._requests.put((key, job))

    def poll(self, step: Hashable) -> PlanOutcome | None:
        """The outcome for ``step`` if it is finished (waits for it only when deterministic)."""
        with self._cond:
            if self.deterministic:
                self._cond.wait_for(lambda: step in self._done or self._thread is None)
            return self._done.get(step)

    def discard(self, step: Hashable) -> None:
        with self._cond:
            self._done.pop(step, None)

    def _serve(self, ready: threading.Event) -> None:
        try:
            planner = self._make()
        except Exception as exc:  # noqa: BLE001 - reported to the caller of start()
            self._startup_error = f"{type(exc).__name__}: {exc}"
            ready.set()
            return
        ready.set()
        while True:
            item = self._requests.get()
            if item is None:
                return
            step, job = item
            t0 = time.perf_counter()
            try:
                outcome = PlanOutcome(step, job(planner), wall_s=time.perf_counter() - t0)
            except AstroclimbError as exc:
                outcome = PlanOutcome(step, None, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0)
            except Exception as exc:  # noqa: BLE001 - a planner bug must hold the robot, not kill the thread
                outcome = PlanOutcome(step, None, f"planner crashed: {type(exc).__name__}: {exc}",
                                      time.perf_counter() - t0)
            with self._cond:
                self._done[step] = outcome
                if isinstance(step, int):
                    self.planned_wall_s.append(outcome.wall_s)
                self._cond.notify_all()
