"""`astroclimb model` and `astroclimb bench model`: what a newcomer runs first.

How fast the model calls are on this machine is what `bench model` prints, not what a test judges: its
statistics are checked on a clock moved by hand. The tests that start the command line as a subprocess
are ``slow``.
"""

import json
import subprocess
import sys
from types import SimpleNamespace

import pytest

from controller.cli import main

HANG_GUARD_S = 60.0  # a subprocess that runs this long hangs; it never judges speed
CALLS = ("ik_batch_1000", "ik_single", "fk_feet_world", "dynamics", "centroidal_momentum")


def run_cli(*args):
    proc = subprocess.run([sys.executable, "-m", "controller.cli", *args], capture_output=True, text=True,
                          timeout=HANG_GUARD_S)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


@pytest.mark.slow
def test_help_lists_the_commands():
    out = run_cli("--help")
    assert "model" in out and "bench" in out and "check-config" in out


@pytest.mark.slow
def test_model_summary_as_json():
    summary = json.loads(run_cli("model", "--json"))
    assert summary["total_mass_kg"] == pytest.approx(2.25388)
    assert [j["name"] for j in summary["joints"]][:3] == ["lf_yaw", "lf_pitch", "lf_knee"]
    assert summary["nominal_stance"]["feet_base_m"]["rh"] == pytest.approx([-0.14, -0.14, -0.11])
    assert summary["base_low_m"] == pytest.approx(0.025)


@pytest.mark.slow
def test_model_summary_for_a_person_mentions_mass_and_stance():
    out = run_cli("model")
    assert "total mass: 2.25388 kg" in out and "nominal stance" in out


@pytest.mark.slow
def test_bench_model_prints_a_median_p90_and_fastest_time_for_each_call():
    """The real run, on this machine's clock: every call is timed, and its figures are in order."""
    figures = json.loads(run_cli("bench", "model", "--json", "--repeat", "5"))
    assert figures["repeat"] == 5 and set(figures["figures"]) == set(CALLS)
    for call in CALLS:
        f = figures["figures"][call]
        assert figures[f"{call}_median_s"] == f["median_s"]
        assert 0.0 < f["min_s"] <= f["median_s"] <= f["p90_s"]


class HandClock:
    """``time.perf_counter`` for `bench model`, moved by hand: each call's k-th timed repetition lasts
    ``durations_s[k]``. Repetitions are timed start then end, so every second reading moves the clock."""

    def __init__(self, durations_s: list[float]) -> None:
        self.durations_s = durations_s
        self.now_s = 1000.0
        self.readings = 0

    def perf_counter(self) -> float:
        repetition, is_end = divmod(self.readings, 2)
        self.readings += 1
        if is_end:
            self.now_s += self.durations_s[repetition % len(self.durations_s)]
        return self.now_s


def test_bench_model_reports_the_median_p90_and_fastest_of_the_timed_repetitions(monkeypatch, capsys):
    """Five repetitions lasting 3, 1, 5, 2, 4 units (2^-12 s: exact in floating point): the median is
    3 units, the fastest 1, and p90 4.6 (linear between the 4th and 5th of the sorted five, as numpy's
    default percentile: rank 0.9 x 4 = 3.6). The untimed warm-up call reads no clock."""
    from controller.cli import bench_model

    unit_s = 2.0 ** -12
    clock = HandClock([3 * unit_s, 1 * unit_s, 5 * unit_s, 2 * unit_s, 4 * unit_s])
    monkeypatch.setattr(bench_model, "time", SimpleNamespace(perf_counter=clock.perf_counter))
    assert main(["bench", "model", "--json", "--repeat", "5"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert clock.readings == 2 * 5 * len(CALLS)  # start and end of 5 repetitions per call, nothing else
    for call in CALLS:
        f = figures["figures"][call]
        assert f["median_s"] == figures[f"{call}_median_s"] == 3 * unit_s, call
        assert f["min_s"] == 1 * unit_s, call
        assert f["p90_s"] == pytest.approx(4.6 * unit_s, rel=1e-12), call
