"""`campaign` and `compare` with goals and terrain files as grid axes (controller/cli/campaign/goals.py).

``--goal G`` is repeated for each value of the goal axis (a value's commas are its own; a route of
waypoints is one value, ``X1,Y1;X2,Y2``, split into several `sim --goal` flags), ``--max-steps`` and
``--start`` go to every walk, ``--terrain FILE`` is repeated for each value of the terrain axis (the fractal's
seeds, Hurst and sigma refused beside it). The rows gain goal and terrain-file columns (an older results file
gains them on open), and the report the rate of goals reached with its Wilson interval.

Most of it needs no walk: the grid, the stored rows and the report are checked on hand-made summaries, and
one campaign runs in this process on an inline engine with a stand-in walk that reads its flags as the real
walk does (the machinery is the campaign's, only the engine and the walk are replaced). The slow test is a
real campaign on a local Ray: one seed, one goal, both planners.
"""

from __future__ import annotations

import json
import shlex
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from controller.cli import build_parser, join_signed_values, main
from controller.cli.campaign.goals import parse_goal, parse_goal_axis, parse_start, parse_terrain_axis
from controller.cli.campaign.grid import build_grid, point_key
from controller.cli.campaign.report import goal_rates, rates, render_markdown, wilson
from controller.cli.campaign.store import _ADDED_WALK_COLUMNS, RESULTS_FILE, Store, goal_columns
from controller.cli.campaign.walk import sim_args, walk_entry
from controller.config import DEFAULT_CONFIG
from tests.controller.campaign_files import old_results_file

PINNED = "test-pinned"  # --code-version: the rows' key does not move when someone edits the checkout mid-test
GOAL_COLUMNS = ("goal", "reached", "goal_error_m", "goal_steps", "goal_time_s", "path_length_m", "terrain_file",
                "terrain_sha256")


def flat_map(path: Path, n: int = 256) -> Path:
    """A flat .npy height map, n x n cells (at the config's 5 mm: about 1.28 m a side, centred on 0)."""
    np.save(path, np.zeros((n, n)))
    return path


def grid_of(tmp_path, *, goals=(None,), seeds=(1,), hursts=(None,), planners=("baseline", "ramp"), start=None,
            files=(), max_steps=80, faults=None):
    from controller.cli.campaign.faults import parse_fault_axis

    return build_grid(config=DEFAULT_CONFIG, planners=list(planners), seeds=list(seeds), hursts=list(hursts),
                      sigmas=[None], sets={}, cycles=1, rate_hz=None, out=tmp_path, goals=list(goals),
                      max_steps=max_steps, start=start, terrain_files=parse_terrain_axis(files, 0.005),
                      faults=parse_fault_axis(faults))


def rows_of(out):
    db = sqlite3.connect(out / RESULTS_FILE)
    db.row_factory = sqlite3.Row
    try:
        return [dict(r) for r in db.execute("SELECT * FROM walks ORDER BY id")]
    finally:
        db.close()


# ------------------------------------------------------------------------------------------ the flags

def test_a_goal_value_keeps_its_commas_and_is_written_one_way():
    assert parse_goal("0.10,0.0") == "0.1,0" and parse_goal(" -0.3 , 0.05 , 90 ") == "-0.3,0.05,90"
    assert parse_goal("0.1,-0.0") == "0.1,0"  # -0 is 0
    assert parse_goal("0.1,0;0.2,0.05,45") == "0.1,0;0.2,0.05,45"  # a route: waypoints joined by ';'
    # each --goal is one value of the axis, duplicates (the same goal written two ways) dropped
    assert parse_goal_axis(["0.1,0", "0.10,0.00", "0,0.1"]) == ["0.1,0", "0,0.1"]
    assert parse_goal_axis(None) == [None] and parse_start("0,0.05,-30") == "0,0.05,-30" and parse_start(None) is None


