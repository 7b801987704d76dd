"""`campaign --faults`: faults as an axis of the grid, and each row saying how its walk ended.

The axis (controller/cli/campaign/faults.py): ``none``; a fault set in `sim --fault`'s grammar, several
faults joined by ``+`` into one walk; ``random:K[:S]``, K faults per walk (a world kind, a limb, a time
within the walk's span) drawn from a seed of the terrain seed, so both planners meet the same faults on a
terrain and a resumed campaign draws exactly the faults the first run drew. A fault-free grid keeps the
point keys it had before the axis existed.

The rows (controller/cli/campaign/store.py ``walk_ending``) and the report (``ending_rates``,
``false_losses_fault_free``): done, held, another phase or error for every walk, recovered, adrift, grip
and false losses, ``moved_with_lost_foot_s`` when the summary has it.

Most of it needs no walk. The resume test runs stand-in walks on a local Ray (the machinery is the
campaign's, only the walk is replaced); one real walk with an injected fault runs in this process.
"""

from __future__ import annotations

import json
import shlex
import sqlite3

import pytest

from controller.cli import build_parser, main
from controller.cli.campaign.faults import (NO_FAULT, draw_faults, fault_seed, parse_fault_axis, point_faults,
                                            walk_span_s)
from controller.cli.campaign.grid import build_grid, point_key
from controller.cli.campaign.report import ending_rates, false_losses_fault_free, render_markdown, wilson
from controller.cli.campaign.store import RESULTS_FILE, Store, walk_ending
from controller.cli.campaign.walk import sim_args, walk_entry
from controller.cli.fault_args import WORLD_KINDS
from controller.config import DEFAULT_CONFIG, load_config
from tests.controller.campaign_files import old_results_file
from controller.robot.describe import LIMBS

PINNED = "test-pinned"  # --code-version: the rows' key does not move when someone edits the checkout mid-test
SHIPPED_STEP_S = 1.75 + 0.1 + 1.45 + 0.2  # swing + unload + base move + the gripper's open and close


def grid_of(tmp_path, faults, *, seeds=(1, 2), planners=("baseline", "ramp"), hursts=(None,), cycles=1, sets=None):
    return build_grid(config=DEFAULT_CONFIG, planners=list(planners), seeds=list(seeds), hursts=list(hursts),
                      sigmas=[None], sets=sets or {}, cycles=cycles, rate_hz=None, out=tmp_path,
                      faults=parse_fault_axis(faults))


def faults_by_point(grid):
    """{(planner, seed, hurst, fault set): the faults its walk gets}."""
    return {(j.planner, j.point["terrain_seed"], j.point["hurst"], j.point.get("fault_set", "none")):
            tuple(j.point.get("faults", ())) for j in grid.jobs}


# ------------------------------------------------------------------------------------------ the flag

def test_each_faults_value_is_one_value_of_the_axis():
    axis = parse_fault_axis("none,random:2,random:2:1,detach:rf@5.0+detach:lh@5.01,detach-silent:lf@1e+1,random:2")
    assert [c.label for c in axis] == ["none", "random:2", "random:2:1", "detach:rf@5+detach:lh@5.01",
                                       "detach-silent:lf@10"]  # duplicates dropped, faults in their flag form
    none, two, two_again, given, silent = axis
    assert none == NO_FAULT and none.is_none
    assert (two.count, two.salt, two_again.count, two_again.salt) == (2, 0, 2, 1)
    assert given.faults == ("detach:rf@5", "detach:lh@5.01") and not given.is_random
    assert silent.faults == ("detach-silent:lf@10",)  # the '+' of 1e+1 is part of the time, not a separator
    assert parse_fault_axis(None) == [NO_FAULT]  # no --faults: walks without a fault


