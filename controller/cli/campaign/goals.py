"""The campaign's goal and terrain-file axes: ``--goal``, ``--max-steps``, ``--start`` and ``--terrain``.

``--goal G`` (repeatable) gives one value of the goal axis per flag: a value is ``X,Y[,YAW_DEG]`` (the
terrain frame, metres and degrees, as `sim --goal` takes it), so its commas belong to the value and the
values are told apart by repeating the flag, never by a comma. A value may be a route of waypoints,
``X1,Y1;X2,Y2[,YAW]``: split on ``;``, each waypoint one `sim --goal` flag of the same walk, in order.
A value's waypoints are checked by `sim`'s own parser (:meth:`controller.planning.navigation.Goal.parse`)
and written in a canonical form (``0.10,0.0`` -> ``0.1,0``; waypoints joined by ``;``): that text is the
grid point's ``goal`` and the row's ``goal`` column, and the same goal written two ways is one value.
A walk to a goal takes ``--max-steps`` (the step limit, default 80) instead of ``--cycles`` (its point
has ``cycles`` None), and ``--start X,Y[,YAW]`` (one value, not an axis) places the robot.

``--terrain FILE`` (repeatable) gives one value of the terrain axis per flag: a scan (.pcd, .ply) or a
height map (.npy), read when the grid is built (a missing or unreadable file is one error before any
walk) and keyed by its absolute path and the sha256 of its bytes (an edited file is another terrain, so
``--resume`` walks it again). With terrain files the fractal's axes (``--seeds``, ``--hurst``,
``--sigma``) do not apply (`sim` refuses them beside ``--terrain``): the combination is refused. The
file must be readable at the same path wherever a walk runs (a cluster's nodes need their copy).

A grid point without a goal, a start or a terrain file has none of these keys, so the points (and rows)
of such a campaign are keyed as they were before these axes existed.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from controller.errors import AstroclimbError, ConfigError

WAYPOINT_SEPARATOR = ";"
DEFAULT_MAX_STEPS = 80  # as `sim --max-steps` (controller.cli.goal_args.DEFAULT_MAX_STEPS)

GOAL_HELP = ("the goal axis: walk to X,Y[,YAW_DEG] (terrain frame, m, deg) instead of --cycles; repeat the flag "
             "for more values of the axis (a value's commas are its own); a route of waypoints is one value, "
             "X1,Y1;X2,Y2 (quote it: ';' ends a shell command). A value starting with '-' is written "
             "--goal=-0.3,0")
MAX_STEPS_HELP = f"with --goal: each walk gives up after this many steps (default {DEFAULT_MAX_STEPS})"
START_HELP = "where every walk starts, X,Y[,YAW_DEG] (terrain frame, m, deg; default 0,0,0)"
TERRAIN_HELP = ("the terrain axis: walk on this ground instead of the fractal, a scan (.pcd, .ply) or a height map "
                "(.npy); repeat the flag for more values; --seeds, --hurst and --sigma do not apply then")


def _num(value: float) -> str:
    """A coordinate as the canonical text writes it: the shortest exact float, ``0.0`` as ``0``."""
    value = float(value) + 0.0  # -0.0 -> 0.0
    text = repr(value)
    return text[:-2] if text.endswith(".0") else text


def waypoint_text(goal: Any) -> str:
    """A :class:`controller.planning.navigation.Goal` as canonical text: ``0.1,0`` or ``0.1,0,90``."""
    return ",".join(_num(v) for v in goal.as_list())


def parse_goal(value: str, flag: str = "--goal") -> str:
    """One ``--goal`` value (``X,Y[,YAW]`` or waypoints joined by ``;``) -> its canonical text; a ConfigError
    naming the flag, the value and the waypoint that is wrong."""
    from controller.planning.navigation import Goal

    text = str(value).strip()
    if not text:
        raise ConfigError(f"{flag}: an empty value (expected X,Y[,YAW_DEG], or waypoints X1,Y1;X2,Y2)")
    parts = text.split(WAYPOINT_SEPARATOR)
    out = []
    for i, part in enumerate(parts, 1):
        where = f"{flag} {value!r}: " + (f"waypoint {i} of {len(parts)}: " if len(parts) > 1 else "")
        if not part.strip():
            raise ConfigError(f"{where}an empty waypoint (waypoints are joined by a single '{WAYPOINT_SEPARATOR}')")
        try:
            goal = Goal.parse(part.strip(), flag)
        except ConfigError as exc:
            raise ConfigError(where + str(exc).removeprefix(f"{flag}: ")) from None
        out.append(waypoint_text(goal))
    return WAYPOINT_SEPARATOR.join(out)


def parse_goal_axis(values: Sequence[str] | None) -> list[str | None]:
    """The ``--goal`` flags' values, canonical, in order, duplicates dropped; None (no --goal) -> [None]."""
    if not values:
        return [None]
    out: list[str | None] = []
    for v in values:
        label = parse_goal(v)
        if label not in out:
            out.append(label)
    return out


