"""The loop's side of telemetry: a ring of float rows in shared memory, and a bounded event queue.

One producer (the control loop, in the controller's process) and one consumer (the telemetry process).
The block starts with a header of int64 counters, each written by one side only: the producer's
``head`` (rows ever committed) and ``refused`` (rows dropped because the ring was full) on one cache
line, the consumer's ``tail`` (rows ever drained) and its report counters on the next; the rows follow.

Commit order: the producer fills row ``head % capacity`` and only then stores ``head + 1``; the consumer
loads ``head``, copies rows ``[tail, head)`` and only then stores the new ``tail``. A row is therefore
never read while it is written, and never overwritten before it was copied. This relies on the CPU
keeping stores in order and loads in order, as x86-64 does (TSO); each counter is one aligned 8-byte
store. Neither side takes a lock or waits: when the ring is full the producer drops the *newest* row
and counts it, so the control cycle is never delayed.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any

import numpy as np

HEAD, REFUSED = 0, 1  # producer's cache line (int64 slots 0..7)
TAIL = 8  # consumer's cache line (slots 8..15); slots 9.. are the consumer's report counters
REPORT = slice(9, 16)
_HEADER_SLOTS = 16  # 128 bytes: two cache lines, the rows start aligned after them


class TelemetryRing:
    """``capacity`` rows of ``width`` float64 values in shared memory, filled by the loop, drained in batches.

    ``TelemetryRing(capacity, width)`` creates the block (and unlinks it on :meth:`close`); :meth:`attach`
    opens it by :attr:`name` in another process. Either side may produce (:meth:`slot`, :meth:`commit`)
    or consume (:meth:`drain`), as long as each role has one user: here the creator is the loop's
    process (producer) and the telemetry process attaches (consumer).
    """

    def __init__(self, capacity: int, width: int, *, name: str | None = None) -> None:
        if capacity < 2 or width < 1:
            raise ValueError(f"ring needs capacity >= 2 and width >= 1, got {capacity} x {width}")
        self.capacity = int(capacity)
        self.width = int(width)
        size = 8 * (_HEADER_SLOTS + self.capacity * self.width)
        self._owner = name is None
        self._shm = shared_memory.SharedMemory(name=name, create=self._owner, size=size if self._owner else 0)
        self.name = self._shm.name
        self._hdr = np.ndarray((_HEADER_SLOTS,), dtype=np.int64, buffer=self._shm.buf)
        self.rows = np.ndarray((self.capacity, self.width), dtype=np.float64, buffer=self._shm.buf,
                               offset=8 * _HEADER_SLOTS)
        if self._owner:
            self._hdr[:] = 0
            self.rows[:] = np.nan
        # each role's own counters (the hook reads these, not shared memory), stored into the header
        self._write = int(self._hdr[HEAD])
        self._refused = int(self._hdr[REFUSED])
        self._tail_seen = int(self._hdr[TAIL])  # producer: the consumer's tail when last looked at
        self._read = int(self._hdr[TAIL])  # consumer
        self._closed = False

    @classmethod
    def attach(cls, name: str, capacity: int, width: int) -> "TelemetryRing":
        """The consumer's view of the ring the producer created under ``name``."""
        return cls(capacity, width, name=name)

    # ------------------------------------------------------------------ producer (the loop thread)
    def slot(self) -> np.ndarray | None:
        """The row to fill next, or None (and one more drop counted) when the ring is full."""
        w = self._write
        if w - self._tail_seen >= self.capacity:
            if self._closed:
                return None
            self._tail_seen = int(self._hdr[TAIL])
            if w - self._tail_seen >= self.capacity:
                self._refused += 1
                self._hdr[REFUSED] = self._refused
                return None
        return self.rows[w % self.capacity]

    def commit(self) -> None:
        """Publish the row handed out by :meth:`slot` (after it was filled)."""
        self._write += 1
        self._hdr[HEAD] = self._write

    @property
    def write(self) -> int:
        """Rows ever committed."""
        return int(self._hdr[HEAD])

    @property
    def dropped(self) -> int:
        """Rows refused because the ring was full."""
        return int(self._hdr[REFUSED])

    @property
    def read(self) -> int:
        """Rows ever drained."""
        return int(self._hdr[TAIL])

    @property
    def pending(self) -> int:
        return self.write - self.read

    # ------------------------------------------------------------------ consumer (the telemetry process)
    def drain(self, out: np.ndarray, max_rows: int | None = None, upto: int | None = None) -> int:
        """Copy up to ``max_rows`` pending rows into ``out`` (n, width), oldest first; returns n.

        With ``upto``, rows at or beyond that commit count stay in the ring (the consumer knows their
        events are not all there yet).
        """
        end = int(self._hdr[HEAD])  # load once: rows committed after this stay for the next drain
        if upto is not None:
            end = min(end, upto)
        n = min(end - self._read, len(out), max_rows if max_rows is not None else len(out))
        if n <= 0:
            return 0
        start = self._read % self.capacity
        first = min(n, self.capacity - start)
        out[:first] = self.rows[start:start + first]
        if n > first:
            out[first:n] = self.rows[:n - first]
        self._read += n
        self._hdr[TAIL] = self._read  # only now may the producer reuse these rows
        return n

    @property
    def report(self) -> np.ndarray:
        """The consumer's own counters (7 int64), readable by the producer at any time."""
        return self._hdr[REPORT]

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Let go of the block (the producer also removes it). Counters stay readable; slot() refuses."""
        if self._closed:
            return
        last = self._hdr.copy()
        self._closed = True
        self._tail_seen = -(1 << 62)  # slot() sees a full ring and returns None
        del self._hdr, self.rows  # no views may outlive the mapping
        self._hdr = last  # a private copy: the counters stay readable
        self.rows = np.empty((0, self.width))
        self._shm.close()
        if self._owner:
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass


@dataclass(frozen=True)
class Event:
    """Something that happened at a cycle and is logged as text or a marker (rare, not per cycle)."""

    tick: int
    t_s: float
    kind: str  # "transition", "monitor", "fault", "plan", "plan_error", "detachment"
    payload: Any


class EventQueue:
    """Bounded FIFO of :class:`Event`; when full, new events are dropped and counted.

    The loop thread puts, another thread of the same process takes (deque append/popleft are atomic).
    """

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
        """Pop every event at or before ``tick``."""
        out: list[Event] = []
        q = self._q
        while q and q[0].tick <= tick:
            out.append(q.popleft())
        return out

    def take_all(self) -> list[Event]:
        out: list[Event] = []
        q = self._q
        while q:
            out.append(q.popleft())
        return out

    def extend(self, events: list[Event]) -> None:
        """Append events already counted elsewhere (the consumer's side: no bound, they were admitted)."""
        self._q.extend(events)

    def __len__(self) -> int:
        return len(self._q)
