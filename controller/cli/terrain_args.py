"""The ground a walk is on: ``--terrain FILE`` (a scan or a height map) or the config's fractal, and the
graspability map its footholds are chosen on and its world holds by.

``--terrain FILE`` reads a point cloud (PCD, PLY) or a height map (.npy) into the terrain frame (its z the
scan's regression-plane normal: :mod:`controller.ground.scanned`), gridded at ``[sim.terrain]
resolution_m`` for the physics and the planner, with its holes filled low. The graspability map is scored
on its own grid (``[grasp] resolution_m``, 2 mm) from the same source and cached by the source's hash.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


def add_terrain_file_arg(p: argparse.ArgumentParser) -> None:
    """``--terrain FILE``."""
    p.add_argument("--terrain", type=Path, default=None, metavar="FILE",
                   help="walk on this ground instead of the fractal: a point cloud (.pcd v0.7 ascii/binary/"
                        "binary_compressed, .ply) put in its regression plane's frame, or a height map (.npy); "
                        "--terrain-seed, --sigma and --hurst do not apply then")


@dataclass
class WalkGround:
    """What a walk stands on: the height map (physics and planner), the scan it came from (None: generated),
    the graspability map (None: not needed), and the summary's ``terrain`` block."""

    height_map: Any
    scan: Any = None  # controller.ground.scanned.ScannedGround
    grasp: Any = None  # controller.ground.graspability.GraspMap
    info: dict = field(default_factory=dict)


def footholds_graspable(cfg: Any) -> bool:
    """Whether the goal-directed gait chooses among graspable cells (``[gait] footholds``)."""
    mode = cfg.gait.footholds
    return mode == "graspable" or (mode == "auto" and cfg.sim.grasp == "graspable")


def needs_grasp_map(cfg: Any, goals: tuple = ()) -> bool:
    """A graspability map is needed by a graspable world, or by a walk to goals on graspable footholds."""
    return cfg.sim.grasp == "graspable" or (bool(goals) and footholds_graspable(cfg))


def grasp_map_of(cfg: Any, height_map: Any, known: np.ndarray | None, key: str, regrid=None) -> Any:
    """The graspability map of a ground, from the cache when it holds it (``[grasp] cache``).

    ``regrid(resolution_m)`` grids the same source at the score's resolution (a scan's points); without it
    the height map is resampled bilinearly (a generated or .npy map), every cell known unless ``known``
    (the map's own grid) says otherwise."""
    from controller.ground.graspability import cached_grasp_map, score_grid

    g = cfg.grasp
    gripper = g.gripper()

    def compute():
        from controller.ground.scanned import resample

        grid = regrid(g.resolution_m) if regrid is not None else resample(height_map, known, g.resolution_m)
        return score_grid(grid.z_m, grid.known, g.resolution_m, grid.origin_m, gripper, g.threshold)

    if not g.cache:
        return compute()
    return cached_grasp_map(key, compute, gripper=gripper, resolution_m=g.resolution_m, threshold=g.threshold)


def height_map_key(height_map: Any) -> str:
    """A cache key for a generated height map: the hash of its heights and placement."""
    h = hashlib.sha256(np.ascontiguousarray(height_map.z_m, dtype=np.float64).tobytes())
    h.update(repr((float(height_map.resolution_m), tuple(float(v) for v in height_map.origin_m))).encode())
    return "heightmap:" + h.hexdigest()


def walk_ground(cfg: Any, args: argparse.Namespace, generated: Any = None, goals: tuple = ()) -> WalkGround:
    """The ground of a walk: ``args.terrain`` when given (read once here), else ``generated`` (a ready
    height map, or None to let the simulator build the config's fractal: the caller's), with the
    graspability map when :func:`needs_grasp_map`."""
    check_world_args(cfg, args, strict=False)
    path = getattr(args, "terrain", None)
    info: dict[str, Any] = {}
    scan = None
    if cfg.sim.world == "air_table":  # its flat table (the bars' faces), nothing generated or read
        from controller.cli.sim_setup import world_terrain

        hm = generated if generated is not None else world_terrain(cfg)
        info = {"source": "air_table"}
    elif path is not None:
        from controller.ground.scanned import load_ground

        scan = load_ground(path, cfg.sim.terrain.resolution_m)
        hm = scan.height_map
        info = {"source": "file", **scan.summary()}
    else:
        hm = generated
        if hm is None:
            from controller.cli.sim_setup import terrain_of

            hm = terrain_of(cfg, seed=getattr(args, "terrain_seed", None), sigma_m=getattr(args, "sigma", None),
                            hurst=getattr(args, "hurst", None))
        info = {"source": "fractal"}
    if path is not None:
        check_room_for_robot(hm, cfg.stance.foot_x_m, cfg.stance.foot_y_m, f"--terrain {path}")
    info["resolution_m"] = float(hm.resolution_m)
    info["extent_m"] = [float(v) for v in hm.extent_m]
    grasp = None
    if needs_grasp_map(cfg, goals):
        t0 = time.perf_counter()
        if scan is not None:
            key = f"scan:{scan.provenance.sha256}:{cfg.sim.terrain.resolution_m!r}"
            grasp = grasp_map_of(cfg, hm, scan.known, key, regrid=scan.regrid)
        else:
            grasp = grasp_map_of(cfg, hm, None, height_map_key(hm))
        info["graspability"] = {"resolution_m": float(grasp.resolution_m), "threshold": float(grasp.threshold),
                                "graspable_fraction": float(grasp.graspable_fraction),
                                "time_s": time.perf_counter() - t0, "world": cfg.sim.grasp,
                                "footholds": "graspable" if footholds_graspable(cfg) else "anywhere"}
    return WalkGround(hm, scan, grasp, info)


