"""`astroclimb compare`: the paper's experiment — baseline and RAMP walk the same world(s), and a report.

Every terrain (each ``--seeds`` x ``--hurst`` combination) is walked by both planners. compare is a small
campaign (:mod:`controller.cli.campaign`): the same grid, the same walk, and the same results file
(``OUT/results.sqlite``, one row committed as each walk ends, so ``astroclimb campaign --redraw OUT`` also
draws it), run on local processes rather than Ray, so compare needs no extra: each walk in its own
process (multiprocessing 'spawn'; ``--jobs`` at a time), so pybullet clients never mix and two cores walk
two worlds at once; a walk whose process dies is walked once more. A child keeps its run's ground-truth
time series (per control period: max hold force, GIA margin) in ``OUT/series/`` once its walk ends, so
nothing extra runs on the loop. The report itself is :mod:`controller.report`.

``--set KEY=V`` (repeatable) and ``--time-scale S`` change the config of every walk, both planners alike:
one value per key (a grid of values is a campaign's), parsed by the campaign's own parser and checked by
the config loader; the walks' setup file is written as ``OUT/configs/<hash>.toml`` (extending the base
file), which each row's ``sim`` command reads.

``--goal G`` (repeatable: each one more walk per terrain and planner; a route ``X1,Y1;X2,Y2`` is one),
``--max-steps``, ``--start`` and ``--terrain FILE`` (repeatable, instead of the fractal's seeds and Hurst)
are the campaign's axes (:mod:`controller.cli.campaign.goals`). With a goal, the report (``report.md``,
``summary.json``'s ``goals``) also gives each planner's rate of goals reached with its 95 % Wilson interval,
per goal and per terrain, and a table of the walks to a goal (:func:`add_goal_report`).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from controller.cli.common import add_config_arg, add_json_arg, emit
from controller.config import Config
from controller.errors import AstroclimbError, ConfigError
from controller.cli.campaign.grid import parse_numbers, parse_seed_ranges

DEFAULT_OUT = Path("compare-report")
PLANNERS: tuple[str, ...] = ("baseline", "ramp")


class CompareError(AstroclimbError):
    """A walk of the comparison failed (its row, with the error, is in the results file)."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="baseline vs RAMP on the same terrain(s): a report folder with a "
                                       "side-by-side table and the paper's figures")
    add_config_arg(p)
    add_json_arg(p)
    p.add_argument("--seeds", "--terrain-seed", dest="seeds", default=None, metavar="A,B,...",
                   help="fractal terrain seed(s): 1,2,3 or ranges like 1-10 (default: the config's)")
    p.add_argument("--sigma", type=float, default=None, help="terrain elevation std, m (default: the config's, 0.03)")
    p.add_argument("--hurst", default=None, metavar="H1,H2,...",
                   help="terrain roughness, Hurst exponent(s) in (0, 1), comma-separated; lower is rougher "
                        "(default: the config's). Every seed x Hurst pair is one terrain")
    p.add_argument("--cycles", type=int, default=1, help="gait cycles per walk (4 steps each; default 1)")
    p.add_argument("--rate", type=float, default=None, help="control rate, Hz (default: the config's)")
    p.add_argument("--set", dest="sets", action="append", default=None, metavar="KEY=V",
                   help="a config key and its value for both planners' walks, e.g. ramp.swing_clearance_m=0.005 "
                        "(repeatable; one value per key: a grid of values is `campaign --set`'s); checked by the "
                        "config loader")
    p.add_argument("--time-scale", type=float, default=None, metavar="S",
                   help="the gait's time scale for both planners' walks: the config's [gait] time_scale (1: the "
                        "paper's pace, 2: twice as fast; default: the config's)")
    from controller.cli.campaign.goals import add_goal_axis_args

    add_goal_axis_args(p)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"report folder (default {DEFAULT_OUT}/)")
    p.add_argument("--rrd", action="store_true",
                   help="also save the first terrain's two Rerun recordings (OUT/<planner>.rrd)")
    p.add_argument("--jobs", type=int, default=2, help="walks run at once, one process each (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--redraw", action="store_true",
                   help="walk nothing: rewrite report.md and the figures in --out from its summary.json and series/")
    p.set_defaults(func=run)


