"""`astroclimb compare` and controller.report: the folder a real (short) run writes, the aggregates on
hand-made summaries, and one clear line for a bad flag."""

import json
import struct
import subprocess
import sys

import numpy as np
import pytest

from controller.cli import main
from controller.cli.compare_cmd import parse_hurst, parse_seeds
from controller.errors import ConfigError
from controller.report import (ReportError, RunResult, RunSeries, aggregate_runs, findings, first_failing_hurst,
                               group_by_terrain, overview_terrains, render_markdown, terrain_key, write_report)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def png_size(path):
    """(width, height) of a PNG file; fails the test if it is not one."""
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def fake_summary(planner, seed, hurst, detach_times=(), peak=0.5, margin=0.3, steps=4):
    return {"planner": planner, "terrain_seed": seed, "sigma_m": 0.03, "hurst": hurst,
            "steps_completed": steps, "steps_requested": 4, "final_phase": "done" if steps == 4 else "hold",
            "hold_reason": "" if steps == 4 else "gripper lost", "distance_m": 0.01 * steps,
            "detachments": [{"time_s": t, "limb": "lf", "force_n": 0.91} for t in detach_times],
            "max_contact_force_n": peak, "min_gia_margin": margin}


def fake_runs():
    """Baseline fails on the rough terrains only, RAMP never: two seeds at three Hurst values."""
    out = []
    for hurst in (0.8, 0.5, 0.3):
        for seed in (1, 2):
            fails = hurst <= 0.3 or (hurst == 0.5 and seed == 2)
            out.append(fake_summary("baseline", seed, hurst, detach_times=(3.0, 5.5) if fails else (),
                                    peak=0.95 if fails else 0.6, margin=-0.1 if fails else 0.3,
                                    steps=2 if fails else 4))
            out.append(fake_summary("ramp", seed, hurst, peak=0.4 + (0.8 - hurst) / 10, margin=0.35))
    return out


def test_aggregates_count_runs_with_a_detachment_per_planner_and_per_hurst():
    agg = aggregate_runs(fake_runs(), 0.9)
    assert list(agg) == ["baseline", "ramp"]
    b, r = agg["baseline"], agg["ramp"]
    assert (b["runs"], b["runs_with_detachment"], b["total_detachments"]) == (6, 3, 6)
    assert b["detachment_rate"] == pytest.approx(0.5)
    assert b["steps_completed"] == 3 * 4 + 3 * 2 and b["steps_requested"] == 24 and b["runs_completed"] == 3
    assert b["max_contact_force_n"] == 0.95 and b["min_gia_margin"] == -0.1
    assert list(b["per_hurst"]) == ["0.80", "0.50", "0.30"]  # smooth to rough
    assert [b["per_hurst"][h]["detachment_rate"] for h in ("0.80", "0.50", "0.30")] == [0.0, 0.5, 1.0]
    assert b["per_hurst"]["0.50"]["runs"] == 2 and b["per_hurst"]["0.30"]["total_detachments"] == 4
    assert r["detachment_rate"] == 0.0 and r["total_detachments"] == 0
    assert r["per_hurst"]["0.30"]["max_contact_force_n"] == pytest.approx(0.45)
    assert first_failing_hurst(agg, "baseline") == 0.5 and first_failing_hurst(agg, "ramp") is None


def test_findings_say_which_way_it_went():
    text = findings(aggregate_runs(fake_runs(), 0.9), 0.9)
    assert "Baseline detached in 3 of 6 run(s)" in text and "RAMP detached in 0 of 6" in text
    assert "Smoothest terrain with a detachment: baseline Hurst 0.50, RAMP none tried" in text
    both_fine = [fake_summary("baseline", 1, 0.8, peak=0.52), fake_summary("ramp", 1, 0.8, peak=0.48)]
    text = findings(aggregate_runs(both_fine, 0.9), 0.9)
    assert text.startswith("Neither planner detached")
    assert "8 % lower" in text and "do not separate the planners" in text
    assert "push into the surface" not in text and "stopped before" not in text
    held = [fake_summary("baseline", 1, 0.8, peak=1.2, steps=2), fake_summary("ramp", 1, 0.8)]
    text = findings(aggregate_runs(held, 0.9), 0.9)
    assert 'baseline 1 of 1, RAMP 0 of 1 (the controller held: "gripper lost")' in text
    assert "baseline's peak above it in 1 run(s) without a detachment was a push" in text
    assert "push into the surface" not in findings(aggregate_runs(fake_runs(), 0.9), 0.9)  # over the limit: detached
    standing = [dict(s, steps_requested=0, steps_completed=0) for s in both_fine]
    assert "--cycles 0" in findings(aggregate_runs(standing, 0.9), 0.9)


