"""The paper's experiment as a report: baseline and RAMP side by side over one or more terrains.

`astroclimb compare` runs the walks; this module turns their results into a report folder:
``summary.json`` (every run's `sim` summary and per-planner aggregates, also per Hurst value),
``report.md`` (a side-by-side table and a plain statement of what the runs show), and PNG figures like
the paper's (max contact force vs time with the holding limit, GIA margin vs time, both planners on one
plot, detachments marked; peak force and detachment rate against roughness when several Hurst values
ran). It reads plain dicts (as ``astroclimb sim --json`` prints them) and numpy time series only, so it
never depends on the simulator. matplotlib (Agg backend) draws the figures.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from controller.errors import AstroclimbError

PLANNER_ORDER: tuple[str, ...] = ("baseline", "ramp")  # the paper's "without", then "with"
PLANNER_LABEL: dict[str, str] = {"baseline": "baseline", "ramp": "RAMP"}
PLANNER_COLOUR: dict[str, str] = {"baseline": "tab:red", "ramp": "tab:blue"}
OVERVIEW_TERRAINS = 4  # terrains drawn in overview.png (every terrain still gets its own figure)


class ReportError(AstroclimbError):
    """The runs handed to the report cannot make one (no runs, a time series that does not match...)."""


@dataclass(frozen=True)
class RunSeries:
    """One run's ground truth per control period: what the time-series figures draw."""

    t_s: np.ndarray  # (n,) sim time
    max_hold_force_n: np.ndarray  # (n,) largest hold force over the attached grippers in the period
    gia_margin_m_s2: np.ndarray  # (n,) GIA margin of the true state

    def __post_init__(self) -> None:
        n = len(self.t_s)
        if len(self.max_hold_force_n) != n or len(self.gia_margin_m_s2) != n:
            raise ReportError(f"time series of unequal length: t_s {n}, max_hold_force_n "
                              f"{len(self.max_hold_force_n)}, gia_margin_m_s2 {len(self.gia_margin_m_s2)}")

    @classmethod
    def from_truth_arrays(cls, arrays: dict[str, np.ndarray]) -> "RunSeries":
        """The columns the report needs from ``GroundTruth.arrays()``."""
        return cls(np.asarray(arrays["t_s"], dtype=float), np.asarray(arrays["max_hold_force_n"], dtype=float),
                   np.asarray(arrays["gia_margin_m_s2"], dtype=float))

    def save(self, path: Path) -> None:
        """Write as a compressed .npz (the run's figures can be redrawn from it)."""
        np.savez_compressed(path, t_s=self.t_s, max_hold_force_n=self.max_hold_force_n,
                            gia_margin_m_s2=self.gia_margin_m_s2)

    @classmethod
    def load(cls, path: Path) -> "RunSeries":
        with np.load(path) as z:
            return cls(z["t_s"], z["max_hold_force_n"], z["gia_margin_m_s2"])


@dataclass(frozen=True)
class RunResult:
    """One walk: its `sim` summary and (if kept) its time series."""

    summary: dict[str, Any]
    series: RunSeries | None = None


@dataclass(frozen=True)
class ReportFiles:
    """What :func:`write_report` wrote (paths inside the report folder)."""

    summary_json: Path
    report_md: Path
    figures: list[Path] = field(default_factory=list)


PAPER_NOTE = ("The terrain's roughness (Hurst) and several other settings are this project's choices, not the "
              "paper's, and both planners share them: see docs/paper_vs_project.md in the astroclimb repository.")
"""Said in every report (compare's and campaign's): what is the paper's and what is not."""


# ---------------------------------------------------------------------------------------------- aggregates


AIR_TABLE_KEY = ("table", "air_table", "")  # the air table's runs: one world, whatever their seed


def terrain_key(summary: dict[str, Any]) -> tuple:
    """(seed, sigma_m, hurst) of a generated terrain, ("file", name, sha256[:12]) of a terrain file: the runs
    with the same key walked the same world."""
    t = summary.get("terrain") or {}
    if t.get("source") == "file":
        p = t.get("provenance", {})
        return "file", Path(str(p.get("path", "?"))).name, str(p.get("sha256", ""))[:12]
    if t.get("source") == "air_table":  # no terrain but the table's bars: its seed, sigma and Hurst mean nothing
        return AIR_TABLE_KEY
    return int(summary["terrain_seed"]), float(summary["sigma_m"]), float(summary["hurst"])


