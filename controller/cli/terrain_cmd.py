"""`astroclimb terrain FILE`: what the planner will use of a scan or a height map.

It reads the file (a point cloud: .pcd, .ply; or a height map: .npy), puts it in its terrain frame (z the
cloud's regression-plane normal), grids it for the physics and the planner (``[sim.terrain]
resolution_m``), scores every cell of its own 2 mm grid for the gripper (``[grasp]``) and clusters the
graspable cells into targets. It prints the frame (the plane's rotation and origin in the input's frame),
the extent, the resolution and the holes, and the targets with their scores, each in the input's frame
and the terrain's. ``time_s`` is the sum of the stages (reading, gridding, scoring, choosing targets),
not the interpreter's start.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from controller.cli.common import add_config_arg, add_json_arg, config_of, emit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("terrain", help="read a scan (.pcd, .ply) or a height map (.npy): its terrain frame, "
                                       "holes and graspable targets, as the planner will use them")
    p.add_argument("file", type=Path, help="the scan or height map")
    add_config_arg(p)
    add_json_arg(p)
    p.add_argument("--resolution", type=float, default=None,
                   help="the physics' and planner's grid, m (default: the config's [sim.terrain] resolution_m)")
    p.add_argument("--no-cache", action="store_true", help="score the map again even if the cache holds it")
    p.add_argument("--targets", type=int, default=50, help="list at most this many targets, best first (default 50)")
    p.add_argument("--rerun", type=Path, default=None, metavar="PATH.rrd",
                   help="also save a Rerun recording of the map, its graspable cells and targets")
    s = p.add_argument_group("writing a synthetic scan (--synthesize: FILE is written, then read as above)")
    s.add_argument("--synthesize", action="store_true",
                   help="write FILE (.pcd or .ply) as a depth sensor would scan the config's generated terrain "
                        "(sim.scan_synth: occlusion, range noise, dropout holes, outliers, a tilted frame), and the "
                        "terrain itself as FILE.truth.npy")
    s.add_argument("--terrain-seed", type=int, default=None, help="the generated terrain's seed (default: the config's)")
    s.add_argument("--sigma", type=float, default=None, help="its elevation std, m (default: the config's)")
    s.add_argument("--hurst", type=float, default=None, help="its Hurst exponent (default: the config's)")
    s.add_argument("--tilt-deg", type=float, default=60.0, help="the ground's tilt in the scan's frame (default 60)")
    s.add_argument("--sensor", default="0,-0.4,1.0", metavar="X,Y,Z",
                   help="the sensor's position in the terrain's frame, m (default 0,-0.4,1.0)")
    s.add_argument("--noise", type=float, default=0.0005, help="range noise std, m (default 0.0005)")
    s.add_argument("--holes", type=float, default=0.01, help="share of the area in dropout holes (default 0.01)")
    s.add_argument("--encoding", choices=("ascii", "binary", "binary_compressed"), default="binary_compressed",
                   help="a .pcd's encoding (default binary_compressed)")
    p.set_defaults(func=run)


def synthesize(cfg: Any, args: argparse.Namespace) -> dict[str, Any]:
    """Write ``args.file``: a synthetic scan of the config's generated terrain; returns what was written."""
    from controller.cli.sim_setup import terrain_of
    from controller.errors import ConfigError
    from sim.scan_synth import synthetic_scan, write_pcd, write_ply

    try:
        sensor = [float(v) for v in args.sensor.split(",")]
    except ValueError:
        sensor = []
    if len(sensor) != 3 or not all(np.isfinite(sensor)):
        raise ConfigError(f"--sensor: expected X,Y,Z in metres, got {args.sensor!r}")
    if not 0.0 <= args.tilt_deg <= 90.0:
        raise ConfigError(f"--tilt-deg: expected degrees in [0, 90], got {args.tilt_deg}")
    hm = terrain_of(cfg, seed=args.terrain_seed, sigma_m=args.sigma, hurst=args.hurst)
    xyz = synthetic_scan(hm, sensor, args.tilt_deg, noise_m=args.noise, hole_fraction=args.holes,
                         seed=0 if args.terrain_seed is None else args.terrain_seed)
    suffix = args.file.suffix.lower()
    if suffix == ".pcd":
        write_pcd(args.file, xyz, encoding=args.encoding, extra_fields=True, nan_points=10)
    elif suffix == ".ply":
        write_ply(args.file, xyz, binary=args.encoding != "ascii")
    else:
        raise ConfigError(f"--synthesize: {args.file} must end in .pcd or .ply")
    truth = args.file.with_name(args.file.name + ".truth.npy")
    hm.save(truth)  # the ground it was scanned from, for a walk on both (`sim --terrain` takes either)
    return {"written": str(args.file), "points": int(len(xyz)), "tilt_deg": args.tilt_deg, "sensor_m": sensor,
            "height_map": str(truth)}