def test_the_report_gives_each_planners_imu_peaks_and_which_completed_as_the_papers_fig_8():
    runs = [dict(fake_summary("baseline", 1, 0.8, steps=2), imu_peaks={"lin_acc_max_m_s2": 0.42, "ang_acc_max_rad_s2": 3.1,
                                                                       "swing": {"lin_acc_max_m_s2": 0.16,
                                                                                 "ang_acc_max_rad_s2": 1.27}}),
            dict(fake_summary("ramp", 1, 0.8), imu_peaks={"lin_acc_max_m_s2": 0.21, "ang_acc_max_rad_s2": 1.4,
                                                          "swing": {"lin_acc_max_m_s2": 0.12, "ang_acc_max_rad_s2": 0.76}})]
    agg = aggregate_runs(runs, 0.9)
    assert (agg["baseline"]["imu_lin_acc_max_m_s2"], agg["ramp"]["imu_ang_acc_max_rad_s2"]) == (0.42, 1.4)
    text = findings(agg, 0.9)
    assert "IMU measured peaks of baseline 0.420 m/s^2 and 3.100 rad/s^2, RAMP 0.210 m/s^2 and 1.400 rad/s^2" in text
    assert "while a limb swung baseline 0.160 m/s^2 and 1.270 rad/s^2, RAMP 0.120 m/s^2 and 0.760 rad/s^2" in text
    assert agg["ramp"]["imu_swing_ang_acc_max_rad_s2"] == 0.76
    md = render_markdown(runs, agg, [], {"holding_force_n": 0.9, "cycles": 1})
    assert "| runs that completed | 0 of 1 | 1 of 1 |" in md
    assert "| peak IMU linear acceleration, m/s^2 | 0.420 | 0.210 |" in md
    assert "| 1.75 / 3.10 |" not in md and "| 0.420 / 0.210 | 3.100 / 1.400 |" in md
    old = aggregate_runs([fake_summary("ramp", 1, 0.8)], 0.9)  # a summary from before imu_peaks
    assert np.isnan(old["ramp"]["imu_lin_acc_max_m_s2"]) and "IMU" not in findings(old, 0.9)


def test_on_the_air_table_the_report_names_the_table_not_a_terrain():
    """The table has no terrain: its walks' seed, sigma and Hurst (the config's, unused) are not reported."""
    summaries = [dict(fake_summary(p, 1, 0.8), terrain={"source": "air_table"}, world="air_table")
                 for p in ("baseline", "ramp")]
    md = render_markdown(summaries, aggregate_runs(summaries, 0.9), [], {"holding_force_n": 0.9, "cycles": 1})
    assert "1 gait cycle(s) per run on the air table;" in md
    assert "any of the 1 walk(s) on the air table." in md
    assert "| the air table | - | - | 4/4 / 4/4 |" in md
    assert "terrain(s)" not in md and "| 1 | 30 | 0.80 |" not in md
    assert terrain_key(summaries[0]) == terrain_key(summaries[1])  # one world, the runs side by side


def test_markdown_puts_the_planners_side_by_side_and_flags_forces_over_the_limit():
    summaries = fake_runs()
    md = render_markdown(summaries, aggregate_runs(summaries, 0.9), [], {"holding_force_n": 0.9, "cycles": 1})
    assert "| | baseline | RAMP |" in md
    assert "| runs with a detachment | 3 (50 %) | 0 (0 %) |" in md
    assert "| 2 | 30 | 0.50 | 2/4 / 4/4 | 2 / 0 | **0.950** / 0.430 |" in md
    assert "| 0.30 | 2 | 100 % / 0 % | 4 / 0 | 0.950 / 0.450 |" in md


