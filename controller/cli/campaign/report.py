"""A campaign's report from its rows: rates with 95 % Wilson intervals, ``report.md`` and ``campaign.png``.

It reads the results file's rows only (:mod:`.store`), so ``campaign --redraw DIR`` redraws without
walking. A walk "detached" when the world lost at least one grasp in it; it went "adrift" when fewer than
two feet held at some physics step. Rates count the walks that ran to a summary ("ok"); failed walks
(raised, or lost with their worker) are counted beside them, never as a success or a failure of the gait.

Lines are drawn per *variant*: the planner, plus whatever else takes several values among the rows
(a ``--set`` key, the gait time scale, sigma, cycles, rate, the fault set). Roughness is the Hurst
exponent (lower is rougher).

How the walks ended (:func:`ending_rates`), per planner and per fault set: the rates of walks that ended
done, held (in HOLD), in another phase, or in error (raised or lost: these are counted here, and only
here), and of walks that went adrift (the world's ``adrift``: fewer than two feet held at some step,
even for a moment), each of every walk of the group, with the same Wilson intervals; of the walks that
lost a hold in the world, the rate recovered (done with four feet held); and the false losses (a grip
loss the world never caused) in the walks without an injected fault (:func:`false_losses_fault_free`).

Goals (:func:`goal_rates`), only when some walk had one: per planner, the rate of goals reached (the world's
truth puts the base within the goal's tolerance at the end, and its yaw when the goal gives one) of the
walks to a goal that ran to a summary, with a 95 % Wilson interval, failed walks counted beside; the
median error, steps, time and path length of the reached ones; and the same per value of every axis that
takes several values among them (the goal, the Hurst exponent, the terrain file, the start, sigma, the
rate, the fault set, a ``--set`` key). Walks without a goal report as before, and have no goal figures.

A walk on a terrain file has no Hurst exponent: where the rates are per Hurst, its file's name stands in
its place (after the Hurst values), and the figure draws the fractal walks only.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from controller.report import PAPER_NOTE, pyplot

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile
PLANNER_ORDER = ("baseline", "ramp")
PLANNER_LABEL = {"baseline": "baseline", "ramp": "RAMP"}
PLANNER_COLOUR = {"baseline": "tab:red", "ramp": "tab:blue"}
FIGURE = "campaign.png"



def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of k successes in n trials ((0, 1) for n = 0).

    The interval always holds the observed rate k / n: at k = 0 its low end is 0 and at k = n its high end is
    1 exactly (in closed form they are; in floating point ``centre - half`` came out 2.8e-17 for 0 of 7, and
    an error bar below its own point is negative, which matplotlib refuses)."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= k <= n:
        raise ValueError(f"wilson: {k} successes in {n} trials")
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    lo = 0.0 if k == 0 else min(p, max(0.0, centre - half))
    hi = 1.0 if k == n else max(p, min(1.0, centre + half))
    return lo, hi


def hurst_key(hurst: float) -> str:
    """How a Hurst value is spelled as a JSON key (as compare spells it: 0.8 -> "0.80")."""
    return f"{float(hurst):.2f}"


def terrain_file_name(row: dict[str, Any]) -> str | None:
    """The name of a row's terrain file (None: the fractal terrain)."""
    path = row.get("terrain_file")
    return Path(str(path)).name if path else None


def terrain_key(row: dict[str, Any]) -> str:
    """Where a row walked, as the rates key it: its Hurst key, or the name of its terrain file."""
    name = terrain_file_name(row)
    if name is not None or row.get("hurst") is None:
        return name or "(unknown terrain)"
    return hurst_key(row["hurst"])


def _terrain_order(keys) -> list[str]:
    """Hurst keys smooth to rough, then terrain files by name."""
    def key(k: str) -> tuple[int, float, str]:
        try:
            return 0, -float(k), k
        except ValueError:
            return 1, 0.0, k

    return sorted(set(keys), key=key)


def goal_of(row: dict[str, Any]) -> str | None:
    """A row's goal (its canonical text), None for a walk without one (or a row from before goals)."""
    return row.get("goal") or None


def _sets(row: dict[str, Any]) -> dict[str, Any]:
    s = row.get("sets")
    return json.loads(s) if isinstance(s, str) else dict(s or {})


def fault_set_of(row: dict[str, Any]) -> str:
    """A row's fault set (its ``--faults`` value; ``none`` for rows written before the fault axis)."""
    return row.get("fault_set") or "none"


