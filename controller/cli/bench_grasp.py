"""`astroclimb bench grasp`: how long scoring a height grid's graspability takes, and its memory.

Figures: compiling the kernel (once, apart: a fresh install compiles, later runs load numba's cache);
scoring a 1 m x 1 m fractal map at 2 mm (sim.fractal, sigma 30 mm, Hurst 0.5), ``--repeats`` times,
median and worst; extracting its targets; scoring a 3 m x 3 m map once, its time and the process's peak
resident memory (getrusage ru_maxrss, the whole process's high-water mark, read after it) beside the
peak of the arrays allocated while it was scored (tracemalloc, which numpy reports its buffers to).
The keys name the default sizes; ``--size`` and ``--large-size`` change them (the JSON says which).
"""

from __future__ import annotations

import argparse
import resource
import time
import tracemalloc
from typing import Any

import numpy as np

from controller.cli.common import add_json_arg, emit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("grasp", help="time graspability scoring: a 1 m map at 2 mm (repeated), its targets, a 3 m map "
                                     "(time and peak memory)")
    add_json_arg(p)
    p.add_argument("--repeats", type=int, default=5, help="times the 1 m map is scored (default 5): median and worst")
    p.add_argument("--seed", type=int, default=1, help="fractal terrain seed (default 1)")
    p.add_argument("--hurst", type=float, default=0.5, help="fractal roughness (default 0.5)")
    p.add_argument("--sigma", type=float, default=0.03, help="fractal height std, m (default 0.03)")
    p.add_argument("--resolution", type=float, default=0.002, help="grid (and voxel) size, m (default 0.002)")
    p.add_argument("--size", type=float, default=1.0, help="side of the repeated map, m (default 1)")
    p.add_argument("--no-scan", action="store_true",
                   help="skip the large map's synthetic scan (read, gridded and scored as a walk would)")
    p.add_argument("--large-size", type=float, default=3.0,
                   help="side of the map whose memory is measured, m (default 3; 0 skips it)")
    p.set_defaults(func=run)