def test_the_flags_parse_as_repeated_values(tmp_path):
    args = build_parser().parse_args(join_signed_values(
        ["campaign", "--goal", "0.1,0", "--goal", "-0.05,0.02", "--goal=0.1,0;0.2,0", "--max-steps", "30",
         "--start", "0,0.01", "--terrain", str(tmp_path / "a.npy"), "--terrain", str(tmp_path / "b.npy")]))
    assert args.goal == ["0.1,0", "-0.05,0.02", "0.1,0;0.2,0"] and args.max_steps == 30 and args.start == "0,0.01"
    assert args.terrain == [tmp_path / "a.npy", tmp_path / "b.npy"]
    compare = build_parser().parse_args(["compare", "--goal", "0.1,0", "--terrain", "x.npy", "--max-steps", "5"])
    assert (compare.goal, compare.terrain, compare.max_steps) == (["0.1,0"], [Path("x.npy")], 5)


@pytest.mark.parametrize("flags, message", [
    (["--goal", "0.1"], "--goal '0.1': expected X,Y or X,Y,YAW_DEG"),
    (["--goal", "0.1,zero"], "--goal '0.1,zero': expected numbers X,Y[,YAW_DEG]"),
    (["--goal", "0.1,0;0.2"], "--goal '0.1,0;0.2': waypoint 2 of 2: expected X,Y or X,Y,YAW_DEG"),
    (["--goal", "0.1,0;"], "--goal '0.1,0;': waypoint 2 of 2: an empty waypoint"),
    (["--goal", "0.1,nan"], "--goal '0.1,nan': expected finite numbers"),
    (["--goal", "0.1,0", "--max-steps", "0"], "--max-steps: expected a whole number >= 1, got 0"),
    (["--start", "0"], "--start: expected X,Y or X,Y,YAW_DEG"),
    (["--start", "0,0;0.1,0"], "--start '0,0;0.1,0': one place"),
    (["--goal", "3,0"], "--goal 3,0: off the map"),  # the grid checks every goal on every terrain's map
])
def test_a_bad_goal_flag_is_one_clear_line_naming_it_and_nothing_runs(tmp_path, capsys, flags, message):
    for command in ("campaign", "compare"):
        out = tmp_path / f"never-{command}"
        assert main([command, "--out", str(out), *flags]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("astroclimb: error: ") and message in err[0], (command, err)
        assert not out.exists()


def test_a_bad_terrain_file_is_one_clear_line_before_any_walk(tmp_path, capsys):
    flat = flat_map(tmp_path / "flat.npy")
    (tmp_path / "notes.txt").write_text("rock")
    (tmp_path / "bad.npy").write_text("not numpy")
    cases = [
        (["--terrain", str(tmp_path / "missing.npy")], f"--terrain {tmp_path / 'missing.npy'}: no such file"),
        (["--terrain", str(tmp_path)], "not a file"),
        (["--terrain", str(tmp_path / "notes.txt")], "expected a scan or a height map (.pcd, .ply, .npy), got .txt"),
        (["--terrain", str(tmp_path / "bad.npy")], "cannot read it as a .npy height map"),
        (["--terrain", str(flat), "--seeds", "1-3", "--hurst", "0.5"],
         "--terrain: --seeds, --hurst describe the generated fractal terrain and do not apply to a terrain file"),
        (["--terrain", str(flat), "--goal", "0.7,0"], "--goal 0.7,0: off the map"),
    ]
    for command in ("campaign", "compare"):
        for flags, message in cases:
            out = tmp_path / "never"
            assert main([command, "--out", str(out), *flags]) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and message in err[0], (command, flags, err)
            assert not out.exists()


def test_the_help_says_how_values_are_separated(capsys):
    with pytest.raises(SystemExit):
        main(["campaign", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "repeat the flag for more values of the axis" in text and "X1,Y1;X2,Y2" in text
    assert "--goal=-0.3,0" in text and "--seeds, --hurst and --sigma do not apply" in text


# ------------------------------------------------------------------------------------------ the grid

def test_a_point_without_goals_keeps_its_old_key(tmp_path):
    (job, _) = grid_of(tmp_path).jobs
    assert job.point_key == ('{"cycles":1,"hurst":0.8,"planner":"baseline","rate_hz":null,"sets":{},'
                             '"sigma_m":0.03,"terrain_seed":1}')
    assert "--goal" not in " ".join(job.sim_flags()) and "--cycles 1" in job.sim_command()


def test_goals_are_an_axis_beside_the_planners_and_each_walk_gets_its_flags(tmp_path):
    grid = grid_of(tmp_path, goals=parse_goal_axis(["0.1,0", "-0.05,0.02;0.1,0,90"]), seeds=(1, 2), max_steps=12,
                   start="0,0.01")
    assert len(grid.jobs) == 2 * 2 * 2 and len({j.point_key for j in grid.jobs}) == 8
    assert [(j.point["terrain_seed"], j.point["goal"], j.planner) for j in grid.jobs[:4]] == [
        (1, "0.1,0", "baseline"), (1, "0.1,0", "ramp"),  # a goal's two planners side by side
        (1, "-0.05,0.02;0.1,0,90", "baseline"), (1, "-0.05,0.02;0.1,0,90", "ramp")]
    assert grid.axes["goals"] == ["0.1,0", "-0.05,0.02;0.1,0,90"]
    job = grid.jobs[2]
    assert job.point == {"planner": "baseline", "terrain_seed": 1, "hurst": 0.8, "sigma_m": 0.03, "cycles": None,
                         "rate_hz": None, "sets": {}, "goal": "-0.05,0.02;0.1,0,90", "max_steps": 12,
                         "start": "0,0.01"}
    flags = job.sim_flags()
    assert flags[flags.index("--planner"):flags.index("--planner") + 8] == [
        "--planner", "baseline", "--terrain-seed", "1", "--sigma", "0.03", "--hurst", "0.8"]
    assert "--goal=-0.05,0.02" in flags and "--goal=0.1,0,90" in flags and "--cycles" not in flags
    assert flags[flags.index("--max-steps") + 1] == "12" and "--start=0,0.01" in flags
    # the walk parses them as `sim` does: the route's waypoints in order, the step limit, the start
    args = sim_args(job)
    assert args.goal == ["-0.05,0.02", "0.1,0,90"] and args.max_steps == 12 and args.start == "0,0.01"
    # and the row's command line walks it again alone (a leading minus sign stays with its flag)
    parsed = build_parser().parse_args(join_signed_values(shlex.split(job.sim_command())[1:]))
    assert parsed.command == "sim" and parsed.goal == ["-0.05,0.02", "0.1,0,90"] and parsed.max_steps == 12
    assert job.label() == "baseline seed 1 Hurst 0.80 sigma 30 mm goal -0.05,0.02;0.1,0,90 from 0,0.01"


def test_terrain_files_are_an_axis_keyed_by_path_and_content(tmp_path):
    a, b = flat_map(tmp_path / "a.npy"), flat_map(tmp_path / "b.npy", 200)
    grid = grid_of(tmp_path, goals=["0.1,0"], files=[a, b, a])  # a file given twice is one value
    assert [(Path(j.point["terrain_file"]).name, j.planner) for j in grid.jobs] == [
        ("a.npy", "baseline"), ("a.npy", "ramp"), ("b.npy", "baseline"), ("b.npy", "ramp")]
    job = grid.jobs[0]
    assert job.point["terrain_file"] == str(a.resolve()) and len(job.point["terrain_sha256"]) == 64
    assert (job.point["terrain_seed"], job.point["hurst"], job.point["sigma_m"]) == (None, None, None)
    assert grid.axes["terrain_files"] == [str(a.resolve()), str(b.resolve())] and "seeds" not in grid.axes
    flags = job.sim_flags()
    assert flags[flags.index("--terrain") + 1] == str(a.resolve()) and "--terrain-seed" not in flags
    assert "--hurst" not in flags and "--sigma" not in flags
    args = sim_args(job)
    assert args.terrain == a.resolve() and args.goal == ["0.1,0"]
    assert job.label() == "baseline terrain a.npy goal 0.1,0"
    # the key follows the file's bytes: an edited file is another terrain, walked again on --resume
    before = job.point_key
    np.save(a, np.full((256, 256), 0.001))
    assert grid_of(tmp_path, goals=["0.1,0"], files=[a]).jobs[0].point_key != before
    # a periodic walk on a file keeps its cycles
    assert grid_of(tmp_path, files=[b]).jobs[0].point["cycles"] == 1


def test_random_faults_of_a_walk_to_a_goal_fall_within_its_max_steps(tmp_path):
    grid = grid_of(tmp_path, goals=["0.1,0"], max_steps=8, faults="random:3")
    span = 8 * 3.5  # the shipped gait's step is 3.5 s
    baseline, ramp = grid.jobs
    assert baseline.point["faults"] == ramp.point["faults"] and len(baseline.point["faults"]) == 3
    assert all(0 <= float(f.split("@")[1]) < span for f in baseline.point["faults"])


# ------------------------------------------------------------------------------------------ the rows

def goal_summary(planner="ramp", *, reached=True, error_m=0.002, steps=6, terrain=None, target=((0.1, 0.0),)):
    s = {"planner": planner, "terrain_seed": 1, "hurst": 0.8, "sigma_m": 0.03, "steps_completed": steps,
         "steps_requested": 80, "final_phase": "done", "hold_reason": "", "detachments": [], "adrift": False,
         "max_contact_force_n": 0.5, "min_gia_margin": 0.3, "speed_m_s": 0.005, "distance_m": 0.1,
         "holding_force_n": 0.9, "terrain": terrain or {"source": "fractal"},
         "goal": {"target": [list(t) for t in target], "reached": reached, "error_m": error_m, "yaw_error_deg": None,
                  "steps": steps, "path_length_m": 0.107, "time_s": 21.0, "judged_by": "truth", "estimate": None,
                  "why_not": "" if reached else f"step limit: {steps} steps without reaching the goal"}}
    return s


def ok_outcome(summary):
    return {"status": "ok", "summary": summary, "wall_s": 1.0, "cpu_s": 1.0, "host": "h", "pid": 1,
            "node_id": None, "worker_code_version": PINNED}


def test_a_row_holds_the_goal_and_the_terrain_file(tmp_path):
    flat = flat_map(tmp_path / "flat.npy")
    grid = grid_of(tmp_path, goals=["0.1,0"], files=[flat])
    job = grid.jobs[1]
    sha = job.point["terrain_sha256"]
    terrain = {"source": "file", "provenance": {"path": str(flat), "sha256": sha, "format": "npy"}}
    store = Store(tmp_path / RESULTS_FILE)
    try:
        row = store.append(job, ok_outcome(goal_summary(terrain=terrain)), code_version=PINNED, git_describe=None,
                           campaign_id=None)
        failed = store.append(grid.jobs[0], {"status": "error", "summary": None, "error": "ValueError: x"},
                              code_version=PINNED, git_describe=None, campaign_id=None)
        stored = {r["id"]: r for r in store.rows()}
    finally:
        store.close()
    r = stored[row["id"]]
    assert {c: r[c] for c in GOAL_COLUMNS} == {
        "goal": "0.1,0", "reached": 1, "goal_error_m": 0.002, "goal_steps": 6, "goal_time_s": 21.0,
        "path_length_m": 0.107, "terrain_file": str(flat.resolve()), "terrain_sha256": sha}
    assert (r["terrain_seed"], r["hurst"], r["cycles"]) == (None, None, None)
    f = stored[failed["id"]]  # a walk that raised: its goal and file from the point, no figures
    assert (f["goal"], f["reached"], f["goal_error_m"], f["terrain_file"], f["terrain_sha256"]) == (
        "0.1,0", None, None, str(flat.resolve()), sha)


def test_the_goal_columns_of_a_summary_alone_and_of_a_walk_without_a_goal():
    cols = goal_columns({}, goal_summary(reached=False, error_m=float("nan"), target=((-0.3, 0.0), (0.1, 0.0, 90.0))))
    assert cols["goal"] == "-0.3,0;0.1,0,90" and cols["reached"] == 0 and cols["goal_error_m"] is None
    plain = goal_columns({"planner": "ramp"}, {"final_phase": "done", "terrain": {"source": "fractal"}})
    assert all(v is None for v in plain.values())


def test_an_older_results_file_gains_the_goal_columns_and_keeps_its_rows(tmp_path):
    path = tmp_path / RESULTS_FILE
    before_goals = tuple(c for c in _ADDED_WALK_COLUMNS if c[0] not in GOAL_COLUMNS)
    old_results_file(path, before_goals, dict(point_key="{}", config_hash="h", code_version="old", status="ok",
                                              planner="ramp", hurst=0.8, cycles=1, final_phase="done", ending="done"))
    store = Store(path)
    try:
        (old,) = store.rows()
        assert all(old[c] is None for c in GOAL_COLUMNS)  # the new columns, empty in the old row
        job = grid_of(tmp_path, goals=["0.1,0"], planners=["ramp"]).jobs[0]
        store.append(job, ok_outcome(goal_summary()), code_version=PINNED, git_describe=None, campaign_id=None)
        rows = store.rows()
    finally:
        store.close()
    assert [(r["goal"], r["reached"]) for r in rows] == [(None, None), ("0.1,0", 1)]
    assert goal_rates(rows)["ramp"]["all"]["walks"] == 1  # the old walk had no goal: not counted


# ------------------------------------------------------------------------------------------ the report

def goal_row(planner, seed, goal="0.1,0", *, reached=True, error_m=0.003, steps=6, status="ok", hurst=0.8,
             terrain_file=None):
    ok = status == "ok"
    return {"status": status, "planner": planner, "terrain_seed": seed, "hurst": hurst, "sigma_m": 0.03,
            "cycles": None, "rate_hz": None, "sets": "{}", "code_version": "v1", "host": "test",
            "point_key": json.dumps({"planner": planner, "terrain_seed": seed, "goal": goal}),
            "error": None if ok else "ValueError: no foothold", "sim_command": "astroclimb sim ...",
            "detachments": 0 if ok else None, "adrift": 0 if ok else None, "max_contact_force_n": 0.5 if ok else None,
            "min_gia_margin": 0.3 if ok else None, "speed_m_s": 0.005 if ok else None, "wall_s": 10.0 if ok else None,
            "cpu_s": 9.0 if ok else None, "holding_force_n": 0.9, "ending": "done" if ok else "error",
            "goal": goal, "reached": (int(reached) if ok else None), "goal_error_m": error_m if ok else None,
            "goal_steps": steps if ok else None, "goal_time_s": 3.5 * steps if ok else None,
            "path_length_m": 0.1 if ok else None, "terrain_file": terrain_file, "terrain_sha256": None}


def test_the_rate_of_goals_reached_with_its_interval_and_the_medians_of_the_reached():
    rows = [goal_row("ramp", s, reached=True, error_m=0.001 * s, steps=5 + s) for s in (1, 2, 3)]
    rows += [goal_row("ramp", 4, reached=False, error_m=0.05, steps=80), goal_row("ramp", 5, status="error")]
    rows += [goal_row("baseline", s, reached=s == 1) for s in (1, 2, 3, 4)]
    out = goal_rates(rows)
    assert list(out) == ["baseline", "ramp"]
    ramp = out["ramp"]["all"]
    assert (ramp["walks"], ramp["failed"], ramp["reached"], ramp["reached_rate"]) == (4, 1, 3, 0.75)
    assert (ramp["reached_ci_low"], ramp["reached_ci_high"]) == wilson(3, 4)
    assert ramp["error_median_m"] == pytest.approx(0.002) and ramp["steps_median"] == 7.0  # the reached ones only
    assert ramp["time_median_s"] == pytest.approx(24.5) and ramp["not_reached_error_median_m"] == 0.05
    base = out["baseline"]["all"]
    assert (base["reached"], base["walks"]) == (1, 4) and (base["reached_ci_low"], base["reached_ci_high"]) == wilson(1, 4)
    assert out["ramp"]["by"] == {}  # one goal, one terrain: nothing to break down
    none_reached = goal_rates([goal_row("ramp", 1, reached=False)])["ramp"]["all"]
    assert none_reached["reached"] == 0 and none_reached["error_median_m"] is None and none_reached["reached_ci_low"] == 0


def test_the_goal_rates_per_value_of_each_axis_that_varies():
    rows = [goal_row(p, s, g, reached=(g == "0.1,0"), hurst=h) for p in ("baseline", "ramp") for g in ("0.1,0", "0,0.1")
            for h in (0.8, 0.3) for s in (1, 2)]
    by = goal_rates(rows)["ramp"]["by"]
    assert list(by) == ["goal", "hurst"]
    assert list(by["goal"]) == ["goal 0.1,0", "goal 0,0.1"] and list(by["hurst"]) == ["Hurst 0.80", "Hurst 0.30"]
    assert by["goal"]["goal 0.1,0"]["reached_rate"] == 1.0 and by["goal"]["goal 0,0.1"]["reached_rate"] == 0.0
    assert by["hurst"]["Hurst 0.30"]["walks"] == 4 and by["hurst"]["Hurst 0.30"]["reached"] == 2
    files = [goal_row("ramp", None, hurst=None, terrain_file=f"/data/{n}.npy", reached=n == "a") for n in ("a", "b")]
    by = goal_rates(files)["ramp"]["by"]
    assert list(by) == ["terrain_file"] and by["terrain_file"]["a.npy"]["reached"] == 1
    assert list(rates(files)["ramp"]) == ["a.npy", "b.npy"]  # a file's walks where a Hurst would be


def test_the_report_has_the_goals_section_and_walks_without_goals_report_as_before():
    rows = [goal_row("ramp", s, reached=s != 3) for s in (1, 2, 3)] + [goal_row("baseline", 1)]
    md = render_markdown(rows, {"config": "c.toml"})
    assert "## Goals reached" in md
    lo, hi = wilson(2, 3)
    assert f"| ramp | *all* |  | 3 | 2 (67 %, {lo * 100:.0f} %-{hi * 100:.0f} %) | 3.0 | 6 | 21.0 | 3.0 | 0 |" in md
    plain = [dict(goal_row("ramp", 1), goal=None, reached=None, cycles=1, point_key="{}")]
    assert "Goals reached" not in render_markdown(plain, {}) and goal_rates(plain) == {}
    files = [goal_row("ramp", None, hurst=None, terrain_file="/data/rock.npy")]
    md = render_markdown(files, {})
    assert "| variant | Hurst or terrain file |" in md and "| ramp | rock.npy | 1 | 0 |" in md


class InlineEngine:
    """Walks each job in this process, one after the other (the campaign's engine interface)."""

    name = "inline"

    def __init__(self, address=None, num_cpus=None):
        pass

    def start(self):
        return {"address": "inline", "nodes": 1, "cpus": 1}

    def run(self, jobs, walk):
        for job in jobs:
            yield job, walk_entry(walk, job)

    def close(self):
        pass


def walk_to_the_goal_it_was_given(job):
    """A stand-in walk that reads its flags as the real walk does and reaches goals with x <= 0.1 m only."""
    args = sim_args(job)
    last = [float(v) for v in args.goal[-1].split(",")]
    reached = last[0] <= 0.1
    terrain = {"source": "fractal"} if args.terrain is None else {
        "source": "file", "provenance": {"path": str(args.terrain), "sha256": job.point["terrain_sha256"]}}
    return goal_summary(job.planner, reached=reached, error_m=0.001 if reached else 0.04,
                        steps=6 if reached else args.max_steps, terrain=terrain,
                        target=[[float(v) for v in g.split(",")] for g in args.goal])


def test_a_campaign_with_goals_and_terrain_files_from_flags_to_report(tmp_path, monkeypatch, capsys):
    import controller.cli.campaign.engine as engine

    monkeypatch.setattr(engine, "RayEngine", InlineEngine)
    monkeypatch.setattr(engine, "check_campaign_install", lambda: None)
    from controller.cli.campaign_cmd import campaign, human

    a, b = flat_map(tmp_path / "a.npy"), flat_map(tmp_path / "b.npy")
    out = tmp_path / "c"
    flags = ["campaign", "--goal", "0.1,0", "--goal", "0.05,0;0.2,0", "--max-steps", "20", "--terrain", str(a),
             "--terrain", str(b), "--out", str(out), "--quiet", "--code-version", PINNED]
    doc = campaign(build_parser().parse_args(flags), walk=walk_to_the_goal_it_was_given)
    assert (doc["walks"], doc["walked"], doc["failed"]) == (8, 8, 0)
    rows = rows_of(out)
    assert sorted((Path(r["terrain_file"]).name, r["goal"], r["planner"], r["reached"]) for r in rows) == sorted(
        (f, g, p, int(g == "0.1,0")) for f in ("a.npy", "b.npy") for g in ("0.1,0", "0.05,0;0.2,0")
        for p in ("baseline", "ramp"))
    assert {r["goal_steps"] for r in rows} == {6, 20} and all(len(r["terrain_sha256"]) == 64 for r in rows)
    assert all("--max-steps 20" in r["sim_command"] and "--terrain" in r["sim_command"] for r in rows)
    for planner in ("baseline", "ramp"):
        g = doc["goals"][planner]
        assert (g["all"]["walks"], g["all"]["reached"]) == (4, 2)
        assert (g["all"]["reached_ci_low"], g["all"]["reached_ci_high"]) == wilson(2, 4)
        assert g["by"]["goal"]["goal 0.1,0"]["reached_rate"] == 1.0 and g["by"]["goal"]["goal 0.05,0;0.2,0"][
            "reached_rate"] == 0.0
        assert sorted(g["by"]["terrain_file"]) == ["a.npy", "b.npy"]
        assert sorted(doc["rates"][planner]) == ["a.npy", "b.npy"]
    md = (out / "report.md").read_text()
    assert "## Goals reached" in md and "| ramp | goal | goal 0.1,0 | 2 | 2 (100 %" in md
    assert not (out / "campaign.png").exists()  # the figure is of the fractal walks (a file has no Hurst)
    text = human(doc)
    assert "ramp     goals: reached 2/4 (50 %" in text and "terrain a.npy" in text
    # resume walks nothing; a grown goal axis walks only the new goal
    doc = campaign(build_parser().parse_args([*flags, "--resume"]), walk=walk_to_the_goal_it_was_given)
    assert (doc["walks"], doc["walked"], doc["skipped"]) == (8, 0, 8)
    doc = campaign(build_parser().parse_args([*flags, "--goal", "0,0.05", "--resume"]),
                   walk=walk_to_the_goal_it_was_given)
    assert (doc["walks"], doc["walked"], doc["skipped"]) == (12, 4, 8)
    # the redraw reads the rows alone
    assert main(["campaign", "--redraw", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["goals"]["ramp"]["all"]["walks"] == 6


def test_a_fault_free_campaign_without_goals_keeps_resuming_its_old_rows(tmp_path, monkeypatch):
    """An old results file (its points keyed before the goal axis) resumes: nothing walked again."""
    import controller.cli.campaign.engine as engine

    monkeypatch.setattr(engine, "RayEngine", InlineEngine)
    monkeypatch.setattr(engine, "check_campaign_install", lambda: None)
    from controller.cli.campaign_cmd import campaign
    from tests.controller.test_campaign_walks import fake_summary

    out = tmp_path / "c"
    grid = grid_of(tmp_path, seeds=(1, 2))
    out.mkdir()
    store = Store(out / RESULTS_FILE)
    try:
        for job in grid.jobs:  # the rows as the code before goals stored them: the same keys
            old_key = json.dumps({k: job.point[k] for k in ("planner", "terrain_seed", "hurst", "sigma_m", "cycles",
                                                            "rate_hz", "sets")}, sort_keys=True, separators=(",", ":"))
            assert old_key == job.point_key == point_key(job.point)
            store.append(job, ok_outcome(fake_summary(job)), code_version=PINNED, git_describe=None, campaign_id=None)
    finally:
        store.close()
    doc = campaign(build_parser().parse_args(["campaign", "--seeds", "1-2", "--out", str(out), "--quiet",
                                              "--code-version", PINNED, "--resume"]), walk=fake_summary)
    assert (doc["walks"], doc["walked"], doc["skipped"]) == (4, 0, 4) and "goals" not in doc


# ------------------------------------------------------------------------------------------ compare

def test_compare_plans_one_series_file_per_walk_and_reports_the_goals(tmp_path):
    from controller.cli.compare_cmd import add_goal_report, plan_jobs
    from controller.report import ReportFiles

    args = build_parser().parse_args(["compare", "--seeds", "1", "--goal", "0.1,0", "--goal", "0,0.1",
                                      "--max-steps", "9", "--out", str(tmp_path / "r")])
    plan = plan_jobs(args, tmp_path / "r")
    assert [(j.planner, j.point["goal"]) for j in plan.jobs] == [
        ("baseline", "0.1,0"), ("ramp", "0.1,0"), ("baseline", "0,0.1"), ("ramp", "0,0.1")]
    assert len({j.series_path for j in plan.jobs}) == 4 and all("--max-steps 9" in j.sim_command() for j in plan.jobs)
    flat = flat_map(tmp_path / "flat.npy")
    args = build_parser().parse_args(["compare", "--terrain", str(flat), "--goal", "0.1,0", "--out", str(tmp_path / "r")])
    (b, r) = plan_jobs(args, tmp_path / "r").jobs
    assert "--terrain" in b.sim_flags() and Path(b.series_path).name == "baseline-t1-flat.npz"
    # the report: summary.json's goals and report.md's section, from the walks' summaries
    (tmp_path / "rep").mkdir()
    files = ReportFiles(tmp_path / "rep" / "summary.json", tmp_path / "rep" / "report.md")
    files.summary_json.write_text(json.dumps({"aggregates": {}, "runs": []}))
    files.report_md.write_text("# astroclimb compare\n")
    summaries = [goal_summary("baseline", reached=False, error_m=0.03, steps=9), goal_summary("ramp")]
    add_goal_report(files, summaries)
    doc = json.loads(files.summary_json.read_text())
    assert doc["goals"]["ramp"]["all"]["reached"] == 1 and doc["goals"]["baseline"]["all"]["reached"] == 0
    assert doc["goals"]["baseline"]["all"]["reached_ci_high"] == pytest.approx(wilson(0, 1)[1])
    md = files.report_md.read_text()
    assert "## Goals reached" in md and "| ramp | seed 1, Hurst 0.80 | 0.1,0 | yes | 2.0 | 6 |" in md
    assert "| baseline | seed 1, Hurst 0.80 | 0.1,0 | no | 30.0 | 9 |" in md and "step limit: 9 steps" in md
    before = files.report_md.read_text()
    add_goal_report(files, [dict(s, goal=None) for s in summaries])  # no goal: the report is left as it was
    assert files.report_md.read_text() == before


# ------------------------------------------------------------------------------------------ a real campaign

@pytest.mark.slow  # a local Ray and two real walks
def test_a_real_campaign_of_one_seed_one_goal_and_both_planners_reaches_it(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["campaign", "--goal", "0.05,0.0", "--hurst", "0.5", "--seeds", "1", "--cpus", "2",
                 "--out", str(out), "--json", "--quiet", "--code-version", PINNED]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc["walks"], doc["walked"], doc["failed"]) == (2, 2, 0)
    rows = rows_of(out)
    assert sorted(r["planner"] for r in rows) == ["baseline", "ramp"]
    for r in rows:
        summary = json.loads(r["summary"])
        assert r["status"] == "ok" and r["goal"] == "0.05,0" and r["reached"] == 1, summary.get("goal")
        assert r["goal_error_m"] == summary["goal"]["error_m"] <= summary["goal"]["tolerance_m"]
        assert r["goal_steps"] == summary["goal"]["steps"] >= 1 and r["path_length_m"] > 0.02
        assert r["cycles"] is None and r["terrain_file"] is None and "--goal=0.05,0" in r["sim_command"]
    for planner in ("baseline", "ramp"):
        g = doc["goals"][planner]["all"]
        assert (g["walks"], g["reached"], g["reached_rate"]) == (1, 1, 1.0)
        assert (g["reached_ci_low"], g["reached_ci_high"]) == wilson(1, 1)
    assert "## Goals reached" in (out / "report.md").read_text()
    print({r["planner"]: (r["goal_error_m"], r["goal_steps"], r["wall_s"]) for r in rows})