def parse_seeds(text: str | None) -> list[int | None]:
    """``--seeds 1,2,3`` or ``1-3`` -> [1, 2, 3] (duplicates dropped); None -> [None] (the config's seed).
    The campaign's parser: compare is a small campaign."""
    return parse_seed_ranges(text)


def parse_hurst(text: str | None) -> list[float | None]:
    """``--hurst 0.8,0.5`` -> [0.8, 0.5] (duplicates dropped); None -> [None] (the config's value)."""
    return parse_numbers(text, "--hurst", "numbers in (0, 1)", lambda v: 0.0 < v < 1.0)


def parse_config_sets(items: Sequence[str] | None, time_scale: float | None = None) -> dict[str, Any]:
    """``--set KEY=V`` (repeatable) and ``--time-scale S`` -> {key: value}, the config keys laid over the
    base file for both planners' walks.

    The campaign's parser (:func:`controller.cli.campaign.grid.parse_sets`: the same ``KEY=V`` form, values
    read as TOML, the same refusals), with one value per key: compare walks one config, so a list of values
    (a campaign's grid) is refused naming the key. ``--time-scale`` is ``gait.time_scale``, as in a campaign.
    Whether a key exists and its value is in range is the config loader's to say (:func:`plan_jobs`)."""
    from controller.cli.campaign.grid import TIME_SCALE_KEY, parse_sets

    out: dict[str, Any] = {}
    for key, values in parse_sets(items).items():
        if len(values) != 1:
            raise ConfigError(f"--set {key}: compare takes one value per key, for both planners' walks, got "
                              f"{len(values)} ({', '.join(json.dumps(v) for v in values)}); a grid of values is "
                              "`astroclimb campaign --set`'s")
        out[key] = values[0]
    if time_scale is not None:
        if not math.isfinite(time_scale) or time_scale <= 0:
            raise ConfigError(f"--time-scale: expected a number > 0, got {time_scale}")
        out[TIME_SCALE_KEY] = time_scale
    return out


@dataclass(frozen=True)
class ComparePlan:
    """compare's walks and the one config they walk on (the base file, or the base with ``--set`` keys)."""

    jobs: list[Any]  # controller.cli.campaign.grid.WalkJob
    grid: Any  # controller.cli.campaign.grid.Grid: writes the variant's setup file the rows' commands read
    config: Config  # the walks' config, as the loader validated it
    sets: dict[str, Any]


def plan_jobs(args: argparse.Namespace, out: Path) -> ComparePlan:
    """Both planners on every seed x Hurst terrain, terrain by terrain (baseline first): compare's grid, built
    as a campaign's is (a flag left out takes the config's value; the ``--set`` keys, one value each, laid
    over the base file and validated by the config loader: a bad key or value is its one-line error naming
    it); each walk keeps its time series in ``OUT/series/`` (and the first terrain its Rerun recordings,
    with ``--rrd``). Nothing is written here."""
    from controller.cli.campaign.grid import build_grid

    sets = parse_config_sets(args.sets, args.time_scale)
    grid = build_grid(config=args.config, planners=PLANNERS, seeds=parse_seeds(args.seeds),
                      hursts=parse_hurst(args.hurst), sigmas=[args.sigma], sets={k: [v] for k, v in sets.items()},
                      cycles=args.cycles, rate_hz=args.rate, out=out, order="hurst", **goal_axes_of(args))
    goals = list(dict.fromkeys(j.point.get("goal") for j in grid.jobs))
    files = list(dict.fromkeys(j.point.get("terrain_file") for j in grid.jobs))
    jobs = []
    for job in grid.jobs:
        p = job.point
        if p.get("terrain_file") is not None:
            name = f"{p['planner']}-t{files.index(p['terrain_file']) + 1}-{Path(p['terrain_file']).stem}"
        else:
            name = f"{p['planner']}-s{p['terrain_seed']}-h{p['hurst']:.2f}"
        if p.get("goal") is not None and len(goals) > 1:  # one series file per walk
            name += f"-g{goals.index(p['goal']) + 1}"
        first = job.index < len(PLANNERS)
        jobs.append(dataclasses.replace(job, series_path=str(out / "series" / f"{name}.npz"),
                                        rrd_path=str(out / f"{p['planner']}.rrd") if args.rrd and first else None))
    (variant,) = grid.variants  # one value per key: one config for every walk
    return ComparePlan(jobs, grid, variant.config, sets)