def terrain_label(key: tuple) -> str:
    if key == AIR_TABLE_KEY:
        return "the air table"
    if key[0] == "file":
        return f"{key[1]} (sha256 {key[2]})"
    seed, sigma_m, hurst = key
    return f"seed {seed}, sigma {sigma_m * 1000:.0f} mm, Hurst {hurst:.2f}"


def terrain_slug(key: tuple) -> str:
    """A file-name-safe name of a terrain, e.g. ``s1-h0.80-sig30mm`` (a file's: ``file-NAME-SHA``)."""
    if key == AIR_TABLE_KEY:
        return "air-table"
    if key[0] == "file":
        name = "".join(c if c.isalnum() or c in "-_." else "_" for c in key[1])
        return f"file-{name}-{key[2]}"
    seed, sigma_m, hurst = key
    return f"s{seed}-h{hurst:.2f}-sig{sigma_m * 1000:.0f}mm"


def hurst_key(hurst: float) -> str:
    """How a Hurst value is spelled as a JSON key (two decimals: 0.8 -> "0.80")."""
    return f"{float(hurst):.2f}"


def _aggregate(summaries: Sequence[dict[str, Any]], holding_force_n: float) -> dict[str, Any]:
    n = len(summaries)
    detached = sum(1 for s in summaries if s["detachments"])
    return {
        "runs": n,
        "runs_with_detachment": detached,
        "detachment_rate": detached / n if n else 0.0,
        "total_detachments": sum(len(s["detachments"]) for s in summaries),
        "steps_completed": sum(int(s["steps_completed"]) for s in summaries),
        "steps_requested": sum(int(s["steps_requested"]) for s in summaries),
        # a walk to a goal is complete when it reached it (its steps_requested is a limit, not a count)
        "runs_completed": sum(1 for s in summaries if (s["goal"]["reached"] if s.get("goal")
                                                       else int(s["steps_completed"]) >= int(s["steps_requested"]))),
        "max_contact_force_n": max((float(s["max_contact_force_n"]) for s in summaries), default=0.0),
        "median_peak_contact_force_n": float(np.median([s["max_contact_force_n"] for s in summaries])) if n else 0.0,
        "min_gia_margin": min((float(s["min_gia_margin"]) for s in summaries), default=0.0),
        # the paper's Fig. 8: the largest base accelerations the IMU measured (a summary without imu_peaks: NaN)
        "imu_lin_acc_max_m_s2": max((_imu(s, "lin_acc_max_m_s2") for s in summaries), default=float("nan")),
        "imu_ang_acc_max_rad_s2": max((_imu(s, "ang_acc_max_rad_s2") for s in summaries), default=float("nan")),
        "imu_swing_lin_acc_max_m_s2": max((_imu(s, "lin_acc_max_m_s2", "swing") for s in summaries), default=float("nan")),
        "imu_swing_ang_acc_max_rad_s2": max((_imu(s, "ang_acc_max_rad_s2", "swing") for s in summaries),
                                            default=float("nan")),
        "distance_m": sum(float(s["distance_m"]) for s in summaries),
        "hold_reasons": sorted({str(s["hold_reason"]) for s in summaries if s.get("hold_reason")}),
        # a peak over the limit that broke nothing was a push into the surface (only pulls detach)
        "runs_over_limit_without_detachment": sum(1 for s in summaries if not s["detachments"]
                                                  and float(s["max_contact_force_n"]) > holding_force_n),
    }


def _imu(summary: dict[str, Any], key: str, part: str = "") -> float:
    """One of a walk's ``imu_peaks`` (``part`` "swing": while a limb swung), NaN for a summary without it."""
    peaks = summary.get("imu_peaks") or {}
    if part:
        peaks = peaks.get(part) or {}
    return float(peaks.get(key, float("nan")))


