"""`astroclimb campaign`: a grid of walks, each a Ray task, every finished walk's row saved the moment it ends.

The grid is planners x terrain seeds x Hurst x sigma x gait time scale x any config key x faults
(:mod:`controller.cli.campaign.grid`; the fault axis, none, given or random faults per walk:
:mod:`controller.cli.campaign.faults`), and, when given, goals (``--goal``, repeated: each a value of the
axis, a route ``X1,Y1;X2,Y2`` one value; ``--max-steps``, ``--start``) and terrain files (``--terrain``,
repeated, instead of the fractal's seeds x Hurst x sigma): :mod:`controller.cli.campaign.goals`. The
report then gives the rate of goals reached per planner and per axis value. By default ``ray.init()`` starts a local Ray on this machine's
cores; ``--address auto``, ``--address HOST:PORT`` (a ``ray start --head`` head) or ``--address
ray://HOST:10001`` uses a running cluster (docs/campaigns.md). Each row says how its walk ended (done,
held, another phase, error; recovered, adrift, grip and false losses). Rows go to
``OUT/results.sqlite`` (:mod:`controller.cli.campaign.store`); ``--resume`` walks only what the file does
not hold yet for this code and config; the report is ``OUT/report.md`` and ``OUT/campaign.png``
(:mod:`controller.cli.campaign.report`), redrawn from the file by ``--redraw``.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
import time
from pathlib import Path
from typing import Any, Callable

from controller.cli.common import add_config_arg, add_json_arg, emit
from controller.errors import ConfigError

DEFAULT_OUT = Path("campaign-results")


def register(sub: argparse._SubParsersAction) -> None:
    from controller.cli.campaign.faults import HELP as FAULTS_HELP
    from controller.cli.campaign.goals import add_goal_axis_args

    p = sub.add_parser("campaign", help="a grid of walks (planners x seeds x Hurst x sigma x config keys x faults) "
                                        "on Ray: every walk's row saved as it finishes, resumable, and a report")
    add_config_arg(p)
    add_json_arg(p)
    p.add_argument("--planners", default=None, metavar="P1,P2",
                   help="planners, comma-separated, from ramp, baseline (default: both)")
    p.add_argument("--seeds", default=None, metavar="1-200,300",
                   help="terrain seeds: whole numbers and inclusive ranges A-B, comma-separated (default: the config's)")
    p.add_argument("--hurst", default=None, metavar="H1,H2",
                   help="terrain roughness, Hurst exponents in (0, 1), comma-separated; lower is rougher "
                        "(default: the config's)")
    p.add_argument("--sigma", default=None, metavar="M1,M2",
                   help="terrain elevation std in m, comma-separated, in [0, 0.5] (default: the config's)")
    p.add_argument("--time-scale", default=None, metavar="S1,S2",
                   help="gait time scales, comma-separated: the config's [gait] time_scale (1: the paper's pace, "
                        "2: twice as fast)")
    p.add_argument("--set", dest="sets", action="append", default=None, metavar="KEY=V1,V2",
                   help="a config key and its values, e.g. ramp.swing_clearance_m=0,0.005 (repeatable: every "
                        "combination is walked); checked by the config loader")
    p.add_argument("--faults", default=None, metavar="F1,F2", help=FAULTS_HELP)
    add_goal_axis_args(p)
    p.add_argument("--cycles", type=int, default=1,
                   help="gait cycles per walk (4 steps each; default 1); a walk to a --goal takes --max-steps")
    p.add_argument("--rate", type=float, default=None, help="control rate, Hz (default: the config's)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help=f"folder of the results file and the report (default {DEFAULT_OUT}/)")
    p.add_argument("--resume", action="store_true",
                   help="go on with the results already in --out: walk only the grid points it lacks for this "
                        "code and config (walks whose worker died are walked again)")
    p.add_argument("--code-version", default=None, metavar="LABEL",
                   help="key the rows by LABEL instead of this code's version (package version + source hash): "
                        "for edits you know change no walk; --resume then skips what LABEL's rows hold")
    p.add_argument("--address", default=None,
                   help="a running Ray cluster: 'auto' (the one `ray start` runs on this machine), HOST:PORT (the "
                        "address `ray start --head --port PORT` prints, which other nodes join with `ray start "
                        "--address`) or ray://HOST:10001 (Ray Client) (default: start a local Ray on this "
                        "machine's cores)")
    p.add_argument("--cpus", type=int, default=None,
                   help="CPUs of the local Ray (default: all of this machine's); one walk per CPU")
    p.add_argument("--redraw", nargs="?", const=True, default=None, metavar="DIR",
                   help="walk nothing: rewrite report.md and campaign.png of DIR (default: --out) from its "
                        "results file")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run)


def _time_scale_sets(text: str | None) -> list[Any] | None:
    """--time-scale's values, as values of ``gait.time_scale`` (refused while the config has no such key)."""
    from controller.cli.campaign.grid import parse_numbers
    from controller.config import GaitConfig

    if text is None:
        return None
    values = parse_numbers(text, "--time-scale", "numbers > 0", lambda v: v > 0)
    if "time_scale" not in {f.name for f in dataclasses.fields(GaitConfig)}:
        raise ConfigError("--time-scale: this version's config has no [gait] time_scale key to pass it through "
                          "(issue 17, item 5 adds it), so a walk cannot be given a gait time scale; nothing walked")
    return values


