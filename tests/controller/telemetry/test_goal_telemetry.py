"""What Rerun shows of the goal-directed gait: the goals and the graspable cells on the terrain (static),
each step's candidates, target and chosen foothold coloured by its graspability, a log line of the choice,
and a route planned with ``--plan-only`` written to an .rrd (read back here with rerun's own reader)."""

from __future__ import annotations

import argparse
import pickle
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from tests.controller.telemetry.rrd import values

from controller.ground.graspability import GraspMap
from controller.ground.gripper import GripperGeometry
from controller.planning.navigation import FootholdChoice, Goal
from controller.planning.step import PlanFigures, StanceState, StepPlan, Trajectory
from controller.robot.describe import URDF_PATH
from controller.telemetry import SinkSpec, Telemetry
from controller.telemetry.logger import RerunLogger, Thresholds, choice_text
from controller.telemetry.ring import Event
from controller.telemetry.scene import MAX_GRASP_POINTS, SURFACE_LIFT_M, GraspCloud, grasp_cloud, score_colors
from controller.terrain import HeightMap

RES = 0.01
GOALS = (Goal(0.2, 0.0), Goal(0.3, 0.1, 90.0))


def sloped_terrain() -> HeightMap:
    """A plane rising 0.1 m per m along x, 1 m square at 1 cm: heights are easy to check."""
    n = 101
    x = -0.5 + np.arange(n) * RES
    return HeightMap(np.tile((0.1 * x)[:, None], (1, n)), RES, (-0.5, -0.5))


