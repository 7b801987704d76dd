"""`astroclimb bench loop`: the controller paced to wall-clock, the simulated world in its own process.

How fast this machine is, is what the bench prints, not what a test asserts. What is checked holds on
any machine, however loaded: the figures of a real run say what a paced loop is (at most one cycle per
deadline, an overrun skipping the deadlines it missed, every overrun classified once, each wake-up's
lateness measured); why the world's process makes the loop's write cheap is checked as a condition (a
write returns while that process is stopped); and what the bench reports of the host is checked with
snapshots and a walk given by hand. Pacing itself, on a clock moved by hand, is tests/controller/runtime/
test_loop.py's. The tests that run the bench or a world process are ``slow``.
"""

import contextlib
import io
import json
import os
import signal
from pathlib import Path

import pytest

from controller.cli import main
from tests.waiting import HANG_GUARD_S

SECONDS = 1.0
RATE_HZ = 500.0  # the bench's default rate
DEADLINES = int(SECONDS * RATE_HZ)


def _bench(*extra):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["bench", "loop", "--json", "--seconds", str(SECONDS), *extra]) == 0
    return json.loads(out.getvalue().strip().splitlines()[-1])


@pytest.fixture(scope="module")
def runs():
    """One run with the world in its own process (truth every period), one with it in the loop's thread."""
    return {"process": _bench("--truth-every", "1"), "in_process": _bench("--sim-in-process")}


def _paced(r):
    """The figures of one paced run of DEADLINES deadlines, by what pacing means, not by how fast."""
    assert r["rate_hz"] == RATE_HZ
    # a cycle per deadline at most: an overrun skips at least the next deadline, and the run ends at the
    # first cycle that reaches DEADLINES (so its own overrun, if any, is the one that may pass it)
    assert r["cycles"] >= 1 and r["cycles"] + r["overruns"] <= DEADLINES + 1
    assert r["overrun_fraction"] == r["overruns"] / r["cycles"]
    assert sum(r["overrun_causes"].values()) == r["overruns"]  # each overrun has one cause
    assert r["lateness_p99_s"] > 0.0  # paced: each wake-up after its deadline is measured (lockstep records 0)
    assert r["compute_p50_s"] <= r["compute_p99_s"] <= r["compute_max_s"]
    assert r["read_p50_s"] > 0.0 and r["write_p50_s"] > 0.0  # the backend's calls were timed


@pytest.mark.slow
def test_bench_loop_runs_the_world_in_its_own_process(runs):
    r = runs["process"]
    assert r["sim_process"] is True and r["truth_every"] == 1
    _paced(r)


@pytest.mark.slow
def test_bench_loop_can_step_the_world_in_the_loops_thread_for_comparison(runs):
    r = runs["in_process"]
    assert r["sim_process"] is False and r["truth_every"] == 10
    _paced(r)


@pytest.mark.slow
def test_a_write_to_the_world_in_its_own_process_only_sends_while_in_the_loops_thread_it_is_the_physics():
    """Why the two runs' write p50 differ (the bench prints both): with the world's process stopped, a
    write still returns (a write that stepped the physics would wait for it, and fail after the reply
    timeout, here the hang guard), and the period it sent arrives once the process runs again; in the loop's thread the write
    returns with the world one control period further."""
    from controller.backend import Command
    from controller.cli.sim_setup import build_sim, sim_spec
    from controller.config import load_config
    from sim.process import SimProcessBackend

    cfg = load_config()
    period_s = 1.0 / RATE_HZ
    remote = SimProcessBackend(sim_spec(cfg), reply_timeout_s=HANG_GUARD_S)  # as build_sim(process=True)
    try:
        start = remote.open(period_s)
        os.kill(remote.pid, signal.SIGSTOP)
        try:
            remote.write(Command(start.joint_pos_rad))  # returns: nothing here waits for the stopped physics
        finally:
            os.kill(remote.pid, signal.SIGCONT)
        assert remote.read().t_s == pytest.approx(period_s)
    finally:
        remote.close()
    local = build_sim(cfg, process=False)
    try:
        start = local.backend.open(period_s)
        assert local.world.t_s == start.t_s == 0.0
        local.backend.write(Command(start.joint_pos_rad))
        assert local.world.t_s == pytest.approx(period_s)  # the write was the physics period
    finally:
        local.backend.close()


def test_bench_loop_refuses_a_bad_truth_interval(capsys):
    assert main(["bench", "loop", "--seconds", "1", "--truth-every", "0"]) == 2
    assert "--truth-every" in capsys.readouterr().err


@pytest.mark.slow
def test_bench_loop_reads_the_hosts_steal_from_proc_stat(runs):
    """A real run on Linux: steal is a fraction read from /proc/stat, and the probe was taken."""
    if not Path("/proc/stat").is_file():
        pytest.skip("no /proc/stat on this host: steal is None by design")
    for r in runs.values():
        assert isinstance(r["steal_fraction"], float) and 0.0 <= r["steal_fraction"] <= 1.0
        assert r["machine_probe_s"] > 0.0


