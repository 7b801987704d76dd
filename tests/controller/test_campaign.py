"""`astroclimb campaign` on a local Ray (one instance for the module, 2 CPUs): a 4-walk campaign of real
(stance-only) walks and its rows, a row re-run alone, resume, a walk that raises, a worker killed (retried
once, then a lost row; the campaign completes), Ctrl-C with every finished row kept, the report redrawn, and
one clear line for a bad flag or a missing Ray.

Walks that must fail or die are stand-in walk functions (tests/controller/test_campaign_walks.py, which a
worker imports by name, and which imports next to nothing): the machinery is the campaign's, only the walk
is replaced. Nothing waits on the clock: each
assertion follows from the campaign having returned.
"""

import json
import shlex
import sqlite3
import struct

import pytest

import ray  # the campaign extra; the test extra includes it

from controller.cli import build_parser, main
from controller.cli.campaign.engine import ProcessEngine
from controller.cli.campaign.grid import build_grid, config_table, parse_seed_ranges, parse_sets, table_hash
from controller.cli.campaign.report import rates, wilson
from controller.cli.campaign.walk import walk_entry
from controller.cli.campaign_cmd import campaign
from controller.config import DEFAULT_CONFIG, config_from_table, load_config
from tests.controller.test_campaign_walks import DyingWalk, walk_raising_on_seed_2

PINNED = "test-pinned"  # --code-version: the rows' key does not move when someone edits the checkout mid-test


@pytest.fixture(scope="module")
def local_ray():
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", data[16:24])


def args_of(*argv):
    return build_parser().parse_args(["campaign", *argv])


def rows_of(out):
    db = sqlite3.connect(out / "results.sqlite")
    db.row_factory = sqlite3.Row
    try:
        return [dict(r) for r in db.execute("SELECT * FROM walks ORDER BY id")]
    finally:
        db.close()


# ------------------------------------------------------------------------- the campaign on Ray

