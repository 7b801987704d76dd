"""`astroclimb bench plan`: the issue's keys, the paper's gait, times over repeated walks."""

import json

from controller.cli import main


def test_bench_plan_reports_the_paper_gait_figures_and_times_over_repeats(capsys):
    assert main(["bench", "plan", "--json", "--steps", "2", "--repeat", "2"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("lrst_time_median_s", "plan_time_median_s", "plan_time_max_s", "peak_dlin_ratio", "swing_height_m",
                "min_gia_margin"):
        assert key in out
    assert out["repeats"] == 2 and len(out["plan_time_median_per_repeat_s"]) == 2
    assert out["steps_planned"] == 2 and [s["limb"] for s in out["steps"]] == ["lh", "rh"]  # rear limbs first
    assert 0.0 < out["lrst_time_median_s"] < out["plan_time_median_s"] <= out["plan_time_max_s"]
    assert abs(out["swing_height_m"] - 0.04) < 0.002  # the paper's step height, within the 2 mm
    assert out["peak_dlin_ratio"] < 1.0  # LRST lowers the peak momentum change against the baseline
    assert out["min_gia_margin"] > 0.0
    # far fewer cost evaluations than the public C++ code's derivative-free search (71 to 1000)
    assert 1 <= out["lrst_evaluations_median"] <= 40
    assert all(s["lrst_evaluations"] >= 1 for s in out["steps"])