def aggregate_runs(summaries: Sequence[dict[str, Any]], holding_force_n: float) -> dict[str, dict[str, Any]]:
    """Per planner: runs, detachment rate (runs with >= 1 detachment / runs), total detachments, steps,
    max contact force, min GIA margin, ... overall and ``per_hurst`` (keyed by :func:`hurst_key`)."""
    out: dict[str, dict[str, Any]] = {}
    planners = [p for p in PLANNER_ORDER if any(s["planner"] == p for s in summaries)]
    planners += sorted({s["planner"] for s in summaries} - set(planners))
    for planner in planners:
        mine = [s for s in summaries if s["planner"] == planner]
        agg = _aggregate(mine, holding_force_n)
        hursts = sorted({float(s["hurst"]) for s in mine}, reverse=True)  # smooth to rough
        agg["per_hurst"] = {hurst_key(h): _aggregate([s for s in mine if hurst_key(s["hurst"]) == hurst_key(h)],
                                                     holding_force_n)
                            for h in hursts}
        out[planner] = agg
    return out


def first_failing_hurst(aggregates: dict[str, dict[str, Any]], planner: str) -> float | None:
    """The smoothest (largest) Hurst value at which ``planner`` had a run with a detachment, or None."""
    failing = [float(h) for h, a in aggregates[planner]["per_hurst"].items() if a["runs_with_detachment"]]
    return max(failing) if failing else None


def findings(aggregates: dict[str, dict[str, Any]], holding_force_n: float, worlds: str = "terrain(s) tried") -> str:
    """What the runs show, in plain sentences, whichever way it went. ``worlds`` names what the runs walked
    on ("walk(s) on the air table" there)."""
    if not aggregates:
        raise ReportError("no runs to report")
    names = [p for p in PLANNER_ORDER if p in aggregates] + [p for p in aggregates if p not in PLANNER_ORDER]
    a0 = aggregates[names[0]]
    if a0["steps_requested"] == 0:
        return ("No steps were asked for (--cycles 0): the robot only held its initial stance, so these "
                "figures compare nothing about walking.")
    n_h = len(a0["per_hurst"])
    parts: list[str] = []
    failed = {p: aggregates[p]["runs_with_detachment"] for p in names}
    if not any(failed.values()):
        parts.append(f"Neither planner detached a gripper in any of the {a0['runs']} {worlds}"
                     + (f" (Hurst {', '.join(a0['per_hurst'])})" if n_h > 1 else "") + ".")
    else:
        parts.append("; ".join(f"{PLANNER_LABEL.get(p, p)} detached in {failed[p]} of {aggregates[p]['runs']} "
                               f"run(s) ({aggregates[p]['total_detachments']} detachment(s))" for p in names) + ".")
        if n_h > 1:
            first = {p: first_failing_hurst(aggregates, p) for p in names}
            parts.append("Smoothest terrain with a detachment: " + ", ".join(
                f"{PLANNER_LABEL.get(p, p)} " + (f"Hurst {first[p]:.2f}" if first[p] is not None else "none tried")
                for p in names) + " (lower Hurst is rougher).")
    incomplete = {p: aggregates[p]["runs"] - aggregates[p]["runs_completed"] for p in names}
    if any(incomplete.values()):
        reasons = sorted({r for p in names for r in aggregates[p]["hold_reasons"]})
        parts.append("Runs that stopped before their last step or short of their goal: " + ", ".join(
            f"{PLANNER_LABEL.get(p, p)} {incomplete[p]} of {aggregates[p]['runs']}" for p in names)
            + (" (the controller held: " + ", ".join(f'"{r}"' for r in reasons) + ")" if reasons else "") + ".")
    parts.append("Peak |hold force| " + ", ".join(
        f"{PLANNER_LABEL.get(p, p)} {aggregates[p]['max_contact_force_n']:.3f} N" for p in names)
        + " (median of the runs' peaks " + ", ".join(
        f"{PLANNER_LABEL.get(p, p)} {aggregates[p]['median_peak_contact_force_n']:.3f} N" for p in names)
        + f"; holding limit {holding_force_n:.2f} N); lowest GIA margin " + ", ".join(
        f"{PLANNER_LABEL.get(p, p)} {aggregates[p]['min_gia_margin']:.3f} m/s^2" for p in names) + ".")
    if all(np.isfinite(aggregates[p]["imu_lin_acc_max_m_s2"]) for p in names):
        parts.append("The base's IMU measured peaks of " + ", ".join(
            f"{PLANNER_LABEL.get(p, p)} {aggregates[p]['imu_lin_acc_max_m_s2']:.3f} m/s^2 and "
            f"{aggregates[p]['imu_ang_acc_max_rad_s2']:.3f} rad/s^2" for p in names) + " (linear and angular)"
            + ("; while a limb swung " + ", ".join(
                f"{PLANNER_LABEL.get(p, p)} {aggregates[p]['imu_swing_lin_acc_max_m_s2']:.3f} m/s^2 and "
                f"{aggregates[p]['imu_swing_ang_acc_max_rad_s2']:.3f} rad/s^2" for p in names)
               if all(np.isfinite(aggregates[p]["imu_swing_lin_acc_max_m_s2"]) for p in names) else "") + ".")
    over = [p for p in names if aggregates[p]["runs_over_limit_without_detachment"]]
    if over:
        parts.append("Only a pull above the limit breaks a grasp: " + ", ".join(
            f"{PLANNER_LABEL.get(p, p)}'s peak above it in {aggregates[p]['runs_over_limit_without_detachment']} "
            "run(s) without a detachment" for p in over) + " was a push into the surface.")
    if "ramp" in aggregates and "baseline" in aggregates:
        fb, fr = (aggregates[p]["median_peak_contact_force_n"] for p in ("baseline", "ramp"))
        if fb > 0:
            d = (fr - fb) / fb
            parts.append(f"RAMP's median peak is {abs(d) * 100:.0f} % {'lower' if d < 0 else 'higher'} than the "
                         "baseline's" + (" — no grasp broke on either side, so these worlds do not separate the "
                                         "planners by failure." if not any(failed.values()) else "."))
    text = " ".join(parts)
    return text[:1].upper() + text[1:]