def goal_axes_of(args: argparse.Namespace) -> dict[str, Any]:
    """compare's goal, start and terrain-file axes (:func:`controller.cli.campaign.goals.goal_axes`), the
    fractal's flags refused beside --terrain."""
    from controller.cli.campaign.goals import goal_axes
    from controller.config import load_config

    return goal_axes(args, load_config(args.config), **{"--seeds": args.seeds, "--hurst": args.hurst,
                                                        "--sigma": args.sigma})


def check_args(args: argparse.Namespace) -> None:
    """Every flag checked before a process starts: one clear line naming the flag."""
    from controller.cli.sim_cmd import check_sim_args

    parse_seeds(args.seeds)
    parse_config_sets(args.sets, args.time_scale)
    for h in parse_hurst(args.hurst):
        check_sim_args(argparse.Namespace(cycles=args.cycles, sigma=args.sigma, hurst=h, rate=args.rate))
    if args.jobs < 1:
        raise ConfigError(f"--jobs: expected a whole number >= 1, got {args.jobs}")
    if args.out.exists() and not args.out.is_dir():
        raise ConfigError(f"--out: {args.out} exists and is not a folder")
    if not args.redraw:
        goal_axes_of(args)  # a malformed goal, a missing terrain file: one line before anything runs


def compare(args: argparse.Namespace, argv_text: str = "astroclimb compare") -> dict[str, Any]:
    """Run every walk, write the report folder; returns the summary.json object.

    compare is a small campaign: the same grid, walk and results file (``OUT/results.sqlite``, a row
    committed as each walk ends, walks whose process died retried once), on local processes instead of
    Ray (``--jobs`` at a time), with its own side-by-side report."""
    from controller.cli.campaign.engine import ProcessEngine
    from controller.cli.campaign.store import RESULTS_FILE, Store
    from controller.cli.campaign.version import code_version, git_describe
    from controller.cli.campaign.walk import sim_walk
    from controller.report import RunResult, RunSeries, load_report, write_report

    check_args(args)
    out: Path = args.out
    if args.redraw:
        runs, meta = load_report(out)
        files = write_report(out, runs, meta)
        add_goal_report(files, [r.summary for r in runs])
        return _document(files, out)
    plan = plan_jobs(args, out)  # every config key checked before anything is written
    cfg, jobs = plan.config, plan.jobs
    (out / "series").mkdir(parents=True, exist_ok=True)
    plan.grid.write_files()  # with --set: OUT/configs/<hash>.toml, the config each row's `sim` command reads
    progress = not args.quiet
    if progress:
        goals = len({j.point.get("goal") for j in jobs})
        each = f"to {goals} goal(s), up to {args.max_steps} steps" if jobs[0].point.get("goal") is not None \
            else f"{args.cycles} cycle(s)"
        print(f"compare: {len(jobs)} walks ({len(jobs) // 2} terrain(s) x 2 planners, {each} "
              f"each), {min(args.jobs, len(jobs))} at a time", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    results: dict[int, dict[str, Any]] = {}
    failures: list[str] = []
    engine = ProcessEngine(min(args.jobs, len(jobs)))
    version, describe = code_version(), git_describe()
    store = Store(out / RESULTS_FILE)
    campaign_id = store.begin(command=argv_text, engine=engine.name, address="local", cpus=engine.jobs,
                              code_version=version, git_describe=describe, config=str(args.config), walks=len(jobs))
    try:
        for job, outcome in engine.run(jobs, sim_walk):
            row = store.append(job, outcome, code_version=version, git_describe=describe, campaign_id=campaign_id)
            if row["status"] != "ok":
                failures.append(f"{job.label()}: {row['error']}")
                if progress:
                    print(f"  {job.label()}: {row['status'].upper()}: {row['error']}", file=sys.stderr, flush=True)
                continue
            summary = outcome["summary"]
            summary["wall_s"] = outcome["wall_s"]
            results[job.index] = summary
            if progress:
                print(f"  {job.label()}: "
                      f"{summary['steps_completed']}/{summary['steps_requested']} steps, "
                      f"{len(summary['detachments'])} detachments, peak {summary['max_contact_force_n']:.3f} N, "
                      f"min GIA margin {summary['min_gia_margin']:.3f} m/s^2, IMU peaks "
                      f"{summary['imu_peaks']['lin_acc_max_m_s2']:.3f} m/s^2 {summary['imu_peaks']['ang_acc_max_rad_s2']:.2f} rad/s^2"
                      + ("" if row.get("reached") is None else
                         f", goal {'reached' if row['reached'] else 'NOT reached'}")
                      + f" ({summary['wall_s']:.0f} s wall)",
                      file=sys.stderr, flush=True)
    finally:
        store.end(campaign_id, walked=len(results) + len(failures), failed=len(failures),
                  wall_s=time.perf_counter() - t0, interrupted=int(len(results) + len(failures) < len(jobs)))
        store.close()
    wall_s = time.perf_counter() - t0
    if failures:
        raise CompareError(f"compare: {len(failures)} of {len(jobs)} walks failed (first: {failures[0]}); every "
                           f"walk's row is in {out / RESULTS_FILE}")
    runs = [RunResult(results[j.index], RunSeries.load(Path(j.series_path))) for j in jobs]
    meta = {"command": argv_text, "config": str(args.config), "cycles": args.cycles,
            "seeds": sorted({j.point["terrain_seed"] for j in jobs}),
            "hurst": sorted({j.point["hurst"] for j in jobs}, reverse=True),
            "sigma_m": args.sigma if args.sigma is not None else cfg.sim.terrain.sigma_m,
            "holding_force_n": cfg.sim.holding_force_n, "sets": plan.sets, "jobs": args.jobs, "wall_s": wall_s,
            "recordings": [j.rrd_path for j in jobs if j.rrd_path is not None], "results": RESULTS_FILE,
            "engine": engine.name}
    if any(j.point.get("goal") is not None for j in jobs):
        meta.update(goals=list(dict.fromkeys(j.point["goal"] for j in jobs)), max_steps=args.max_steps)
        del meta["cycles"]  # a walk to a goal takes steps, not cycles
    if any(j.point.get("start") is not None for j in jobs):
        meta["start"] = jobs[0].point["start"]
    if any(j.point.get("terrain_file") is not None for j in jobs):
        meta["terrain_files"] = list(dict.fromkeys(j.point["terrain_file"] for j in jobs))
    files = write_report(out, runs, meta)
    add_goal_report(files, [r.summary for r in runs])
    return _document(files, out)


def goal_rows(summaries: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """compare's walks as the campaign report's rows (its goal columns from each `sim` summary): what
    :func:`controller.cli.campaign.report.goal_rates` reads. A walk on a terrain file has no Hurst."""
    from controller.cli.campaign.store import goal_columns

    rows = []
    for s in summaries:
        cols = goal_columns({}, s)
        on_file = cols["terrain_file"] is not None
        rows.append({"status": "ok", "planner": s.get("planner"),
                     "terrain_seed": None if on_file else s.get("terrain_seed"),
                     "hurst": None if on_file else s.get("hurst"), "sigma_m": None if on_file else s.get("sigma_m"),
                     "sets": "{}", **cols, "why_not": (s.get("goal") or {}).get("why_not") or ""})
    return rows


def add_goal_report(files: Any, summaries: Sequence[dict[str, Any]]) -> None:
    """With walks to a goal: ``goals`` in summary.json (:func:`controller.cli.campaign.report.goal_rates`:
    per planner the rate reached, its 95 % Wilson interval, the median error and steps of the reached ones,
    and the same per goal and per terrain) and report.md's section on them, with a row per walk. Nothing
    without a goal: such a report is as before."""
    from controller.cli.campaign.report import goal_rates, render_goals, terrain_key

    rows = goal_rows(summaries)
    if not any(r["goal"] for r in rows):
        return
    doc = json.loads(files.summary_json.read_text())
    doc["goals"] = goal_rates(rows)
    files.summary_json.write_text(json.dumps(doc, indent=1) + "\n")
    lines = ["", *render_goals(rows), "", "Each walk to a goal (the goal's last waypoint is judged):", "",
             "| planner | terrain | goal | reached | error, mm | steps | path, cm | time, s | why not |",
             "|---|---|---|---|---:|---:|---:|---:|---|"]
    for r, s in zip(rows, summaries):
        if not r["goal"]:
            continue
        terrain = terrain_key(r) if r["terrain_file"] else f"seed {r['terrain_seed']}, Hurst {terrain_key(r)}"

        def num(x: float | None, scale: float, fmt: str) -> str:
            return "-" if x is None else format(x * scale, fmt)

        lines.append(f"| {r['planner']} | {terrain} | {r['goal']} | {'yes' if r['reached'] else 'no'} | "
                     f"{num(r['goal_error_m'], 1000, '.1f')} | {'-' if r['goal_steps'] is None else r['goal_steps']} | "
                     f"{num(r['path_length_m'], 100, '.1f')} | {num(r['goal_time_s'], 1, '.1f')} | "
                     f"{r['why_not'].replace('|', '/') or '-'} |")
    with files.report_md.open("a") as fh:
        fh.write("\n".join(lines) + "\n")


def _document(files: Any, out: Path) -> dict[str, Any]:
    """What --json prints: exactly what summary.json holds, plus where the report's files are."""
    document = json.loads(files.summary_json.read_text())
    document.update({"out": str(out), "summary_json": str(files.summary_json), "report_md": str(files.report_md),
                     "figures": [str(f) for f in files.figures]})
    return document


def human(d: dict[str, Any]) -> str:
    lines = [f"compare: {len(d['runs'])} walks in {d['wall_s']:.0f} s wall; report in {d['out']}/"]
    for planner, a in d["aggregates"].items():
        lines.append(f"  {planner:8s} runs {a['runs']}, with a detachment {a['runs_with_detachment']} "
                     f"({a['detachment_rate'] * 100:.0f} %), detachments {a['total_detachments']}, "
                     f"steps {a['steps_completed']}/{a['steps_requested']}, peak force {a['max_contact_force_n']:.3f} N, "
                     f"min GIA margin {a['min_gia_margin']:.3f} m/s^2")
    from controller.cli.campaign.report import goal_human_lines

    lines += goal_human_lines(d.get("goals") or {})
    lines.append(f"  {d['report_md']}")
    lines += [f"  {f}" for f in d["figures"]]
    lines += [f"  {r}" for r in d["recordings"]]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    argv_text = "astroclimb " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["compare"] \
        else "astroclimb compare"
    emit(compare(args, argv_text), args.json, human)
    return 0
