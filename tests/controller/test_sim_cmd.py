"""`astroclimb sim`, end to end: the controller walks HubRobo one gait cycle on the simulated asteroid."""

import argparse
import json
import subprocess
import sys

import pytest

from controller.cli.sim_cmd import simulate
from controller.config import load_config

KEYS = ("planner", "terrain_seed", "sim_time_s", "steps_completed", "distance_m", "speed_m_s", "detachments",
        "max_contact_force_n", "min_gia_margin", "monitor_events", "loop")


def sim_args(**over):
    a = dict(planner="ramp", terrain_seed=None, sigma=None, hurst=None, cycles=1, rate=None, realtime=False,
             quiet=True, json=True, config=None, rerun="off")
    a.update(over)
    return argparse.Namespace(**a)


@pytest.fixture(scope="module")
def ramp_cycle():
    return simulate(load_config(), sim_args())


def test_ramp_walks_one_cycle_without_losing_a_gripper(ramp_cycle):
    s = ramp_cycle
    assert s["steps_completed"] == 4 and s["final_phase"] == "done"
    assert s["detachments"] == []
    assert s["max_contact_force_n"] < 0.9
    assert s["min_gia_margin"] > 0.0
    assert s["distance_m"] == pytest.approx(0.08, abs=0.005)  # one stride per cycle


def test_the_walk_keeps_the_papers_pace(ramp_cycle):
    assert ramp_cycle["speed_m_s"] >= 0.0057 * 0.98  # 8 cm per 14 s cycle


def test_the_summary_has_the_documented_keys(ramp_cycle):
    for key in KEYS:
        assert key in ramp_cycle
    for key in ("rate_hz", "overruns", "compute_p50_s", "compute_p99_s", "compute_max_s"):
        assert key in ramp_cycle["loop"]
    json.dumps(ramp_cycle)  # plain data throughout


def test_the_same_seed_replays_bit_for_bit(ramp_cycle):
    """Lockstep physics and plans waited for in virtual time: a run does not depend on machine load."""
    again = simulate(load_config(), sim_args())
    assert again["transitions"] == ramp_cycle["transitions"]
    assert again["max_contact_force_n"] == ramp_cycle["max_contact_force_n"]
    assert again["min_gia_margin"] == ramp_cycle["min_gia_margin"]


def test_bad_flags_are_one_clear_error_line():
    proc = subprocess.run([sys.executable, "-m", "controller.cli", "sim", "--hurst", "1.5"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == ["astroclimb: error: --hurst: expected a number in (0, 1), got 1.5"]


def assert_recovered_from_one_loss(s, limb, within_s):
    """Issue 14's walk: one loss, found within ``within_s`` of the world's event, one recovery that holds,
    and the walk finished on four feet, never held by fewer than two."""
    assert [x["limb"] for x in s["grip_losses"]] == [limb]
    assert 0.0 <= s["grip_losses"][0]["detected_after_s"] <= within_s
    assert [(r["limb"], r["ok"]) for r in s["recoveries"]] == [(limb, True)]
    assert s["steps_completed"] == 4 and s["final_phase"] == "done"
    assert s["holding_at_end"] == 4 and not s["adrift"]
    assert [d["cause"] for d in s["detachments"]] == ["injected"]  # nothing else let go


def test_a_gripper_lost_mid_swing_is_found_the_next_cycle_and_recovered():
    """The rock under rf crumbles while rh swings: the gripper reports it, the controller finds it the
    next cycle, lets rh land (on two feet the robot turns, so rh descends until it touches), brings rf
    back to its foothold and walks on."""
    s = simulate(load_config(), sim_args(fault=["detach:rf@5.0"], scenario=None))
    assert_recovered_from_one_loss(s, "rf", 0.02)
    assert s["grip_losses"][0]["cause"] == "gripper reports empty"


def test_a_silent_loss_is_found_by_its_hold_check_before_any_other_gripper_opens():
    """The gripper keeps saying it holds: rf goes quiet mid-swing, the supports are drawn, rf does not
    resist, and it is lost, half a second at most after the rock crumbled; no release before it."""
    s = simulate(load_config(), sim_args(fault=["detach-silent:rf@5.0"], scenario=None))
    assert_recovered_from_one_loss(s, "rf", 0.5)
    assert s["grip_losses"][0]["cause"].startswith("silent loss")
    found = s["grip_losses"][0]["t_s"]
    opened = [t["t_s"] for t in s["transitions"] if t["from"] == "release" and t["to"] == "swing" and t["t_s"] > 5.0]
    assert opened and opened[0] > found


def test_a_standing_robot_reads_its_holds_noise_floor():
    """Nothing moves (no steps): each holding foot's estimated force is what the estimate reads at rest.
    At 1e-6 g a foot at rest carries nothing but the stance's internal forces, micro-newtons here."""
    s = simulate(load_config(), sim_args(cycles=0))
    floor = s["grip_noise_floor"]
    assert floor["samples"] >= 4 * 200  # four feet, the half second the run holds its final phase
    assert floor["max_n"] < 1e-3
    assert s["grip_losses"] == [] and s["holds_at_end"] == {"lf": "holding", "lh": "holding", "rh": "holding",
                                                            "rf": "holding"}
