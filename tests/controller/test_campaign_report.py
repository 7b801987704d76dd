"""A campaign's report is written for every grid a real campaign can leave: rows that raised ("error"),
rows whose worker died ("lost"), points where no walk ran to a summary, one walk per point, and rates of
exactly 0 and 1. Its 95 % intervals are Wilson's, checked against the closed forms at the ends.

The report once crashed after 200 walks (``ValueError: 'yerr' must not contain negative values``): at 0 of
7 walks detached, the interval's low end came out 2.8e-17 in floating point, above the rate itself, and an
error bar below its point was negative.
"""

from __future__ import annotations

import json
import math
import sqlite3

import pytest

from controller.cli import main
from controller.cli.campaign.report import Z95, rates, render_markdown, wilson, write_campaign_report
from controller.cli.campaign.store import RESULTS_FILE, Store

HURSTS = (0.5, 0.3, 0.2, 0.1)


def walk_row(planner: str, seed: int, hurst: float, *, status: str = "ok", detachments: int = 0,
             adrift: bool = False) -> dict:
    """One row as the results file stores it (the columns the report reads)."""
    ok = status == "ok"
    return {"status": status, "planner": planner, "terrain_seed": seed, "hurst": hurst, "sigma_m": 0.03,
            "cycles": 1, "rate_hz": None, "sets": "{}", "code_version": "v1", "host": "test",
            "error": None if ok else "the terrain under the feet is too rough to spawn on",
            "sim_command": f"astroclimb sim --planner {planner} --terrain-seed {seed} --hurst {hurst}",
            "detachments": detachments if ok else None, "adrift": int(adrift) if ok else None,
            "max_contact_force_n": (0.95 if detachments else 0.4 + 0.01 * seed) if ok else None,
            "min_gia_margin": 0.2 - 0.01 * seed if ok else None, "speed_m_s": 0.0055 if ok and not adrift else None,
            "wall_s": 30.0 + seed if ok else None, "cpu_s": 28.0 + seed if ok else None,
            "holding_force_n": 0.9 if ok else None}


def the_crashing_campaign() -> list[dict]:
    """The shape of the 200-walk campaign that crashed: 25 seeds x 4 Hurst x 2 planners, 4 spawn errors,
    RAMP detaching on 2 walks and the baseline on 24."""
    rows = []
    for planner in ("ramp", "baseline"):
        for hurst in HURSTS:
            for seed in range(1, 26):
                if planner == "ramp":
                    det = 1 if (seed == 7 and hurst in (0.2, 0.1)) else 0
                else:
                    det = 1 if seed <= {0.5: 0, 0.3: 4, 0.2: 8, 0.1: 12}[hurst] else 0
                status = "error" if (seed == 25 and hurst in (0.2, 0.1)) else "ok"
                rows.append(walk_row(planner, seed, hurst, status=status, detachments=det))
    return rows


# ---------------------------------------------------------------------------------- the intervals

@pytest.mark.parametrize("n", range(1, 301))
def test_the_interval_of_no_success_runs_from_0_to_z2_over_n_plus_z2(n):
    lo, hi = wilson(0, n)
    assert lo == 0.0
    assert hi == pytest.approx(Z95 ** 2 / (n + Z95 ** 2), rel=1e-12)


@pytest.mark.parametrize("n", range(1, 301))
def test_the_interval_of_all_successes_runs_from_n_over_n_plus_z2_to_1(n):
    lo, hi = wilson(n, n)
    assert hi == 1.0
    assert lo == pytest.approx(n / (n + Z95 ** 2), rel=1e-12)


