"""`astroclimb bench soak`: the soak walks for many gait cycles and reports, per process, what grows.

What it measures is checked against what a process is known to do (a file opened is one more fd, a
thread started is one more thread, 64 MB touched is 64 MB more RSS), its per-cycle loop figures against
numpy over the same compute times (wrapping the ring), and a short soak end to end. The figures of the
long soak are the benchmark's to print, not a test's to judge.
"""

from __future__ import annotations

import json
import math
import mmap
import os
import threading

import numpy as np
import pytest

from controller.cli import main
from controller.cli.bench_soak import TERRAIN_MARGIN_M, Sampler, read_process, soak_terrain
from controller.config import load_config
from controller.errors import ConfigError
from controller.runtime.loop import CycleRecorder

HANG_GUARD_S = 60.0


def test_read_process_counts_an_opened_file_and_a_started_thread():
    pid = os.getpid()
    _, fds0, threads0 = read_process(pid)
    started, release = threading.Event(), threading.Event()

    def park() -> None:
        started.set()
        release.wait(HANG_GUARD_S)

    t = threading.Thread(target=park, daemon=True)
    with open(os.devnull) as _f:
        t.start()
        assert started.wait(HANG_GUARD_S)
        _, fds1, threads1 = read_process(pid)
        release.set()
        t.join(HANG_GUARD_S)
    assert fds1 == fds0 + 1
    assert threads1 == threads0 + 1


def test_read_process_sees_memory_that_is_touched():
    """64 MB of fresh anonymous memory, every page written (an mmap of its own: the allocator cannot
    serve it from pages the process already holds)."""
    size = 64 * 2 ** 20
    rss0, _, _ = read_process(os.getpid())
    block = mmap.mmap(-1, size)
    try:
        for at in range(0, size, mmap.PAGESIZE):
            block[at] = 1
        rss1, _, _ = read_process(os.getpid())
    finally:
        block.close()
    assert rss1 - rss0 >= 60.0


def test_read_process_of_a_process_that_is_gone_is_none():
    pid = os.fork()
    if pid == 0:
        os._exit(0)
    os.waitpid(pid, 0)
    assert read_process(pid) is None


def test_the_per_cycle_figures_are_over_the_control_cycles_of_that_gait_cycle_even_across_the_ring_wrap():
    """A ring of 16 cycles; gait cycles of 10 control cycles: the second and third wrap it."""
    rec = CycleRecorder(capacity=16)
    period_s = 0.002
    rng = np.random.default_rng(1)
    compute = rng.uniform(1e-4, 3e-3, size=30)
    sampler = Sampler(rec, period_s)
    sampler.start()
    sampler.mark(0, 0, 0.0, 0)
    for k, c in enumerate(compute):
        rec.record(0.0, 1e-5, float(c), 1e-5)
        if (k + 1) % 10 == 0:
            sampler.mark((k + 1) // 10, k + 1, (k + 1) * period_s, overruns=k // 10)
            # the loop goes on only after the sampler has read this gait cycle (as in a real gait cycle,
            # which is 7,000 control cycles, far shorter than the ring): wait for it, with a hang guard
            for _ in range(int(HANG_GUARD_S * 100)):
                if len(sampler.cycles) == (k + 1) // 10:
                    break
                threading.Event().wait(0.01)
    sampler.close()
    assert [f.cycle for f in sampler.cycles] == [1, 2, 3]
    for f, part in zip(sampler.cycles, np.split(compute, 3)):
        assert f.control_cycles == 10
        assert f.compute_p99_s == pytest.approx(np.percentile(part, 99))
        assert f.compute_max_s == pytest.approx(part.max())
        assert f.over_period == int(np.sum(part > period_s))
    assert [f.overruns for f in sampler.cycles] == [0, 1, 1]  # the loop's count at each mark, differenced


def test_the_soak_terrain_holds_the_whole_walk_with_a_margin_at_each_end():
    cfg = load_config()
    hm, spawn = soak_terrain(cfg, 50, seed=1, sigma_m=None, hurst=None)
    walk_m = 50 * cfg.gait.stride_m
    size_m = (hm.z_m.shape[0] - 1) * hm.resolution_m
    assert size_m == pytest.approx(walk_m + 2 * TERRAIN_MARGIN_M, abs=2 * hm.resolution_m)
    heading = math.radians(cfg.gait.heading_deg)
    start = np.array(spawn)
    end = start + walk_m * np.array([math.cos(heading), math.sin(heading)])
    lo = np.array(hm.origin_m)
    hi = lo + size_m
    for point in (start, end):
        assert np.all(point - TERRAIN_MARGIN_M >= lo - 1e-9) and np.all(point + TERRAIN_MARGIN_M <= hi + 1e-9)


def test_a_short_walk_keeps_the_configs_terrain():
    cfg = load_config()
    hm, _ = soak_terrain(cfg, 2, seed=1, sigma_m=None, hurst=None)
    assert hm.z_m.shape[0] * hm.resolution_m == pytest.approx(cfg.sim.terrain.size_m, abs=hm.resolution_m)


def test_a_walk_longer_than_the_simulator_allows_is_refused():
    with pytest.raises(ConfigError, match="over the simulator's 20 m"):
        soak_terrain(load_config(), 300, seed=1, sigma_m=None, hurst=None)


@pytest.mark.parametrize("flags, message", [
    (["--cycles", "0"], "--cycles: expected a whole number >= 1, got 0"),
    (["--hil-cycles", "-1"], "--hil-cycles: expected a whole number >= 0, got -1"),
    (["--rerun-save", "run.txt"], "--rerun-save: expected a path ending in .rrd"),
])
def test_bad_soak_flags_are_one_clear_line(flags, message, capsys):
    assert main(["bench", "soak", *flags]) != 0
    assert message in capsys.readouterr().err


@pytest.mark.slow
def test_a_two_cycle_soak_with_a_recording_samples_every_process_at_every_cycle(tmp_path, capsys):
    rrd = tmp_path / "soak.rrd"
    assert main(["bench", "soak", "--cycles", "2", "--rerun-save", str(rrd), "--json", "--quiet"]) == 0
    d = json.loads(capsys.readouterr().out)
    for key in ("rss_growth_mb", "fd_growth", "thread_growth", "compute_p99_first_s", "compute_p99_last_s",
                "telemetry_rows_dropped"):
        assert key in d
    sim = d["sim"]
    assert sim["walk"]["steps_completed"] == 8 and sim["walk"]["final_phase"] == "done"
    # each part in its own process, each sampled when the walk started and at the end of each gait cycle
    assert set(sim["processes"]) == {"loop", "world", "planner", "telemetry"}
    assert len({p["rss_start_mb"] for p in sim["processes"].values()}) == 4  # four processes, not one four times
    for name, samples in sim["samples"].items():
        assert [s["cycle"] for s in samples] == [0, 1, 2], name
        assert all(s["rss_mb"] > 10 and s["fds"] > 0 and s["threads"] >= 1 for s in samples), name
    assert [c["cycle"] for c in sim["per_cycle"]] == [1, 2]
    # a gait cycle is 14 s of sim time at 500 Hz: 7,000 control cycles, give or take the grasp's wait
    assert all(6500 <= c["control_cycles"] <= 7500 for c in sim["per_cycle"])
    assert sum(c["control_cycles"] for c in sim["per_cycle"]) <= sim["walk"]["loop_cycles"]
    assert d["telemetry_rows_dropped"] == 0 and sim["telemetry_rows_logged"] > 2000
    assert rrd.stat().st_size > 100_000
    assert d["hil"] is None
