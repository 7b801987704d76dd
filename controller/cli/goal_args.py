"""The flags of a walk sent somewhere (`sim`, `hil`, `compare`): ``--goal``, ``--max-steps``, ``--start``,
and the summary's ``goal`` block.

``--goal X,Y[,YAW_DEG]`` (terrain frame, metres and degrees; repeat it for waypoints) replaces the periodic
gait's ``--cycles`` with a goal-directed one (:mod:`controller.planning.navigation`) and a step limit,
``--max-steps``. ``--start X,Y[,YAW_DEG]`` places the robot (the simulator searches nearby for a stance
that stands, and the summary says where it started).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.errors import ConfigError

DEFAULT_MAX_STEPS = 80


def add_goal_args(p: argparse.ArgumentParser) -> None:
    """``--goal`` (repeatable), ``--max-steps`` and ``--start``."""
    p.add_argument("--goal", action="append", default=None, metavar="X,Y[,YAW_DEG]",
                   help="walk to this goal (terrain frame, m; YAW in degrees about the plane's normal), choosing "
                        "each step's limb and foothold; repeat for waypoints. Replaces --cycles with --max-steps")
    p.add_argument("--max-steps", type=int, default=DEFAULT_MAX_STEPS,
                   help=f"with --goal: give up after this many steps (default {DEFAULT_MAX_STEPS})")
    p.add_argument("--plan-only", action="store_true",
                   help="with --goal: plan the route (every step from the last one's planned end) and print it, "
                        "without walking")
    p.add_argument("--start", default=None, metavar="X,Y[,YAW_DEG]",
                   help="where the robot starts (terrain frame, m, deg; default 0,0,0); where it cannot stand, "
                        "the nearest stance within 10 cm that can")


@dataclass(frozen=True)
class GoalRequest:
    """What the flags asked for: the goals (empty: the periodic gait), the step limit and the start."""

    goals: tuple  # controller.planning.navigation.Goal
    max_steps: int
    start_xy_m: tuple[float, float]
    start_yaw_deg: float


def goal_request(args: argparse.Namespace) -> GoalRequest:
    """The parsed ``--goal``/``--max-steps``/``--start``; ConfigError naming a malformed one."""
    from controller.planning.navigation import Goal

    goals = tuple(Goal.parse(g) for g in (getattr(args, "goal", None) or ()))
    max_steps = int(getattr(args, "max_steps", DEFAULT_MAX_STEPS))
    if goals and max_steps < 1:
        raise ConfigError(f"--max-steps: expected a whole number >= 1, got {max_steps}")
    start = getattr(args, "start", None)
    if start is None:
        xy, yaw = (0.0, 0.0), 0.0
    else:
        s = Goal.parse(start, "--start")
        xy, yaw = (s.x_m, s.y_m), (s.yaw_deg or 0.0)
    return GoalRequest(goals, max_steps, xy, yaw)


def check_goals_on_map(req: GoalRequest, terrain: Any, foot_x_m: float, foot_y_m: float) -> None:
    """Every goal's nominal stance (feet at +-foot_x, +-foot_y about it, any yaw) lies on the map; else
    one ConfigError naming the goal and the map's extent."""
    extent = getattr(terrain, "extent_m", None)
    if extent is None:
        return
    x0, x1, y0, y1 = extent
    r = math.hypot(foot_x_m, foot_y_m) + 0.02
    for g in req.goals:
        if not (x0 + r <= g.x_m <= x1 - r and y0 + r <= g.y_m <= y1 - r):
            raise ConfigError(f"--goal {','.join(f'{v:g}' for v in g.as_list())}: off the map: the robot standing "
                              f"there needs x in [{x0 + r:.3f}, {x1 - r:.3f}] m and y in [{y0 + r:.3f}, "
                              f"{y1 - r:.3f}] m (the map covers x [{x0:.3f}, {x1:.3f}], y [{y0:.3f}, {y1:.3f}])")


def _yaw_deg(quat_xyzw: np.ndarray) -> float:
    from controller.planning.navigation import base_yaw_rad

    return math.degrees(base_yaw_rad(quat_xyzw))


def _errors(goal: Any, pos: np.ndarray, quat: np.ndarray) -> tuple[float, float | None]:
    from controller.planning.navigation import wrap_rad

    err = float(np.linalg.norm(np.asarray(pos, float)[:2] - goal.xy_m))
    yaw = None if goal.yaw_deg is None else abs(math.degrees(wrap_rad(math.radians(_yaw_deg(quat) - goal.yaw_deg))))
    return err, yaw


