"""`astroclimb model` and `astroclimb bench model`: what a newcomer runs first."""

import json
import subprocess
import sys

import pytest


def run_cli(*args):
    proc = subprocess.run([sys.executable, "-m", "controller.cli", *args], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_help_lists_the_commands():
    out = run_cli("--help")
    assert "model" in out and "bench" in out and "check-config" in out


def test_model_summary_as_json():
    summary = json.loads(run_cli("model", "--json"))
    assert summary["total_mass_kg"] == pytest.approx(2.25388)
    assert [j["name"] for j in summary["joints"]][:3] == ["lf_yaw", "lf_pitch", "lf_knee"]
    assert summary["nominal_stance"]["feet_base_m"]["rh"] == pytest.approx([-0.14, -0.14, -0.11])
    assert summary["base_low_m"] == pytest.approx(0.025)


def test_model_summary_for_a_person_mentions_mass_and_stance():
    out = run_cli("model")
    assert "total mass: 2.25388 kg" in out and "nominal stance" in out


def test_bench_model_prints_its_figures():
    figures = json.loads(run_cli("bench", "model", "--json", "--repeat", "5"))
    for key in ("ik_batch_1000_median_s", "dynamics_median_s", "ik_single_median_s"):
        assert 0 < figures[key] < 1.0