# ---------------------------------------------------------------------------------------------- markdown

def _pair(values: Sequence[str]) -> str:
    return " / ".join(values)


def render_markdown(summaries: Sequence[dict[str, Any]], aggregates: dict[str, dict[str, Any]],
                    figures: Sequence[Path], meta: dict[str, Any]) -> str:
    """report.md: what ran, the side-by-side table, the findings, the per-Hurst table, the figures."""
    names = [p for p in PLANNER_ORDER if p in aggregates] + [p for p in aggregates if p not in PLANNER_ORDER]
    head = _pair([PLANNER_LABEL.get(p, p) for p in names])
    holding = float(meta.get("holding_force_n", 0.9))
    what = (f"walks to {', '.join(str(g) for g in meta['goals'])} (at most {meta.get('max_steps', '?')} steps)"
            if meta.get("goals") else f"{meta.get('cycles', '?')} gait cycle(s)")
    keys = {terrain_key(s) for s in summaries}
    table = keys == {AIR_TABLE_KEY}
    lines = ["# astroclimb compare: baseline vs RAMP", "",
             f"{what} per run on " + ("the air table" if table else f"{len(keys)} terrain(s)")
             + f"; holding force {holding:.2f} N; config `{meta.get('config', '?')}`; "
             f"wall time {float(meta.get('wall_s', 0.0)):.0f} s.", "",
             f"Command: `{meta.get('command', 'astroclimb compare')}`", "",
             PAPER_NOTE, "",
             "## What the runs show", "",
             findings(aggregates, holding, "walk(s) on the air table" if table else "terrain(s) tried"), "",
             "## Per planner", "",
             "| | " + " | ".join(PLANNER_LABEL.get(p, p) for p in names) + " |",
             "|---|" + "---:|" * len(names)]
    rows = [("runs", lambda a: f"{a['runs']}"),
            ("runs with a detachment", lambda a: f"{a['runs_with_detachment']} ({a['detachment_rate'] * 100:.0f} %)"),
            ("detachments", lambda a: f"{a['total_detachments']}"),
            ("steps completed", lambda a: f"{a['steps_completed']} of {a['steps_requested']}"),
            ("peak hold force, N", lambda a: f"{a['max_contact_force_n']:.3f}"),
            ("median of the runs' peak hold force, N", lambda a: f"{a['median_peak_contact_force_n']:.3f}"),
            ("lowest GIA margin, m/s^2", lambda a: f"{a['min_gia_margin']:.3f}"),
            ("runs that completed", lambda a: f"{a['runs_completed']} of {a['runs']}"),
            ("peak IMU linear acceleration, m/s^2", lambda a: f"{a['imu_lin_acc_max_m_s2']:.3f}"),
            ("peak IMU angular acceleration, rad/s^2", lambda a: f"{a['imu_ang_acc_max_rad_s2']:.3f}"),
            ("... while a limb swung: linear, m/s^2", lambda a: f"{a['imu_swing_lin_acc_max_m_s2']:.3f}"),
            ("... while a limb swung: angular, rad/s^2", lambda a: f"{a['imu_swing_ang_acc_max_rad_s2']:.3f}"),
            ("distance walked, cm", lambda a: f"{a['distance_m'] * 100:.1f}")]
    lines += [f"| {label} | " + " | ".join(fmt(aggregates[p]) for p in names) + " |" for label, fmt in rows]
    lines += ["", f"## Per terrain ({head})", "",
              "| seed | sigma, mm | Hurst | steps | detachments | peak hold force, N | lowest GIA margin, m/s^2 "
              "| distance, cm | IMU peak linear, m/s^2 | IMU peak angular, rad/s^2 | ended |",
              "|---:|---:|---:|---|---|---|---|---|---|---|---|"]
    by_key: dict[tuple[int, float, float], dict[str, dict[str, Any]]] = {}
    for s in summaries:
        by_key.setdefault(terrain_key(s), {})[s["planner"]] = s
    for key in sorted(by_key, key=lambda k: (1, k[1], k[2], 0.0) if k[0] in ("file", "table")
                      else (0, -k[2], k[0], k[1])):
        runs = by_key[key]

        def cell(fmt, runs=runs) -> str:
            return _pair([fmt(runs[p]) if p in runs else "-" for p in names])

        def flag(f: float) -> str:
            return f"**{f:.3f}**" if f > holding else f"{f:.3f}"

        where = ("the air table | - | - | " if key == AIR_TABLE_KEY else f"{key[1]} (file) | - | - | "
                 if key[0] == "file" else f"{key[0]} | {key[1] * 1000:.0f} | {key[2]:.2f} | ")
        lines.append(f"| {where}"
                     + " | ".join([cell(lambda s: f"{s['steps_completed']}/{s['steps_requested']}"),
                                   cell(lambda s: f"{len(s['detachments'])}"),
                                   cell(lambda s: flag(float(s['max_contact_force_n']))),
                                   cell(lambda s: f"{s['min_gia_margin']:.3f}"),
                                   cell(lambda s: f"{s['distance_m'] * 100:.1f}"),
                                   cell(lambda s: f"{_imu(s, 'lin_acc_max_m_s2'):.3f}"),
                                   cell(lambda s: f"{_imu(s, 'ang_acc_max_rad_s2'):.3f}"),
                                   cell(lambda s: s['final_phase'] + (f" ({s['hold_reason']})"
                                                                      if s.get('hold_reason') else ""))]) + " |")
    first = aggregates[names[0]]
    if len(first["per_hurst"]) > 1:
        lines += ["", f"## Against roughness (lower Hurst is rougher; {head})", "",
                  "| Hurst | runs | detachment rate | detachments | peak hold force, N | lowest GIA margin, m/s^2 |",
                  "|---:|---:|---|---|---|---|"]
        for h in first["per_hurst"]:
            per = [aggregates[p]["per_hurst"].get(h) for p in names]
            lines.append(f"| {h} | {per[0]['runs']} | "
                         + " | ".join([_pair([f"{a['detachment_rate'] * 100:.0f} %" if a else "-" for a in per]),
                                       _pair([f"{a['total_detachments']}" if a else "-" for a in per]),
                                       _pair([f"{a['max_contact_force_n']:.3f}" if a else "-" for a in per]),
                                       _pair([f"{a['min_gia_margin']:.3f}" if a else "-" for a in per])]) + " |")
    if meta.get("recordings"):
        lines += ["", "Rerun recordings of the first terrain: " + ", ".join(
            f"`{Path(r).name}`" for r in meta["recordings"]) + " (open with `rerun FILE.rrd`)."]
    if figures:
        lines += ["", "## Figures", ""] + [f"![{f.stem}]({f.name})" for f in figures]
    lines += ["", "Peak hold force: the largest |force| (push or pull) on any holding gripper in a control "
              "period (ground truth). A gripper lets go when a *pull* exceeds the holding force; bold values "
              "exceed it. Steps are a/b completed/asked; `hold` means the controller stopped the walk (reason "
              "given). IMU peaks: the largest (filtered) linear and angular accelerations of the base its IMU "
              "measured, the walk's `imu_peaks` (what the paper's Fig. 8 compares). Every run's full `sim` summary "
              "is in `summary.json`; time series in `series/`.", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- figures

def pyplot():
    """matplotlib's pyplot on the Agg backend (files, no display), imported only when a figure is drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw_time_series(ax_force, ax_gia, runs: Sequence[RunResult], holding_force_n: float, title: str) -> None:
    """Max hold force and GIA margin vs time for the runs of one terrain, detachments marked."""
    for r in sorted(runs, key=lambda r: PLANNER_ORDER.index(r.summary["planner"])
                    if r.summary["planner"] in PLANNER_ORDER else 99):
        p = r.summary["planner"]
        colour = PLANNER_COLOUR.get(p, "tab:gray")
        n_det = len(r.summary["detachments"])
        label = (f"{PLANNER_LABEL.get(p, p)}: {n_det} detachment{'s' if n_det != 1 else ''}, "
                 f"{r.summary['steps_completed']}/{r.summary['steps_requested']} steps"
                 + (" (held)" if r.summary["final_phase"] == "hold" else ""))
        if r.series is not None and len(r.series.t_s):
            s = r.series
            lw = 1.1 if p == "baseline" else 0.7  # the baseline drawn first and wider shows under RAMP
            ax_force.plot(s.t_s, s.max_hold_force_n, color=colour, lw=lw, alpha=0.85, label=label)
            ax_gia.plot(s.t_s, s.gia_margin_m_s2, color=colour, lw=lw, alpha=0.85, label=PLANNER_LABEL.get(p, p))
            if r.summary["final_phase"] == "hold":  # where the controller stopped the walk
                ax_force.plot(s.t_s[-1], s.max_hold_force_n[-1], "s", color=colour, ms=6)
                ax_gia.plot(s.t_s[-1], s.gia_margin_m_s2[-1], "s", color=colour, ms=6)
        det = r.summary["detachments"]
        if det:
            t = np.array([d["time_s"] for d in det])
            ax_force.scatter(t, [d["force_n"] for d in det], marker="x", s=50, color=colour, zorder=5, lw=2)
            for tt in t:
                ax_gia.axvline(tt, color=colour, ls=":", lw=1.0)
    ax_force.axhline(holding_force_n, color="k", ls="--", lw=1.0, label=f"holding limit {holding_force_n:.2f} N")
    if any(r.summary["detachments"] for r in runs):
        ax_force.scatter([], [], marker="x", color="k", label="detachment")
        ax_gia.plot([], [], color="k", ls=":", lw=1.0, label="detachment")
    if any(r.summary["final_phase"] == "hold" for r in runs):
        for ax in (ax_force, ax_gia):
            ax.plot([], [], "s", color="k", ms=5, label="walk held (stopped)")
    ax_force.set_ylabel("max contact (hold) force, N")
    ax_force.set_ylim(bottom=0.0, top=max(ax_force.get_ylim()[1], holding_force_n * 1.15))
    ax_force.set_title(f"Max contact force — {title}", fontsize=10)
    ax_gia.axhline(0.0, color="k", ls="--", lw=1.0)
    ax_gia.set_ylabel("GIA margin, m/s^2")
    ax_gia.set_title(f"GIA margin — {title}", fontsize=10)
    for ax, where in ((ax_force, "upper right"), (ax_gia, "lower right")):
        legend = ax.legend(loc=where, fontsize=8, framealpha=0.9)
        for line in legend.get_lines():
            line.set_linewidth(2.0)
    for ax in (ax_force, ax_gia):
        ax.set_xlabel("sim time, s")
        ax.grid(alpha=0.3)


def _draw_roughness(ax_force, ax_rate, summaries: Sequence[dict[str, Any]],
                    aggregates: dict[str, dict[str, Any]], holding_force_n: float) -> None:
    """Peak hold force (every run, and the worst per Hurst) and detachment rate against Hurst."""
    names = [p for p in PLANNER_ORDER if p in aggregates]
    hursts = sorted({float(h) for p in names for h in aggregates[p]["per_hurst"]})
    width = 0.8 * (min(np.diff(hursts)) if len(hursts) > 1 else 0.1) / max(len(names), 1)
    for i, p in enumerate(names):
        colour = PLANNER_COLOUR.get(p, "tab:gray")
        per = aggregates[p]["per_hurst"]
        hs = sorted(float(h) for h in per)
        ax_force.plot(hs, [per[hurst_key(h)]["max_contact_force_n"] for h in hs], "-o", color=colour,
                      label=f"{PLANNER_LABEL.get(p, p)} (worst run)")
        mine = [s for s in summaries if s["planner"] == p]
        ax_force.scatter([s["hurst"] for s in mine], [s["max_contact_force_n"] for s in mine], color=colour,
                         alpha=0.35, s=18)
        offset = (i - (len(names) - 1) / 2) * width
        ax_rate.bar([h + offset for h in hs], [per[hurst_key(h)]["detachment_rate"] * 100 for h in hs],
                    width=width, color=colour, label=PLANNER_LABEL.get(p, p))
    ax_force.axhline(holding_force_n, color="k", ls="--", lw=1.0, label=f"holding limit {holding_force_n:.2f} N")
    ax_force.set_ylabel("peak hold force, N")
    ax_force.set_ylim(bottom=0.0, top=max(ax_force.get_ylim()[1], holding_force_n * 1.15))
    ax_force.set_title("Peak contact force vs roughness (dots: single runs)", fontsize=10)
    ax_rate.set_ylabel("runs with a detachment, %")
    ax_rate.set_ylim(0, 105)
    ax_rate.set_title("Detachment rate vs roughness", fontsize=10)
    for ax in (ax_force, ax_rate):
        ax.set_xticks(hursts)
        ax.set_xlim(max(hursts) + 0.1, min(hursts) - 0.1)  # rougher to the right
        ax.set_xlabel("Hurst exponent  (rougher →)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")


def plot_terrain(path: Path, runs: Sequence[RunResult], holding_force_n: float) -> Path:
    """One terrain's figure: max contact force and GIA margin vs time, both planners."""
    plt = pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(13, 4.2), constrained_layout=True)
    _draw_time_series(a, b, runs, holding_force_n, terrain_label(terrain_key(runs[0].summary)))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_roughness(path: Path, summaries: Sequence[dict[str, Any]], aggregates: dict[str, dict[str, Any]],
                   holding_force_n: float) -> Path:
    """Peak force and detachment rate against the Hurst exponent, both planners."""
    plt = pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(13, 4.2), constrained_layout=True)
    _draw_roughness(a, b, summaries, aggregates, holding_force_n)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def overview_terrains(terrains: Sequence[Sequence[RunResult]],
                      limit: int = OVERVIEW_TERRAINS) -> list[Sequence[RunResult]]:
    """At most ``limit`` terrains for the overview: those where a walk detached or stopped first, then the
    rest, shown in their original order (every terrain still gets its own figure)."""
    def failed(runs: Sequence[RunResult]) -> bool:
        return any(r.summary["detachments"] or r.summary["final_phase"] == "hold" for r in runs)

    order = sorted(range(len(terrains)), key=lambda i: (not failed(terrains[i]), i))[:limit]
    return [terrains[i] for i in sorted(order)]


