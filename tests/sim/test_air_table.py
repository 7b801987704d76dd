"""The air-table world (sim/air_table.py, ``[sim] world = "air_table"``): its config, its bars, the planar
constraint on the base, frictionless drift, the pinch rule, the IMU, the CLI's refusal of terrain flags.

Until the two-arm robot lands these use HubRobo's URDF: its limbs are spine grippers, or marked "pinch" in
the limb table (``LimbSpec(..., gripper="pinch")``) where the pinch rule is exercised in the world."""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np
import pybullet as p
import pytest

from controller.backend import Command, GripperCommand, GripperState
from controller.config import CONFIG_DIR, AirTableConfig, config_from_table, load_config
from controller.errors import ConfigError
from controller.robot.describe import HUBROBO_LIMBS
from sim.air_table import AirTable, PinchVerdict, angle_about_y, approach_angle_deg, pinch_verdict, twist_about_y
from sim.world import SimError, World, WorldParams

FOOT_X_M = 0.15  # HubRobo's stance with its feet on bars 0.10 m apart (2 x 0.15 = 3 spacings)
ON_BARS = AirTable(bars_x_m=AirTableConfig().bars_x_m(FOOT_X_M))
FLOAT = WorldParams(gravity_m_s2=(0.0, 0.0, 0.0), gripper_close_s=0.02, gripper_open_s=0.02)
PINCH = tuple(dataclasses.replace(limb, gripper="pinch") for limb in HUBROBO_LIMBS)
AIR_TABLE = {"sim": {"world": "air_table", "gravity_m_s2": [0.0, 0.0, 0.0]}, "stance": {"foot_x_m": FOOT_X_M}}


def _table_world(table: AirTable = ON_BARS, params: WorldParams = FLOAT, **kw) -> World:
    return World(table.height_map(0.01), params, foot_x_m=FOOT_X_M, air_table=table, **kw)


def _lift(world: World, dz_m: float = 0.05) -> None:
    """Put the robot dz_m above the table in its spawn posture, at rest: nothing touches it."""
    s = world.spawn
    world._set_robot_state(np.asarray(s.base_pos_m) + [0.0, 0.0, dz_m], np.asarray(s.base_quat_xyzw),
                           np.asarray(s.joint_pos_rad))


def _base(world: World):
    pos, q = p.getBasePositionAndOrientation(world._robot, physicsClientId=world._cid)
    v, w = p.getBaseVelocity(world._robot, physicsClientId=world._cid)
    return np.array(pos), np.array(q), np.array(v), np.array(w)


# ---------------------------------------------------------------------------------------------- config
def test_the_defaults_are_the_asteroid_and_the_papers_table():
    cfg = config_from_table({})
    assert cfg.sim.world == "asteroid"
    a = cfg.sim.air_table
    assert (a.bar_spacing_m, a.bar_diameter_m, a.bar_count, a.table_length_m, a.capture_m, a.capture_angle_deg) == \
        (0.10, 0.02, 9, 1.2, 0.01, 60.0)


@pytest.mark.parametrize("name", sorted(f.name for f in CONFIG_DIR.glob("*.toml")))
def test_every_shipped_config_loads_the_air_tables_on_the_table_the_rest_on_the_asteroid(name):
    assert load_config(CONFIG_DIR / name).sim.world == ("air_table" if name.startswith("zerog") else "asteroid")


def test_the_bars_stand_under_the_stances_feet_every_spacing_on_the_table():
    cfg = config_from_table(AIR_TABLE)
    bars = cfg.sim.air_table.bars_x_m(FOOT_X_M)
    assert len(bars) == 9 and FOOT_X_M in bars and -FOOT_X_M in bars
    assert np.allclose(np.diff(bars), 0.10)
    assert max(abs(b) for b in bars) + 0.01 <= 0.6
    assert config_from_table({**AIR_TABLE, "stance": {"foot_x_m": 0.2}}).sim.air_table.bars_x_m(0.2) == \
        (-0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.4)


