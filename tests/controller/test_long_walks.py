"""Walks longer than one gait cycle, through `astroclimb sim` (main, as the console script runs it): the
README's own job, `sim --cycles 5`, and `--cycles 2` on both planners.

What a longer walk must show, against the gait's own design rather than the code's output: every step of
every cycle completed (4 per cycle), no grasp lost, all four feet held at the end, the summary's last
transition naming the completion; each cycle lasting the configured period (4 steps x (swing + support)
= 14 s at the paper's pace) and advancing the base one stride (`[gait] stride_m`, 8 cm), so the distance
grows with the cycles; and the feet staying on the simulated terrain (1.28 m square, centred on the
spawn: a walk that left it would step off the world's ground).

The world's ground truth (feet, distance walked) is taken by wrapping `sim_cmd.simulate` to pass
`on_truth`; everything else is the command's own path. Sim time only: nothing here reads the wall clock.
"""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from controller.cli import main, sim_cmd
from controller.config import load_config

pytestmark = pytest.mark.slow

CFG = load_config()
STRIDE_M = CFG.gait.stride_m  # 0.08 m: the base advances one stride per cycle
CYCLE_S = 2 * 4 * CFG.gait.swing_s  # the paper's period T = 2 n T_sw: n = 4 limbs, T_sw = 1.75 s: 14 s
HALF_MAP_M = CFG.sim.terrain.size_m / 2  # the terrain is a size_m square centred on the spawn


@dataclass
class Walk:
    summary: dict[str, Any]
    truth: dict[str, np.ndarray]  # the world's samples: t_s, feet_m (T, 4, 3), distance_walked_m, ...


def walk_sim(*flags: str) -> Walk:
    """`astroclimb sim FLAGS --json --quiet` through main; its JSON summary and the world's ground truth."""
    kept: list[dict[str, np.ndarray]] = []
    real = sim_cmd.simulate

    def keeping_truth(cfg, args, **kw):
        return real(cfg, args, on_truth=lambda truth: kept.append(truth.arrays()), **kw)

    out = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(out):
        mp.setattr(sim_cmd, "simulate", keeping_truth)
        code = main(["sim", *flags, "--json", "--quiet"])
    assert code == 0
    return Walk(json.loads(out.getvalue()), kept[0])


@pytest.fixture(scope="module")
def walks():
    """The walks these tests read, each walked once for the module: (planner, cycles) -> Walk."""
    cache: dict[tuple[str, int], Walk] = {}

    def get(planner: str, cycles: int) -> Walk:
        if (planner, cycles) not in cache:
            cache[(planner, cycles)] = walk_sim("--planner", planner, "--cycles", str(cycles))
        return cache[(planner, cycles)]

    return get


def at(truth: dict[str, np.ndarray], key: str, t_s: float) -> np.ndarray:
    """The ground-truth sample of ``key`` at sim time ``t_s`` (the first at or after it)."""
    i = min(int(np.searchsorted(truth["t_s"], t_s)), len(truth["t_s"]) - 1)
    return truth[key][i]


def cycle_starts_s(summary: dict[str, Any]) -> list[float]:
    """When each gait cycle began: the first limb of the order (lh) released at steps 0, 4, 8, ..."""
    first = CFG.gait.order[0]
    return [t["t_s"] for t in summary["transitions"]
            if t["to"] == "release" and t["limb"] == first and t["step"] % 4 == 0]


def check_completed(walk: Walk, planner: str, cycles: int) -> None:
    s = walk.summary
    steps = 4 * cycles
    assert (s["planner"], s["cycles_requested"], s["steps_requested"]) == (planner, cycles, steps)
    assert s["steps_completed"] == steps
    assert (s["final_phase"], s["hold_reason"]) == ("done", "")
    last = s["transitions"][-1]
    assert (last["to"], last["cause"]) == ("done", f"{steps} steps completed")
    assert s["detachments"] == [] and s["grip_losses"] == [] and not s["adrift"]
    assert s["holding_at_end"] == 4 and set(s["holds_at_end"].values()) == {"holding"}
    assert s["plan_errors"] == [] and s["commands_rejected"] == 0


def test_sim_cycles_5_the_readmes_main_job_walks_20_steps_without_losing_a_grasp(walks):
    w = walks("ramp", 5)
    check_completed(w, "ramp", 5)
    # the human summary a user reads says the same
    assert "steps completed     20 of 20  (ended in done)" in sim_cmd.human_summary(w.summary)
    assert "detachments         0" in sim_cmd.human_summary(w.summary)
    # 5 cycles (35,000 control cycles) fit the loop's 131,072-cycle ring: its figures cover the whole walk
    loop = w.summary["loop"]
    assert loop["cycles"] == pytest.approx(w.summary["sim_time_s"] * CFG.loop.rate_hz, abs=2)
    assert loop["window"] == loop["cycles"] < 131_072


def test_each_of_five_cycles_lasts_the_gait_period_and_advances_the_base_one_stride(walks):
    w = walks("ramp", 5)
    starts = cycle_starts_s(w.summary)
    assert len(starts) == 5
    ends = starts[1:] + [w.summary["transitions"][-1]["t_s"]]
    for k, (t0, t1) in enumerate(zip(starts, ends)):
        assert t1 - t0 == pytest.approx(CYCLE_S, rel=0.01), f"cycle {k + 1}"
        advance = at(w.truth, "distance_walked_m", t1) - at(w.truth, "distance_walked_m", t0)
        assert advance == pytest.approx(STRIDE_M, rel=0.10), f"cycle {k + 1}"
    assert w.summary["distance_m"] == pytest.approx(5 * STRIDE_M, rel=0.05)
    assert w.summary["speed_m_s"] == pytest.approx(STRIDE_M / CYCLE_S, rel=0.05)


def test_five_cycles_stay_on_the_terrain(walks):
    """The feet never leave the simulated map (x and y within half its size of the spawn), nor does the
    base: 5 cycles of 8 cm on a 1.28 m map bring the front feet to x = 0.54 m, 10 cm from its edge. (6 cycles
    reach 0.62 m; at 7 the lf foot steps to 0.70 m, off the map, its gripper closes on nothing and the walk
    holds at step 26 of 28: a longer walk needs a larger terrain.)"""
    w = walks("ramp", 5)
    feet = w.truth["feet_m"]
    assert np.max(np.abs(feet[..., :2])) < HALF_MAP_M
    assert np.max(np.abs(w.truth["base_pos_m"][:, :2])) < HALF_MAP_M


@pytest.mark.parametrize("planner", ["ramp", "baseline"])
def test_two_cycles_on_either_planner_complete_8_steps_and_walk_two_strides(walks, planner):
    w = walks(planner, 2)
    check_completed(w, planner, 2)
    assert w.summary["distance_m"] == pytest.approx(2 * STRIDE_M, rel=0.05)
    assert w.summary["sim_time_s"] == pytest.approx(walks("ramp", 5).summary["sim_time_s"] - 3 * CYCLE_S, rel=0.01)


def test_the_distance_grows_with_the_cycles(walks):
    three_more_cycles_m = walks("ramp", 5).summary["distance_m"] - walks("ramp", 2).summary["distance_m"]
    assert three_more_cycles_m == pytest.approx(3 * STRIDE_M, rel=0.10)
    # the first two cycles of the 5-cycle walk are the 2-cycle walk (same seed, same planner, lockstep)
    w5, w2 = walks("ramp", 5), walks("ramp", 2)
    t2 = w2.summary["transitions"][-1]["t_s"]
    assert at(w5.truth, "distance_walked_m", t2) == pytest.approx(w2.summary["distance_m"], abs=2e-3)