def check_room_for_robot(height_map: Any, foot_x_m: float, foot_y_m: float, what: str) -> None:
    """A map too small for the robot to stand on anywhere is one ConfigError naming its size and the
    stance's (the feet at +-foot_x, +-foot_y about the base, any yaw, and a palm's margin)."""
    from controller.errors import ConfigError

    x0, x1, y0, y1 = height_map.extent_m
    need = 2.0 * (math.hypot(foot_x_m, foot_y_m) + 0.02)
    if min(x1 - x0, y1 - y0) < need:
        raise ConfigError(f"{what}: the map covers {x1 - x0:.3f} x {y1 - y0:.3f} m, too small for the robot: its "
                          f"stance needs {need:.3f} x {need:.3f} m (feet at +-{foot_x_m:g}, +-{foot_y_m:g} m, any yaw)")


def hold_field_of(cfg: Any, ground: WalkGround) -> Any:
    """The simulated world's holding model for ``[sim] grasp`` (None: it holds anywhere)."""
    if cfg.sim.grasp != "graspable" or ground.grasp is None:
        return None
    from sim.hold_field import HoldField

    g = ground.grasp
    return HoldField(np.asarray(g.scores), tuple(g.origin_m), float(g.resolution_m), float(cfg.grasp.threshold),
                     float(cfg.grasp.floor_score))


def check_world_args(cfg: Any, args: argparse.Namespace, *, strict: bool = True) -> None:
    """The air table (``[sim] world = "air_table"``) has no terrain: the terrain's flags (``--terrain``,
    ``--terrain-seed``, ``--sigma``, ``--hurst``) given to a walk on it are one ConfigError naming them.

    ``strict``: any of them given (a command's own flags: ``sim``). Not strict: ``--terrain``, or a fractal
    flag whose value is not the config's ``[sim.terrain]`` one (what every walk checks, :func:`walk_ground`:
    a campaign's or compare's walk is given the config's seed, sigma and Hurst exponent, resolved, and a
    walk on the table ignores them)."""
    if cfg.sim.world != "air_table":
        return
    t = cfg.sim.terrain
    check_table_axes(cfg, {flag: getattr(args, key) for flag, key, own in (
        ("--terrain", "terrain", None), ("--terrain-seed", "terrain_seed", t.seed), ("--sigma", "sigma", t.sigma_m),
        ("--hurst", "hurst", t.hurst))
        if getattr(args, key, None) is not None and (strict or own is None or getattr(args, key) != own)})


def check_table_axes(cfg: Any, flags: dict[str, Any]) -> None:
    """A grid of walks (`compare`, `campaign`) on the air table: its terrain axes (``flags``: each flag's
    value, None where not given, e.g. ``{"--seeds": "1,2", "--hurst": None}``) are one ConfigError naming
    them (`compare` and `campaign` before any walk starts; a walk's own flags by :func:`check_world_args`)."""
    from controller.errors import ConfigError

    if cfg.sim.world != "air_table":
        return
    given = [f"{flag} {','.join(map(str, value)) if isinstance(value, (list, tuple)) else value}"
             for flag, value in flags.items() if value is not None and value != []]
    if given:
        raise ConfigError(f"{', '.join(given)}: the terrain's flags do not apply to the air table: it has no terrain "
                          "but its bars ([sim] world = \"air_table\")")


def check_terrain_args(args: argparse.Namespace) -> None:
    """``--terrain`` with the fractal's own flags is a contradiction: one ConfigError naming them."""
    from controller.errors import ConfigError

    if getattr(args, "terrain", None) is None:
        return
    given = [f for f, k in (("--terrain-seed", "terrain_seed"), ("--sigma", "sigma"), ("--hurst", "hurst"))
             if getattr(args, k, None) is not None]
    if given:
        raise ConfigError(f"--terrain {args.terrain}: {', '.join(given)} describe the generated fractal terrain and "
                          "do not apply to a terrain file")
