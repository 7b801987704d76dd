"""The shared-memory ring between the loop (producer) and the telemetry process (consumer)."""

from __future__ import annotations

import multiprocessing as mp
import time

import numpy as np
import pytest

from controller.telemetry.ring import TelemetryRing

WIDE = 16384  # 128 KiB rows: filling one takes long enough that a wrong commit order shows (see below)


def produce(name: str, capacity: int, width: int, rows: int, go, enough) -> None:
    """A second process's producer: row n (the n-th committed) holds n in every column. It offers
    ``rows`` rows, and goes on offering (up to 50x more) until the consumer says it has ``enough``:
    on a loaded machine the two processes may otherwise hardly run at the same time."""
    ring = TelemetryRing.attach(name, capacity, width)
    go.wait()
    try:
        offered = 0
        while offered < rows or (not enough.is_set() and offered < 50 * rows):
            slot = ring.slot()
            offered += 1
            if slot is None:
                continue
            slot[:] = float(ring.write)
            ring.commit()
    finally:
        ring.close()


def test_the_ring_hands_rows_back_in_order_across_the_wrap():
    ring = TelemetryRing(8, 2)
    try:
        out = np.empty((8, 2))
        got: list[float] = []
        for k in range(30):
            slot = ring.slot()
            assert slot is not None
            slot[:] = (k, -k)
            ring.commit()
            if k % 3 == 2:
                n = ring.drain(out)
                got.extend(out[:n, 0])
        n = ring.drain(out)
        got.extend(out[:n, 0])
        assert got == list(range(30)) and ring.dropped == 0
    finally:
        ring.close()


def test_a_full_ring_drops_the_newest_rows_counts_them_and_takes_rows_again_once_drained():
    ring = TelemetryRing(4, 3)
    try:
        for k in range(10):
            slot = ring.slot()
            if slot is not None:
                slot[:] = k
                ring.commit()
        assert (ring.write, ring.dropped, ring.pending) == (4, 6, 4)
        out = np.empty((8, 3))
        assert ring.drain(out) == 4 and list(out[:4, 0]) == [0, 1, 2, 3]  # the oldest were kept
        slot = ring.slot()
        assert slot is not None
        slot[:] = 99
        ring.commit()
        assert ring.drain(out) == 1 and out[0, 0] == 99 and ring.dropped == 6
        assert ring.drain(out, upto=3) == 0  # rows below a mark only
    finally:
        ring.close()
    assert (ring.write, ring.dropped, ring.pending) == (5, 6, 0)  # counters outlive the block
    assert ring.slot() is None


@pytest.mark.slow
def test_a_consumer_never_sees_a_torn_row_from_a_producer_in_another_process():
    """A producer process fills rows as fast as it can while this one drains. With the commit order
    reversed (head stored before the row is filled) this setup returns torn rows (about 1 % of them
    when tried); with the ring's order, none."""
    cap = 4  # tiny: the producer laps the consumer all the time
    ring = TelemetryRing(cap, WIDE)
    ctx = mp.get_context("spawn")
    go, enough = ctx.Event(), ctx.Event()
    rows = 40_000
    proc = ctx.Process(target=produce, args=(ring.name, cap, WIDE, rows, go, enough), daemon=True)
    proc.start()
    out = np.empty((cap, WIDE))
    expected = 0
    torn = 0
    try:
        go.set()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            n = ring.drain(out, max_rows=1 + expected % cap)
            for r in out[:n]:
                torn += int(not np.all(r == r[0]))
                assert r[0] == expected, (r[0], expected)  # in order, none skipped: drops are the newest
                expected += 1
            if expected >= 500:
                enough.set()
            if n == 0 and not proc.is_alive():
                break
        proc.join(10)
        assert proc.exitcode == 0
        n = ring.drain(out)
        assert n == 0
        assert torn == 0
        committed, refused = ring.write, ring.dropped
        assert committed == expected and committed + refused >= rows
        assert committed >= 500 and refused > 0  # both sides were busy at once
    finally:
        if proc.is_alive():
            proc.kill()
        ring.close()