def waypoints(goal: str) -> list[str]:
    """A goal value's waypoints, each a `sim --goal` value."""
    return goal.split(WAYPOINT_SEPARATOR)


def goals_of(goal: str) -> tuple:
    """A goal value as `sim`'s Goals (:class:`controller.planning.navigation.Goal`)."""
    from controller.planning.navigation import Goal

    return tuple(Goal.parse(w) for w in waypoints(goal))


def parse_start(text: str | None) -> str | None:
    """``--start X,Y[,YAW]`` -> its canonical text (None: the config's spawn at 0,0)."""
    if text is None:
        return None
    from controller.planning.navigation import Goal

    value = str(text).strip()
    if WAYPOINT_SEPARATOR in value:
        raise ConfigError(f"--start {text!r}: one place X,Y[,YAW_DEG], not waypoints")
    return waypoint_text(Goal.parse(value, "--start"))


def check_max_steps(max_steps: int) -> int:
    if int(max_steps) < 1:
        raise ConfigError(f"--max-steps: expected a whole number >= 1, got {max_steps}")
    return int(max_steps)


def goal_label(target: Any) -> str | None:
    """A summary's ``goal.target`` (a list of [x, y(, yaw)]) as the canonical goal text (None: no goal)."""
    if not isinstance(target, (list, tuple)) or not target:
        return None
    try:
        return WAYPOINT_SEPARATOR.join(",".join(_num(v) for v in w) for w in target)
    except (TypeError, ValueError):
        return None


# ------------------------------------------------------------------------------------------ terrain files

@dataclass(frozen=True)
class TerrainFile:
    """One value of the terrain axis: a file, where it is (absolute), the sha256 of its bytes, its extent."""

    path: str
    sha256: str
    extent_m: tuple[float, float, float, float] | None = None

    @property
    def name(self) -> str:
        return Path(self.path).name

    @property
    def fault_seed_base(self) -> int:
        """What a terrain seed is to random faults, for a file: from its bytes (both planners alike)."""
        return int(self.sha256[:8], 16) & 0x7FFFFFFF


def parse_terrain_axis(paths: Sequence[Path | str] | None, resolution_m: float) -> list[TerrainFile]:
    """The ``--terrain`` files, each read as `sim --terrain` reads it (:func:`controller.ground.scanned.load_ground`,
    at ``resolution_m``): a missing, unsupported or unreadable file is one ConfigError naming it, before any
    walk. Duplicates (the same file by absolute path) are dropped."""
    if not paths:
        return []
    from controller.ground.scan_io import SUPPORTED_SUFFIXES
    from controller.ground.scanned import load_ground

    out: list[TerrainFile] = []
    for given in paths:
        path = Path(given).expanduser()
        if not path.exists():
            raise ConfigError(f"--terrain {given}: no such file")
        if not path.is_file():
            raise ConfigError(f"--terrain {given}: not a file")
        if path.suffix.lower() not in SUPPORTED_SUFFIXES:
            raise ConfigError(f"--terrain {given}: expected a scan or a height map ({', '.join(SUPPORTED_SUFFIXES)}), "
                              f"got {path.suffix or 'no extension'}")
        try:
            ground = load_ground(path, resolution_m)
        except AstroclimbError as exc:
            raise ConfigError(f"--terrain {given}: {exc}") from None
        resolved = str(path.resolve())
        if any(t.path == resolved for t in out):
            continue
        out.append(TerrainFile(resolved, ground.provenance.sha256,
                               tuple(float(v) for v in ground.height_map.extent_m)))
    return out


