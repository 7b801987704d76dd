"""Walking to a goal: a non-periodic gait that chooses, each step, which limb swings and where it lands.

The paper's gait walks straight on a fixed stride. ClimbLab (the lab's simulator) walks to goals instead,
swinging the limb with the most graspable options ahead, onto the graspable point of longest stride
toward the goal, with a kinematic check repeated until a choice passes. This module does the same
with three differences, each for a reason:

- **Where the feet should be.** Every step the robot wants to stand in a pose ``lead_m`` ahead of the
  base toward the goal (or at the goal, when nearer), turned up to ``turn_lead_deg`` toward the
  direction of travel (or, near the last goal, toward its yaw). Each limb's *target* is its nominal
  stance offset (``[stance] foot_x_m, foot_y_m``) about that pose. With the base at the feet's centroid
  (the regression-plane stance), a lead of 0.625 strides gives a steady crawl of one stride per cycle:
  the foot that lands is ``lead`` ahead of the base, and the base follows by a quarter stride a step.
- **Which limb, where.** The pair (limb, foothold) that brings one foot nearest its target wins: the gain
  is the distance to the target before minus after. Candidates are the graspable cells within
  ``search_radius_m`` of the target and ``max_stride_m`` of the foot (every point, with ``grasp =
  "anywhere"``: the target itself, then points nearer the foot). The limb that swung last step is not
  chosen again while another one gains. Near the goal a limb's target is where its foot puts the feet's
  centroid (the base) on the goal, so discrete footholds still end within the tolerance.
- **Feasible and stable.** Each choice, best first, is planned by the step planner (RAMP or the baseline:
  both get the same footholds, so ``compare`` stays fair). It passes when the planner finds a motion
  inside the joint limits (with their margin), the predicted GIA margin of the planned support stays at
  or above ``min_gia_margin``, and every limb's manipulability at the step's end is at least
  ``min_manipulability``. At most ``max_tries`` choices are planned.

The base's heading at the step's end follows the feet: the yaw that best fits the nominal offsets to
the feet about their centroid (a least-squares 2-D rotation), so the body turns as the feet do.

The goal is reached when the base origin's projection on the terrain plane is within ``tolerance_m``
of the last goal, and, when the goal has a yaw, the base's yaw about the plane normal is within
``yaw_tolerance_deg`` of it. Intermediate goals (waypoints) are passed within ``max(tolerance_m,
max_stride_m / 2)``, yaw not judged. The terrain frame is the world frame here: its z is the terrain's
regression-plane normal (``controller.ground``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from controller.errors import AstroclimbError, ConfigError, PlanningError
from controller.planning.geometry import quat_to_rot
from controller.planning.step import StanceState, StepPlan


class GoalReached(AstroclimbError):
    """Not a failure: the stance already stands within the tolerance of the last goal."""


class NavigationError(PlanningError):
    """No step brings the robot nearer its goal (no graspable foothold within reach, every choice
    infeasible, or a goal off the map)."""


@dataclass(frozen=True)
class Goal:
    """A goal in the terrain frame: the base origin's position on the plane and, optionally, its yaw."""

    x_m: float
    y_m: float
    yaw_deg: float | None = None

    @classmethod
    def parse(cls, text: str, flag: str = "--goal") -> "Goal":
        """``X,Y`` or ``X,Y,YAW_DEG`` (metres, degrees), as the command line gives it."""
        parts = [p.strip() for p in str(text).split(",")]
        if len(parts) not in (2, 3):
            raise ConfigError(f"{flag}: expected X,Y or X,Y,YAW_DEG (metres, degrees), got {text!r}")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise ConfigError(f"{flag}: expected numbers X,Y[,YAW_DEG], got {text!r}") from None
        if not all(math.isfinite(v) for v in values):
            raise ConfigError(f"{flag}: expected finite numbers, got {text!r}")
        return cls(values[0], values[1], values[2] if len(values) == 3 else None)

    @property
    def xy_m(self) -> np.ndarray:
        return np.array([self.x_m, self.y_m])

    def as_list(self) -> list[float]:
        return [self.x_m, self.y_m] + ([] if self.yaw_deg is None else [self.yaw_deg])