def test_bench_loop_reports_the_steal_between_snapshots_around_the_walk_and_the_probe_before_it(monkeypatch, capsys):
    """The host's figures, with the snapshots, the probe and the walk given by hand: the probe before
    anything runs, a /proc/stat snapshot either side of the walk, their steal share (50 of 1000 ticks:
    0.05) and the walk's own loop figures reported as they came."""
    from controller.cli import host_probe, sim_cmd

    happened: list[str] = []
    snapshots = iter([host_probe.parse_cpu_times(PROC_STAT_BEFORE), host_probe.parse_cpu_times(PROC_STAT_AFTER)])

    def read_cpu_times(*_):
        happened.append("snapshot")
        return next(snapshots)

    def machine_probe_s():
        happened.append("probe")
        return 4.2e-3

    loop = {"rate_hz": RATE_HZ, "cycles": 480, "overruns": 12, "compute_p50_s": 1e-4, "compute_p99_s": 2e-4,
            "compute_max_s": 3e-4, "lateness_p99_s": 5e-5, "read_p50_s": 2e-5, "write_p50_s": 1e-5, "wall_s": 1.02,
            "handoff_p50_s": 1e-6, "handoff_p99_s": 2e-6, "overrun_causes": {"late_wake": 12}, "overrun_cycles": []}

    def simulate(cfg, args, **kwargs):
        happened.append("walk")
        assert args.realtime and kwargs["max_s"] == SECONDS  # paced to wall-clock, for --seconds
        return {"loop": loop, "sim_process": True, "steps_completed": 0, "telemetry": None, "warnings": [],
                "stages": None}

    monkeypatch.setattr(host_probe, "read_cpu_times", read_cpu_times)
    monkeypatch.setattr(host_probe, "machine_probe_s", machine_probe_s)
    monkeypatch.setattr(sim_cmd, "simulate", simulate)
    assert main(["bench", "loop", "--json", "--seconds", str(SECONDS)]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert happened == ["probe", "snapshot", "walk", "snapshot"]
    assert r["steal_fraction"] == pytest.approx(0.05) and r["machine_probe_s"] == 4.2e-3
    assert (r["cycles"], r["overruns"], r["seconds"]) == (480, 12, 1.02)
    assert r["overrun_fraction"] == 12 / 480 and r["overrun_causes"] == {"late_wake": 12}
    assert (r["read_p50_s"], r["write_p50_s"], r["lateness_p99_s"]) == (2e-5, 1e-5, 5e-5)


# two snapshots of a host's /proc/stat, 1000 ticks apart, 50 of them stolen by the hypervisor
PROC_STAT_BEFORE = """\
cpu  1000 20 300 5000 10 0 5 100 0 0
cpu0 500 10 150 2500 5 0 3 50 0 0
cpu1 500 10 150 2500 5 0 2 50 0 0
intr 123456 0 0
ctxt 987654
"""
PROC_STAT_AFTER = """\
cpu  1400 20 400 5440 10 0 15 150 70 0
cpu0 700 10 200 2720 5 0 8 75 35 0
cpu1 700 10 200 2720 5 0 7 75 35 0
intr 123999 0 0
ctxt 999999
"""


def test_steal_is_read_from_the_aggregate_cpu_line():
    from controller.cli.host_probe import parse_cpu_times

    t = parse_cpu_times(PROC_STAT_BEFORE)
    assert t.steal == 100
    assert t.total == 1000 + 20 + 300 + 5000 + 10 + 0 + 5 + 100  # guest columns are already in user and nice


def test_steal_fraction_is_the_stolen_share_of_all_cpu_time_between_two_snapshots():
    from controller.cli.host_probe import parse_cpu_times, steal_fraction

    before, after = parse_cpu_times(PROC_STAT_BEFORE), parse_cpu_times(PROC_STAT_AFTER)
    assert after.total - before.total == 1000
    assert steal_fraction(before, after) == pytest.approx(0.05)
    assert steal_fraction(before, before) is None  # no time passed: nothing to say
    assert steal_fraction(None, after) is None and steal_fraction(before, None) is None


def test_an_old_kernels_short_cpu_line_has_no_steal():
    from controller.cli.host_probe import parse_cpu_times, steal_fraction

    before, after = parse_cpu_times("cpu  10 0 10 80\n"), parse_cpu_times("cpu  20 0 20 160\n")
    assert before.steal == 0 and steal_fraction(before, after) == 0.0
    with pytest.raises(ValueError):
        parse_cpu_times("cpu0 10 0 10 80\n")


def test_read_cpu_times_is_none_without_proc_stat(tmp_path):
    from controller.cli.host_probe import read_cpu_times

    assert read_cpu_times(tmp_path / "stat") is None
    (tmp_path / "stat").write_text(PROC_STAT_AFTER)
    assert read_cpu_times(tmp_path / "stat").steal == 150


def test_the_human_output_says_the_steal_and_the_probe():
    from controller.cli.bench_loop import host_line

    assert host_line({"steal_fraction": 0.003, "machine_probe_s": 4.2e-3}) == (
        "steal 0.30 % of CPU time over the run; machine probe 4.20 ms (compare runs by it)")
    assert "do not compare" in host_line({"steal_fraction": 0.22, "machine_probe_s": 4.2e-3})
    assert host_line({"steal_fraction": None, "machine_probe_s": 4.2e-3}).startswith("steal unknown")


def test_the_trivial_controller_computes_nothing_and_repeats_its_hold():
    """bench loop --trivial measures the floor (the OS and the hand-off): its controller's update is the
    same command every cycle, whatever the state."""
    import numpy as np

    from controller.cli.bench_loop import HoldController

    joints = np.linspace(-0.5, 0.5, 12)
    c = HoldController(joints)
    joints[:] = 0.0  # the controller keeps its own copy
    first, second = c.update(None), c.update(None)
    assert first is second and not c.finished
    np.testing.assert_array_equal(first.joint_pos_rad, np.linspace(-0.5, 0.5, 12))