def test_every_interval_holds_its_own_rate():
    """What an error bar needs: low <= k/n <= high, for every k of every n up to 200."""
    for n in range(1, 201):
        for k in range(n + 1):
            lo, hi = wilson(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0, (k, n, lo, hi)


def test_the_interval_of_half_matches_the_textbook_value():
    # 5 of 10: Wilson's 95 % interval is 0.2366-0.7634 (symmetric about 0.5)
    lo, hi = wilson(5, 10)
    assert lo == pytest.approx(0.23659, abs=1e-5) and hi == pytest.approx(0.76341, abs=1e-5)
    assert lo + hi == pytest.approx(1.0, abs=1e-12)


def test_a_count_outside_the_trials_is_an_error():
    with pytest.raises(ValueError, match="3 successes in 2 trials"):
        wilson(3, 2)


# ---------------------------------------------------------------------------------- the report

@pytest.mark.slow
def test_the_campaign_that_crashed_gets_its_report_and_figure(tmp_path):
    rows = the_crashing_campaign()
    files = write_campaign_report(tmp_path, rows, {"command": "astroclimb campaign ..."})
    assert [f.name for f in files.figures] == ["campaign.png"] and files.figures[0].stat().st_size > 10_000
    md = files.report_md.read_text()
    # RAMP at Hurst 0.5: 25 walks, none detached (the cell whose interval crashed the figure)
    assert "| ramp | 0.50 | 25 | 0 | 0 % (0 %-" in md
    # the baseline at Hurst 0.1: 24 walks that ran (one spawn error), 12 detached
    assert "| baseline | 0.10 | 24 | 12 | 50 % (" in md
    assert "## Failed walks" in md and md.count("too rough to spawn on") == 4


@pytest.mark.slow
def test_a_point_where_every_walk_failed_has_no_rate(tmp_path):
    """An error or lost row is neither a success nor a failure of the gait: a point with only those shows
    its failures and no rate (not a rate of 0 %)."""
    rows = [walk_row("ramp", 1, 0.5), walk_row("ramp", 2, 0.5, detachments=1),
            walk_row("ramp", 1, 0.1, status="error"), walk_row("ramp", 2, 0.1, status="lost")]
    cell = rates(rows)["ramp"]["0.10"]
    assert (cell["walks"], cell["failed"]) == (0, 2)
    files = write_campaign_report(tmp_path, rows, {})
    md = files.report_md.read_text()
    assert "| ramp | 0.10 | 0 | - | - | - | - | 2 |" in md
    assert "| ramp | 0.50 | 2 | 1 | 50 % (" in md
    assert files.figures and files.figures[0].exists()


@pytest.mark.slow
def test_one_walk_per_point_at_rates_0_and_1(tmp_path):
    """One walk a point: each rate is 0 or 1, and its interval is the closed form's."""
    rows = [walk_row("ramp", 1, h, detachments=int(h < 0.3), adrift=h == 0.1) for h in HURSTS]
    rows += [walk_row("baseline", 1, h, detachments=1, adrift=True) for h in HURSTS]
    per = rates(rows)
    assert per["ramp"]["0.50"]["detachment_rate"] == 0.0 and per["ramp"]["0.10"]["detachment_rate"] == 1.0
    assert per["ramp"]["0.50"]["ci_high"] == pytest.approx(Z95 ** 2 / (1 + Z95 ** 2))
    assert per["baseline"]["0.30"]["ci_low"] == pytest.approx(1 / (1 + Z95 ** 2))
    assert per["baseline"]["0.30"]["adrift_ci_high"] == 1.0
    files = write_campaign_report(tmp_path, rows, {})
    md = files.report_md.read_text()
    assert "| baseline | 0.30 | 1 | 1 | 100 % (21 %-100 %) | 1 | 100 % (21 %-100 %) | 0 |" in md
    assert files.figures[0].exists()


def test_a_grid_of_only_failures_writes_a_report_without_a_figure(tmp_path):
    rows = [walk_row("ramp", s, 0.5, status="error") for s in (1, 2)]
    files = write_campaign_report(tmp_path, rows, {})
    assert files.figures == []
    md = files.report_md.read_text()
    assert "0 ran to a summary, 2 failed" in md and "| ramp | 0.50 | 0 | - |" in md


def test_render_markdown_names_every_variant_and_point():
    md = render_markdown(the_crashing_campaign(), {})
    for planner in ("ramp", "baseline"):
        for h in HURSTS:
            assert f"| {planner} | {h:.2f} |" in md


# ---------------------------------------------------------------------------------- through the command

def _fill(out, rows) -> None:
    """A results file holding ``rows``, written with the store's own schema."""
    Store(out / RESULTS_FILE).close()
    db = sqlite3.connect(out / RESULTS_FILE)
    for i, r in enumerate(rows):
        r = dict(r, point_key=json.dumps([r["planner"], r["terrain_seed"], r["hurst"], i]), config_hash="c")
        db.execute(f"INSERT INTO walks ({', '.join(r)}) VALUES ({', '.join('?' * len(r))})", tuple(r.values()))
    db.commit()
    db.close()


@pytest.mark.slow
def test_redraw_of_the_crashed_campaign_prints_one_json_object(tmp_path, capsys):
    _fill(tmp_path, the_crashing_campaign() + [walk_row("ramp", 99, 0.1, status="lost")])
    assert main(["campaign", "--redraw", str(tmp_path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["redrawn"] is True and doc["walks"] == 201 and doc["failed"] == 5
    cell = doc["rates"]["ramp"]["0.50"]
    assert cell["walks"] == 25 and cell["detachment_rate"] == 0.0 and cell["ci_low"] == 0.0
    assert math.isclose(cell["ci_high"], Z95 ** 2 / (25 + Z95 ** 2))
    assert (tmp_path / "report.md").exists() and (tmp_path / "campaign.png").exists()


@pytest.mark.slow
def test_redraw_text_says_a_point_without_a_walk_has_no_rate(tmp_path, capsys):
    _fill(tmp_path, [walk_row("ramp", 1, 0.5), walk_row("ramp", 1, 0.1, status="error")])
    assert main(["campaign", "--redraw", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "Hurst 0.10:    0 walks ran to a summary, 1 failed" in out
    assert "Hurst 0.50:    1 walks, detached   0.0 %" in out