@dataclass(frozen=True)
class NavParams:
    """The goal-directed gait's settings (``[gait]`` keys; SI units)."""

    goals: tuple[Goal, ...]
    foot_x_m: float = 0.14  # nominal stance offsets about the base ([stance])
    foot_y_m: float = 0.14
    tolerance_m: float = 0.01
    yaw_tolerance_deg: float = 3.0
    max_stride_m: float = 0.08  # a foot moves at most this far in one step
    lead_m: float = 0.05  # the pose the feet aim for is this far ahead of the base
    turn_lead_deg: float = 15.0  # ... turned at most this much from the base's yaw
    search_radius_m: float = 0.04  # graspable candidates within this of a limb's target
    centroid_fix_m: float = 0.03  # near the goal a target moves at most this far to put the base on it
    min_gain_m: float = 0.002  # a step that brings no foot nearer its target than this is no progress
    max_tries: int = 6
    min_gia_margin: float = 0.0  # m/s^2, the planned support's predicted margin
    min_manipulability: float = 4.0e-4  # m^3/rad^3, every limb at the step's end

    def __post_init__(self) -> None:
        if not self.goals:
            raise ConfigError("a goal-directed walk needs at least one goal")


@dataclass(frozen=True)
class FootholdChoice:
    """How one step's limb and foothold were chosen (for the summary and telemetry)."""

    limb: str
    foothold_xy_m: tuple[float, float]
    target_xy_m: tuple[float, float]
    gain_m: float  # how much nearer its target the foot lands
    score: float | None  # the foothold's graspability (None: grasp anywhere)
    candidates: int  # (limb, foothold) pairs that made progress
    tried: int  # ... planned before one passed
    goal_index: int
    rejected: tuple[str, ...] = ()  # why the choices before it failed
    candidates_xy_m: tuple[tuple[float, float], ...] = ()  # the best candidates of every limb (telemetry), best first


class GraspCells(Protocol):
    """What the gait needs of a graspability map (controller.ground.graspability.GraspMap)."""

    scores: np.ndarray
    origin_m: tuple[float, float]
    resolution_m: float
    threshold: float


def base_yaw_rad(quat_xyzw: np.ndarray) -> float:
    """The base's yaw about the terrain normal: the heading of its x axis projected on the plane."""
    R = quat_to_rot(np.asarray(quat_xyzw, float))
    return math.atan2(R[1, 0], R[0, 0])