def small_map(terrain: HeightMap, n: int = 21, origin=(0.0, -0.1)) -> GraspMap:
    """n x n cells of 1 cm from ``origin``: graspable (>= 0.9) where i + j is even, one cell unknown."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    scores = np.where((i + j) % 2 == 0, 0.9 + 0.1 * i / (n - 1), 0.5).astype(np.float32)
    z = terrain.height(origin[0] + i * RES, origin[1] + j * RES)
    known = np.ones((n, n), dtype=bool)
    known[0, 0] = False
    return GraspMap(scores=scores, z_m=z, known=known, origin_m=origin, resolution_m=RES,
                    gripper=GripperGeometry(), threshold=0.9)


def a_choice(limb: str = "lf", score: float | None = 0.95) -> FootholdChoice:
    return FootholdChoice(limb=limb, foothold_xy_m=(0.1, 0.05), target_xy_m=(0.12, 0.06), gain_m=0.031, score=score,
                          candidates=7, tried=2, goal_index=1, rejected=("rh at [0.1, -0.1]: GIA margin 0.001 < 0.01",),
                          candidates_xy_m=((0.1, 0.05), (0.11, 0.04), (0.09, 0.06)))


def a_plan(terrain: HeightMap, limb: str = "lf", choice: FootholdChoice | None = None,
           x0: float = 0.0) -> StepPlan:
    """A step plan with short trajectories (the logger reads poses, the path, the plane, the choice)."""
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (5, 1))
    base = np.column_stack([np.linspace(x0, x0 + 0.02, 5), np.zeros(5), np.full(5, 0.1)])
    traj = Trajectory(0.01, np.zeros((5, 12)), np.zeros((5, 12)), base, quat)
    feet = np.array([[x0 + 0.14, 0.14, 0.0], [x0 - 0.14, 0.14, 0.0], [x0 - 0.14, -0.14, 0.0], [x0 + 0.14, -0.14, 0.0]])
    start = StanceState(base[0], quat[0], np.zeros(12), feet)
    end = StanceState(base[-1], quat[0], np.zeros(12), feet + [0.02, 0.0, 0.0])
    xy = np.array(choice.foothold_xy_m if choice else (x0 + 0.16, 0.14))
    foothold = np.array([xy[0], xy[1], float(terrain.height(*xy))])
    path = np.linspace(feet[0], foothold, 6) + [0.0, 0.0, 0.01]
    return StepPlan(limb, start, traj, traj, end, foothold, path, np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.0,
                    PlanFigures(0.1, 0.01, 0.02, 0.5), choice=choice)


def read(path: Path) -> tuple[dict[str, list], dict[str, list]]:
    """(static chunks, temporal chunks) per entity path."""
    static, temporal = defaultdict(list), defaultdict(list)
    for c in RrdReader(path).stream().to_chunks():
        (static if c.is_static else temporal)[str(c.entity_path)].append(c)
    return static, temporal


def by_tick(chunks, name: str, timeline: str = "tick") -> list:
    """The values of ``name`` in the order of ``timeline`` (chunks come back in any order), the rows
    without one (another archetype's row in the same chunk) left out."""
    out = []
    for c in chunks:
        b = c.to_record_batch()
        if name in b.schema.names:
            out.extend(zip(b.column(timeline).to_pylist(), b.column(name).to_pylist()))
    return [v for _, v in sorted(out, key=lambda tv: tv[0]) if v is not None]


def recording(path: Path):
    import rerun as rr

    rec = rr.RecordingStream("astroclimb-test", make_default=False, make_thread_default=False)
    rec.set_sinks(rr.FileSink(str(path)))
    return rec


def finish(rec) -> None:
    rec.flush(timeout_sec=10.0)
    rec.disconnect()


def a_logger(rec) -> RerunLogger:
    from controller.robot.describe import JOINT_ROLES, LIMBS

    names = tuple(f"{l}_{r}" for l in LIMBS for r in JOINT_ROLES)
    return RerunLogger(rec, names, LIMBS, Thresholds((1, 2, 3), (1, 2, 3), 0.9), URDF_PATH)


# ---------------------------------------------------------------------------------- geometry
def test_the_cloud_has_the_known_graspable_cells_on_the_map_s_surface_coloured_by_score():
    terrain = sloped_terrain()
    gm = small_map(terrain)
    cloud = grasp_cloud(gm)
    ok = (gm.scores >= 0.9) & gm.known
    assert cloud.stride == 1 and len(cloud.positions_m) == cloud.graspable_cells == ok.sum()
    i = np.rint((cloud.positions_m[:, 0] - gm.origin_m[0]) / RES).astype(int)
    j = np.rint((cloud.positions_m[:, 1] - gm.origin_m[1]) / RES).astype(int)
    assert ok[i, j].all() and not ((i == 0) & (j == 0)).any()  # the unknown cell is left out
    np.testing.assert_allclose(cloud.positions_m[:, 2], gm.z_m[i, j] + SURFACE_LIFT_M, atol=1e-6)
    np.testing.assert_allclose(cloud.scores, gm.scores[i, j])
    # amber at the threshold, green at 1, red below it
    c = score_colors(np.array([0.9, 1.0, 0.5]), 0.9)
    assert c[0].tolist() == [250, 200, 40] and c[1].tolist() == [40, 200, 90] and c[2].tolist() == [230, 60, 50]
    assert (cloud.colors_rgb == score_colors(cloud.scores, 0.9)).all()


def test_a_large_map_is_at_most_50k_points_each_its_block_s_best_cell_and_pickles_small():
    n = 640  # a 1.28 m map at 2 mm: 410k cells
    rng = np.random.default_rng(3)
    scores = rng.uniform(0.9, 1.0, (n, n)).astype(np.float32)
    gm = GraspMap(scores=scores, z_m=np.zeros((n, n)), known=np.ones((n, n), bool), origin_m=(-0.64, -0.64),
                  resolution_m=0.002, gripper=GripperGeometry(), threshold=0.9)
    cloud = grasp_cloud(gm)
    assert len(cloud.positions_m) <= MAX_GRASP_POINTS and cloud.stride == 3 and cloud.graspable_cells == n * n
    assert len(cloud.positions_m) == (-(-n // 3)) ** 2  # one per block: every block has graspable cells
    i = np.rint((cloud.positions_m[:, 0] + 0.64) / 0.002).astype(int)
    j = np.rint((cloud.positions_m[:, 1] + 0.64) / 0.002).astype(int)
    blocks = scores[: n - n % 3, : n - n % 3].reshape(n // 3, 3, n // 3, 3).max(axis=(1, 3))
    inner = (i < n - n % 3) & (j < n - n % 3)
    np.testing.assert_array_equal(cloud.scores[inner], blocks[i[inner] // 3, j[inner] // 3])
    assert cloud.radius_m == pytest.approx(0.003)
    assert len(pickle.dumps(cloud)) < 1_500_000
    # a block shows its best cell, wherever it is in the block
    sparse = np.zeros((n, n), np.float32)
    sparse[::1, ::2] = 0.95
    sparse[5, 7] = 0.99
    cloud2 = grasp_cloud(GraspMap(scores=sparse, z_m=np.zeros((n, n)), known=np.ones((n, n), bool),
                                  origin_m=(0.0, 0.0), resolution_m=0.002, gripper=GripperGeometry(), threshold=0.9))
    assert len(cloud2.positions_m) <= MAX_GRASP_POINTS
    best = np.isclose(cloud2.scores, 0.99)
    assert best.sum() == 1 and np.allclose(cloud2.positions_m[best][0, :2], [5 * 0.002, 7 * 0.002])


# ---------------------------------------------------------------------------------- the logger
@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A logger's static scene with two goals and a map, then a step with a choice and one without."""
    path = tmp_path_factory.mktemp("goal") / "logger.rrd"
    terrain = sloped_terrain()
    rec = recording(path)
    logger = a_logger(rec)
    logger.log_static(terrain, GOALS, small_map(terrain))
    logger.log_batch(np.empty((0, 100)), [Event(10, 0.1, "plan", a_plan(terrain, "lf", a_choice()))], 0)
    logger.log_batch(np.empty((0, 100)), [Event(20, 0.2, "plan", a_plan(terrain, "rh", None, x0=0.05))], 0)
    finish(rec)
    return terrain, read(path)


def test_the_static_scene_has_each_goal_on_the_terrain_the_last_highlighted_with_its_yaw(logged):
    terrain, (static, _) = logged
    for k, g in enumerate(GOALS):
        pos = values(static[f"/world/goal/{k}"], "Points3D:positions")
        assert len(pos) == 1 and len(pos[0]) == 1
        x, y, z = pos[0][0]
        assert (x, y) == pytest.approx((g.x_m, g.y_m)) and z == pytest.approx(float(terrain.height(x, y)) + SURFACE_LIFT_M)
        assert values(static[f"/world/goal/{k}/ring"], "LineStrips3D:strips")
    labels = [values(static[f"/world/goal/{k}"], "Points3D:labels")[0][0] for k in range(2)]
    assert labels == ["waypoint 0: (0.200, 0.000) m", "goal 1: (0.300, 0.100) m, yaw 90 deg"]
    radii = [values(static[f"/world/goal/{k}"], "Points3D:radii")[0][0] for k in range(2)]
    assert radii[1] > radii[0]  # the last goal stands out
    assert "/world/goal/0/yaw" not in static  # a goal without a yaw has no arrow
    (vec,), = values(static["/world/goal/1/yaw"], "Arrows3D:vectors")
    assert vec[0] == pytest.approx(0.0, abs=1e-9) and vec[1] > 0  # 90 degrees: along +y


def test_the_static_scene_has_the_graspable_cells_on_the_map_s_surface(logged):
    terrain, (static, _) = logged
    gm = small_map(terrain)
    pos = np.array(values(static["/world/graspability"], "Points3D:positions")[0])
    assert len(pos) == ((gm.scores >= 0.9) & gm.known).sum()
    np.testing.assert_allclose(pos[:, 2], terrain.height(pos[:, 0], pos[:, 1]) + SURFACE_LIFT_M, atol=1e-6)
    assert len(values(static["/world/graspability"], "Points3D:colors")[0]) == len(pos)


def test_a_step_s_choice_shows_its_candidates_target_and_foothold_by_graspability(logged):
    terrain, (_, temporal) = logged
    (cand,) = by_tick(temporal["/world/plan/candidates"], "Points3D:positions")
    cand = np.array(cand)
    np.testing.assert_allclose(cand[:, :2], a_choice().candidates_xy_m, atol=1e-6)
    np.testing.assert_allclose(cand[:, 2], terrain.height(cand[:, 0], cand[:, 1]) + SURFACE_LIFT_M, atol=1e-6)
    (target,), = by_tick(temporal["/world/plan/target"], "Points3D:positions")
    assert target[:2] == pytest.approx([0.12, 0.06]) and target[2] == pytest.approx(0.012 + SURFACE_LIFT_M)
    colors = by_tick(temporal["/world/plan/foothold"], "Points3D:colors")
    assert len(colors) == 2
    expected = score_colors(np.array([0.95]), 0.9)[0]
    rgba = colors[0][0]
    assert [(rgba >> s) & 0xFF for s in (24, 16, 8)] == expected.tolist()  # by its graspability
    # the next step has no choice: its candidates and target are cleared, not left from the last step
    assert len(by_tick(temporal["/world/plan/candidates"], "Clear:is_recursive")) == 1
    assert len(by_tick(temporal["/world/plan/target"], "Clear:is_recursive")) == 1


def test_the_plan_log_has_one_line_of_the_choice(logged):
    _, (_, temporal) = logged
    lines = [t[0] for t in by_tick(temporal["/log/plan"], "TextLog:text")]
    choice = [t for t in lines if t.startswith("choice")]
    assert choice == ["choice lf toward goal 1: gain 31.0 mm, graspability 0.95 (threshold 0.9), tried 2 of 7 "
                      "candidates, 1 rejected (first: rh at [0.1, -0.1]: GIA margin 0.001 < 0.01)"]
    assert len(lines) == 3  # two step plans and one choice
    assert "graspability anywhere" in choice_text(a_choice(score=None))


# ---------------------------------------------------------------------------------- the route
@pytest.fixture(scope="module")
def route_file(tmp_path_factory):
    from controller.telemetry.route import save_route_rrd

    path = tmp_path_factory.mktemp("route") / "route.rrd"
    terrain = sloped_terrain()
    plans = [a_plan(terrain, "lf", a_choice("lf")), a_plan(terrain, "rh", a_choice("rh", 0.92), x0=0.02)]
    status = save_route_rrd(path, terrain, GOALS, small_map(terrain), plans)
    return path, status, plans


def test_a_planned_route_is_written_to_an_rrd_rerun_reads_back(route_file):
    path, status, plans = route_file
    assert status.active and not status.warnings and path.stat().st_size > 0
    static, temporal = read(path)
    for e in ("/world/terrain", "/world/goal/0", "/world/goal/1", "/world/goal/1/yaw", "/world/graspability",
              "/world/route/footholds", "/world/route/swing_paths", "/world/route/base_path", "/world/route/start"):
        assert e in static, e
    assert values(static["/world/route/footholds"], "Points3D:labels")[0] == ["1 lf", "2 rh"]
    assert len(values(static["/world/route/swing_paths"], "LineStrips3D:strips")[0]) == 2
    (strip,), = values(static["/world/route/base_path"], "LineStrips3D:strips")
    strip = np.array(strip)
    assert strip[0] == pytest.approx(plans[0].start.base_pos_m) and strip[-1] == pytest.approx(plans[-1].end.base_pos_m)
    # each step on the step timeline: its candidates, target, foothold, the stance after it, its log line
    for e in ("/world/plan/candidates", "/world/plan/target", "/world/plan/foothold", "/world/plan/swing_path",
              "/world/route/feet", "/world/route/robot", "/log/plan"):
        assert sorted(values(temporal[e], "step")) == [1, 2], e  # one row a step
    lines = [t[0] for t in by_tick(temporal["/log/plan"], "TextLog:text", "step")]
    assert len(lines) == 2 and lines[0].startswith("step 1 lf: swing") and "choice lf toward goal 1" in lines[0]


def test_the_route_recording_has_its_own_layout():
    from controller.telemetry.blueprint import ROUTE_VIEW, route_blueprint

    assert route_blueprint() is not None and ROUTE_VIEW == "Planned route"


def test_route_to_rerun_saves_with_the_rerun_flags_and_refuses_serve_with_a_warning(tmp_path):
    from controller.cli.telemetry_args import add_rerun_args, route_to_rerun

    p = argparse.ArgumentParser()
    add_rerun_args(p)
    terrain = sloped_terrain()
    plans = [a_plan(terrain, "lf", a_choice())]
    said: list[str] = []
    path = tmp_path / "plan.rrd"
    warns = route_to_rerun(p.parse_args(["--rerun", "save", str(path)]), terrain=terrain, goals=GOALS, grasp=None,
                           plans=plans, announce=said.append)
    assert warns == [] and said == [f"rerun: recording to {path}"] and path.stat().st_size > 0
    static, _ = read(path)
    assert "/world/graspability" not in static and "/world/goal/1" in static  # no map: grasp anywhere
    warns = route_to_rerun(p.parse_args(["--rerun", "serve"]), terrain=terrain, goals=GOALS, grasp=None, plans=plans,
                           announce=said.append)
    assert len(warns) == 1 and "serve" in warns[0]
    assert route_to_rerun(p.parse_args([]), terrain=terrain, goals=GOALS, grasp=None, plans=plans) == []


# ---------------------------------------------------------------------------------- across the process boundary
def test_the_goals_and_the_map_s_cloud_are_the_first_event_to_the_telemetry_process(tmp_path):
    terrain = sloped_terrain()
    tel = Telemetry(SinkSpec("save", path=tmp_path / "x.rrd"), terrain=terrain, goals=GOALS,
                    grasp=small_map(terrain), announce=None)
    try:
        (e,) = tel.events.take_all()
        assert (e.kind, e.tick) == ("scene", -1)
        assert e.payload.goals == GOALS and isinstance(e.payload.grasp, GraspCloud)
        back = pickle.loads(pickle.dumps(e))
        assert back.payload.goals == GOALS and len(back.payload.grasp.positions_m) == len(e.payload.grasp.positions_m)
    finally:
        tel.close()
    plain = Telemetry(SinkSpec("save", path=tmp_path / "y.rrd"), terrain=terrain, announce=None)
    try:
        assert len(plain.events) == 0  # no goals, no map: nothing more than before
    finally:
        plain.close()


@pytest.mark.slow
def test_a_walk_s_telemetry_made_with_goals_and_a_map_records_them(tmp_path):
    """TelemetryMaker (what run_walk calls) with the new context keys, through the telemetry process."""
    from controller.cli.telemetry_args import TelemetryMaker, add_rerun_args
    from tests.waiting import HANG_GUARD_S

    p = argparse.ArgumentParser()
    add_rerun_args(p)
    path = tmp_path / "walk.rrd"
    terrain = sloped_terrain()
    maker = TelemetryMaker(p.parse_args(["--rerun", "save", str(path), "--rerun-linger", "0"]), None)
    tel = maker(controller=None, loop=None, terrain=terrain, goals=GOALS, grasp=small_map(terrain))
    assert tel is not None
    stats = tel.close(timeout_s=HANG_GUARD_S)
    assert stats.sink_active and not stats.warnings
    static, _ = read(path)
    for e in ("/world/terrain", "/world/goal/0", "/world/goal/1", "/world/goal/1/yaw", "/world/graspability"):
        assert e in static, e