def plot_overview(path: Path, terrains: Sequence[Sequence[RunResult]], summaries: Sequence[dict[str, Any]],
                  aggregates: dict[str, dict[str, Any]], holding_force_n: float, title: str) -> Path:
    """Everything at a glance: a row per terrain (the first few) and, for several Hurst values, roughness."""
    plt = pyplot()
    shown = overview_terrains(terrains)
    if len(shown) < len(terrains):
        title += (f" — {len(shown)} of {len(terrains)} terrains shown (those where a walk failed, then the "
                  "rest; every terrain has its own figure)")
    rough = len(next(iter(aggregates.values()))["per_hurst"]) > 1
    rows = len(shown) + (1 if rough else 0)
    fig, axes = plt.subplots(rows, 2, figsize=(13, 3.6 * rows + 0.6), constrained_layout=True, squeeze=False)
    for row, runs in zip(axes, shown):
        _draw_time_series(row[0], row[1], runs, holding_force_n, terrain_label(terrain_key(runs[0].summary)))
    if rough:
        _draw_roughness(axes[-1][0], axes[-1][1], summaries, aggregates, holding_force_n)
    fig.suptitle(title, fontsize=12)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------- the folder

def group_by_terrain(runs: Sequence[RunResult]) -> list[list[RunResult]]:
    """Runs grouped by world, in the order the terrains first appear."""
    groups: dict[tuple[int, float, float], list[RunResult]] = {}
    for r in runs:
        groups.setdefault(terrain_key(r.summary), []).append(r)
    return list(groups.values())