def variant_axes(rows: Sequence[dict[str, Any]]) -> list[str]:
    """What besides planner, seed and Hurst takes several values among the rows."""
    axes = []
    for col in ("sigma_m", "cycles", "rate_hz"):
        if len({r.get(col) for r in rows}) > 1:
            axes.append(col)
    if len({fault_set_of(r) for r in rows}) > 1:
        axes.append("faults")
    if len({goal_of(r) for r in rows}) > 1:
        axes.append("goal")
    if len({_start_of(r) for r in rows}) > 1:
        axes.append("start")
    values: dict[str, set[str]] = {}
    for r in rows:
        for k, v in _sets(r).items():
            values.setdefault(k, set()).add(json.dumps(v))
    keys = sorted(values)
    for k in keys:
        if len(values[k]) > 1 or any(k not in _sets(r) for r in rows):
            axes.append("set:" + k)
    return axes


def _start_of(row: dict[str, Any]) -> str | None:
    """A row's ``--start`` (from its grid point: there is no column of its own), None: the config's."""
    try:
        point = json.loads(row.get("point_key") or "{}")
    except (TypeError, ValueError):
        return None
    return point.get("start") if isinstance(point, dict) else None  # (an older key may be a list: no start)


def axis_label(row: dict[str, Any], a: str) -> str:
    """A row's value of the axis ``a`` (of :func:`variant_axes`, or ``hurst`` / ``terrain_file``) as a label."""
    if a == "sigma_m":
        return "terrain file" if row.get("sigma_m") is None else f"sigma {row['sigma_m'] * 1000:g} mm"
    if a == "cycles":
        return "to a goal" if row.get("cycles") is None else f"{row['cycles']} cycle(s)"
    if a == "rate_hz":
        return f"{row['rate_hz'] or 'config'} Hz"
    if a == "faults":
        return f"faults {fault_set_of(row)}"
    if a == "goal":
        return f"goal {goal_of(row) or '(none)'}"
    if a == "start":
        return f"from {_start_of(row) or 'the config start'}"
    if a == "hurst":
        return "terrain file" if row.get("hurst") is None else f"Hurst {hurst_key(row['hurst'])}"
    if a == "terrain_file":
        return terrain_file_name(row) or "fractal terrain"
    key = a[4:]
    v = _sets(row).get(key, "(config)")
    return f"{key}={v if isinstance(v, str) else json.dumps(v)}"


def variant_of(row: dict[str, Any], axes: Sequence[str]) -> str:
    return " ".join([str(row["planner"])] + [axis_label(row, a) for a in axes])


def _cell(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in rows if r["status"] == "ok"]
    n = len(ok)
    det = sum(1 for r in ok if (r.get("detachments") or 0) > 0)
    adrift = sum(1 for r in ok if r.get("adrift"))
    lo, hi = wilson(det, n)
    alo, ahi = wilson(adrift, n)
    peaks = [float(r["max_contact_force_n"]) for r in ok if r.get("max_contact_force_n") is not None]
    margins = [float(r["min_gia_margin"]) for r in ok if r.get("min_gia_margin") is not None]
    # a walk adrift drifts: its "speed" is not the gait's
    speeds = [float(r["speed_m_s"]) for r in ok if r.get("speed_m_s") is not None and not r.get("adrift")]
    walls = [float(r["wall_s"]) for r in ok if r.get("wall_s") is not None]
    return {
        "walks": n, "failed": len(rows) - n,
        "detached": det, "detachment_rate": det / n if n else 0.0, "ci_low": lo, "ci_high": hi,
        "adrift": adrift, "adrift_rate": adrift / n if n else 0.0, "adrift_ci_low": alo, "adrift_ci_high": ahi,
        "peak_force_median_n": float(np.median(peaks)) if peaks else None,
        "peak_force_max_n": max(peaks) if peaks else None,
        "min_gia_margin": min(margins) if margins else None,
        "gia_margin_median": float(np.median(margins)) if margins else None,
        "speed_median_m_s": float(np.median(speeds)) if speeds else None,
        "wall_median_s": float(np.median(walls)) if walls else None,
    }


def _order(names: Sequence[str]) -> list[str]:
    def key(name: str) -> tuple[int, str]:
        first = name.split(" ", 1)[0]
        return (PLANNER_ORDER.index(first) if first in PLANNER_ORDER else 9, name)

    return sorted(set(names), key=key)