def wrap_rad(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def feet_yaw_rad(feet_xy_m: np.ndarray, nominal_xy_m: np.ndarray) -> float:
    """The yaw whose rotation best maps the nominal offsets onto the feet about their centroid (2-D
    least squares: atan2 of the summed cross and dot products)."""
    d = np.asarray(feet_xy_m, float) - np.asarray(feet_xy_m, float).mean(axis=0)
    n = np.asarray(nominal_xy_m, float)
    cross = float(np.sum(n[:, 0] * d[:, 1] - n[:, 1] * d[:, 0]))
    dot = float(np.sum(n[:, 0] * d[:, 0] + n[:, 1] * d[:, 1]))
    return math.atan2(cross, dot)


def _rot2(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


@dataclass
class GoalStatus:
    """Where a stance stands against the goals."""

    goal_index: int
    error_m: float
    yaw_error_deg: float | None
    reached: bool


class Navigator:
    """Chooses and plans each step of a walk to the goals (one per walk; its planner's worker owns it).

    ``plan_step`` is called in step order (a step planned again after a recovery repeats its number);
    it remembers which limb swung each step and which waypoint is next.
    """

    def __init__(self, limbs: tuple[str, ...], nominal_xy_m: np.ndarray, nav: NavParams,
                 grasp: GraspCells | None = None, manipulability: Callable[[StepPlan], np.ndarray] | None = None
                 ) -> None:
        self.limbs = tuple(limbs)
        self.nominal = np.asarray(nominal_xy_m, float)[:, :2]
        self.nav = nav
        self.grasp = grasp
        self._manipulability = manipulability
        self.goal_index = 0
        self._limb_of_step: dict[int, str] = {}
        self._left: dict[int, np.ndarray] = {}  # limb index -> the hold it left on its last step

    # ------------------------------------------------------------------ status
    def status(self, base_pos_m: np.ndarray, base_quat_xyzw: np.ndarray) -> GoalStatus:
        """The goal the robot is walking to and its distance from it; passes waypoints it is at."""
        nav = self.nav
        b = np.asarray(base_pos_m, float)[:2]
        last = len(nav.goals) - 1
        passing = max(nav.tolerance_m, nav.max_stride_m / 2.0)
        while self.goal_index < last and np.linalg.norm(nav.goals[self.goal_index].xy_m - b) <= passing:
            self.goal_index += 1
        g = nav.goals[self.goal_index]
        err = float(np.linalg.norm(g.xy_m - b))
        yaw_err = None if g.yaw_deg is None else math.degrees(
            abs(wrap_rad(base_yaw_rad(base_quat_xyzw) - math.radians(g.yaw_deg))))
        reached = (self.goal_index == last and err <= nav.tolerance_m
                   and (yaw_err is None or yaw_err <= nav.yaw_tolerance_deg))
        return GoalStatus(self.goal_index, err, yaw_err, reached)

    # ------------------------------------------------------------------ the step
    def plan_step(self, plan_with: Callable[..., StepPlan], start: StanceState, step: int) -> StepPlan:
        """Choose the limb and foothold of ``step`` from ``start`` and plan it with ``plan_with(start, limb,
        foothold_xy_m=, forward=)``; raises GoalReached, or NavigationError naming why no step helps."""
        nav = self.nav
        st = self.status(start.base_pos_m, start.base_quat_xyzw)
        yaw_note = "" if st.yaw_error_deg is None else f", yaw {st.yaw_error_deg:.1f} deg off"
        if st.reached and st.error_m <= nav.tolerance_m / 2.0:
            # within half the tolerance by this estimate: the world's truth, a few mm off it, still agrees
            raise GoalReached(f"goal reached: base {st.error_m * 1e3:.1f} mm from it{yaw_note}")
        goal = nav.goals[st.goal_index]
        feet = np.asarray(start.feet_world_m, float)
        b = np.asarray(start.base_pos_m, float)[:2]
        yaw = base_yaw_rad(start.base_quat_xyzw)
        d = goal.xy_m - b
        dist = float(np.linalg.norm(d))
        final = st.goal_index == len(nav.goals) - 1
        near = final and dist <= 2.0 * nav.max_stride_m
        if near:
            want = yaw if goal.yaw_deg is None else math.radians(goal.yaw_deg)
        else:
            want = math.atan2(d[1], d[0]) if dist > 1e-9 else yaw
        lead = math.radians(nav.turn_lead_deg)
        yaw_t = yaw + float(np.clip(wrap_rad(want - yaw), -lead, lead))
        pose_xy = goal.xy_m.copy() if dist <= nav.lead_m else b + d / dist * nav.lead_m
        targets = pose_xy + self.nominal @ _rot2(yaw_t).T
        if dist <= nav.lead_m:  # near the goal: a foot's target puts the feet's centroid on it
            n = len(feet)
            others = feet[:, :2].sum(axis=0)[None, :] - feet[:, :2]
            fix = n * pose_xy[None, :] - others - targets
            norm = np.linalg.norm(fix, axis=1, keepdims=True)
            targets = targets + fix * np.minimum(1.0, nav.centroid_fix_m / np.maximum(norm, 1e-12))
        previous = self._limb_of_step.get(step - 1)
        toward = d / dist if (self.grasp is not None and dist > nav.lead_m) else None
        options = self._options(feet, targets, previous, toward)
        if not options and toward is not None:
            options = self._sparse_options(feet, targets, previous, toward)
        if not options and self.grasp is not None and final and dist <= 2.0 * nav.max_stride_m:
            options = self._pose_options(feet, goal, previous, targets)
        options = [o for o in options if not self._returns(o[1], o[2])]
        if not options and st.reached:
            raise GoalReached(f"goal reached: base {st.error_m * 1e3:.1f} mm from it{yaw_note} (no step brings it nearer)")
        if not options:
            where = "graspable foothold" if self.grasp is not None else "foothold"
            raise NavigationError(f"no {where} within reach brings a foot nearer its target (goal "
                                  f"{goal.as_list()}, base {dist * 1e3:.0f} mm from it)")
        rejected: list[str] = []
        for k, (gain, i, xy, score) in enumerate(options[:nav.max_tries]):
            limb = self.limbs[i]
            new_feet = feet[:, :2].copy()
            new_feet[i] = xy
            fy = feet_yaw_rad(new_feet, self.nominal)
            forward = np.array([math.cos(fy), math.sin(fy), 0.0])
            try:
                plan = plan_with(start, limb, foothold_xy_m=xy, forward=forward)
            except PlanningError as exc:
                rejected.append(f"{limb} at {np.round(xy, 3).tolist()}: {exc}")
                continue
            why = self._unstable(plan)
            if why:
                rejected.append(f"{limb} at {np.round(xy, 3).tolist()}: {why}")
                continue
            self._limb_of_step[step] = limb
            self._left[i] = feet[i, :2].copy()  # the hold this foot leaves: it does not come straight back
            choice = FootholdChoice(limb=limb, foothold_xy_m=(float(xy[0]), float(xy[1])),
                                    target_xy_m=(float(targets[i, 0]), float(targets[i, 1])), gain_m=float(gain),
                                    score=score, candidates=len(options), tried=k + 1, goal_index=st.goal_index,
                                    rejected=tuple(rejected),
                                    candidates_xy_m=tuple((float(o[2][0]), float(o[2][1])) for o in options[:24]))
            return _with_choice(plan, choice)
        raise NavigationError(f"every foothold tried toward goal {goal.as_list()} failed ({len(rejected)} of "
                              f"{len(options)}): " + "; ".join(rejected[:3]))

    def _unstable(self, plan: StepPlan) -> str:
        nav = self.nav
        if plan.figures.min_gia_margin < nav.min_gia_margin:
            return f"GIA margin {plan.figures.min_gia_margin:.3g} m/s^2 below {nav.min_gia_margin:.3g}"
        if self._manipulability is not None and nav.min_manipulability > 0.0:
            w = np.asarray(self._manipulability(plan), float)
            if w.min() < nav.min_manipulability:
                j = int(np.argmin(w))
                return f"{self.limbs[j]}'s manipulability {w[j]:.3g} below {nav.min_manipulability:.3g} at the end"
        return ""

    def _options(self, feet: np.ndarray, targets: np.ndarray, previous: str | None,
                 toward: np.ndarray | None = None) -> list[tuple[float, int, np.ndarray, float | None]]:
        """(gain, limb index, foothold xy, score) of every candidate that makes progress, best first; the
        limb that swung last step only where no other limb gains. ``toward`` (a unit vector, on a sparse
        graspability map away from the goal): no foot steps back against it (a foot that went ahead of its
        target on the only hold there waits for the others instead of stepping back and forth)."""
        nav = self.nav
        out: list[tuple[float, int, np.ndarray, float | None]] = []
        for i in range(len(self.limbs)):
            p = feet[i, :2]
            before = float(np.linalg.norm(targets[i] - p))
            xy, score = self._candidates(p, targets[i])
            if len(xy) == 0:
                continue
            gain = before - np.linalg.norm(xy - targets[i][None, :], axis=1)
            ok = gain >= nav.min_gain_m
            if toward is not None:
                ok &= (xy - p[None, :]) @ toward >= 0.0
            for k in np.flatnonzero(ok)[np.argsort(-gain[ok], kind="stable")][:nav.max_tries]:
                out.append((float(gain[k]), i, xy[k], None if score is None else float(score[k])))
        return _ranked(out, self.limbs, previous)

    def _sparse_options(self, feet: np.ndarray, targets: np.ndarray, previous: str | None, toward: np.ndarray
                        ) -> list[tuple[float, int, np.ndarray, float | None]]:
        """Where no graspable cell brings a foot nearer its target (holds sparser than the stride), ClimbLab's
        rule: the graspable cell of longest stride toward the goal within the foot's reach, kept within
        ``search_radius_m`` + a stride of the foot's target so the stance does not stretch apart; the gain
        is the progress toward the goal."""
        nav = self.nav
        out: list[tuple[float, int, np.ndarray, float | None]] = []
        for i in range(len(self.limbs)):
            p = feet[i, :2]
            xy, score = self._graspable_within(p, nav.max_stride_m, p)
            if len(xy) == 0:
                continue
            gain = (xy - p[None, :]) @ toward
            ok = (gain >= nav.min_gain_m) & (np.linalg.norm(xy - targets[i][None, :], axis=1)
                                             <= nav.search_radius_m + nav.max_stride_m)
            for k in np.flatnonzero(ok)[np.argsort(-gain[ok], kind="stable")][:nav.max_tries]:
                out.append((float(gain[k]), i, xy[k], float(score[k])))
        return _ranked(out, self.limbs, previous)

    def _pose_options(self, feet: np.ndarray, goal: Goal, previous: str | None, targets: np.ndarray
                      ) -> list[tuple[float, int, np.ndarray, float | None]]:
        """Near the last goal on graspable holds, where no hold brings a foot nearer its target: the cell
        within a stride, and within ``search_radius_m`` + ``centroid_fix_m`` of the foot's target (a stance
        the limbs can hold), that brings the stance itself nearest the goal (:meth:`_pose_cost`, as the
        base would stand on it); the gain is that pose error's fall, in metres of the position tolerance."""
        nav = self.nav
        xy_all = feet[:, :2]
        before = self._pose_cost(xy_all, goal)
        out: list[tuple[float, int, np.ndarray, float | None]] = []
        for i in range(len(self.limbs)):
            p = feet[i, :2]
            xy, score = self._graspable_within(p, nav.max_stride_m, p)
            # the foot no farther from its target than it stands (and so within reach of the stance)
            keep = np.linalg.norm(xy - targets[i][None, :], axis=1) <= nav.search_radius_m + nav.centroid_fix_m
            xy, score = xy[keep], score[keep]
            for k in range(len(xy)):
                gain = (before - self._pose_cost(_moved(xy_all, i, xy[k]), goal)) * nav.tolerance_m
                if gain >= nav.min_gain_m * 0.25:
                    out.append((gain, i, xy[k], float(score[k])))
        return _ranked(out, self.limbs, previous, distinct=True)

    def _returns(self, i: int, xy: np.ndarray) -> bool:
        """Whether foot ``i`` would step back onto the hold it left on its last step (two objectives, or two
        holds of equal worth, would otherwise hand it back and forth)."""
        left = self._left.get(i)
        return left is not None and float(np.linalg.norm(np.asarray(xy, float) - left)) < DISTINCT_M

    def _pose_cost(self, feet_xy: np.ndarray, goal: Goal) -> float:
        """How far the stance on these feet stands from the goal: its centroid's distance in position
        tolerances, plus (a goal with a yaw) its feet's yaw error in yaw tolerances."""
        nav = self.nav
        c = float(np.linalg.norm(feet_xy.mean(axis=0) - goal.xy_m)) / nav.tolerance_m
        if goal.yaw_deg is not None:
            yaw = feet_yaw_rad(feet_xy, self.nominal)
            c += abs(math.degrees(wrap_rad(yaw - math.radians(goal.yaw_deg)))) / nav.yaw_tolerance_deg
        return c

    def _candidates(self, foot_xy: np.ndarray, target_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Footholds (K, 2) for a foot at ``foot_xy`` aiming at ``target_xy``, and their scores."""
        nav = self.nav
        step = target_xy - foot_xy
        reach = float(np.linalg.norm(step))
        if reach > nav.max_stride_m:
            target_xy = foot_xy + step * (nav.max_stride_m / reach)
        if self.grasp is None:  # anywhere: the target, then points nearer the foot
            lam = np.array([1.0, 0.8, 0.6, 0.4])[:, None]
            return foot_xy[None, :] + lam * (target_xy - foot_xy)[None, :], None
        xy, score = self._graspable_within(target_xy, nav.search_radius_m, foot_xy)
        if len(xy) == 0:  # none near the target: any graspable cell within the stride (ClimbLab's reach)
            xy, score = self._graspable_within(foot_xy, nav.max_stride_m, foot_xy)
        return xy, score

    def _graspable_within(self, centre_xy: np.ndarray, r: float, foot_xy: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
        """The graspable cells within ``r`` of ``centre_xy`` and a stride of the foot, and their scores."""
        xy, score = graspable_cells_within(self.grasp, centre_xy, r)
        near = np.linalg.norm(xy - np.asarray(foot_xy, float)[None, :2], axis=1) <= self.nav.max_stride_m
        return xy[near], score[near]


DISTINCT_M = 0.01  # candidates of one limb closer than this are one hold: only the best of them is tried


def _ranked(options: list, limbs: tuple[str, ...], previous: str | None, distinct: bool = False) -> list:
    """Options (gain, limb index, xy, score) best first, ties in limb order; those of the limb that swung last
    after all the others. ``distinct``: of a limb's candidates within DISTINCT_M of a better one, only the
    better (near the goal the choices tried are distinct holds, not six cells of one rock that all fail
    alike; on the way there the next cell of the same rock is the next best, as measured in the walks)."""
    key = lambda o: (-o[0], o[1])  # noqa: E731
    kept: list = []
    for o in sorted(options, key=key):
        if not distinct or all(k[1] != o[1] or float(np.linalg.norm(k[2] - o[2])) >= DISTINCT_M for k in kept):
            kept.append(o)
    return [o for o in kept if limbs[o[1]] != previous] + [o for o in kept if limbs[o[1]] == previous]


def graspable_cells_within(grasp: GraspCells, centre_xy: np.ndarray, radius_m: float
                           ) -> tuple[np.ndarray, np.ndarray]:
    """(K, 2) centres of the cells scoring at least the map's threshold within ``radius_m`` of ``centre_xy``,
    and their scores (K,)."""
    res = float(grasp.resolution_m)
    x0, y0 = grasp.origin_m
    nx, ny = grasp.scores.shape
    c = np.asarray(centre_xy, float)
    i0 = max(0, int(math.floor((c[0] - radius_m - x0) / res)))
    i1 = min(nx, int(math.ceil((c[0] + radius_m - x0) / res)) + 1)
    j0 = max(0, int(math.floor((c[1] - radius_m - y0) / res)))
    j1 = min(ny, int(math.ceil((c[1] + radius_m - y0) / res)) + 1)
    if i0 >= i1 or j0 >= j1:
        return np.zeros((0, 2)), np.zeros(0)
    window = np.asarray(grasp.scores[i0:i1, j0:j1])
    ii, jj = np.nonzero(window >= grasp.threshold)
    xy = np.column_stack([x0 + (ii + i0) * res, y0 + (jj + j0) * res])
    near = np.linalg.norm(xy - c[None, :2], axis=1) <= radius_m
    return xy[near], window[ii[near], jj[near]].astype(float)


def best_graspable_near(grasp: GraspCells, xy_m: np.ndarray, radius_m: float, avoid_m: float
                        ) -> tuple[np.ndarray, float] | None:
    """The graspable cell nearest ``xy_m`` within ``radius_m`` but farther than ``avoid_m`` from it (a
    foot's new hold after the old one crumbled: not the same rock face), best score first among the
    equally near; None when there is none."""
    xy, score = graspable_cells_within(grasp, xy_m, radius_m)
    d = np.linalg.norm(xy - np.asarray(xy_m, float)[None, :2], axis=1)
    ok = d > avoid_m
    if not ok.any():
        return None
    res = float(grasp.resolution_m)
    k = np.flatnonzero(ok)[np.lexsort((-score[ok], np.round(d[ok] / res)))[0]]
    return xy[k], float(score[k])


def _moved(feet_xy: np.ndarray, i: int, xy: np.ndarray) -> np.ndarray:
    """The feet with foot ``i`` at ``xy``."""
    f = np.array(feet_xy, dtype=float)
    f[i] = xy
    return f


def _with_choice(plan: StepPlan, choice: FootholdChoice) -> StepPlan:
    from dataclasses import replace

    return replace(plan, choice=choice)


@dataclass(frozen=True)
class GoalRoute:
    """A planned route (``--plan-only``): every step's plan until the goal is reached or a step fails."""

    plans: list[StepPlan] = field(default_factory=list)
    reached: bool = False
    reason: str = ""


def plan_route(navigator: Navigator, plan_with: Callable[..., StepPlan], start: StanceState,
               max_steps: int) -> GoalRoute:
    """Every step to the goal planned ahead, each from the last one's planned end (no walking): the route
    the walk would take if every step went as planned."""
    plans: list[StepPlan] = []
    stance = start
    for step in range(max_steps):
        try:
            plan = navigator.plan_step(plan_with, stance, step)
        except GoalReached as exc:
            return GoalRoute(plans, True, str(exc))
        except PlanningError as exc:
            return GoalRoute(plans, False, f"{type(exc).__name__}: {exc}")
        plans.append(plan)
        stance = plan.end
    st = navigator.status(stance.base_pos_m, stance.base_quat_xyzw)
    if st.reached:
        return GoalRoute(plans, True, f"goal reached: base {st.error_m * 1e3:.1f} mm from it")
    return GoalRoute(plans, False, f"step limit: {max_steps} steps, base {st.error_m * 1e3:.0f} mm from the goal")