@pytest.mark.slow  # real walks on Ray
def test_four_real_walks_on_local_ray_then_resume_walks_nothing(local_ray, tmp_path, capsys):
    out = tmp_path / "c"
    flags = ["--seeds", "1-2", "--planners", "ramp,baseline", "--cycles", "0", "--out", str(out), "--json", "--quiet",
             "--code-version", PINNED]
    assert main(["campaign", *flags]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc["walks"], doc["walked"], doc["failed"], doc["engine"]) == (4, 4, 0, "ray")
    assert doc["results"] == str(out / "results.sqlite") and (out / "results.sqlite").exists()
    assert sorted(doc["rates"]) == ["baseline", "ramp"]
    for planner in ("baseline", "ramp"):
        cell = doc["rates"][planner]["0.80"]
        assert cell["walks"] == 2 and cell["detachment_rate"] == 0.0 and cell["adrift_rate"] == 0.0
        assert cell["ci_low"] == 0.0 and cell["ci_high"] == pytest.approx(wilson(0, 2)[1])
    assert doc["walks_per_cpu_hour"] > 0
    rows = rows_of(out)
    assert len(rows) == 4 and {r["status"] for r in rows} == {"ok"}
    assert sorted((r["planner"], r["terrain_seed"]) for r in rows) == [
        ("baseline", 1), ("baseline", 2), ("ramp", 1), ("ramp", 2)]
    for r in rows:
        assert r["code_version"] == PINNED and r["worker_code_version"] and r["host"] and r["wall_s"] > 0
        assert r["config_hash"] == doc["config_hashes"][0]
        summary = json.loads(r["summary"])  # every field of the `sim` summary
        for key in ("planner", "terrain_seed", "steps_completed", "detachments", "adrift", "max_contact_force_n",
                    "min_gia_margin", "loop", "transitions", "monitor_events", "sim_time_s"):
            assert key in summary
        assert json.loads(r["point_key"])["terrain_seed"] == r["terrain_seed"]
    md = (out / "report.md").read_text()
    assert "95 % Wilson" in md and "| ramp | 0.80 | 2 | 0 |" in md
    assert png_size(out / "campaign.png")[0] > 600

    # a row re-runs alone: its stored `sim` command gives the same walk
    row = rows[0]
    argv = shlex.split(row["sim_command"])
    assert argv[:2] == ["astroclimb", "sim"]
    assert main(argv[1:]) == 0
    again = json.loads(capsys.readouterr().out)
    first = json.loads(row["summary"])
    for key in ("max_contact_force_n", "min_gia_margin", "distance_m", "steps_completed", "sim_time_s"):
        assert again[key] == first[key], key

    # resume: nothing left to walk; without --resume the folder is refused
    assert main(["campaign", *flags, "--resume"]) == 0
    doc2 = json.loads(capsys.readouterr().out)
    assert (doc2["walks"], doc2["walked"], doc2["skipped"], doc2["failed"]) == (4, 0, 4, 0)
    assert doc2["rates"] == doc["rates"] and len(rows_of(out)) == 4
    assert main(["campaign", *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "already holds 4 walk(s): add --resume" in err[0]

    # redraw: from the file, walking nothing
    (out / "report.md").unlink()
    assert main(["campaign", "--redraw", str(out), "--json"]) == 0
    doc3 = json.loads(capsys.readouterr().out)
    assert doc3["walks"] == 4 and doc3["walked"] == 0 and doc3["rates"] == doc["rates"]
    assert (out / "report.md").exists()


@pytest.mark.slow  # Ray
def test_a_walk_that_raises_is_a_failed_row_and_the_grid_grows_on_resume(local_ray, tmp_path):
    out = tmp_path / "c"
    flags = ["--seeds", "1-2", "--cycles", "1", "--out", str(out), "--quiet", "--code-version", PINNED]
    doc = campaign(args_of(*flags), walk=walk_raising_on_seed_2)
    assert (doc["walks"], doc["walked"], doc["failed"]) == (4, 4, 1)
    failed = [r for r in rows_of(out) if r["status"] != "ok"]
    assert len(failed) == 1
    f = failed[0]
    assert (f["status"], f["planner"], f["terrain_seed"]) == ("error", "baseline", 2)
    assert f["error"] == "ValueError: the planner found no foothold" and "Traceback" in f["traceback"]
    assert f["summary"] is None and "--terrain-seed 2" in f["sim_command"]
    # the failed walk is counted beside the rates, not in them
    cell = doc["rates"]["baseline"]["0.80"]
    assert (cell["walks"], cell["failed"], cell["detached"], cell["detachment_rate"]) == (1, 1, 1, 1.0)
    assert cell["ci_low"] == pytest.approx(wilson(1, 1)[0])
    assert "## Failed walks" in (out / "report.md").read_text()
    # a raise is a result: resume does not walk it again, and walks only the points the grid gained
    doc = campaign(args_of(*flags, "--seeds", "1-3", "--resume"), walk=walk_raising_on_seed_2)
    assert (doc["walks"], doc["walked"], doc["skipped"], doc["failed"]) == (6, 2, 4, 1)


@pytest.mark.slow  # Ray
def test_a_killed_worker_is_retried_once_then_its_walk_is_a_lost_row(local_ray, tmp_path):
    out = tmp_path / "c"
    log = tmp_path / "attempts.txt"
    flags = ["--seeds", "1-2", "--cycles", "1", "--out", str(out), "--quiet", "--code-version", PINNED]
    doc = campaign(args_of(*flags), walk=DyingWalk(log))
    assert (doc["walks"], doc["walked"], doc["failed"]) == (4, 4, 1)
    by = {(r["planner"], r["terrain_seed"]): r for r in rows_of(out)}
    lost = by[("baseline", 1)]
    assert lost["status"] == "lost" and lost["attempts"] == 2 and "worker died" in lost["error"]
    assert by[("baseline", 2)]["status"] == "ok"  # died once, the retry walked
    assert by[("ramp", 1)]["status"] == by[("ramp", 2)]["status"] == "ok"
    tries = log.read_text().split()
    assert tries.count("baseline-1") == 2 and tries.count("baseline-2") == 2  # max_retries=1: two attempts at most
    # a lost walk is walked again on resume (here it dies again: two more attempts)
    doc = campaign(args_of(*flags, "--resume"), walk=DyingWalk(log))
    assert (doc["walked"], doc["failed"]) == (1, 1)
    assert log.read_text().split().count("baseline-1") == 4


@pytest.mark.slow  # Ray
def test_ctrl_c_keeps_every_finished_row_and_resume_goes_on(local_ray, tmp_path):
    out = tmp_path / "c"
    flags = ["--seeds", "1-3", "--cycles", "1", "--out", str(out), "--quiet", "--code-version", PINNED]
    seen = []

    def interrupt_after_first(row):
        seen.append(row)
        raise KeyboardInterrupt  # as a Ctrl-C right after the first row was committed

    doc = campaign(args_of(*flags), walk=walk_raising_on_seed_2, on_row=interrupt_after_first)
    assert doc["interrupted"] and doc["walked"] == 1 and doc["walks"] == 6
    rows = rows_of(out)
    assert len(rows) == 1 and rows[0]["id"] == seen[0]["id"]
    db = sqlite3.connect(out / "results.sqlite")
    assert db.execute("SELECT interrupted, walked FROM campaigns").fetchall() == [(1, 1)]
    db.close()
    doc = campaign(args_of(*flags, "--resume"), walk=walk_raising_on_seed_2)
    assert not doc["interrupted"] and (doc["walked"], doc["skipped"]) == (5, 1) and len(rows_of(out)) == 6


# ------------------------------------------------------------------------- the process engine (compare's)

@pytest.mark.slow  # child processes
def test_the_process_engine_retries_a_dead_child_once(tmp_path):
    log = tmp_path / "attempts.txt"
    grid = build_grid(config=DEFAULT_CONFIG, planners=["baseline"], seeds=[1, 2], hursts=[None],
                      sigmas=[None], sets={}, cycles=1, rate_hz=None, out=tmp_path)
    outcomes = {job.point["terrain_seed"]: o for job, o in ProcessEngine(2).run(grid.jobs, DyingWalk(log))}
    assert len(outcomes) == 2
    assert outcomes[1]["status"] == "lost" and outcomes[1]["attempts"] == 2 and "died" in outcomes[1]["error"]
    assert outcomes[2]["status"] == "ok" and outcomes[2]["attempts"] == 2
    assert log.read_text().split().count("baseline-1") == 2


# ------------------------------------------------------------------------- flags, grid, config keys

@pytest.mark.parametrize("flags, message", [
    (["--seeds", "5-1"], "--seeds: expected whole numbers >= 0 and ranges A-B"),
    (["--seeds", "1-x"], "--seeds: expected whole numbers >= 0 and ranges A-B"),
    (["--hurst", "0.8,1.2"], "--hurst: expected comma-separated numbers in (0, 1)"),
    (["--sigma", "-0.1"], "--sigma: expected comma-separated numbers in [0, 0.5] m"),
    (["--planners", "ramp,fast"], "--planners: expected comma-separated names from"),
    (["--set", "ramp.swing_clearance_m=0,0.9"], "--set on "),  # the loader's own message, below
    (["--set", "ramp.no_such_key=1"], "ramp.no_such_key: unknown key"),
    (["--set", "ramp.c1"], "--set: expected KEY=VALUE"),
    (["--set", "sim.terrain.hurst=0.5"], "--set sim.terrain.hurst: this key has its own axis: use --hurst"),
    (["--time-scale", "0"], "--time-scale: expected comma-separated numbers > 0"),
    (["--cycles", "-1"], "--cycles: expected a whole number >= 0"),
    (["--cpus", "0"], "--cpus: expected a whole number >= 1"),
])
def test_a_bad_flag_is_one_clear_line_and_nothing_runs(tmp_path, capsys, flags, message):
    out = tmp_path / "never"
    assert main(["campaign", "--out", str(out), *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("astroclimb: error: ") and message in err[0], err
    assert not out.exists()


def test_a_set_value_is_checked_by_the_config_loader(tmp_path, capsys):
    assert main(["campaign", "--out", str(tmp_path / "x"), "--set", "ramp.swing_clearance_m=0,0.9"]) == 2
    err = capsys.readouterr().err.strip()
    assert "ramp.swing_clearance_m: expected a number >= 0 and <= 0.05" in err and "got 0.9" in err


def phase_times(summary, phase):
    """How long each entry of ``phase`` lasted (s), from the walk's transitions."""
    ts = summary["transitions"]
    return [b["t_s"] - a["t_s"] for a, b in zip(ts, ts[1:]) if a["to"] == phase and b["from"] == phase]


@pytest.mark.slow  # two real walks on Ray
def test_time_scale_walks_every_point_at_each_gait_pace(local_ray, tmp_path, capsys):
    """`--time-scale 1,2` is an axis of the grid: each point walked at the config's [gait] time_scale 1 and 2.

    By hand, from the shipped [gait]: a step is swing_s + unload_s + base_move_s + gripper_s = 1.75 + 0.1 +
    1.45 + 0.2 = 3.5 s at 1 (the paper's 14 s cycle). At 2 it takes 1.75 s, the gripper's 0.2 s unshrunk,
    so the swing and the base move take (1.75 - 0.2) / (3.5 - 0.2) = 0.4697 of their times: 0.8220 s and
    0.6811 s, to a control period (2 ms at 500 Hz)."""
    out = tmp_path / "c"
    assert main(["campaign", "--seeds", "1", "--planners", "ramp", "--time-scale", "1,2", "--cycles", "1",
                 "--out", str(out), "--json", "--quiet", "--code-version", PINNED]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc["walks"], doc["walked"], doc["failed"]) == (2, 2, 0)
    rows = rows_of(out)
    by_scale = {json.loads(r["sets"])["gait.time_scale"]: r for r in rows}
    assert sorted(by_scale) == [1.0, 2.0] and {r["status"] for r in rows} == {"ok"}
    assert len(doc["rates_by_variant"]) == 2  # the report tells the two paces apart
    period_s = 1.0 / 500.0
    factor = (3.5 / 2 - 0.2) / (3.5 - 0.2)
    for scale, (swing_s, base_move_s) in {1.0: (1.75, 1.45), 2.0: (1.75 * factor, 1.45 * factor)}.items():
        row = by_scale[scale]
        summary = json.loads(row["summary"])
        assert summary["steps_completed"] == 4 and summary["detachments"] == []
        swings, base_moves = phase_times(summary, "swing"), phase_times(summary, "base_move")
        assert len(swings) == 4 and len(base_moves) == 4
        assert swings == pytest.approx([swing_s] * 4, abs=period_s + 1e-9), scale
        assert base_moves == pytest.approx([base_move_s] * 4, abs=period_s + 1e-9), scale
        # the row's own `sim` command walks at its pace: its --config holds that time scale
        argv = shlex.split(row["sim_command"])
        assert load_config(argv[argv.index("--config") + 1]).gait.time_scale == scale


def test_without_ray_campaign_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    assert main(["campaign", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install -e '.[campaign]'" in err[0]


def test_grid_points_configs_and_variant_files(tmp_path):
    assert parse_seed_ranges("1-3,7,2,10-11") == [1, 2, 3, 7, 10, 11] and parse_seed_ranges(None) == [None]
    assert parse_sets(["ramp.swing_clearance_m=0,0.005", "grip.guard=true,false", "ramp.alpha=auto,fixed",
                       "sim.imu_accel_bias_m_s2=[0, 0, 1],[0, 0, 0]"]) == {
        "ramp.swing_clearance_m": [0, 0.005], "grip.guard": [True, False], "ramp.alpha": ["auto", "fixed"],
        "sim.imu_accel_bias_m_s2": [[0, 0, 1], [0, 0, 0]]}
    cfg = load_config(DEFAULT_CONFIG)
    table = config_table(cfg)
    assert config_from_table(table, source=cfg.source) == cfg  # the table is the config, exactly
    grid = build_grid(config=DEFAULT_CONFIG, planners=["baseline", "ramp"], seeds=[1, 2], hursts=[0.8, 0.3],
                      sigmas=[None], sets={"ramp.swing_clearance_m": [0, 0.005]}, cycles=1, rate_hz=None, out=tmp_path)
    assert len(grid.jobs) == 2 * 2 * 2 * 2 and len({j.point_key for j in grid.jobs}) == 16
    assert [j.point["terrain_seed"] for j in grid.jobs[:8]] == [1] * 8  # seed by seed
    grid.write_files()
    by_value = {v.sets[0][1]: v for v in grid.variants}
    assert by_value[0].config.ramp.swing_clearance_m == 0.0
    assert by_value[0.005].config_hash == table_hash(table)  # 0.005 is the shipped value: the same config
    for v in grid.variants:  # the variant file `sim --config` reads is the config the walk got
        assert table_hash(config_table(load_config(v.path))) == v.config_hash
    job = next(j for j in grid.jobs if j.point["sets"]["ramp.swing_clearance_m"] == 0)
    parsed = build_parser().parse_args(shlex.split(job.sim_command())[1:])
    assert parsed.command == "sim" and parsed.planner == job.planner and parsed.terrain_seed == job.point["terrain_seed"]
    assert parsed.config == by_value[0].path.resolve()


def test_wilson_intervals_and_rates():
    assert wilson(0, 0) == (0.0, 1.0)
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    rows = [{"status": "ok", "planner": "ramp", "hurst": 0.5, "detachments": d, "adrift": a, "max_contact_force_n": 0.4,
             "min_gia_margin": 0.2, "speed_m_s": 0.005, "wall_s": 10.0, "sigma_m": 0.03, "cycles": 1, "rate_hz": None,
             "sets": "{}"} for d, a in ((0, 0), (2, 1), (0, 0), (1, 0))]
    rows.append(dict(rows[0], status="error"))
    cell = rates(rows)["ramp"]["0.50"]
    assert (cell["walks"], cell["failed"], cell["detached"], cell["adrift"]) == (4, 1, 2, 1)
    assert cell["detachment_rate"] == 0.5 and (cell["ci_low"], cell["ci_high"]) == wilson(2, 4)
    assert cell["adrift_rate"] == 0.25


def test_code_version_follows_the_walk_sources_only(tmp_path):
    from controller.cli.campaign.version import in_walk, source_hash

    for rel in ("controller/a.py", "controller/report.py", "controller/cli/hil_cmd.py", "controller/cli/sim_cmd.py",
                "controller/cli/campaign/store.py", "sim/world.py", "docs/x.md"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("x = 1\n")
    first = source_hash(tmp_path)
    for rel in ("controller/report.py", "controller/cli/hil_cmd.py", "controller/cli/campaign/store.py", "docs/x.md"):
        (tmp_path / rel).write_text("x = 2\n")  # none of these runs in a walk
        source_hash.cache_clear()
        assert source_hash(tmp_path) == first, rel
    for rel in ("sim/world.py", "controller/cli/sim_cmd.py"):
        (tmp_path / rel).write_text("x = 3\n")
        source_hash.cache_clear()
        assert source_hash(tmp_path) != first, rel
    assert in_walk("controller/cli/walk.py") and in_walk("controller/cli/campaign/walk.py")
    assert not in_walk("controller/cli/campaign_cmd.py") and not in_walk("controller/cli/bench_sim.py")


def test_walk_entry_turns_an_exception_into_an_outcome(tmp_path):
    grid = build_grid(config=DEFAULT_CONFIG, planners=["baseline"], seeds=[2], hursts=[None], sigmas=[None], sets={},
                      cycles=1, rate_hz=None, out=tmp_path)
    outcome = walk_entry(walk_raising_on_seed_2, grid.jobs[0])
    assert outcome["status"] == "error" and outcome["error"].startswith("ValueError") and outcome["summary"] is None