def rates(rows: Sequence[dict[str, Any]], by: str = "planner") -> dict[str, dict[str, dict[str, Any]]]:
    """{planner (or variant): {hurst key: {walks, detachment_rate, ci_low, ci_high, adrift_rate, ...}}},
    Hurst smooth to rough (a terrain file's walks under the file's name, after them). ``by="variant"``
    splits the planners by the other varying axes."""
    axes = variant_axes(rows) if by == "variant" else []
    groups: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for r in rows:
        name = variant_of(r, axes) if by == "variant" else str(r["planner"])
        groups.setdefault(name, {}).setdefault(terrain_key(r), []).append(r)
    return {name: {h: _cell(groups[name][h]) for h in _terrain_order(groups[name])}
            for name in _order(list(groups))}


ENDING_RATES = ("done", "held", "other", "error", "adrift")  # the rates of every walk of a group


def _rate(k: int, n: int, name: str) -> dict[str, Any]:
    lo, hi = wilson(k, n)
    return {name: k, f"{name}_rate": k / n if n else 0.0, f"{name}_ci_low": lo, f"{name}_ci_high": hi}


def _ending(row: dict[str, Any]) -> str:
    """A row's ending; a row from before the ending columns gets its own from status and final phase."""
    from controller.cli.campaign.store import ENDING_OF_PHASE, ERROR_ENDING

    if row.get("ending"):
        return str(row["ending"])
    if row["status"] != "ok":
        return ERROR_ENDING
    phase = row.get("final_phase") or "unknown"
    return ENDING_OF_PHASE.get(phase, phase)