def plan(args: argparse.Namespace):
    """Every flag checked and the grid built (each variant validated by the config loader), before anything
    walks: a bad flag or key is one line naming it."""
    from controller.cli.campaign.faults import parse_fault_axis
    from controller.cli.campaign.grid import (TIME_SCALE_KEY, build_grid, parse_numbers, parse_planners,
                                              parse_seed_ranges, parse_sets)
    from controller.cli.sim_cmd import check_sim_args

    check_sim_args(argparse.Namespace(cycles=args.cycles, sigma=None, hurst=None, rate=args.rate))
    if args.cpus is not None and args.cpus < 1:
        raise ConfigError(f"--cpus: expected a whole number >= 1, got {args.cpus}")
    if args.cpus is not None and args.address is not None:
        raise ConfigError("--cpus: a cluster (--address) has the CPUs its nodes were started with")
    if args.out.exists() and not args.out.is_dir():
        raise ConfigError(f"--out: {args.out} exists and is not a folder")
    planners = parse_planners(args.planners)
    seeds = parse_seed_ranges(args.seeds)
    hursts = parse_numbers(args.hurst, "--hurst", "numbers in (0, 1)", lambda v: 0.0 < v < 1.0)
    sigmas = parse_numbers(args.sigma, "--sigma", "numbers in [0, 0.5] m", lambda v: 0.0 <= v <= 0.5)
    sets = parse_sets(args.sets)
    scales = _time_scale_sets(args.time_scale)
    if scales is not None:
        sets[TIME_SCALE_KEY] = scales
    faults = parse_fault_axis(getattr(args, "faults", None))
    from controller.config import load_config

    from controller.cli.campaign.goals import goal_axes

    axes = goal_axes(args, load_config(args.config), **{
        "--seeds": args.seeds, "--hurst": args.hurst, "--sigma": args.sigma})
    return build_grid(config=args.config, planners=planners, seeds=seeds, hursts=hursts, sigmas=sigmas, sets=sets,
                      cycles=args.cycles, rate_hz=args.rate, out=args.out, order="seed", faults=faults, **axes)


def _document(rows: list[dict[str, Any]], files: Any, results: Path, **extra: Any) -> dict[str, Any]:
    from controller.cli.campaign.report import (ending_rates, false_losses_fault_free, goal_rates, rates, throughput,
                                                variant_axes)

    doc: dict[str, Any] = dict(extra)
    doc.update({"failed": sum(1 for r in rows if r["status"] != "ok"), "results": str(results),
                "rates": rates(rows)})
    if variant_axes(rows):
        doc["rates_by_variant"] = rates(rows, by="variant")
    doc["endings"] = ending_rates(rows)
    doc["false_losses_fault_free"] = false_losses_fault_free(rows)
    goals = goal_rates(rows)
    if goals:  # walks without a goal report as before
        doc["goals"] = goals
    doc.update(throughput(rows))
    doc.update({"report_md": str(files.report_md), "figures": [str(f) for f in files.figures]})
    return doc


def redraw(out: Path) -> dict[str, Any]:
    """Rewrite the report of the campaign folder ``out`` from its results file alone. A folder that is
    missing, a file, or holds no results file, a file that is not one or is damaged, and a file without a
    walk yet are each one error naming it (and nothing is written)."""
    from controller.cli.campaign.report import write_campaign_report
    from controller.cli.campaign.store import RESULTS_FILE, Store

    if not out.exists():
        raise ConfigError(f"--redraw: {out}: no such folder (the --out folder of a campaign)")
    if not out.is_dir():
        raise ConfigError(f"--redraw: {out} is not a folder (the --out folder of a campaign, holding {RESULTS_FILE})")
    store = Store(out / RESULTS_FILE, create=False)
    try:
        rows = store.latest_rows()
        runs = store.campaigns()
    finally:
        store.close()
    if not rows:
        raise ConfigError(f"--redraw: {out / RESULTS_FILE} holds no walk yet ({len(runs)} campaign run(s) began "
                          "there): nothing to draw")
    last = runs[-1] if runs else {}
    meta = {"results": RESULTS_FILE, "command": last.get("command"), "config": last.get("config"),
            "git_describe": last.get("git_describe")}
    files = write_campaign_report(out, rows, meta)
    return _document(rows, files, out / RESULTS_FILE, walks=len(rows), walked=0, skipped=len(rows),
                     engine=None, out=str(out), redrawn=True)


