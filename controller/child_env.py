"""The environment a helper process (planner, telemetry) is started with."""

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