def ending_cell(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """How the walks of ``rows`` ended: counts and rates (95 % Wilson intervals) of done, held, other
    (any other final phase), error and adrift, of every walk; recovered, of the walks that lost a hold;
    grip losses, false losses and the largest ``moved_with_lost_foot_s`` (None where no row has one)."""
    n = len(rows)
    endings = [_ending(r) for r in rows]
    counts = {"done": endings.count("done"), "held": endings.count("held"), "error": endings.count("error")}
    counts["other"] = n - sum(counts.values())
    counts["adrift"] = sum(1 for r, e in zip(rows, endings) if e != "error" and r.get("adrift"))
    cell: dict[str, Any] = {"walks": n}
    for name in ENDING_RATES:
        cell.update(_rate(counts[name], n, name))
    cell["other_endings"] = sorted({e for e in endings if e not in ("done", "held", "error")})
    lost_hold = [r for r, e in zip(rows, endings) if e != "error" and (r.get("detachments") or 0) > 0]
    recovered = sum(1 for r in lost_hold if r.get("recovered"))
    lo, hi = wilson(recovered, len(lost_hold))
    cell.update({"lost_a_hold": len(lost_hold), "recovered": recovered,
                 "recovered_rate": recovered / len(lost_hold) if lost_hold else None,
                 "recovered_ci_low": lo if lost_hold else None, "recovered_ci_high": hi if lost_hold else None})
    cell["grip_losses"] = sum(int(r.get("grip_losses") or 0) for r in rows)
    cell["false_losses"] = sum(int(r.get("false_losses") or 0) for r in rows)
    moved = [float(r["moved_with_lost_foot_s"]) for r in rows if r.get("moved_with_lost_foot_s") is not None]
    cell["moved_with_lost_foot_s_max"] = max(moved) if moved else None
    cell["moved_with_lost_foot_walks"] = sum(1 for m in moved if m > 0)
    cell["errors"] = sorted({str(r.get("error") or r["status"]).split(":", 1)[0]
                             for r, e in zip(rows, endings) if e == "error"})
    return cell


def ending_rates(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """{planner: {"all": cell, "by_faults": {fault set: cell}}} (:func:`ending_cell`), fault sets in the
    order the rows first name them."""
    out: dict[str, dict[str, Any]] = {}
    for planner in _order([str(r["planner"]) for r in rows]):
        mine = [r for r in rows if str(r["planner"]) == planner]
        sets = list(dict.fromkeys(fault_set_of(r) for r in mine))
        out[planner] = {"all": ending_cell(mine),
                        "by_faults": {f: ending_cell([r for r in mine if fault_set_of(r) == f]) for f in sets}}
    return out


def false_losses_fault_free(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """{planner: {walks, false_losses, walks_with_false_losses, rate and 95 % interval of such walks}},
    of the walks without an injected fault that ran to a summary (the target is 0). A row from before
    the ending columns has no count: it is left out of ``walks``."""
    out: dict[str, dict[str, Any]] = {}
    clean = [r for r in rows if fault_set_of(r) == "none" and r["status"] == "ok" and r.get("false_losses") is not None]
    for planner in _order([str(r["planner"]) for r in rows]):
        mine = [r for r in clean if str(r["planner"]) == planner]
        with_false = sum(1 for r in mine if r["false_losses"] > 0)
        lo, hi = wilson(with_false, len(mine))
        out[planner] = {"walks": len(mine), "false_losses": sum(int(r["false_losses"]) for r in mine),
                        "walks_with_false_losses": with_false,
                        "rate": with_false / len(mine) if mine else 0.0, "ci_low": lo, "ci_high": hi}
    return out


GOAL_AXES = ("goal", "hurst", "terrain_file")  # besides the variant axes (start, sigma, rate, faults, set keys)


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if values else None


def goal_cell(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Of the walks to a goal in ``rows``: how many ran to a summary (``walks``; the others are ``failed``),
    how many reached it (rate, 95 % Wilson interval), and the median error (m), steps, time (s) and path
    length (m) of the reached ones (None when none was)."""
    ok = [r for r in rows if r["status"] == "ok" and r.get("reached") is not None]
    n = len(ok)
    reached = [r for r in ok if r["reached"]]
    lo, hi = wilson(len(reached), n)

    def med(col: str) -> float | None:
        return _median([float(r[col]) for r in reached if r.get(col) is not None])

    return {"walks": n, "failed": len(rows) - n, "reached": len(reached),
            "reached_rate": len(reached) / n if n else 0.0, "reached_ci_low": lo, "reached_ci_high": hi,
            "error_median_m": med("goal_error_m"), "steps_median": med("goal_steps"),
            "time_median_s": med("goal_time_s"), "path_length_median_m": med("path_length_m"),
            "not_reached_error_median_m": _median([float(r["goal_error_m"]) for r in ok if not r["reached"]
                                                   and r.get("goal_error_m") is not None])}


def goal_rates(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """{planner: {"all": cell, "by": {axis: {value: cell}}}} (:func:`goal_cell`) of the rows with a goal
    ({} when none has one), ``by`` holding every axis that takes several values among them (:data:`GOAL_AXES`
    and the variant axes but cycles, values labelled by :func:`axis_label`, in the order the rows first name
    them; Hurst smooth to rough)."""
    mine_all = [r for r in rows if goal_of(r) is not None]
    if not mine_all:
        return {}
    axes = [a for a in GOAL_AXES if len({axis_label(r, a) for r in mine_all}) > 1]
    axes += [a for a in variant_axes(mine_all) if a not in axes and a != "cycles"]
    out: dict[str, dict[str, Any]] = {}
    for planner in _order([str(r["planner"]) for r in mine_all]):
        mine = [r for r in mine_all if str(r["planner"]) == planner]
        by: dict[str, dict[str, Any]] = {}
        for a in axes:
            labels = list(dict.fromkeys(axis_label(r, a) for r in mine))
            if a == "hurst":
                labels.sort(key=lambda t: (0, -float(t.split()[-1])) if t.startswith("Hurst ") else (1, 0.0))
            by[a] = {v: goal_cell([r for r in mine if axis_label(r, a) == v]) for v in labels}
        out[planner] = {"all": goal_cell(mine), "by": by}
    return out


def throughput(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Walks per CPU-hour (from each walk's own CPU seconds, measured in its worker), wall and CPU seconds."""
    ok = [r for r in rows if r["status"] == "ok" and r.get("cpu_s") is not None]
    cpu = [float(r["cpu_s"]) for r in ok]
    wall = [float(r["wall_s"]) for r in ok if r.get("wall_s") is not None]
    return {"walks_per_cpu_hour": 3600.0 * len(cpu) / sum(cpu) if cpu and sum(cpu) > 0 else None,
            "cpu_s_per_walk_median": float(np.median(cpu)) if cpu else None,
            "wall_s_per_walk_median": float(np.median(wall)) if wall else None,
            "cpu_s_total": sum(cpu), "wall_s_total": sum(wall)}


# ---------------------------------------------------------------------------------------------- markdown

def _pct(x: float) -> str:
    return f"{x * 100:.0f} %"


def _f(x: float | None, fmt: str = ".3f") -> str:
    return "-" if x is None else format(x, fmt)


def render_markdown(rows: Sequence[dict[str, Any]], meta: dict[str, Any]) -> str:
    by_variant = rates(rows, by="variant")
    tp = throughput(rows)
    fails = [r for r in rows if r["status"] != "ok"]
    hosts = sorted({r["host"] for r in rows if r.get("host")})
    versions = sorted({r["code_version"] for r in rows})
    lines = ["# astroclimb campaign", "",
             f"{len(rows)} walks in `{meta.get('results', 'results.sqlite')}`: {len(rows) - len(fails)} ran to a "
             f"summary, {len(fails)} failed. Code {', '.join(f'`{v}`' for v in versions)}"
             + (f" (`git describe`: {meta['git_describe']})" if meta.get("git_describe") else "")
             + f"; config `{meta.get('config', '?')}`; host(s) {', '.join(hosts) or '-'}.", ""]
    if meta.get("command"):
        lines += [f"Command: `{meta['command']}`", ""]
    lines += [PAPER_NOTE, ""]
    files = any(terrain_file_name(r) for r in rows)
    where = "Hurst or terrain file" if files else "Hurst"
    lines += ["## Detachment and adrift rates against roughness", "",
              "A walk *detached* when the world lost at least one grasp in it; it was *adrift* when fewer than "
              "two feet held at some physics step. Rates are of the walks that ran to a summary, with 95 % "
              "Wilson intervals; lower Hurst is rougher." + (" A walk on a terrain file is listed under the "
                                                            "file's name." if files else ""), "",
              f"| variant | {where} | walks | detached | detachment rate (95 % CI) | adrift | adrift rate (95 % CI) | failed |",
              "|---|---:|---:|---:|---|---:|---|---:|"]
    for name, per in by_variant.items():
        for h, c in per.items():
            if not c["walks"]:  # every walk of the point failed: no rate, not a rate of 0
                lines.append(f"| {name} | {h} | 0 | - | - | - | - | {c['failed']} |")
                continue
            lines.append(f"| {name} | {h} | {c['walks']} | {c['detached']} | {_pct(c['detachment_rate'])} "
                         f"({_pct(c['ci_low'])}-{_pct(c['ci_high'])}) | {c['adrift']} | {_pct(c['adrift_rate'])} "
                         f"({_pct(c['adrift_ci_low'])}-{_pct(c['adrift_ci_high'])}) | {c['failed']} |")
    lines += ["", *render_endings(rows)]
    if any(goal_of(r) is not None for r in rows):
        lines += ["", *render_goals(rows)]
    holding = next((float(r["holding_force_n"]) for r in rows if r.get("holding_force_n")), 0.9)
    lines += ["", "## Peak hold force and lowest GIA margin", "",
              f"Per walk: the largest hold force on any gripper (push or pull; a pull above {holding:.2f} N breaks "
              "a grasp) and the lowest GIA margin (below 0: the robot would tip or slide).", "",
              f"| variant | {where} | median peak force, N | max peak force, N | median lowest GIA margin, m/s^2 "
              "| lowest GIA margin, m/s^2 | median speed (walks not adrift), cm/s |", "|---|---:|---:|---:|---:|---:|---:|"]
    for name, per in by_variant.items():
        for h, c in per.items():
            speed = None if c["speed_median_m_s"] is None else c["speed_median_m_s"] * 100
            lines.append(f"| {name} | {h} | {_f(c['peak_force_median_n'])} | {_f(c['peak_force_max_n'])} | "
                         f"{_f(c['gia_margin_median'])} | {_f(c['min_gia_margin'])} | {_f(speed)} |")
    wpch = tp["walks_per_cpu_hour"]
    lines += ["", "## Cost", "",
              f"Median wall time per walk {_f(tp['wall_s_per_walk_median'], '.1f')} s, median CPU time "
              f"{_f(tp['cpu_s_per_walk_median'], '.1f')} s (measured in each walk's worker): "
              f"{_f(wpch, '.0f')} walks per CPU-hour."
              + (f" This run: {meta['walked']} walk(s) in {meta['wall_s']:.0f} s wall on {meta.get('cpus', '?')} "
                 f"CPU(s) ({meta.get('engine', '?')})." if meta.get("walked") else ""), ""]
    if fails:
        lines += ["## Failed walks", "",
                  "| planner | seed | Hurst | status | error | re-run alone |", "|---|---:|---:|---|---|---|"]
        for r in fails[:50]:
            err = (r.get("error") or "").replace("|", "\\|")
            seed = "-" if r.get("terrain_seed") is None else r["terrain_seed"]
            lines.append(f"| {r['planner']} | {seed} | {terrain_key(r)} | {r['status']} | {err} | "
                         f"`{r['sim_command']}` |")
        if len(fails) > 50:
            lines.append(f"| ... {len(fails) - 50} more in the results file | | | | | |")
        lines.append("")
    lines += ["## Figure", "", f"![campaign]({FIGURE})", "",
              "Every row's full `sim` summary is in the results file (`summary`, JSON), with the command that "
              "walks it again alone (`sim_command`): `sqlite3 results.sqlite \"select sim_command from walks "
              "where detachments > 0\"`.", ""]
    return "\n".join(lines)


def _rate_text(c: dict[str, Any], name: str) -> str:
    return f"{c[name]} ({_pct(c[name + '_rate'])}, {_pct(c[name + '_ci_low'])}-{_pct(c[name + '_ci_high'])})"


def _mm(x: float | None) -> str:
    return "-" if x is None else f"{x * 1000:.1f}"


def _goal_row(planner: str, axis: str, value: str, c: dict[str, Any]) -> str:
    if not c["walks"]:
        return f"| {planner} | {axis} | {value} | 0 | - | - | - | - | - | {c['failed']} |"
    return (f"| {planner} | {axis} | {value} | {c['walks']} | {c['reached']} ({_pct(c['reached_rate'])}, "
            f"{_pct(c['reached_ci_low'])}-{_pct(c['reached_ci_high'])}) | {_mm(c['error_median_m'])} | "
            f"{_f(c['steps_median'], '.0f')} | {_f(c['time_median_s'], '.1f')} | "
            f"{_mm(c['not_reached_error_median_m'])} "
            f"| {c['failed']} |")


def render_goals(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The report's section on goals reached, per planner and per value of each axis that varies."""
    lines = ["## Goals reached", "",
             "Of the walks to a goal that ran to a summary: *reached* when the world's truth puts the base within "
             "the goal's tolerance at the end (and its yaw, when the goal gives one), a count (rate, 95 % Wilson "
             "interval); the median error, steps and walking time are of the reached walks, the last error "
             "column of the others. Failed walks (raised, or lost with their worker) are counted beside.", "",
             "| planner | axis | value | walks | reached (rate, 95 % CI) | median error, mm | median steps "
             "| median time, s | median error not reached, mm | failed |",
             "|---|---|---|---:|---|---:|---:|---:|---:|---:|"]
    for planner, per in goal_rates(rows).items():
        lines.append(_goal_row(planner, "*all*", "", per["all"]))
        for axis, cells in per["by"].items():
            for value, c in cells.items():
                lines.append(_goal_row(planner, axis, value.replace("|", "\\|"), c))
    return lines


def render_endings(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The report's section on how the walks ended, per planner and fault set, and the false losses of the
    fault-free walks."""
    lines = ["## How the walks ended", "",
             "Of every walk of the row: *done* (all steps), *held* (ended in HOLD), *other* (another final phase), "
             "*error* (raised, or its worker died), each a count (rate, 95 % Wilson interval); *adrift*: the "
             "world held fewer than two feet at some step, even for a moment (a walk that re-caught is both "
             "adrift and done). *Recovered*: of the walks that lost a hold in the world, those that ended done "
             "with four feet held. A *false loss* is a grip loss the world never caused.", "",
             "| planner | faults | walks | done | held | other | error | adrift | recovered / lost a hold "
             "| grip losses | false losses | max moved with a lost foot, s |",
             "|---|---|---:|---|---|---|---|---|---|---:|---:|---:|"]
    for planner, per in ending_rates(rows).items():
        groups = list(per["by_faults"].items())
        if len(groups) > 1:
            groups.append((None, per["all"]))  # the planner's total, over its fault sets
        for label, c in groups:
            rec = "-" if not c["lost_a_hold"] else \
                f"{c['recovered']} / {c['lost_a_hold']} ({_pct(c['recovered_ci_low'])}-{_pct(c['recovered_ci_high'])})"
            other = _rate_text(c, "other") + (f" ({', '.join(c['other_endings'])})" if c["other_endings"] else "")
            lines.append(f"| {planner} | {'*all*' if label is None else f'`{label}`'} | {c['walks']} | {_rate_text(c, 'done')} | {_rate_text(c, 'held')} "
                         f"| {other} | {_rate_text(c, 'error')} | {_rate_text(c, 'adrift')} | {rec} "
                         f"| {c['grip_losses']} | {c['false_losses']} | {_f(c['moved_with_lost_foot_s_max'])} |")
    clean = false_losses_fault_free(rows)
    lines += ["", "False losses in the walks without an injected fault (the target is 0):", ""]
    for planner, c in clean.items():
        if not c["walks"]:
            lines.append(f"- {planner}: no fault-free walk ran to a summary")
            continue
        lines.append(f"- {planner}: {c['false_losses']} false loss(es) in {c['walks_with_false_losses']} of "
                     f"{c['walks']} walk(s) ({_pct(c['rate'])}, 95 % CI {_pct(c['ci_low'])}-{_pct(c['ci_high'])})")
    return lines


def goal_human_lines(goals: dict[str, Any]) -> list[str]:
    """The human lines of the goals reached, per planner and per axis value (campaign's and compare's)."""
    lines = []

    def text(c: dict[str, Any]) -> str:
        if not c["walks"]:
            return f"0 walks ran to a summary, {c['failed']} failed"
        err = "" if c["error_median_m"] is None else (f", median error {c['error_median_m'] * 1000:.1f} mm in "
                                                      f"{c['steps_median']:.0f} steps")
        return (f"reached {c['reached']}/{c['walks']} ({c['reached_rate'] * 100:.0f} %, 95 % CI "
                f"{c['reached_ci_low'] * 100:.0f}-{c['reached_ci_high'] * 100:.0f} %){err}"
                + (f", {c['failed']} failed" if c["failed"] else ""))

    for planner, per in goals.items():
        lines.append(f"  {planner:8s} goals: {text(per['all'])}")
        for axis, cells in per["by"].items():
            for value, c in cells.items():
                lines.append(f"  {planner:8s}   {value}: {text(c)}")
    return lines


# ---------------------------------------------------------------------------------------------- figure

def _colours(names: Sequence[str]) -> dict[str, str]:
    cycle = ["tab:blue", "tab:red", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
             "tab:cyan", "tab:gray"]
    out: dict[str, str] = {}
    if all(n in PLANNER_COLOUR for n in names):
        return {n: PLANNER_COLOUR[n] for n in names}
    for i, n in enumerate(names):
        out[n] = cycle[i % len(cycle)]
    return out


def plot_campaign(path: Path, rows: Sequence[dict[str, Any]], title: str) -> Path:
    """Six panels: detachment and adrift rate vs Hurst (Wilson bars), peak hold force and lowest GIA margin
    per Hurst (boxes), speed against detachment rate, wall time per walk."""
    plt = pyplot()
    rows = [r for r in rows if r.get("hurst") is not None]  # the fractal walks: a terrain file has no Hurst
    by_variant = rates(rows, by="variant")
    names = list(by_variant)
    colour = _colours(names)
    axes_of = variant_axes(rows)
    ok = [r for r in rows if r["status"] == "ok"]
    hursts = sorted({float(r["hurst"]) for r in rows})
    fig, ax = plt.subplots(3, 2, figsize=(13, 13), constrained_layout=True)
    step = min(np.diff(hursts)) if len(hursts) > 1 else 0.1
    width = 0.7 * step / max(len(names), 1)
    for i, name in enumerate(names):
        per = by_variant[name]
        hs = [float(h) for h in per]
        slot = (len(names) - 1) / 2 - i  # the Hurst axis runs backwards (rougher to the right): first on the left
        off = slot * width * 0.6
        for a, rate, lo, hi in ((ax[0][0], "detachment_rate", "ci_low", "ci_high"),
                                (ax[0][1], "adrift_rate", "adrift_ci_low", "adrift_ci_high")):
            # a point with no walk that ran to a summary (every row an error or lost) has no rate to draw
            drawn = [h for h in per if per[h]["walks"] > 0]
            if not drawn:
                continue
            y = np.array([per[h][rate] for h in drawn]) * 100
            err = np.array([[per[h][rate] - per[h][lo] for h in drawn],
                            [per[h][hi] - per[h][rate] for h in drawn]]) * 100
            a.errorbar(np.array([float(h) for h in drawn]) + off, y, yerr=err, fmt="-o", color=colour[name],
                       capsize=4, label=f"{name} (n per point: {min(per[h]['walks'] for h in drawn)}-"
                                        f"{max(per[h]['walks'] for h in drawn)})")
        mine = [r for r in ok if variant_of(r, axes_of) == name]
        for a, col in ((ax[1][0], "max_contact_force_n"), (ax[1][1], "min_gia_margin")):
            data, pos = [], []
            for h in hs:
                vals = [float(r[col]) for r in mine if hurst_key(r["hurst"]) == hurst_key(h) and r.get(col) is not None]
                if vals:
                    data.append(vals)
                    pos.append(h + slot * width)
            if data:
                bp = a.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True, manage_ticks=False)
                for box in bp["boxes"]:
                    box.set_facecolor(colour[name])
                    box.set_alpha(0.45)
                a.plot([], [], "s", color=colour[name], alpha=0.6, label=name)
        xs = [per[h]["speed_median_m_s"] * 100 for h in per if per[h]["speed_median_m_s"] is not None]
        ys = [per[h]["detachment_rate"] * 100 for h in per if per[h]["speed_median_m_s"] is not None]
        labels = [h for h in per if per[h]["speed_median_m_s"] is not None]
        ax[2][0].plot(xs, ys, "o", color=colour[name], label=name, ms=7)
        for x, y, h in zip(xs, ys, labels):
            ax[2][0].annotate(f"H {h}", (x, y), textcoords="offset points", xytext=(5, 4), fontsize=7,
                              color=colour[name])
        walls = [float(r["wall_s"]) for r in mine if r.get("wall_s") is not None]
        if walls:
            ax[2][1].hist(walls, bins=min(30, max(5, len(walls) // 3)), color=colour[name], alpha=0.5, label=name)
    holding = next((float(r["holding_force_n"]) for r in rows if r.get("holding_force_n")), 0.9)
    ax[1][0].axhline(holding, color="k", ls="--", lw=1.0, label=f"holding force {holding:.2f} N")
    ax[1][1].axhline(0.0, color="k", ls="--", lw=1.0)
    titles = [("Walks with a detachment (95 % Wilson interval)", "walks with a detachment, %"),
              ("Walks adrift (fewer than 2 feet held; 95 % Wilson interval)", "walks adrift, %"),
              ("Peak hold force per walk", "peak hold force, N"),
              ("Lowest GIA margin per walk", "lowest GIA margin, m/s^2")]
    for a, (t, yl) in zip([ax[0][0], ax[0][1], ax[1][0], ax[1][1]], titles):
        a.set_title(t, fontsize=10)
        a.set_ylabel(yl)
        a.set_xticks(hursts)
        a.set_xlim(max(hursts) + step * 0.6, min(hursts) - step * 0.6)  # rougher to the right
        a.set_xlabel("Hurst exponent (rougher →)")
    for a in (ax[0][0], ax[0][1]):
        a.set_ylim(-3, 103)
    lo, hi = ax[2][0].get_xlim()
    if hi - lo < 0.1 * max(abs(hi), 1e-9):  # one pace: show it as one, not as noise in the fourth digit
        mid = (lo + hi) / 2
        ax[2][0].set_xlim(mid * 0.9, mid * 1.1)
    ax[2][0].set_title("Speed against detachment rate (one point per variant and Hurst)", fontsize=10)
    ax[2][0].set_xlabel("median speed of the walks not adrift, cm/s")
    ax[2][0].set_ylabel("walks with a detachment, %")
    ax[2][0].set_ylim(-3, 103)
    ax[2][1].set_title("Wall time per walk", fontsize=10)
    ax[2][1].set_xlabel("wall time, s")
    ax[2][1].set_ylabel("walks")
    for row in ax:
        for a in row:
            a.grid(alpha=0.3)
            if a.get_legend_handles_labels()[0]:
                a.legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=12)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


@dataclass(frozen=True)
class CampaignReport:
    report_md: Path
    figures: list[Path] = field(default_factory=list)


def write_campaign_report(out: Path, rows: Sequence[dict[str, Any]], meta: dict[str, Any]) -> CampaignReport:
    """report.md and campaign.png in ``out`` (nothing drawn for a campaign without rows)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figures = []
    if any(r["status"] == "ok" and r.get("hurst") is not None for r in rows):
        n = len(rows)
        figures.append(plot_campaign(out / FIGURE, rows, f"astroclimb campaign: {n} walk(s)"))
    md = out / "report.md"
    md.write_text(render_markdown(rows, meta) if rows else "# astroclimb campaign\n\nNo walks yet.\n")
    return CampaignReport(md, figures)