@pytest.mark.parametrize("table, words", [
    ({"sim": {"world": "air_table"}}, ["stance.foot_x_m", "sim.air_table.bar_spacing_m", "2.800 spacings"]),
    ({**AIR_TABLE, "sim": {"world": "air_table", "air_table": {"bar_count": 30}}}, ["sim.air_table.bar_count", "the 12 bars a 1.2 m table carries"]),
    ({**AIR_TABLE, "sim": {"world": "air_table", "air_table": {"bar_count": 2}}}, ["bar_count", "x = -0.15 m"]),
    ({**AIR_TABLE, "sim": {"world": "air_table", "air_table": {"capture_m": 0.06}}}, ["sim.air_table.capture_m"]),
    ({**AIR_TABLE, "sim": {"world": "air_table", "air_table": {"bar_diameter_m": 0.1}}}, ["bar_diameter_m"]),
    ({**AIR_TABLE, "sim": {"world": "air_table", "terrain": {"rocks_per_m2": 5.0}}},
     ["sim.terrain.rocks_per_m2", "do not apply to the air table"]),
    ({"sim": {"world": "mars"}}, ["sim.world", "'air_table'"]),
    ({"sim": {"air_table": {"capture_angle_deg": 120}}}, ["sim.air_table.capture_angle_deg", "deg"]),
])
def test_a_table_its_stance_cannot_stand_on_is_one_error_naming_the_keys(table, words):
    with pytest.raises(ConfigError) as exc:
        config_from_table(table)
    for w in words:
        assert w in str(exc.value)


def test_the_asteroid_ignores_the_table_keys():
    """Off the table, a stance whose feet would miss the bars loads as before."""
    assert config_from_table({"sim": {"air_table": {"bar_spacing_m": 0.07}}}).stance.foot_x_m == 0.14


# ---------------------------------------------------------------------------------------------- the rule
def test_a_pinch_on_the_bar_and_square_holds():
    v = pinch_verdict(ON_BARS, (0.15, 0.14, 0.0), (0.0, 0.0, -1.0))
    assert v == PinchVerdict(True, 0.15, 0.0, 0.0, "")


def test_a_pinch_15_mm_off_the_bar_closes_on_nothing_and_says_so():
    v = pinch_verdict(ON_BARS, (0.15 + 0.015, 0.0, 0.0), (0.0, 0.0, -1.0))
    assert not v.holds and v.bar_x_m == 0.15 and v.off_m == pytest.approx(0.015)
    assert v.reason.startswith("off the bar by 15.0 mm")


def test_a_pinch_turned_70_deg_closes_on_nothing_and_says_so():
    """The posts are round: jaws close round one from any approach within 60 deg of square, not beyond."""
    a = math.radians(70.0)
    v = pinch_verdict(ON_BARS, (-0.15, 0.0, 0.0), (math.sin(a), 0.0, -math.cos(a)))
    assert not v.holds and v.turned_deg == pytest.approx(70.0)
    assert v.reason.startswith("jaws turned 70.0 deg")
    a = math.radians(50.0)  # a two-joint arm's gripper over a foothold under its hip
    assert pinch_verdict(ON_BARS, (-0.15, 0.0, 0.0), (math.sin(a), 0.0, -math.cos(a))).holds


def test_the_capture_is_its_edges_inclusive_and_the_angle_any_way_from_minus_z():
    assert pinch_verdict(ON_BARS, (0.15 + 0.0099, 0.0, 0.0), (0.0, 0.0, -1.0)).holds
    a = math.radians(59.9)
    assert pinch_verdict(ON_BARS, (0.15, 0.0, 0.0), (0.0, math.sin(a), -math.cos(a))).holds
    assert approach_angle_deg((0.0, 0.0, 2.0)) == pytest.approx(180.0)
    with pytest.raises(SimError):
        approach_angle_deg((0.0, 0.0, 0.0))


def test_a_table_needs_its_bars_on_it():
    with pytest.raises(SimError):
        AirTable(bars_x_m=(0.1, 0.0))
    with pytest.raises(SimError):
        AirTable(bars_x_m=(0.0, 0.7))


def test_the_twist_about_y_keeps_a_pitch_and_drops_a_roll_and_a_yaw():
    pitch = (0.0, math.sin(0.2), 0.0, math.cos(0.2))
    assert twist_about_y(pitch) == pytest.approx(pitch)
    roll_yaw = p.getQuaternionFromEuler((0.3, 0.4, -0.2))
    t = twist_about_y(roll_yaw)
    assert t[0] == t[2] == 0.0 and math.hypot(t[1], t[3]) == pytest.approx(1.0)


