"""The loop's side of telemetry: a preallocated ring of float rows and a bounded event queue.

One producer (the control loop) and one consumer (the telemetry thread). The producer writes row
``write % capacity`` and then advances ``write``; the consumer copies rows ``[read, write)`` and then
advances ``read``. Each index is written by one side only, and a Python int assignment is atomic under
the GIL, so neither side ever takes a lock or waits. When the ring is full (the consumer is behind) the
producer drops the *newest* row and counts it: the control cycle itself is never delayed.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np


class TelemetryRing:
    """``capacity`` rows of ``width`` float64 values, filled by the loop, drained in batches."""

    def __init__(self, capacity: int, width: int) -> None:
        if capacity < 2 or width < 1:
            raise ValueError(f"ring needs capacity >= 2 and width >= 1, got {capacity} x {width}")
        self.capacity = int(capacity)
        self.width = int(width)
        self.rows = np.full((self.capacity, self.width), np.nan)
        self.write = 0  # rows ever committed (producer only)
        self.read = 0  # rows ever drained (consumer only)
        self.dropped = 0  # rows refused because the ring was full (producer only)

    def slot(self) -> np.ndarray | None:
        """The row to fill next, or None (and one more drop counted) when the ring is full."""
        if self.write - self.read >= self.capacity:
            self.dropped += 1
            return None
        return self.rows[self.write % self.capacity]

    def commit(self) -> None:
        """Publish the row handed out by :meth:`slot`."""
        self.write += 1

    @property
    def pending(self) -> int:
        return self.write - self.read

    def drain(self, out: np.ndarray, max_rows: int | None = None) -> int:
        """Copy up to ``max_rows`` pending rows into ``out`` (n, width), oldest first; returns n."""
        end = self.write  # read once: rows committed after this stay for the next drain
        n = min(end - self.read, len(out), max_rows if max_rows is not None else len(out))
        if n <= 0:
            return 0
        start = self.read % self.capacity
        first = min(n, self.capacity - start)
        out[:first] = self.rows[start:start + first]
        if n > first:
            out[first:n] = self.rows[:n - first]
        self.read += n
        return n


@dataclass(frozen=True)
class Event:
    """Something that happened at a cycle and is logged as text or a marker (rare, not per cycle)."""

    tick: int
    t_s: float
    kind: str  # "transition", "monitor", "fault", "plan", "plan_error", "detachment"
    payload: Any


class EventQueue:
    """Bounded FIFO of :class:`Event`; when full, new events are dropped and counted."""

    def __init__(self, capacity: int = 1024) -> None:
        self.capacity = capacity
        self._q: deque[Event] = deque()
        self.dropped = 0

    def put(self, event: Event) -> None:
        if len(self._q) >= self.capacity:
            self.dropped += 1
            return
        self._q.append(event)

    def take_until(self, tick: int) -> list[Event]:
        """Pop every event at or before ``tick`` (deque append/popleft are thread-safe)."""
        out: list[Event] = []
        q = self._q
        while q and q[0].tick <= tick:
            out.append(q.popleft())
        return out

    def __len__(self) -> int:
        return len(self._q)