def _rss_mb() -> float:
    """The process's peak resident set so far (ru_maxrss: kB on Linux), MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _scan_pipeline(hm, resolution_m: float) -> dict[str, Any]:
    """A synthetic scan of ``hm`` (sim.scan_synth: 3 mm spacing, tilted 45 deg) written as a PCD and taken
    through everything a walk does with a scan: read, framed, cleaned, gridded at 5 mm (the physics'),
    gridded again at the score's resolution and scored. The peak RSS is the process's high-water mark after
    it (this whole benchmark's, the large map's scoring included)."""
    import tempfile
    from pathlib import Path

    from controller.ground.graspability import score_grid
    from controller.ground.scanned import load_ground
    from sim.scan_synth import synthetic_scan, write_pcd

    x0, x1, y0, y1 = hm.extent_m
    xyz = synthetic_scan(hm, [0.5 * (x0 + x1), y0 - 0.5, 2.0], 45.0, hole_fraction=0.01, spacing_m=0.003)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "scan.pcd"
        write_pcd(path, xyz, encoding="binary")
        n = int(len(xyz))
        del xyz
        t0 = time.perf_counter()
        ground = load_ground(path, 0.005)
        t1 = time.perf_counter()
        grid = ground.regrid(resolution_m)
        t2 = time.perf_counter()
        scored = score_grid(grid.z_m, grid.known, resolution_m, grid.origin_m)
        t3 = time.perf_counter()
    return {"points": n, "format": "pcd-binary", "load_s": t1 - t0, "regrid_s": t2 - t1, "score_s": t3 - t2,
            "cells": int(scored.scores.size), "holes_fraction": ground.provenance.hole_fraction,
            "peak_rss_mb": _rss_mb()}


def run(args: argparse.Namespace) -> int:
    from controller.cli.host_probe import machine_probe_s
    from controller.errors import ConfigError
    from controller.ground.grasp_kernel import warm_up
    from controller.ground.graspability import graspable_targets, score_grid
    from sim.fractal import fractal_heightmap

    if not 1 <= args.repeats <= 1000:
        raise ConfigError(f"--repeats: expected a whole number in [1, 1000], got {args.repeats}")
    if not (args.size > 0 and args.large_size >= 0 and args.resolution > 0):
        raise ConfigError("--size and --resolution must be > 0, --large-size >= 0")
    import numba

    t0 = time.perf_counter()
    warm_up()
    compile_s = time.perf_counter() - t0

    hm = fractal_heightmap(size_m=args.size, resolution_m=args.resolution, sigma_m=args.sigma, hurst=args.hurst,
                           seed=args.seed)
    known = np.ones(hm.z_m.shape, dtype=bool)
    probe = machine_probe_s()
    times, target_times = [], []
    gm = targets = None
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        gm = score_grid(hm.z_m, known, args.resolution, hm.origin_m)
        times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        targets = graspable_targets(gm)
        target_times.append(time.perf_counter() - t0)
    assert gm is not None and targets is not None

    result: dict[str, Any] = {
        "score_1m_s": {"median": float(np.median(times)), "worst": float(np.max(times)), "repeats": args.repeats},
        "targets_s": float(np.median(target_times)),
        "compile_s": compile_s,
        "cells": int(gm.scores.size),
        "graspable_fraction": gm.graspable_fraction,
        "targets": len(targets),
        "best_score": float(gm.scores.max()),
        "threads": int(numba.get_num_threads()),
        "size_m": args.size, "large_size_m": args.large_size, "resolution_m": args.resolution,
        "hurst": args.hurst, "sigma_m": args.sigma, "seed": args.seed,
        "machine_probe_s": probe,
        "memory_method": "peak_rss_3m_mb: getrusage ru_maxrss after the large map (the process's high-water "
                         "mark); traced_peak_3m_mb: tracemalloc's peak while the large map was scored",
    }
    if args.large_size > 0:
        big = fractal_heightmap(size_m=args.large_size, resolution_m=args.resolution, sigma_m=args.sigma,
                                hurst=args.hurst, seed=args.seed)
        big_known = np.ones(big.z_m.shape, dtype=bool)
        rss_before = _rss_mb()
        tracemalloc.start()
        t0 = time.perf_counter()
        big_map = score_grid(big.z_m, big_known, args.resolution, big.origin_m)
        score_big_s = time.perf_counter() - t0
        _, traced_peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        result.update({"score_3m_s": score_big_s, "peak_rss_3m_mb": _rss_mb(), "rss_before_3m_mb": rss_before,
                       "traced_peak_3m_mb": traced_peak / 2 ** 20, "cells_3m": int(big_map.scores.size),
                       "graspable_fraction_3m": big_map.graspable_fraction})
        del big_map
        if not args.no_scan:
            result["scan_3m"] = _scan_pipeline(big, args.resolution)

    def human(r: dict[str, Any]) -> str:
        s = r["score_1m_s"]
        lines = [f"graspability, {r['size_m']:g} m fractal map at {r['resolution_m'] * 1e3:g} mm "
                 f"({r['cells']} cells, Hurst {r['hurst']:g}, sigma {r['sigma_m'] * 1e3:g} mm, seed {r['seed']}), "
                 f"{r['threads']} threads:",
                 f"  compile (or load numba's cache): {r['compile_s']:.2f} s",
                 f"  score: median {s['median']:.3f} s, worst {s['worst']:.3f} s over {s['repeats']} repeats "
                 f"(machine probe {r['machine_probe_s'] * 1e3:.2f} ms)",
                 f"  targets: {r['targets']} in {r['targets_s'] * 1e3:.1f} ms; graspable {r['graspable_fraction']:.2%} "
                 f"of the cells, best score {r['best_score']:.3f}"]
        if "score_3m_s" in r:
            lines.append(f"  {r['large_size_m']:g} m map ({r['cells_3m']} cells): {r['score_3m_s']:.2f} s, peak RSS "
                         f"{r['peak_rss_3m_mb']:.0f} MB (before it {r['rss_before_3m_mb']:.0f} MB), arrays while "
                         f"scoring {r['traced_peak_3m_mb']:.0f} MB (tracemalloc)")
        if "scan_3m" in r:
            sc = r["scan_3m"]
            lines.append(f"  a {r['large_size_m']:g} m scan of it ({sc['points']} points, {sc['format']}): read, "
                         f"framed, cleaned and gridded at 5 mm in {sc['load_s']:.1f} s, gridded again at "
                         f"{r['resolution_m'] * 1e3:g} mm in {sc['regrid_s']:.1f} s, scored in {sc['score_s']:.1f} s; "
                         f"peak RSS {sc['peak_rss_mb']:.0f} MB")
        return "\n".join(lines)

    emit(result, args.json, human)
    return 0
