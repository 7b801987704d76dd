"""`astroclimb bench loop`: the controller paced to wall-clock, the simulated world in its own process.

What is checked holds on any machine, however loaded: the loop runs at most one cycle per deadline (a
late cycle skips the deadlines it missed, so a slow machine runs fewer), a paced run of N deadlines
takes at least N - 1 periods of wall-clock, and a command sent to a world in its own process costs less
than one that steps the physics in the loop's thread (both measured on the same machine, medians).
How fast this machine is, is what the bench reports, not what a test asserts.
"""

import contextlib
import io
import json

import pytest

from controller.cli import main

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
    assert r["rate_hz"] == RATE_HZ
    assert 1 <= r["cycles"] <= DEADLINES  # never more than one cycle per deadline
    assert 0 <= r["overruns"] <= r["cycles"]
    assert r["seconds"] >= (DEADLINES - 1) / RATE_HZ  # paced: waited for its deadlines, however fast
    for key in ("compute_p50_s", "compute_p99_s", "lateness_p99_s", "overrun_fraction", "read_p50_s", "write_p50_s"):
        assert r[key] >= 0.0
    assert r["compute_p50_s"] <= r["compute_p99_s"] <= r["compute_max_s"]


def test_bench_loop_runs_the_world_in_its_own_process(runs):
    r = runs["process"]
    assert r["sim_process"] is True and r["truth_every"] == 1
    _paced(r)


def test_bench_loop_can_step_the_world_in_the_loops_thread_for_comparison(runs):
    r = runs["in_process"]
    assert r["sim_process"] is False and r["truth_every"] == 10
    _paced(r)


def test_sending_a_command_to_the_world_process_does_not_step_the_physics(runs):
    """In its own process the world steps while the loop sleeps: the loop's write only sends. In the
    loop's thread the write is the physics step."""
    assert runs["process"]["write_p50_s"] < runs["in_process"]["write_p50_s"]


def test_bench_loop_refuses_a_bad_truth_interval(capsys):
    assert main(["bench", "loop", "--seconds", "1", "--truth-every", "0"]) == 2
    assert "--truth-every" in capsys.readouterr().err