def refuse_fractal_axes(files: Sequence[TerrainFile], **given: Any) -> None:
    """``--terrain`` beside the fractal's axes: one ConfigError naming them (``given``: flag -> value or None)."""
    named = [flag for flag, value in given.items() if value is not None]
    if files and named:
        raise ConfigError(f"--terrain: {', '.join(named)} describe the generated fractal terrain and do not apply to "
                          "a terrain file (a campaign walks either terrain files or fractal terrains: run them apart)")


def check_goals_on_extent(goal: str, extent_m: Sequence[float], foot_x_m: float, foot_y_m: float,
                          where: str) -> None:
    """Every waypoint of ``goal`` lies where the robot can stand on a map of ``extent_m`` (`sim`'s own check:
    :func:`controller.cli.goal_args.check_goals_on_map`); else one ConfigError naming the goal and ``where``."""
    from controller.cli.goal_args import GoalRequest, check_goals_on_map

    class _Extent:
        pass

    terrain = _Extent()
    terrain.extent_m = tuple(float(v) for v in extent_m)
    try:
        check_goals_on_map(GoalRequest(goals_of(goal), 1, (0.0, 0.0), 0.0), terrain, foot_x_m, foot_y_m)
    except ConfigError as exc:
        raise ConfigError(f"{exc} ({where})") from None


def point_keys(goal: str | None, max_steps: int, start: str | None, terrain: TerrainFile | None) -> dict[str, Any]:
    """The grid point's keys of these axes: none at all for a walk without them (its key is as before)."""
    out: dict[str, Any] = {}
    if terrain is not None:
        out.update(terrain_file=terrain.path, terrain_sha256=terrain.sha256)
    if goal is not None:
        out.update(goal=goal, max_steps=int(max_steps))
    if start is not None:
        out["start"] = start
    return out


def add_goal_axis_args(p: argparse.ArgumentParser) -> None:
    """``--goal`` (repeatable), ``--max-steps``, ``--start`` and ``--terrain`` (repeatable): campaign's and
    compare's (:mod:`controller.cli.campaign.goals`)."""
    p.add_argument("--goal", dest="goal", action="append", default=None, metavar="X,Y[,YAW]", help=GOAL_HELP)
    p.add_argument("--max-steps", type=int, default=DEFAULT_MAX_STEPS, help=MAX_STEPS_HELP)
    p.add_argument("--start", default=None, metavar="X,Y[,YAW]", help=START_HELP)
    p.add_argument("--terrain", dest="terrain", action="append", type=Path, default=None, metavar="FILE",
                   help=TERRAIN_HELP)


def goal_axes(args: argparse.Namespace, cfg: Any, **fractal_flags: Any) -> dict[str, Any]:
    """The goal, start and terrain-file axes of the flags, as :func:`build_grid`'s keywords; every value
    checked (a malformed goal names --goal and the waypoint; a terrain file is read now, at ``cfg``'s
    resolution: a missing one is one error before any walk; ``fractal_flags``, flag -> value, are refused
    beside --terrain). On the air table every terrain axis is refused, before any walk starts."""
    from controller.cli.terrain_args import check_table_axes

    given = getattr(args, "terrain", None)
    check_table_axes(cfg, {**fractal_flags, "--terrain": given})
    goals = parse_goal_axis(getattr(args, "goal", None))
    max_steps = int(getattr(args, "max_steps", DEFAULT_MAX_STEPS))
    if goals != [None]:
        check_max_steps(max_steps)
    start = parse_start(getattr(args, "start", None))
    if given:
        refuse_fractal_axes(given, **fractal_flags)  # before reading the files: the flags are wrong anyway
    files = parse_terrain_axis(given, cfg.sim.terrain.resolution_m)
    return {"goals": goals, "max_steps": max_steps, "start": start, "terrain_files": files}


def finite(value: Any) -> float | None:
    """A number as a float, None when it is not one (or not finite)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value) if math.isfinite(value) else None
