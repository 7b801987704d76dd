"""`astroclimb bench loop`: the controller paced to wall-clock, the simulated world in its own process."""

import json

import pytest

from controller.cli import main


def _bench(capsys, *extra):
    assert main(["bench", "loop", "--json", "--seconds", "1", *extra]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_bench_loop_runs_the_world_in_its_own_process(capsys):
    r = _bench(capsys, "--truth-every", "1")
    assert r["sim_process"] is True and r["truth_every"] == 1
    assert 100 <= r["cycles"] <= 500 and r["seconds"] == pytest.approx(1.0, abs=0.3)  # overruns skip cycles
    for key in ("compute_p50_s", "compute_p99_s", "lateness_p99_s", "overrun_fraction", "read_p50_s", "write_p50_s"):
        assert r[key] >= 0.0
    assert r["write_p50_s"] < 1e-3  # sending a command does not step the physics


def test_bench_loop_can_step_the_world_in_the_loops_thread_for_comparison(capsys):
    r = _bench(capsys, "--sim-in-process")
    assert r["sim_process"] is False and r["truth_every"] == 10
    assert 100 <= r["cycles"] <= 500


def test_bench_loop_refuses_a_bad_truth_interval(capsys):
    assert main(["bench", "loop", "--seconds", "1", "--truth-every", "0"]) == 2
    assert "--truth-every" in capsys.readouterr().err
