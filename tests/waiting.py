"""The suite's one way to wait for something that happens in another thread or process.

A test never judges speed: it waits for a condition, and fails only when the condition has not come
about within a hang guard, a bound far beyond any healthy run (a loaded 2-core host included), named as
such in the failure."""

from __future__ import annotations

import time
from typing import Callable

HANG_GUARD_S = 60.0  # a wait this long fails only when something hangs; it never judges speed


def wait_for(condition: Callable[[], object], what: str, *, poll_s: float = 0.01,
             guard_s: float = HANG_GUARD_S) -> None:
    """Poll ``condition`` until it holds; fail, naming ``what``, if it does not within the hang guard."""
    deadline = time.monotonic() + guard_s
    while not condition():
        assert time.monotonic() < deadline, f"hang guard: {what} not within {guard_s:g} s"
        time.sleep(poll_s)