@pytest.mark.slow
def test_report_folder_from_hand_made_runs(tmp_path):
    t = np.linspace(0.0, 10.0, 501)
    runs = [RunResult(s, RunSeries(t, 0.5 + 0.1 * np.sin(t), 0.3 + 0.05 * np.cos(t))) for s in fake_runs()]
    files = write_report(tmp_path, runs, {"holding_force_n": 0.9, "cycles": 1, "wall_s": 1.0})
    names = sorted(f.name for f in files.figures)
    assert names[:2] == ["overview.png", "roughness.png"] and len(names) == 2 + 6
    for f in files.figures:
        w, h = png_size(f)
        assert w > 600 and h > 300
    doc = json.loads(files.summary_json.read_text())
    assert doc["aggregates"]["baseline"]["per_hurst"]["0.30"]["detachment_rate"] == 1.0
    assert len(doc["runs"]) == 12 and doc["figures"][0] == "overview.png"
    assert "![roughness](roughness.png)" in files.report_md.read_text()
    # the overview draws the terrains where a walk failed first (then the rest), in their order
    terrains = group_by_terrain(runs)
    assert [terrain_key(t[0].summary) for t in overview_terrains(terrains, limit=4)] == [
        (1, 0.03, 0.8), (2, 0.03, 0.5), (1, 0.03, 0.3), (2, 0.03, 0.3)]
    assert [terrain_key(t[0].summary) for t in overview_terrains(terrains, limit=2)] == [
        (2, 0.03, 0.5), (1, 0.03, 0.3)]
    with pytest.raises(ReportError):  # a series whose columns disagree cannot be drawn
        RunSeries(t, t[:-1], t)