@pytest.mark.parametrize("half_turn_about_z", [False, True], ids=["front arm's frame", "rear arm's frame"])
@pytest.mark.parametrize("theta_rad", [-2.5, -0.3, 0.0, 0.4, 1.9])
def test_a_turn_about_the_worlds_y_adds_itself_to_a_planar_frames_heading(half_turn_about_z, theta_rad):
    """The heading a pinch's clamp holds is of the frame's x axis in the table's plane (read here from
    scipy's rotation matrix), and its rate is the frame's angular velocity about +y. The rear arm's frames
    are the front's turned half a turn about z (their y axis is -y): the rotation's twist about y,
    2 atan2(q_y, q_w), is 0 for every one of them, and the clamp built on it pumped energy into the robot."""
    from scipy.spatial.transform import Rotation

    base = Rotation.from_rotvec([0.0, theta_rad, 0.0])
    if half_turn_about_z:
        base = Rotation.from_rotvec([0.0, 0.0, math.pi]) * base
    x_axis = base.as_matrix()[:, 0]
    assert angle_about_y(tuple(base.as_quat())) == pytest.approx(math.atan2(-x_axis[2], x_axis[0]), abs=1e-12)
    for delta in (1e-4, 0.3, -0.7):
        turned = Rotation.from_rotvec([0.0, delta, 0.0]) * base
        change = angle_about_y(tuple(turned.as_quat())) - angle_about_y(tuple(base.as_quat()))
        assert math.remainder(change - delta, 2.0 * math.pi) == pytest.approx(0.0, abs=1e-12)


# ---------------------------------------------------------------------------------------------- the world
def test_the_terrain_is_a_flat_table_at_z_0():
    hm = ON_BARS.height_map(0.005)
    assert hm.extent_m == pytest.approx((-0.6, 0.6, -0.6, 0.6))
    assert float(np.abs(hm.z_m).max()) == 0.0


def test_the_base_stays_in_its_plane_under_out_of_plane_pushes_and_moves_in_it():
    with _table_world(grasped=False) as w:
        _lift(w)
        pos0, q0, _, _ = _base(w)
        for _ in range(500):  # a push along y and torques about x and z, and an in-plane push along x
            p.applyExternalForce(w._robot, -1, (0.5, 2.0, 0.0), pos0.tolist(), p.WORLD_FRAME, physicsClientId=w._cid)
            p.applyExternalTorque(w._robot, -1, (0.05, 0.0, 0.05), p.WORLD_FRAME, physicsClientId=w._cid)
            w.step(1)
        pos, q, v, om = _base(w)
        assert pos[1] == pos0[1]
        assert v[1] == 0.0 and om[0] == 0.0 and om[2] == 0.0
        assert pos[0] - pos0[0] > 0.01 and v[0] > 0.05  # in the plane it went where it was pushed
        R = np.array(w.base_rotation())  # the base link's rotation: about y only
        assert R[1] == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)
        assert R[:, 1] == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)


def test_in_plane_motion_is_frictionless_the_base_keeps_its_momentum_for_a_second():
    with _table_world(grasped=False) as w:
        _lift(w)
        pos0, _, _, _ = _base(w)
        v0 = np.array([0.05, 0.0, 0.03])
        p.resetBaseVelocity(w._robot, v0.tolist(), [0.0, 0.0, 0.0], physicsClientId=w._cid)
        w.forget_state()
        w.step(1000)
        pos, _, v, om = _base(w)
        assert v == pytest.approx(v0, abs=1e-9)
        assert pos - pos0 == pytest.approx(v0 * 1.0, abs=1e-6)
        assert np.abs(om).max() < 1e-9


def test_the_imu_reads_the_in_plane_accelerations():
    """The sim's base IMU, unchanged: its accelerometer reads the base's in-plane accelerations (the change of
    the constrained velocity over each period, in the base frame) and nothing along the table's normal."""
    from sim.backend import SimBackend

    with _table_world(grasped=False) as w:
        _lift(w)
        backend = SimBackend(w)
        period = 0.002
        backend.open(period)
        force = np.array([0.1, 0.3, 0.0])  # a push at the two front palms: x in the plane, y out of it
        w.set_test_force(0, force)
        w.set_test_force(3, force)
        q = np.asarray(w.spawn.joint_pos_rad)
        along_x = []
        for _ in range(100):
            v0 = w.base_twist()[0]
            backend.write(Command(joint_pos_rad=q))
            imu = backend.read().imu.linear_acc_m_s2
            expected = w.base_rotation().T @ ((w.base_twist()[0] - v0) / period)
            assert imu == pytest.approx(expected, abs=1e-9)
            assert imu[1] == pytest.approx(0.0, abs=1e-12)  # the table carries the push along y
            along_x.append(imu[0])
        # the whole robot's 2 F / m, less what the push's pitch about y takes (it pushes below the base)
        assert np.mean(along_x) == pytest.approx(2 * force[0] / w.mass_kg, rel=0.25)


