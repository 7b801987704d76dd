"""The environment a helper process (planner, telemetry) is started with, and how it yields the CPU."""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Iterator

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """While a child is started: one BLAS/OpenMP thread in it (its small matrices gain nothing from more,
    and a second thread would take the core the control loop runs on); the parent's values come back."""
    saved = {k: os.environ.get(k) for k in THREAD_VARS}
    os.environ.update({k: "1" for k in THREAD_VARS})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


TIME_SHARED_VAR = "ASTROCLIMB_HELPERS_TIME_SHARED"
"""Set to 1, helper processes stay time-shared at the parent's priority (:func:`background` does
nothing). The test suite sets it: on a host whose every core is busy (CI beside other jobs, the suite
run with CPU hogs) a SCHED_IDLE process gets no CPU at all, and a test of what telemetry records would
fail for that, not for what it checks. A robot keeps the default: its helpers below its loop."""


def background(niceness: int, idle: bool = False) -> None:
    """Put the calling process below the control loop: ``niceness``, and with ``idle`` Linux's SCHED_IDLE
    (it runs only on a core nothing else wants, and a waking loop preempts it at once; the threads it
    starts later inherit both). Refusals are ignored: the process then just competes at its nice level.
    With ``ASTROCLIMB_HELPERS_TIME_SHARED=1`` in the environment it does nothing (:data:`TIME_SHARED_VAR`)."""
    if os.environ.get(TIME_SHARED_VAR) == "1":
        return
    try:
        os.nice(niceness)
    except OSError:
        pass
    if idle and hasattr(os, "SCHED_IDLE"):
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        except OSError:
            pass
