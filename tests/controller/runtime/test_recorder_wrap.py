"""The loop's timing ring (`CycleRecorder`) past its capacity of 131,072 cycles (2^17: 262 s at 500 Hz, about
19 gait cycles of 14 s): it keeps the newest cycles, its percentiles and maxima are over the cycles it kept
(`window`), its `cycles` count is every cycle recorded, and what it cannot keep is said, not lost
silently: the stats name the window, and the overrun count, causes and records cover the whole run.

The feed is synthetic (each cycle's figures chosen here), so every expected figure is computed
independently with numpy from the feed itself; the loop test drives the real `FixedRateLoop` on an
injected clock. Nothing here waits on the wall clock.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.backend import Command, ImuSample, RobotState
from controller.runtime.loop import MAX_OVERRUN_RECORDS, OVERRUN_CAUSES, CycleRecorder, FixedRateLoop

CAPACITY = 131_072  # the ring's default (1 << 17), as the issue names it
PERIOD_S = 0.002  # 500 Hz


def feed(rec: CycleRecorder, lateness, read, compute, write, handoff) -> None:
    for row in zip(lateness, read, compute, write, handoff):
        rec.record(*map(float, row))


def synthetic(n: int, n_slow: int, seed: int = 0) -> dict[str, np.ndarray]:
    """n cycles of figures: the oldest ``n_slow`` slow (so a ring that kept them would show it), the rest fast."""
    rng = np.random.default_rng(seed)
    slow = np.arange(n) < n_slow
    return {"lateness": np.where(slow, 5e-4, 2e-5) * rng.uniform(0.5, 1.5, n),
            "read": rng.uniform(1e-5, 5e-5, n),
            "compute": np.where(slow, 1.5e-3, 1.2e-4) * rng.uniform(0.5, 1.5, n),
            "write": rng.uniform(1e-5, 3e-5, n),
            "handoff": rng.uniform(1e-6, 4e-6, n)}


def test_the_default_ring_holds_2_to_the_17_cycles():
    rec = CycleRecorder()
    assert rec.capacity == CAPACITY == 1 << 17
    for ring in (rec.lateness, rec.read, rec.compute, rec.write, rec.handoff):
        assert ring.shape == (CAPACITY,)
    assert CAPACITY * PERIOD_S == pytest.approx(262.144)  # what a 500 Hz walk fills before the ring wraps


def test_past_its_capacity_the_ring_keeps_the_newest_cycles_and_its_figures_are_over_them():
    n = CAPACITY + 40_000
    f = synthetic(n, n_slow=30_000)  # all 30,000 slow cycles are among the 40,000 the ring must drop
    rec = CycleRecorder()
    feed(rec, f["lateness"], f["read"], f["compute"], f["write"], f["handoff"])
    kept = slice(n - CAPACITY, n)  # the newest CAPACITY cycles

    assert rec.count == n
    assert np.array_equal(np.sort(rec.compute), np.sort(f["compute"][kept]))  # exactly those, none older
    assert rec.last_compute_s() == f["compute"][-1] and rec.last_lateness_s() == f["lateness"][-1]

    stats = rec.stats(500.0, overruns=0, skipped=0, wall_s=n * PERIOD_S)
    assert stats.cycles == n  # the count is every cycle recorded ...
    assert stats.window == CAPACITY  # ... and the figures say over how many of them they are
    for name, p50, p99 in (("compute", stats.compute_p50_s, stats.compute_p99_s),
                           ("lateness", stats.lateness_p50_s, stats.lateness_p99_s),
                           ("read", stats.read_p50_s, stats.read_p99_s),
                           ("write", stats.write_p50_s, stats.write_p99_s),
                           ("handoff", stats.handoff_p50_s, stats.handoff_p99_s)):
        assert p50 == pytest.approx(np.percentile(f[name][kept], 50), rel=1e-12), name
        assert p99 == pytest.approx(np.percentile(f[name][kept], 99), rel=1e-12), name
    assert stats.compute_max_s == pytest.approx(f["compute"][kept].max())
    assert stats.lateness_max_s == pytest.approx(f["lateness"][kept].max())
    # the slow oldest cycles fell out of the window: none of them is in the figures (a ring that still
    # counted everything, or read a stale slot, would show them in its p99 and max)
    slow = set(f["compute"][:n - CAPACITY][f["compute"][:n - CAPACITY] > f["compute"][kept].max()])
    assert slow and stats.compute_max_s not in slow and stats.compute_p99_s not in slow
    assert stats.compute_p99_s != np.percentile(f["compute"], 99)


def test_at_exactly_its_capacity_nothing_is_dropped_and_one_more_cycle_drops_only_the_oldest():
    rec = CycleRecorder(capacity=8)
    values = np.arange(1, 9) * 1e-4
    feed(rec, values, values, values, values, values)
    s = rec.stats(500.0, 0, 0, 1.0)
    assert (s.cycles, s.window, s.compute_max_s) == (8, 8, pytest.approx(8e-4))
    assert s.compute_p50_s == pytest.approx(np.percentile(values, 50))
    rec.record(0.0, 0.0, 9e-4, 0.0)
    s = rec.stats(500.0, 0, 0, 1.0)
    assert (s.cycles, s.window) == (9, 8)
    assert sorted(rec.compute) == pytest.approx(list(np.arange(2, 10) * 1e-4))  # 1e-4, the oldest, is gone
    assert rec.last_compute_s() == pytest.approx(9e-4)


def test_an_overrun_just_after_the_wrap_is_classified_by_its_own_figures_not_a_stale_slot():
    rec = CycleRecorder(capacity=4)
    for _ in range(4):  # the ring full of slow-compute cycles ...
        rec.record(0.0, 1e-5, 3e-3, 1e-5)
    rec.record(4e-3, 1e-5, 1e-4, 1e-5)  # ... then, in slot 0 again, a cycle that woke 4 ms late
    assert rec.overrun(4, total_s=4.2e-3) == "late_wake"
    record = rec.overruns[-1]
    assert record["cycle"] == 4 and record["late_wake_s"] == pytest.approx(4e-3)
    assert record["compute_s"] == pytest.approx(1e-4)
    assert record["other_s"] == pytest.approx(4.2e-3 - 4e-3 - 1e-4 - 2e-5)


def test_overruns_from_before_the_wrap_are_still_counted_and_recorded_after_it():
    """The percentiles forget what fell out of the ring (and say so: window < cycles); the overruns
    do not: their count, causes and first records are of the whole run."""
    rec = CycleRecorder(capacity=1000)
    overruns = 0
    for k in range(5000):
        early_spike = k < 300 and k % 3 == 0  # 100 compute overruns, all long gone from the ring by the end
        rec.record(1e-5, 1e-5, 5e-3 if early_spike else 1e-4, 1e-5)
        if early_spike:
            rec.overrun(k, total_s=5.1e-3)
            overruns += 1
    s = rec.stats(500.0, overruns=overruns, skipped=overruns * 2, wall_s=5000 * PERIOD_S)
    assert (s.cycles, s.window, s.overruns, s.skipped_deadlines) == (5000, 1000, 100, 200)
    assert s.compute_max_s == pytest.approx(1e-4)  # the window's max: the spikes are older than it ...
    assert s.overrun_causes == {**dict.fromkeys(OVERRUN_CAUSES, 0), "compute": 100}  # ... but counted
    assert [r["cycle"] for r in s.overrun_cycles] == list(range(0, 300, 3))
    assert all(r["compute_s"] == pytest.approx(5e-3) for r in s.overrun_cycles)
    assert s.as_dict()["overrun_fraction"] == pytest.approx(100 / 5000)


def test_only_the_first_overrun_records_are_kept_and_the_count_goes_on():
    rec = CycleRecorder(capacity=64)
    for k in range(MAX_OVERRUN_RECORDS + 50):
        rec.record(0.0, 0.0, 3e-3, 0.0)
        rec.overrun(k, total_s=3e-3)
    assert len(rec.overruns) == MAX_OVERRUN_RECORDS and rec.overruns[-1]["cycle"] == MAX_OVERRUN_RECORDS - 1
    assert rec.causes["compute"] == MAX_OVERRUN_RECORDS + 50


class SteppedClock:
    """A clock that moves only when told: each cycle's compute is exactly what the controller spends."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class Spender:
    """Backend and controller of a lockstep loop whose update spends ``compute_s[k]`` of the clock."""

    lockstep = True

    def __init__(self, clock: SteppedClock, compute_s: np.ndarray) -> None:
        self.clock, self.compute_s, self.k = clock, compute_s, 0
        self.finished = False

    def read(self) -> RobotState:
        return RobotState(self.clock.now, np.zeros(12), np.zeros(12), np.zeros(12),
                          ImuSample(np.zeros(3), np.zeros(3)), ())

    def update(self, state: RobotState) -> Command:
        self.clock.now += self.compute_s[self.k]
        self.k += 1
        self.finished = self.k == len(self.compute_s)
        return Command(np.zeros(12))

    def write(self, command: Command) -> None:
        pass


def test_a_loop_longer_than_its_ring_reports_every_cycle_and_figures_over_the_newest():
    compute = np.concatenate([np.full(150, 9e-4), np.linspace(1e-4, 2e-4, 100)])  # 250 cycles, ring of 100
    clock = SteppedClock()
    spender = Spender(clock, compute)
    loop = FixedRateLoop(500.0, paced=False, clock=clock, sleep=lambda s: None, recorder=CycleRecorder(100))
    stats = loop.run(spender, spender, freeze_gc=False)
    assert (stats.cycles, stats.window) == (250, 100)
    assert stats.compute_p50_s == pytest.approx(np.percentile(compute[-100:], 50))
    assert stats.compute_p99_s == pytest.approx(np.percentile(compute[-100:], 99))
    assert stats.compute_max_s == pytest.approx(2e-4)
    assert stats.as_dict()["window"] == 100 and stats.as_dict()["cycles"] == 250  # what a summary's "loop" holds