def _close_all(w: World) -> None:
    for i in range(w.n_limbs):
        w.command_gripper(i, GripperCommand.CLOSE)
    w.step(40)


def test_in_the_world_a_pinch_on_its_bar_holds_the_full_force():
    with _table_world(params=dataclasses.replace(FLOAT, limbs=PINCH), grasped=False) as w:
        _close_all(w)
        assert w.gripper_states == (GripperState.HOLDING,) * 4
        assert w.hold_limits_n == [FLOAT.holding_force_n] * 4 and w.pinch_misses == []
        assert w.approach_world(0) @ [0.0, 0.0, -1.0] > math.cos(math.radians(15.0))


def test_in_the_world_a_pinch_off_its_bar_or_turned_closes_empty_and_the_record_says_why():
    off = AirTable(bars_x_m=tuple(x + 0.015 for x in ON_BARS.bars_x_m))
    with _table_world(off, params=dataclasses.replace(FLOAT, limbs=PINCH), grasped=False) as w:
        _close_all(w)
        assert w.gripper_states == (GripperState.EMPTY,) * 4 and w.holding_count == 0
        assert w.hold_limits_n == [0.0] * 4
        assert [m.limb for m in w.pinch_misses] == list(w.limbs)
        assert all(m.reason.startswith("off the bar by 15.0 mm") for m in w.pinch_misses)
        assert w.pinch_misses[0].t_s == pytest.approx(0.02, abs=2e-3) and w.detachments == []
    strict = dataclasses.replace(ON_BARS, capture_angle_deg=1.0)  # HubRobo's tibias stand 2 deg off -z
    with _table_world(strict, params=dataclasses.replace(FLOAT, limbs=PINCH), grasped=False) as w:
        _close_all(w)
        assert w.gripper_states == (GripperState.EMPTY,) * 4
        assert all(m.reason.startswith("jaws turned 2.0 deg") for m in w.pinch_misses)


def test_a_spine_gripper_on_the_table_holds_wherever_it_touches():
    off = AirTable(bars_x_m=tuple(x + 0.015 for x in ON_BARS.bars_x_m))
    with _table_world(off, grasped=False) as w:
        _close_all(w)
        assert w.gripper_states == (GripperState.HOLDING,) * 4 and w.pinch_misses == []


def test_a_pinch_spawned_off_the_bars_is_set_down_on_them_nearby_with_a_note():
    off = AirTable(bars_x_m=tuple(x + 0.015 for x in ON_BARS.bars_x_m))
    with _table_world(off, params=dataclasses.replace(FLOAT, limbs=PINCH)) as w:
        assert w.holding_count == 4
        assert "pinch closes on no bar at spawn: off the bar by 15.0 mm" in w.spawn.search_note
        feet_x = w.feet_world_m()[:, 0]
        assert all(abs(x - off.nearest_bar_m(x)) <= off.capture_m for x in feet_x)


def test_a_spawn_yaw_would_leave_the_plane():
    with pytest.raises(SimError, match="turns about y only"):
        _table_world(spawn_yaw_rad=0.1)


# ---------------------------------------------------------------------------------------------- composition, CLI
def test_the_config_builds_the_table_world_with_its_bars_and_summary():
    from controller.cli.sim_setup import air_table_of, build_sim, world_summary

    cfg = config_from_table(AIR_TABLE)
    assert air_table_of(config_from_table({})) is None
    assert world_summary(config_from_table({})) == {"world": "asteroid"}
    assert world_summary(cfg) == {"world": "air_table", "bars_x_m": list(ON_BARS.bars_x_m)}
    setup = build_sim(cfg)
    try:
        assert setup.world.air_table == ON_BARS
        assert float(np.abs(setup.terrain.z_m).max()) == 0.0
        assert setup.truth.pinch_misses == []
        setup.world.step(100)
        assert _base(setup.world)[0][1] == setup.world._planar.__self__.plane_y_m
    finally:
        setup.world.close()


def _sim_args(*argv: str) -> argparse.Namespace:
    from controller.cli.sim_cmd import add_sim_args

    parser = argparse.ArgumentParser()
    add_sim_args(parser)
    return parser.parse_args(list(argv))