@pytest.mark.slow
def test_compare_runs_both_planners_and_writes_the_report(tmp_path):
    """A real, short comparison (no steps: the stance only) through the command line, as a user runs it."""
    out = tmp_path / "report"
    proc = subprocess.run([sys.executable, "-m", "controller.cli", "compare", "--cycles", "0", "--seeds", "1",
                           "--hurst", "0.8,0.5", "--out", str(out), "--json", "--jobs", "2"],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    printed = json.loads(proc.stdout)  # stdout is one JSON object, whatever the children print
    doc = json.loads((out / "summary.json").read_text())
    assert printed["aggregates"] == doc["aggregates"] and printed["report_md"] == str(out / "report.md")
    assert sorted(doc["aggregates"]) == ["baseline", "ramp"]
    for agg in doc["aggregates"].values():
        for key in ("runs", "detachment_rate", "total_detachments", "steps_completed", "max_contact_force_n",
                    "min_gia_margin", "per_hurst"):
            assert key in agg
        assert agg["runs"] == 2 and sorted(agg["per_hurst"]) == ["0.50", "0.80"]
    assert [(r["planner"], r["hurst"]) for r in doc["runs"]] == [
        ("baseline", 0.8), ("ramp", 0.8), ("baseline", 0.5), ("ramp", 0.5)]
    for r in doc["runs"]:
        assert r["terrain_seed"] == 1 and r["steps_requested"] == 0 and "loop" in r
        with np.load(out / r["series_file"]) as z:
            assert len(z["t_s"]) == len(z["max_hold_force_n"]) == len(z["gia_margin_m_s2"]) > 10
    md = (out / "report.md").read_text()
    assert "| | baseline | RAMP |" in md and "## Per terrain (baseline / RAMP)" in md and "--cycles 0" in md
    for name in ("overview.png", "roughness.png", "terrain-s1-h0.80-sig30mm.png", "terrain-s1-h0.50-sig30mm.png"):
        png_size(out / name)
    # compare is a small campaign: each walk's row is in the campaign's results file, which campaign redraws
    import sqlite3

    db = sqlite3.connect(out / "results.sqlite")
    assert db.execute("SELECT planner, hurst, status FROM walks ORDER BY planner, hurst").fetchall() == [
        ("baseline", 0.5, "ok"), ("baseline", 0.8, "ok"), ("ramp", 0.5, "ok"), ("ramp", 0.8, "ok")]
    db.close()
    proc = subprocess.run([sys.executable, "-m", "controller.cli", "campaign", "--redraw", str(out), "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["rates"]["ramp"]["0.50"]["walks"] == 1


@pytest.mark.slow
def test_compare_with_a_set_walks_both_planners_on_that_config(tmp_path):
    """`compare --set sim.holding_force_n=1.2`: both walks ran on it (their summaries say 1.2 N), the report
    records it, and each row's `sim` command reads the variant's setup file, which holds it."""
    import sqlite3

    from controller.config import load_config

    out = tmp_path / "report"
    proc = subprocess.run([sys.executable, "-m", "controller.cli", "compare", "--cycles", "0", "--seeds", "1",
                           "--set", "sim.holding_force_n=1.2", "--out", str(out), "--json", "--quiet"],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["sets"] == {"sim.holding_force_n": 1.2} and doc["holding_force_n"] == 1.2
    assert [(r["planner"], r["holding_force_n"]) for r in doc["runs"]] == [("baseline", 1.2), ("ramp", 1.2)]
    db = sqlite3.connect(out / "results.sqlite")
    commands = [c for (c,) in db.execute("SELECT sim_command FROM walks")]
    db.close()
    (variant,) = (out / "configs").glob("*.toml")
    assert len(commands) == 2 and all(str(variant.resolve()) in c for c in commands)
    assert load_config(variant).sim.holding_force_n == 1.2


@pytest.mark.parametrize("flags, message", [
    (["--seeds", "1,two"], "--seeds: expected whole numbers >= 0 and ranges"),
    (["--seeds", "3-1"], "--seeds: expected whole numbers >= 0 and ranges"),
    (["--hurst", "0.8,1.5"], "--hurst: expected comma-separated numbers in (0, 1)"),
    (["--hurst", "rough"], "--hurst: expected comma-separated numbers in (0, 1)"),
    (["--jobs", "0"], "--jobs: expected a whole number >= 1"),
    (["--cycles", "-1"], "--cycles: expected a whole number >= 0"),
])
def test_a_bad_flag_is_one_clear_line(tmp_path, capsys, flags, message):
    out = tmp_path / "never"
    assert main(["compare", "--out", str(out), *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("astroclimb: error: " + message), err
    assert not out.exists()  # nothing ran


@pytest.mark.parametrize("flags, message", [
    (["--set", "ramp.swing_clearance_m=0,0.005"], "--set ramp.swing_clearance_m: compare takes one value per key"),
    (["--set", "nonsense"], "--set: expected KEY=VALUE"),
    (["--set", "sim.terrain.hurst=0.5"], "--set sim.terrain.hurst: this key has its own axis: use --hurst"),
    (["--set", "gait.time_scale=2"], "--set gait.time_scale: use --time-scale"),
    (["--time-scale", "0"], "--time-scale: expected a number > 0"),
])
def test_a_bad_set_is_one_clear_line_naming_it(tmp_path, capsys, flags, message):
    out = tmp_path / "never"
    assert main(["compare", "--out", str(out), *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("astroclimb: error: " + message), err
    assert not out.exists()  # nothing ran


@pytest.mark.parametrize("item, named", [
    ("ramp.no_such_key=1", "ramp.no_such_key: unknown key"),
    ("ramp.swing_clearance_m=0.9", "ramp.swing_clearance_m: "),  # out of the loader's range
    ("gait.time_scale_x=2", "gait.time_scale_x: unknown key"),
])
def test_a_set_key_or_value_the_config_loader_refuses_is_its_own_error_before_anything_walks(
        tmp_path, capsys, item, named):
    out = tmp_path / "never"
    assert main(["compare", "--out", str(out), "--set", item]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("astroclimb: error: --set on ") and named in err[0], err
    assert not out.exists()


def test_a_set_is_one_config_for_both_planners_walks_on_every_terrain(tmp_path):
    """Not a grid: each --set is one value, laid over the base file for every walk, baseline and RAMP alike."""
    from controller.cli import build_parser
    from controller.cli.compare_cmd import plan_jobs

    args = build_parser().parse_args(["compare", "--seeds", "1,2", "--set", "sim.holding_force_n=1.2",
                                      "--set", "ramp.swing_clearance_m=0.005", "--time-scale", "2",
                                      "--out", str(tmp_path / "r")])
    plan = plan_jobs(args, tmp_path / "r")
    assert [(j.point["planner"], j.point["terrain_seed"]) for j in plan.jobs] == [
        ("baseline", 1), ("ramp", 1), ("baseline", 2), ("ramp", 2)]
    assert len({j.config_hash for j in plan.jobs}) == 1  # one config for all four walks
    assert plan.sets == {"sim.holding_force_n": 1.2, "ramp.swing_clearance_m": 0.005, "gait.time_scale": 2.0}
    table = plan.jobs[0].config_table
    assert table["sim"]["holding_force_n"] == 1.2 and table["ramp"]["swing_clearance_m"] == 0.005
    assert table["gait"]["time_scale"] == 2.0
    assert plan.config.sim.holding_force_n == 1.2
    assert not (tmp_path / "r").exists()  # planning writes nothing


def test_lists_parse_and_drop_duplicates():
    assert parse_seeds("3, 1,3") == [3, 1] and parse_seeds(None) == [None]
    assert parse_seeds("1-3,7") == [1, 2, 3, 7]  # ranges, as campaign takes them
    assert parse_hurst("0.8,0.5,0.8") == [0.8, 0.5] and parse_hurst(None) == [None]
    with pytest.raises(ConfigError, match="--hurst"):
        parse_hurst("0")
