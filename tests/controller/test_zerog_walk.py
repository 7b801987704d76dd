"""The paper's second experiment (docs/air-table.md, "The experiment"), as the issue asks it: `astroclimb
compare --config controller/configs/zerog_arms.toml --cycles 1`. The two-arm robot walks its gait cycle on
the air table, each arm's pinch landing on the next bar, on both planners.

The paper's claim is about the reactions: in a swing, RAMP shakes the platform less than the baseline
(the IMU's peaks, its Fig. 8). Each planner walks once: the world is deterministic and both walks go
through the same gait, so a swing's peaks are one planner's against the other's in the same swing."""

import pytest

import json

from controller.config import CONFIG_DIR

pytestmark = pytest.mark.slow  # two 40 s walks, one process each

ZEROG = CONFIG_DIR / "zerog_arms.toml"


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    from controller.cli import main

    out = tmp_path_factory.mktemp("zerog") / "report"
    assert main(["compare", "--config", str(ZEROG), "--cycles", "1", "--out", str(out), "--quiet", "--json"]) == 0
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def walks(report):
    return {run["planner"]: run for run in report["runs"]}


def test_the_report_says_both_planners_completed_the_cycle(report):
    assert {p: report["aggregates"][p]["runs_completed"] for p in ("ramp", "baseline")} == {"ramp": 1, "baseline": 1}


@pytest.mark.parametrize("planner", ["ramp", "baseline"])
def test_each_planner_walks_the_cycle_rear_then_front_each_pinch_on_the_next_bar(walks, planner):
    s = walks[planner]
    assert (s["steps_completed"], s["steps_requested"], s["final_phase"]) == (2, 2, "done")
    assert [t["limb"] for t in s["transitions"] if t["to"] == "swing"] == ["rear", "front"]
    assert s["detachments"] == [] and s["pinch_misses"] == []
    assert s["holds_at_end"] == {"front": "holding", "rear": "holding"}
    assert s["distance_m"] == pytest.approx(0.10, abs=0.01)  # one stride: the bars' spacing


def test_in_the_rear_arms_swing_ramp_shakes_the_platform_less_than_the_baseline(walks):
    """The rear swing starts from the symmetric stance on both planners (the front swing starts from where
    each planner's base move left the platform): there RAMP's peaks are lower, as in the paper's Fig. 8."""
    ramp, baseline = (walks[p]["imu_peaks"]["swings"] for p in ("ramp", "baseline"))
    assert [w["limb"] for w in ramp] == [w["limb"] for w in baseline] == ["rear", "front"]
    assert ramp[0]["lin_acc_max_m_s2"] < 0.8 * baseline[0]["lin_acc_max_m_s2"]
    assert ramp[0]["ang_acc_max_rad_s2"] < 0.8 * baseline[0]["ang_acc_max_rad_s2"]