def campaign(args: argparse.Namespace, argv_text: str = "astroclimb campaign", *,
             walk: Callable | None = None, on_row: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run the grid; returns the JSON document. ``walk`` replaces the real walk (tests); ``on_row`` is called
    with each row once it is committed."""
    from controller.cli.campaign.engine import RayEngine, check_campaign_install
    from controller.cli.campaign.progress import Progress
    from controller.cli.campaign.report import write_campaign_report
    from controller.cli.campaign.store import RESULTS_FILE, Store
    from controller.cli.campaign.version import code_version, git_describe
    from controller.cli.campaign.walk import sim_walk

    if args.redraw is not None:
        return redraw(args.out if args.redraw is True else Path(args.redraw))
    check_campaign_install()  # without Ray (or the simulator): how to install it, before anything else
    grid = plan(args)
    out: Path = args.out
    results = out / RESULTS_FILE
    version, describe = args.code_version or code_version(), git_describe()
    done: set[tuple[str, str, str]] = set()
    if results.exists():
        before = Store(results)
        try:
            if not args.resume and before.count():
                raise ConfigError(f"--out: {results} already holds {before.count()} walk(s): add --resume to go on "
                                  "with them (walking only what is missing), or choose another --out")
            done = before.done_keys()
        finally:
            before.close()
    todo = [j for j in grid.jobs if (j.point_key, j.config_hash, version) not in done]
    # grid points the file holds only from other code: walked again (rows are keyed by code version), said so
    held: dict[tuple[str, str], set[str]] = {}
    for point_key, config_hash, ran in done:
        held.setdefault((point_key, config_hash), set()).add(ran)
    again = [j for j in todo if (j.point_key, j.config_hash) in held]
    old_versions = sorted({v for j in again for v in held[(j.point_key, j.config_hash)]})
    if again and not args.quiet:
        print(f"campaign: --resume: {len(again)} walk(s) of the grid are in {results} only as walked by other code "
              f"({', '.join(old_versions)}); this code is {version}, so they are walked again (rows are keyed by "
              "code version, the old rows are kept; --code-version LABEL keys rows by a label of your own)",
              file=sys.stderr, flush=True)
    engine = RayEngine(address=args.address, num_cpus=args.cpus)
    cluster = engine.start()  # before anything is written: a cluster that does not answer leaves no folder
    out.mkdir(parents=True, exist_ok=True)
    store = Store(results)
    try:
        grid.write_files()
        campaign_id = store.begin(command=argv_text, engine=engine.name, address=cluster["address"],
                                  cpus=cluster["cpus"], code_version=version, git_describe=describe,
                                  config=str(args.config), walks=len(grid.jobs))
        if not args.quiet:
            print(f"campaign: {len(grid.jobs)} walks in the grid, {len(grid.jobs) - len(todo)} already in {results}, "
                  f"{len(todo)} to walk on Ray ({cluster['address']}: {cluster['nodes']} node(s), "
                  f"{cluster['cpus']} CPU(s))", file=sys.stderr, flush=True)
        progress = Progress(len(todo), skipped=len(grid.jobs) - len(todo), enabled=not args.quiet)
        t0 = time.perf_counter()
        walked = failed_now = other_code = 0
        versions = {version}
        interrupted = False
        runner = engine.run(todo, walk or sim_walk)
        try:
            for job, outcome in runner:
                # a row is keyed by the code that walked it: a worker running other code (a node with another
                # install, files edited since the campaign started) files its row under its own version
                ran = outcome.get("worker_code_version") or version
                if args.code_version is None and ran != version:
                    other_code += 1
                    versions.add(ran)
                row = store.append(job, outcome, code_version=version if args.code_version else ran,
                                   git_describe=describe, campaign_id=campaign_id)
                walked += 1
                failed_now += row["status"] != "ok"
                progress.update(job.label(), row)
                if on_row is not None:
                    on_row(row)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            runner.close()  # cancels the walks not finished
            progress.close()
            try:
                engine.close()
            finally:
                wall_s = time.perf_counter() - t0
                store.end(campaign_id, walked=walked, failed=failed_now, wall_s=wall_s, interrupted=int(interrupted))
        keys = [(j.point_key, j.config_hash, v) for j in grid.jobs for v in versions]
        rows = _one_per_point(store.rows(keys), version)
    finally:
        store.close()
        engine.close()
    meta = {"results": RESULTS_FILE, "command": argv_text, "config": str(args.config), "git_describe": describe,
            "walked": walked, "wall_s": wall_s, "cpus": cluster["cpus"], "engine": engine.name}
    files = write_campaign_report(out, rows, meta)
    doc = _document(rows, files, results, walks=len(grid.jobs), walked=walked, skipped=len(grid.jobs) - len(todo),
                    failed_now=failed_now, engine=engine.name, out=str(out), wall_s=wall_s,
                    code_version=version, git_describe=describe,
                    config_hashes=sorted({v.config_hash for v in grid.variants}), cluster=cluster,
                    interrupted=interrupted, missing=len(grid.jobs) - len(rows), other_code=other_code,
                    walked_again_other_code=len(again), other_code_versions=old_versions)
    if other_code and not args.quiet:
        print(f"campaign: warning: {other_code} walk(s) ran other code than this campaign's {version} (files edited "
              f"since it started, or a node with another install): their rows are filed under the version that "
              f"walked them ({', '.join(sorted(versions - {version}))}), and --resume walks them again",
              file=sys.stderr)
    return doc


def _one_per_point(rows: list[dict[str, Any]], version: str) -> list[dict[str, Any]]:
    """One row per (point, config): this code's if there is one, else the newest."""
    best: dict[tuple[str, str], dict[str, Any]] = {}
    for r in rows:  # in id order
        key = (r["point_key"], r["config_hash"])
        if key not in best or best[key]["code_version"] != version or r["code_version"] == version:
            best[key] = r
    return sorted(best.values(), key=lambda r: r["id"])


def human(d: dict[str, Any]) -> str:
    if d.get("redrawn"):
        lines = [f"campaign: redrew {d['walks']} walk(s) from {d['results']} ({d['failed']} failed)"]
    else:
        lines = [f"campaign: {d['walks']} walks in the grid, {d['walked']} walked now ({d['failed_now']} failed) in "
                 f"{d['wall_s']:.0f} s on {d['engine']}, {d['skipped']} already done; {d['failed']} failed in all"
                 + ("; INTERRUPTED: run again with --resume to go on" if d.get("interrupted") else "")]
    for planner, per in (d.get("rates_by_variant") or d["rates"]).items():
        for h, c in per.items():
            where = f"Hurst {h}" if h.replace(".", "", 1).isdigit() else f"terrain {h}"
            if not c["walks"]:  # every walk of the point failed: there is no rate
                lines.append(f"  {planner:8s} {where}:    0 walks ran to a summary, {c['failed']} failed")
                continue
            lines.append(f"  {planner:8s} {where}: {c['walks']:4d} walks, detached {c['detachment_rate'] * 100:5.1f} % "
                         f"(95 % CI {c['ci_low'] * 100:.1f}-{c['ci_high'] * 100:.1f} %), adrift "
                         f"{c['adrift_rate'] * 100:.1f} %" + (f", {c['failed']} failed" if c["failed"] else ""))
    for planner, per in (d.get("endings") or {}).items():
        groups = list(per["by_faults"].items())
        if len(groups) > 1:
            groups.append(("(all)", per["all"]))
        for label, c in groups:
            rec = f", recovered {c['recovered']}/{c['lost_a_hold']} that lost a hold" if c["lost_a_hold"] else ""
            lines.append(f"  {planner:8s} faults {label}: {c['walks']} walks: done {c['done_rate'] * 100:.0f} % "
                         f"(95 % CI {c['done_ci_low'] * 100:.0f}-{c['done_ci_high'] * 100:.0f} %), held "
                         f"{c['held_rate'] * 100:.0f} %, adrift {c['adrift_rate'] * 100:.0f} %, error "
                         f"{c['error_rate'] * 100:.0f} %" + (f", other {c['other']}" if c["other"] else "") + rec
                         + f", {c['false_losses']} false loss(es)")
    from controller.cli.campaign.report import goal_human_lines

    lines += goal_human_lines(d.get("goals") or {})
    if d.get("walks_per_cpu_hour"):
        lines.append(f"  {d['walks_per_cpu_hour']:.0f} walks per CPU-hour (median {d['cpu_s_per_walk_median']:.1f} "
                     f"CPU s, {d['wall_s_per_walk_median']:.1f} s wall per walk)")
    lines.append(f"  results {d['results']}")
    lines.append(f"  {d['report_md']}")
    lines += [f"  {f}" for f in d["figures"]]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    argv_text = "astroclimb " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["campaign"] \
        else "astroclimb campaign"
    doc = campaign(args, argv_text)
    emit(doc, args.json, human)
    if doc.get("interrupted"):
        print(f"astroclimb: interrupted: {doc['walked']} walk(s) of this run saved in {doc['results']}; "
              "--resume goes on", file=sys.stderr)
        return 130
    return 0
