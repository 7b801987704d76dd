"""`astroclimb bench grasp` (its module: the lead registers it in bench_cmd.BENCHES): the keys it
reports, on small maps so the test is quick."""

from __future__ import annotations

import argparse
import json

from controller.cli import bench_grasp


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    bench_grasp.register(parser.add_subparsers())
    args = parser.parse_args(["grasp", *argv])
    return args.func(args)


def test_bench_grasp_reports_times_memory_and_the_map_figures(capsys):
    assert _run(["--json", "--repeats", "2", "--size", "0.2", "--large-size", "0.24"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["score_1m_s"]) == {"median", "worst", "repeats"} and out["score_1m_s"]["repeats"] == 2
    assert 0.0 < out["score_1m_s"]["median"] <= out["score_1m_s"]["worst"]
    assert out["cells"] == 100 * 100 and out["cells_3m"] == 120 * 120
    assert 0.0 <= out["graspable_fraction"] <= 1.0 and out["threads"] >= 1
    for key in ("targets_s", "compile_s", "score_3m_s", "traced_peak_3m_mb"):
        assert out[key] >= 0.0
    assert out["peak_rss_3m_mb"] >= out["rss_before_3m_mb"] > 0.0
    assert (out["size_m"], out["large_size_m"]) == (0.2, 0.24)


def test_bench_grasp_says_its_figures_in_words(capsys):
    assert _run(["--repeats", "1", "--size", "0.2", "--large-size", "0"]) == 0
    text = capsys.readouterr().out
    assert "median" in text and "targets" in text and "peak RSS" not in text  # no large map asked for