@pytest.mark.parametrize("value, message", [
    ("random:0", "--faults 'random:0': expected random:K[:S]"),
    ("random:two", "--faults 'random:two': expected random:K[:S]"),
    ("random:1:-1", "--faults 'random:1:-1': expected random:K[:S]"),
    ("random:", "--faults 'random:': expected random:K[:S]"),
    ("random:1:2:3", "--faults 'random:1:2:3': expected random:K[:S]"),
    ("drop:lf_knee@1", "drop is a hil fault"),  # a campaign walks `sim`: the world's kinds only
    ("detach:xx@1", "got 'xx'"),  # the grammar's own messages
    ("explode:rf@1", "unknown kind 'explode'"),
    ("detach:rf@soon", "expected KIND[:DEVICE]@T_S"),
    ("detach:rf@5+", "an empty fault in the set"),
    ("none,", "--faults: an empty value"),
])
def test_a_bad_faults_value_is_one_clear_line_and_nothing_runs(tmp_path, capsys, value, message):
    out = tmp_path / "never"
    assert main(["campaign", "--out", str(out), "--faults", value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("astroclimb: error: ") and message in err[0], err
    assert not out.exists()


def test_random_faults_on_walks_of_no_step_are_refused(tmp_path, capsys):
    assert main(["campaign", "--out", str(tmp_path / "x"), "--faults", "random:1", "--cycles", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--faults random:1: random faults are drawn within the walk's steps, and --cycles 0 walks none" in err


def test_the_help_names_the_separator_and_the_random_form(capsys):
    with pytest.raises(SystemExit):
        main(["campaign", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "--faults F1,F2" in help_text and "joined by '+'" in help_text and "random:K[:S]" in help_text
    assert "kinds detach detach-silent" in help_text


# ------------------------------------------------------------------------------------------ the draws

def test_the_walk_span_is_cycles_times_four_steps_of_the_gaits_timing():
    gait = load_config(DEFAULT_CONFIG).gait
    assert walk_span_s(gait, 1) == pytest.approx(4 * SHIPPED_STEP_S)  # the paper's 14 s cycle
    assert walk_span_s(gait, 3) == pytest.approx(3 * 4 * SHIPPED_STEP_S)
    assert walk_span_s(gait, 0) == 0.0


def test_the_span_follows_the_gait_time_scale(tmp_path):
    """At time scale 2 a step takes 3.5 / 2 s (the gripper's 0.2 s does not shrink, the motions share the
    rest): a random fault of a 2x walk is drawn within 7 s per cycle."""
    grid = grid_of(tmp_path, "random:3", seeds=range(1, 41), planners=["ramp"], sets={"gait.time_scale": [2.0]})
    variant = grid.variants[0]
    assert walk_span_s(variant.config.gait, 1) == pytest.approx(4 * SHIPPED_STEP_S / 2)
    times = [float(f.split("@")[1]) for j in grid.jobs for f in j.point["faults"]]
    assert max(times) < 4 * SHIPPED_STEP_S / 2 and max(times) > 4 * SHIPPED_STEP_S / 4


def test_both_planners_meet_the_same_random_faults_on_a_terrain(tmp_path):
    grid = grid_of(tmp_path, "random:2", seeds=range(1, 11))
    by = faults_by_point(grid)
    for seed in range(1, 11):
        assert by[("baseline", seed, 0.8, "random:2")] == by[("ramp", seed, 0.8, "random:2")]
    assert len({by[("ramp", s, 0.8, "random:2")] for s in range(1, 11)}) == 10  # each terrain its own


def test_a_random_draw_depends_on_the_terrain_seed_only_not_on_the_grid_around_it(tmp_path):
    """The faults of a point are the same whatever else the grid holds (more seeds, other Hurst values,
    one planner or two, another order): what --resume needs to find the points it already walked."""
    small = faults_by_point(grid_of(tmp_path, "random:3", seeds=[4, 5]))
    big = faults_by_point(grid_of(tmp_path, "none,random:3", seeds=[9, 5, 1, 4], hursts=[0.8, 0.3],
                                  planners=["ramp"]))
    for (planner, seed, hurst, label), faults in small.items():
        if planner == "ramp":
            assert big[(planner, seed, hurst, label)] == faults
            assert big[(planner, seed, 0.3, label)] == faults  # the seed's faults on each roughness
    assert faults_by_point(grid_of(tmp_path, "random:3", seeds=[4, 5])) == small  # built again: the same


def test_each_random_fault_is_a_world_kind_on_a_limb_within_the_walk(tmp_path):
    span = 4 * SHIPPED_STEP_S
    grid = grid_of(tmp_path, "random:2", seeds=range(1, 201), planners=["ramp"])
    faults = [f for j in grid.jobs for f in j.point["faults"]]
    assert len(faults) == 400 and all(len(j.point["faults"]) == 2 for j in grid.jobs)
    kinds, limbs, times = set(), set(), []
    for f in faults:
        head, at = f.split("@")
        kind, limb = head.split(":")
        kinds.add(kind)
        limbs.add(limb)
        times.append(float(at))
    assert kinds == set(WORLD_KINDS) and limbs == set(LIMBS)
    assert 0.0 <= min(times) < span / 8 and span * 7 / 8 < max(times) < span
    for j in grid.jobs:  # in time order, to the millisecond
        ts = [float(f.split("@")[1]) for f in j.point["faults"]]
        assert ts == sorted(ts) and all(round(t, 3) == t for t in ts)


def test_the_fault_seed_is_part_of_the_point_and_s_draws_other_faults(tmp_path):
    grid = grid_of(tmp_path, "random:1,random:1:7", seeds=[3], planners=["ramp"])
    first, other = grid.jobs
    assert first.point["fault_seed"] == fault_seed(3) and other.point["fault_seed"] == fault_seed(3, 7)
    assert first.point["faults"] != other.point["faults"]
    assert first.point["faults"] == list(draw_faults(fault_seed(3), 1, 4 * SHIPPED_STEP_S))
    assert first.point_key != other.point_key and json.loads(first.point_key)["faults"] == first.point["faults"]


def test_a_fault_free_grid_keeps_the_point_keys_it_had_without_the_axis(tmp_path):
    plain = build_grid(config=DEFAULT_CONFIG, planners=["ramp"], seeds=[1], hursts=[None], sigmas=[None], sets={},
                       cycles=1, rate_hz=None, out=tmp_path)
    point = {"planner": "ramp", "terrain_seed": 1, "hurst": 0.8, "sigma_m": 0.03, "cycles": 1, "rate_hz": None,
             "sets": {}}
    assert plain.jobs[0].point_key == point_key(point)  # no fault keys: rows of older campaigns still match
    assert grid_of(tmp_path, "none", seeds=[1], planners=["ramp"]).jobs[0].point_key == point_key(point)
    assert point_faults(NO_FAULT, 1, 14.0) == {}


def test_a_fault_set_goes_into_one_walk_and_its_sim_command_walks_it_again(tmp_path):
    grid = grid_of(tmp_path, "none,detach:rf@5.0+detach:lh@5.01", seeds=[1], planners=["ramp"])
    clean, faulty = grid.jobs
    assert faulty.point["faults"] == ["detach:rf@5", "detach:lh@5.01"] and faulty.point["fault_seed"] is None
    assert sim_args(faulty).fault == ["detach:rf@5", "detach:lh@5.01"]  # what the walk itself parses
    assert sim_args(clean).fault == []
    again = build_parser().parse_args(shlex.split(faulty.sim_command())[1:])
    assert again.command == "sim" and again.fault == ["detach:rf@5", "detach:lh@5.01"]
    assert "faults detach:rf@5+detach:lh@5.01" in faulty.label()


# ------------------------------------------------------------------------------------------ how a walk ended

def summary_of(**over):
    s = {"final_phase": "done", "hold_reason": "", "steps_completed": 4, "steps_requested": 4, "adrift": False,
         "holding_at_end": 4, "detachments": [], "grip_losses": [], "recoveries": []}
    s.update(over)
    return s


DETACHED = [{"time_s": 5.0, "limb": "rf", "force_n": 0.0, "cause": "injected", "silent": False}]


@pytest.mark.parametrize("status, summary, expected", [
    ("ok", summary_of(), {"ending": "done", "recovered": 0, "grip_losses": 0, "false_losses": 0}),
    ("ok", summary_of(detachments=DETACHED, grip_losses=[{"t_s": 5.002, "limb": "rf", "detected_after_s": 0.002}],
                      recoveries=[{"limb": "rf", "ok": True}]),
     {"ending": "done", "recovered": 1, "grip_losses": 1, "false_losses": 0, "recoveries": 1, "recoveries_failed": 0}),
    ("ok", summary_of(final_phase="hold", hold_reason="recovery failed", holding_at_end=3, detachments=DETACHED,
                      recoveries=[{"limb": "rf", "ok": False}]),
     {"ending": "held", "recovered": 0, "holding_at_end": 3, "recoveries_failed": 1}),
    ("ok", summary_of(detachments=DETACHED, holding_at_end=3), {"ending": "done", "recovered": 0}),  # a foot short
    ("ok", summary_of(final_phase="fault"), {"ending": "fault"}),
    ("ok", summary_of(grip_losses=[{"t_s": 2.0, "limb": "lf", "detected_after_s": None},
                                   {"t_s": 3.0, "limb": "rh", "detected_after_s": 0.01}]),
     {"grip_losses": 2, "false_losses": 1}),
    ("ok", summary_of(moved_with_lost_foot_s=0.25), {"moved_with_lost_foot_s": 0.25}),
    ("ok", summary_of(), {"moved_with_lost_foot_s": None}),  # a summary without the key: None, not 0
    ("ok", {"final_phase": "done"}, {"ending": "done", "grip_losses": None, "false_losses": None, "recovered": None}),
    ("error", None, {"ending": "error", "grip_losses": None, "recovered": None}),
    ("lost", None, {"ending": "error"}),
])
def test_a_row_says_how_its_walk_ended(status, summary, expected):
    ending = walk_ending(status, summary)
    for key, value in expected.items():
        assert ending[key] == value, key


def fake_job(tmp_path, seed=1, faults="none", planner="ramp"):
    return grid_of(tmp_path, faults, seeds=[seed], planners=[planner]).jobs[-1]


def ok_outcome(summary):
    return {"status": "ok", "summary": summary, "wall_s": 1.0, "cpu_s": 1.0, "host": "h", "pid": 1,
            "node_id": "n1", "worker_code_version": PINNED}


def test_the_stored_row_holds_the_ending_and_the_faults(tmp_path):
    store = Store(tmp_path / RESULTS_FILE)
    try:
        job = fake_job(tmp_path, faults="random:2")
        row = store.append(job, ok_outcome(summary_of(detachments=DETACHED, moved_with_lost_foot_s=0.0)),
                           code_version=PINNED, git_describe=None, campaign_id=None)
        error = store.append(fake_job(tmp_path, seed=2), {"status": "error", "summary": None,
                                                          "error": "PlanningError: no foothold"},
                             code_version=PINNED, git_describe=None, campaign_id=None)
        stored = {r["id"]: r for r in store.rows()}
    finally:
        store.close()
    r = stored[row["id"]]
    assert (r["ending"], r["recovered"], r["fault_set"], r["node_id"], r["moved_with_lost_foot_s"]) == (
        "done", 1, "random:2", "n1", 0.0)
    assert json.loads(r["faults"]) == job.point["faults"] and r["fault_seed"] == fault_seed(1)
    e = stored[error["id"]]
    assert (e["ending"], e["error"], e["fault_set"], json.loads(e["faults"])) == (
        "error", "PlanningError: no foothold", "none", [])


def test_a_results_file_from_before_the_ending_columns_gains_them_and_its_rows_are_kept(tmp_path):
    path = tmp_path / RESULTS_FILE
    old_results_file(path, row=dict(point_key="{}", config_hash="h", code_version="old", status="ok", planner="ramp",
                                    hurst=0.8, final_phase="hold"))
    store = Store(path)
    try:
        (old,) = store.rows()
        assert old["ending"] is None and old["fault_set"] is None  # kept as it was, the new columns empty
        store.append(fake_job(tmp_path), ok_outcome(summary_of()), code_version=PINNED, git_describe=None,
                     campaign_id=None)
        rows = store.rows()
    finally:
        store.close()
    assert [r["ending"] for r in rows] == [None, "done"]
    per = ending_rates(rows)["ramp"]["all"]  # the old row's ending from its final phase, its faults "none"
    assert (per["walks"], per["held"], per["done"]) == (2, 1, 1)


class Returns:
    """A stand-in walk that returns ``value`` (not a summary)."""

    def __init__(self, value):
        self.value = value

    def __call__(self, job):
        return self.value


@pytest.mark.parametrize("walk, named", [
    (Returns(None), "TypeError: the walk returned NoneType, not a summary (a dict)"),
    (Returns([1, 2]), "TypeError: the walk returned list, not a summary (a dict)"),
])
def test_a_walk_that_returns_no_summary_is_an_error_row_naming_it(tmp_path, walk, named):
    outcome = walk_entry(walk, fake_job(tmp_path))
    assert outcome["status"] == "error" and outcome["error"] == named and outcome["summary"] is None
    assert outcome["node_id"] is None  # no Ray in this process


def raise_system_exit(job):
    raise SystemExit(3)


def test_even_a_system_exit_in_a_walk_is_its_row_not_the_campaigns_end(tmp_path):
    outcome = walk_entry(raise_system_exit, fake_job(tmp_path))
    assert outcome["status"] == "error" and outcome["error"] == "SystemExit: 3"


# ------------------------------------------------------------------------------------------ the report

def row(planner, seed, *, fault_set="none", status="ok", ending="done", adrift=False, detachments=0, recovered=None,
        grip_losses=0, false_losses=0, moved=None):
    ok = status == "ok"
    return {"status": status, "planner": planner, "terrain_seed": seed, "hurst": 0.8, "sigma_m": 0.03, "cycles": 1,
            "rate_hz": None, "sets": "{}", "code_version": "v1", "host": "h", "fault_set": fault_set,
            "ending": ending if ok else "error", "error": None if ok else "PlanningError: no foothold",
            "adrift": int(adrift) if ok else None, "detachments": detachments if ok else None,
            "recovered": (int(bool(recovered)) if recovered is not None else 0) if ok else None,
            "grip_losses": grip_losses if ok else None, "false_losses": false_losses if ok else None,
            "moved_with_lost_foot_s": moved, "max_contact_force_n": 0.5 if ok else None,
            "min_gia_margin": 0.2 if ok else None, "speed_m_s": 0.005 if ok else None, "wall_s": 10.0 if ok else None,
            "cpu_s": 9.0 if ok else None, "holding_force_n": 0.9, "sim_command": "astroclimb sim",
            "final_phase": {"done": "done", "held": "hold"}.get(ending, ending) if ok else None}


def chaos_rows():
    """Baseline: 4 fault-free walks (one false loss), 4 random ones (2 lost a hold and were recovered,
    1 held, adrift; 1 error). RAMP: 2 fault-free, 2 random (both recovered, one adrift for a moment)."""
    return [
        row("baseline", 1), row("baseline", 2, false_losses=1, grip_losses=1), row("baseline", 3), row("baseline", 4),
        row("baseline", 1, fault_set="random:1", detachments=1, recovered=True, grip_losses=1, moved=0.0),
        row("baseline", 2, fault_set="random:1", detachments=1, recovered=True, grip_losses=1, moved=0.0),
        row("baseline", 3, fault_set="random:1", ending="held", adrift=True, detachments=2, grip_losses=2, moved=0.3),
        row("baseline", 4, fault_set="random:1", status="error"),
        row("ramp", 1), row("ramp", 2),
        row("ramp", 1, fault_set="random:1", detachments=1, recovered=True, grip_losses=1),
        row("ramp", 2, fault_set="random:1", adrift=True, detachments=2, recovered=True, grip_losses=2),
    ]


def test_the_rates_of_done_held_adrift_and_error_walks_per_planner_and_fault_set():
    rates = ending_rates(chaos_rows())
    assert list(rates) == ["baseline", "ramp"]
    base = rates["baseline"]
    assert list(base["by_faults"]) == ["none", "random:1"]
    chaos = base["by_faults"]["random:1"]
    assert (chaos["walks"], chaos["done"], chaos["held"], chaos["error"], chaos["adrift"], chaos["other"]) == (
        4, 2, 1, 1, 1, 0)
    assert chaos["done_rate"] == 0.5 and (chaos["done_ci_low"], chaos["done_ci_high"]) == wilson(2, 4)
    assert (chaos["error_ci_low"], chaos["error_ci_high"]) == wilson(1, 4)
    assert (chaos["lost_a_hold"], chaos["recovered"]) == (3, 2)
    assert (chaos["recovered_ci_low"], chaos["recovered_ci_high"]) == wilson(2, 3)
    assert chaos["moved_with_lost_foot_s_max"] == 0.3 and chaos["moved_with_lost_foot_walks"] == 1
    assert chaos["errors"] == ["PlanningError"]
    assert base["all"]["walks"] == 8 and base["all"]["false_losses"] == 1
    assert base["by_faults"]["none"]["moved_with_lost_foot_s_max"] is None  # no row had the key
    ramp = rates["ramp"]["by_faults"]["random:1"]
    assert (ramp["done"], ramp["adrift"], ramp["recovered"], ramp["lost_a_hold"]) == (2, 1, 2, 2)


def test_false_losses_are_counted_in_the_walks_without_a_fault():
    clean = false_losses_fault_free(chaos_rows())
    assert clean["baseline"] == {"walks": 4, "false_losses": 1, "walks_with_false_losses": 1, "rate": 0.25,
                                 "ci_low": wilson(1, 4)[0], "ci_high": wilson(1, 4)[1]}
    assert (clean["ramp"]["walks"], clean["ramp"]["false_losses"]) == (2, 0)


def test_the_report_has_how_the_walks_ended_and_the_false_losses():
    md = render_markdown(chaos_rows(), {"command": "astroclimb campaign --faults none,random:1"})
    assert "## How the walks ended" in md
    assert "| baseline | `random:1` | 4 | 2 (50 %, " in md and "| 2 / 3 (" in md
    assert "- baseline: 1 false loss(es) in 1 of 4 walk(s) (25 %" in md
    assert "| baseline faults random:1 | 0.80 |" in md  # the detachment table tells the fault sets apart


# ------------------------------------------------------------------------------------------ walks

@pytest.fixture(scope="module")
def local_ray():
    import ray  # the campaign extra; the test extra includes it

    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def rows_of(out):
    db = sqlite3.connect(out / RESULTS_FILE)
    db.row_factory = sqlite3.Row
    try:
        return [dict(r) for r in db.execute("SELECT * FROM walks ORDER BY id")]
    finally:
        db.close()


@pytest.mark.slow  # Ray
def test_a_resumed_campaign_walks_exactly_the_missing_points_with_the_same_faults(local_ray, tmp_path):
    from controller.cli.campaign_cmd import campaign
    from tests.controller.test_campaign_walks import walk_echoing_faults

    out = tmp_path / "c"

    def args_of(*argv):
        return build_parser().parse_args(["campaign", "--cycles", "1", "--out", str(out), "--quiet",
                                          "--code-version", PINNED, "--faults", "none,random:2", *argv])

    first = campaign(args_of("--seeds", "1-2"), walk=walk_echoing_faults)
    assert (first["walks"], first["walked"], first["failed"]) == (8, 8, 0)
    before = {r["id"]: r for r in rows_of(out)}
    resumed = campaign(args_of("--seeds", "1-3", "--resume"), walk=walk_echoing_faults)
    assert (resumed["walks"], resumed["walked"], resumed["skipped"]) == (12, 4, 8)
    rows = rows_of(out)
    assert {r["id"]: r for r in rows if r["id"] in before} == before  # nothing walked twice, nothing changed
    new = [r for r in rows if r["id"] not in before]
    assert sorted({r["terrain_seed"] for r in new}) == [3]
    # each walk got the faults of its point, the same for both planners, as a fresh grid draws them
    fresh = faults_by_point(grid_of(tmp_path, "none,random:2", seeds=[1, 2, 3]))
    for r in rows:
        walked = json.loads(r["summary"])["faults_walked"]
        assert walked == json.loads(r["faults"]) == list(fresh[(r["planner"], r["terrain_seed"], 0.8, r["fault_set"])])
        assert (len(walked), r["fault_set"]) in ((0, "none"), (2, "random:2"))
    # the document and the report: how the walks ended, the false loss (seed 3) in a fault-free walk
    assert resumed["endings"]["ramp"]["by_faults"]["random:2"]["walks"] == 3
    assert resumed["false_losses_fault_free"]["ramp"]["false_losses"] == 1
    assert "## How the walks ended" in (out / "report.md").read_text()


@pytest.mark.slow  # a real walk
def test_a_real_walk_gets_its_faults_and_its_row_reads_them_from_its_summary(tmp_path):
    """One walk of the shipped gait, one cycle, with a fault set of two detaches: the world injects both
    (the summary's faults_injected), and the row's figures are the summary's. How the controller copes is
    the controller's business; the row only has to say it."""
    from controller.cli.campaign.walk import sim_walk

    job = grid_of(tmp_path, "detach:rf@5.0+detach:lh@5.01", seeds=[1], planners=["ramp"]).jobs[0]
    outcome = walk_entry(sim_walk, job)
    assert outcome["status"] == "ok", outcome["traceback"]
    summary = outcome["summary"]
    assert [f["fault"] for f in summary["faults_injected"]] == ["detach:rf@5", "detach:lh@5.01"]
    store = Store(tmp_path / RESULTS_FILE)
    try:
        r = store.append(job, outcome, code_version=PINNED, git_describe=None, campaign_id=None)
    finally:
        store.close()
    assert r["fault_set"] == "detach:rf@5+detach:lh@5.01" and r["ending"] in ("done", "held", "fault")
    assert r["grip_losses"] == len(summary["grip_losses"])
    assert r["false_losses"] == sum(1 for x in summary["grip_losses"] if x["detected_after_s"] is None)
    assert r["adrift"] == int(summary["adrift"]) and r["holding_at_end"] == summary["holding_at_end"]
    assert r["moved_with_lost_foot_s"] == summary.get("moved_with_lost_foot_s")
    assert "--fault detach:rf@5 --fault detach:lh@5.01" in r["sim_command"]