def describe(cfg: Any, path: Path, resolution_m: float | None = None, cache: bool = True
             ) -> tuple[dict, Any, Any, list]:
    """The command's figures for ``path`` (and the ground, the graspability map and its targets, for a caller
    that shows them)."""
    import dataclasses

    from controller.cli.terrain_args import grasp_map_of
    from controller.ground.graspability import graspable_targets
    from controller.ground.scanned import load_ground

    res = cfg.sim.terrain.resolution_m if resolution_m is None else resolution_m
    ground = load_ground(path, res)
    st = ground.stages_s
    if not cache:
        cfg = dataclasses.replace(cfg, grasp=dataclasses.replace(cfg.grasp, cache=False))
    t0 = time.perf_counter()
    grasp = grasp_map_of(cfg, ground.height_map, ground.known, f"scan:{ground.provenance.sha256}:{res!r}",
                         regrid=ground.regrid)
    t1 = time.perf_counter()
    targets = graspable_targets(grasp)
    t2 = time.perf_counter()
    targets.sort(key=lambda t: -t.score)
    stages = {"reading_s": st["read_s"], "gridding_s": st["frame_s"] + st["outliers_s"] + st["grid_s"],
              "scoring_s": t1 - t0, "choosing_targets_s": t2 - t1}
    xyz_t = np.array([t.xyz_m for t in targets], dtype=float).reshape(-1, 3)
    xyz_in = ground.frame.to_input(xyz_t) if len(xyz_t) else xyz_t
    p = ground.provenance
    out = {
        "file": str(path), "format": p.format, "sha256": p.sha256,
        "frame": ground.frame.as_dict(), "extent_m": list(p.extent_m), "resolution_m": p.resolution_m,
        "points_read": p.points_read, "non_finite_dropped": p.non_finite_dropped,
        "outliers_removed": p.outliers_removed, "holes": {"cells": p.hole_cells, "fraction": p.hole_fraction},
        "graspability": {"resolution_m": float(grasp.resolution_m), "threshold": float(grasp.threshold),
                         "graspable_fraction": float(grasp.graspable_fraction), "method": grasp.method},
        "targets": [{"xyz_input_m": [float(v) for v in xyz_in[k]], "xyz_terrain_m": [float(v) for v in xyz_t[k]],
                     "score": float(t.score)} for k, t in enumerate(targets)],
        "stages_s": stages, "time_s": float(sum(stages.values())),
    }
    return out, ground, grasp, targets


def run(args: argparse.Namespace) -> int:
    from controller.errors import ConfigError

    if args.resolution is not None and not (np.isfinite(args.resolution) and 0.0005 < args.resolution <= 0.1):
        raise ConfigError(f"--resolution: expected metres in (0.0005, 0.1], got {args.resolution}")
    if args.targets < 0:
        raise ConfigError(f"--targets: expected a whole number >= 0, got {args.targets}")
    cfg = config_of(args)
    written = synthesize(cfg, args) if args.synthesize else None
    out, ground, grasp, targets = describe(cfg, args.file, args.resolution, cache=not args.no_cache)
    listed = dict(out, targets=out["targets"][:args.targets], targets_total=len(out["targets"]))
    if written is not None:
        listed["synthesized"] = written
    if args.rerun is not None:
        from controller.telemetry.route import save_route_rrd

        status = save_route_rrd(args.rerun, ground.height_map, (), grasp, [], targets=targets)
        listed["warnings"] = list(getattr(status, "warnings", []))
        listed["rerun"] = str(args.rerun)
    emit(listed, args.json, human)
    return 0


def human(r: dict[str, Any]) -> str:
    f = r["frame"]
    x0, x1, y0, y1 = r["extent_m"]
    lines = [f"{r['file']} ({r['format']}, sha256 {r['sha256'][:16]}): {r['points_read']} points, "
             f"{r['non_finite_dropped']} not finite, {r['outliers_removed']} outliers removed",
             f"  terrain frame       origin {np.round(f['origin_input_m'], 4).tolist()} m (input frame), plane "
             f"normal {f['normal_tilt_deg']:.1f} deg from the input's z",
             "  rotation (rows)     " + "  ".join(str(np.round(row, 4).tolist()) for row in f["rotation_rows"]),
             f"  extent              x [{x0:.3f}, {x1:.3f}] m, y [{y0:.3f}, {y1:.3f}] m at {r['resolution_m'] * 1e3:g} mm; "
             f"holes {r['holes']['cells']} cells ({r['holes']['fraction'] * 100:.1f} %)",
             f"  graspability        {r['graspability']['graspable_fraction'] * 100:.2f} % of the seen cells at "
             f"{r['graspability']['threshold']:.0%} ({r['graspability']['resolution_m'] * 1e3:g} mm grid); "
             f"{r['targets_total']} targets"]
    for t in r["targets"]:
        a, b = t["xyz_terrain_m"], t["xyz_input_m"]
        lines.append(f"    score {t['score']:.3f}  terrain ({a[0]:+.3f}, {a[1]:+.3f}, {a[2]:+.3f})  input "
                     f"({b[0]:+.3f}, {b[1]:+.3f}, {b[2]:+.3f}) m")
    s = r["stages_s"]
    lines.append(f"  time                {r['time_s']:.2f} s (reading {s['reading_s']:.2f}, gridding {s['gridding_s']:.2f}, "
                 f"scoring {s['scoring_s']:.2f}, targets {s['choosing_targets_s']:.2f})")
    return "\n".join(lines)