def goal_summary(req: GoalRequest, tolerance_m: float, yaw_tolerance_deg: float, *, truth_pos_m: np.ndarray | None,
                 truth_quat_xyzw: np.ndarray | None, estimate: Any, steps: int, path_length_m: float | None,
                 time_s: float, final_phase: str, reason: str) -> dict[str, Any]:
    """The summary's ``goal``: {target, reached, error_m, yaw_error_deg, steps, path_length_m, time_s,
    judged_by, estimate, why_not}. The world's truth judges when there is one (sim, hil), with the
    controller's estimate (``estimate``: its last stance, a StanceState) beside it; else the estimate."""
    goal = req.goals[-1]
    est = None
    if estimate is not None:
        e_err, e_yaw = _errors(goal, estimate.base_pos_m, estimate.base_quat_xyzw)
        est = {"error_m": e_err, "yaw_error_deg": e_yaw, "base_xy_m": [float(v) for v in estimate.base_pos_m[:2]],
               "yaw_deg": _yaw_deg(estimate.base_quat_xyzw)}
    if truth_pos_m is not None:
        err, yaw = _errors(goal, truth_pos_m, truth_quat_xyzw)
        judged = "truth"
        where = {"base_xy_m": [float(v) for v in truth_pos_m[:2]], "yaw_deg": _yaw_deg(truth_quat_xyzw)}
    elif est is not None:
        err, yaw, judged, where = est["error_m"], est["yaw_error_deg"], "estimate", {}
    else:
        err, yaw, judged, where = float("nan"), None, "none", {}
    reached = bool(np.isfinite(err) and err <= tolerance_m and (yaw is None or yaw <= yaw_tolerance_deg))
    why = ""
    if not reached:
        if final_phase == "done" and reason.startswith("goal reached"):
            why = (f"the controller judged the goal reached, the world puts the base {err * 1e3:.1f} mm from it"
                   + ("" if yaw is None else f", yaw {yaw:.1f} deg off"))
        elif final_phase == "done":
            why = f"step limit: {steps} steps without reaching the goal"
        else:
            why = f"ended in {final_phase}: {reason}"
    return {"target": [g.as_list() for g in req.goals], "reached": reached, "error_m": err, "yaw_error_deg": yaw,
            "tolerance_m": tolerance_m, "yaw_tolerance_deg": yaw_tolerance_deg, "steps": steps,
            "path_length_m": path_length_m, "time_s": time_s, "judged_by": judged, **where, "estimate": est,
            "why_not": why}


def end_reason(controller: Any, summary: dict[str, Any]) -> str:
    """Why the walk ended: the hold's reason, else the gait's last transition's cause ("goal reached: ...")."""
    t = controller.machine.transitions
    return summary["hold_reason"] or (t[-1].cause if t else "")


def goal_lines(r: dict[str, Any]) -> list[str]:
    """The human summary's lines for a goal-directed walk."""
    g = r.get("goal")
    if not g:
        return []
    yaw = "" if g["yaw_error_deg"] is None else f", yaw {g['yaw_error_deg']:.1f} deg off"
    lines = [f"  goal                {g['target'][-1]}: " + ("reached" if g["reached"] else "NOT reached")
             + f" ({g['error_m'] * 1e3:.1f} mm{yaw}, by the {g['judged_by']}) in {g['steps']} steps, "
             f"{g['time_s']:.1f} s" + ("" if g["path_length_m"] is None else f", path {g['path_length_m'] * 100:.1f} cm")]
    if g["estimate"] is not None and g["judged_by"] == "truth":
        lines.append(f"    controller's estimate: {g['estimate']['error_m'] * 1e3:.1f} mm from the goal")
    if g["why_not"]:
        lines.append(f"    why not: {g['why_not']}")
    return lines


def route_summary(req: GoalRequest, route: Any, tolerance_m: float, yaw_tolerance_deg: float, start: Any,
                  plan_time_s: float) -> dict[str, Any]:
    """``--plan-only``'s summary: the planned route (each step's limb, foothold and how it was chosen, the
    base's planned path) and the ``goal`` block judged on the last planned stance."""
    from controller.cli.walk import foothold_row

    plans = route.plans
    base = [start.base_pos_m[:2]] + [p.end.base_pos_m[:2] for p in plans]
    path = float(np.sum(np.linalg.norm(np.diff(np.asarray(base, float), axis=0), axis=1))) if len(base) > 1 else 0.0
    last = plans[-1].end if plans else start
    goal = goal_summary(req, tolerance_m, yaw_tolerance_deg, truth_pos_m=None, truth_quat_xyzw=None, estimate=last,
                        steps=len(plans), path_length_m=path, time_s=sum(p.swing.duration_s + p.base_move.duration_s
                                                                          for p in plans),
                        final_phase="done" if route.reached else "hold", reason=route.reason)
    goal["judged_by"] = "plan"
    if not route.reached and not goal["why_not"].startswith("step limit"):
        goal["why_not"] = route.reason
    return {"plan_only": True, "route_reason": route.reason, "plan_time_s": plan_time_s,
            "base_path_xy_m": [[float(v) for v in b] for b in base],
            "footholds": [foothold_row((p.limb, p.foothold_world_m, p.choice)) for p in plans], "goal": goal}


def route_lines(r: dict[str, Any]) -> str:
    """The human text of ``--plan-only``."""
    lines = [f"route planned in {r['plan_time_s']:.2f} s: {r['route_reason']}"]
    lines += [f"  step {k + 1:3d}  {f['limb']}  -> ({f['xyz_m'][0]:+.3f}, {f['xyz_m'][1]:+.3f}) m  gain "
              f"{f.get('gain_m', 0.0) * 1e3:.0f} mm" + ("" if f.get("graspability") is None
                                                       else f"  graspability {f['graspability']:.2f}")
              for k, f in enumerate(r["footholds"])]
    lines += goal_lines(r)
    return "\n".join(lines)