@pytest.mark.parametrize("argv, named", [(["--hurst", "0.3"], "--hurst 0.3"), (["--terrain-seed", "4"], "--terrain-seed 4"),
                                         (["--sigma", "0.01", "--hurst", "0.5"], "--sigma 0.01, --hurst 0.5"),
                                         (["--terrain", "scan.pcd"], "--terrain scan.pcd")])
def test_the_terrain_flags_are_refused_on_the_table_in_one_line(argv, named):
    from controller.cli.terrain_args import check_world_args, walk_ground

    cfg = config_from_table(AIR_TABLE)
    args = _sim_args(*argv)
    with pytest.raises(ConfigError) as exc:
        check_world_args(cfg, args)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(named) and "do not apply to the air table: it has no terrain but its bars" in msg
    with pytest.raises(ConfigError):  # and every walk refuses a flag that is not the config's own value
        walk_ground(cfg, args)
    check_world_args(config_from_table({}), args)  # the asteroid takes them


@pytest.mark.parametrize("command, argv, named", [
    ("compare", ["--seeds", "1,2"], "--seeds 1,2"), ("compare", ["--sigma", "0.01"], "--sigma 0.01"),
    ("campaign", ["--hurst", "0.5,0.3"], "--hurst 0.5,0.3"), ("campaign", ["--seeds", "1-3"], "--seeds 1-3")])
def test_a_grid_of_walks_on_the_table_refuses_a_terrain_axis_before_any_walk(tmp_path, capsys, command, argv, named):
    """compare and campaign: one line naming the flags and nothing written, rather than every walk refused in
    turn after the grid has started."""
    from controller.cli import main

    out = tmp_path / "out"
    assert main([command, "--config", str(CONFIG_DIR / "zerog_arms.toml"), "--cycles", "1", "--out", str(out),
                 "--quiet", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith(f"{named}: the terrain's flags do not apply to the air table: it has no terrain but its bars "
                        "([sim] world = \"air_table\")") and "\n" not in err
    assert not out.exists()


def test_a_walk_of_a_campaign_given_the_configs_own_terrain_values_stands_on_the_table():
    from controller.cli.terrain_args import walk_ground

    cfg = config_from_table(AIR_TABLE)
    t = cfg.sim.terrain
    ground = walk_ground(cfg, _sim_args("--terrain-seed", str(t.seed), "--sigma", repr(t.sigma_m), "--hurst", repr(t.hurst)))
    assert ground.info["source"] == "air_table" and ground.info["extent_m"] == pytest.approx([-0.6, 0.6, -0.6, 0.6])


def _gripper_turn_after_a_pitch_command(table: AirTable) -> tuple[float, float]:
    """HubRobo marked "pinch", standing on lf alone, its lf pitch servo told 0.05 rad more: how far lf's
    gripper and the base turn about y (rad) in 0.5 s."""
    with _table_world(table, params=dataclasses.replace(FLOAT, limbs=PINCH, holding_force_n=10.0)) as w:
        for i in range(1, 4):
            w.command_gripper(i, GripperCommand.OPEN)
        w.step(40)
        q = np.array(w.spawn.joint_pos_rad)
        link = w._foot_ids[0]

        def angles() -> tuple[float, float]:
            g = p.getLinkState(w._robot, link, computeForwardKinematics=1, physicsClientId=w._cid)[5]
            return 2.0 * math.atan2(g[1], g[3]), 2.0 * math.atan2(_base(w)[1][1], _base(w)[1][3])

        g0, b0 = angles()
        q[1] += 0.05
        w.set_servos(q)
        w.step(500)
        g1, b1 = angles()
        assert w.gripper_states[0] is GripperState.HOLDING
        return abs(g1 - g0), abs(b1 - b0)


def test_a_pinch_holds_its_turn_about_the_post_up_to_its_jaws_friction_and_slips_beyond():
    """A robot on one pinch does not pivot about it: the clamp keeps the gripper's angle about the post, so a
    servo's turn turns the base instead; with no friction torque the gripper turns round the post freely."""
    gripper, base = _gripper_turn_after_a_pitch_command(ON_BARS)
    assert gripper < 0.005 and base > 2 * gripper  # held: the base turned (by the command about y), the jaws < 0.3 deg
    slack = dataclasses.replace(ON_BARS, pinch_torque_nm=0.0)
    gripper_free, _ = _gripper_turn_after_a_pitch_command(slack)
    assert gripper_free > 4 * gripper  # slipping at every step: the post no longer holds the gripper's angle (6x here)