def write_report(out_dir: Path, runs: Sequence[RunResult], meta: dict[str, Any]) -> ReportFiles:
    """Write summary.json, report.md and the figures into ``out_dir`` (created if missing).

    ``meta`` describes the comparison (command, config, cycles, holding_force_n, wall_s, ...); it is
    stored in summary.json beside ``runs`` and ``aggregates``.
    """
    if not runs:
        raise ReportError("no runs to report")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    holding = float(meta.get("holding_force_n", 0.9))
    summaries = [r.summary for r in runs]
    aggregates = aggregate_runs(summaries, holding)
    terrains = group_by_terrain(runs)
    figures = [plot_overview(out_dir / "overview.png", terrains, summaries, aggregates, holding,
                             "baseline vs RAMP, " + (f"walks to {', '.join(str(g) for g in meta['goals'])}"
                                                     if meta.get("goals") else f"{meta.get('cycles', '?')} cycle(s) per run"))]
    if len(next(iter(aggregates.values()))["per_hurst"]) > 1:
        figures.append(plot_roughness(out_dir / "roughness.png", summaries, aggregates, holding))
    figures += [plot_terrain(out_dir / f"terrain-{terrain_slug(terrain_key(t[0].summary))}.png", t, holding)
                for t in terrains]
    summary_json = out_dir / "summary.json"
    document = dict(meta)
    document.update({"aggregates": aggregates, "runs": summaries, "figures": [f.name for f in figures]})
    summary_json.write_text(json.dumps(_plain(document), indent=1) + "\n")
    report_md = out_dir / "report.md"
    report_md.write_text(render_markdown(summaries, aggregates, figures, meta))
    return ReportFiles(summary_json=summary_json, report_md=report_md, figures=figures)


def load_report(out_dir: Path) -> tuple[list[RunResult], dict[str, Any]]:
    """The runs and meta a report folder holds (summary.json and series/), to redraw it without walking."""
    out_dir = Path(out_dir)
    path = out_dir / "summary.json"
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ReportError(f"{path}: cannot read the report's summary ({exc})") from None
    runs = []
    for s in doc.get("runs", []):
        series = out_dir / s["series_file"] if s.get("series_file") else None
        runs.append(RunResult(s, RunSeries.load(series) if series is not None and series.exists() else None))
    meta = {k: v for k, v in doc.items() if k not in ("aggregates", "runs", "figures")}
    return runs, meta


def _plain(value: Any) -> Any:
    """JSON-ready copy: numpy scalars and arrays to Python, paths to strings."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value
