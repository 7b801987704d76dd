"""The pybullet world against independent references: the height map, Pinocchio, Newton's third law."""

import numpy as np
import pybullet as p
import pytest

from controller.backend import GripperCommand, GripperState
from controller.robot.model import RobotModel
from controller.terrain import HeightMap
from sim.fractal import fractal_heightmap
from sim.world import SimError, World, WorldParams

ONE_G = (0.0, 0.0, -9.81)


@pytest.fixture(scope="module")
def standing(small_terrain):
    """A world left untouched: robot in its spawn stance, four grippers holding, 1e-6 g."""
    w = World(small_terrain)
    yield w
    w.close()


def _triangle_heights(hm: HeightMap, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(N, 2) heights of the two ways to split each grid cell into triangles (along either diagonal)."""
    fx, fy = (x - hm.origin_m[0]) / hm.resolution_m, (y - hm.origin_m[1]) / hm.resolution_m
    ix, iy = np.floor(fx).astype(int), np.floor(fy).astype(int)
    tx, ty = fx - ix, fy - iy
    z = hm.z_m
    z00, z10, z01, z11 = z[ix, iy], z[ix + 1, iy], z[ix, iy + 1], z[ix + 1, iy + 1]
    main = np.where(tx > ty, z00 + tx * (z10 - z00) + ty * (z11 - z10), z00 + ty * (z01 - z00) + tx * (z11 - z01))
    anti = np.where(tx + ty < 1, z00 + tx * (z10 - z00) + ty * (z01 - z00),
                    z11 + (1 - tx) * (z01 - z11) + (1 - ty) * (z10 - z11))
    return np.stack([main, anti], axis=1)


def test_heightfield_in_pybullet_agrees_with_height_map_queries_to_a_fraction_of_the_grid(standing):
    hm = standing.terrain
    x0, x1, y0, y1 = hm.extent_m
    rng = np.random.default_rng(0)
    pts = rng.uniform([x0 + 0.01, y0 + 0.01], [x1 - 0.01, y1 - 0.01], size=(300, 2))
    hits = p.rayTestBatch([[x, y, 1.0] for x, y in pts], [[x, y, -1.0] for x, y in pts],
                          physicsClientId=standing.client_id)
    # rays may hit the robot: keep those that hit the terrain body (the robot covers a small part)
    z_bullet = np.array([h[3][2] if h[0] == standing._terrain_id else np.nan for h in hits])
    keep = np.isfinite(z_bullet)
    assert keep.sum() > 250
    x, y, zb = pts[keep, 0], pts[keep, 1], z_bullet[keep]
    err = np.abs(zb - hm.height(x, y))
    # the map is bilinear, Bullet splits each cell into two triangles: close, not equal
    assert err.max() < 0.25 * hm.resolution_m
    assert np.median(err) < 0.05 * hm.resolution_m
    # and exactly (to float32) one of the two triangulations of the same grid
    tri = np.abs(_triangle_heights(hm, x, y) - zb[:, None]).min(axis=1)
    assert tri.max() < 1e-6


def test_heightfield_grid_nodes_match_exactly_and_x_is_the_first_index():
    z = np.zeros((40, 30))
    z[30, 5] = 0.02  # a single spike at x index 30, y index 5
    hm = HeightMap(z, 0.01, (0.1, -0.3))
    w = World(HeightMap.flat(0.6, 0.01), grasped=False)  # any world, to get a physics client
    try:
        tid = w._add_heightfield(hm)
        x, y = 0.1 + 30 * 0.01, -0.3 + 5 * 0.01
        hit = p.rayTest([x, y, 1.0], [x, y, -1.0], physicsClientId=w.client_id)[0]
        assert hit[0] == tid and hit[3][2] == pytest.approx(0.02, abs=1e-6)
    finally:
        w.close()


def test_spawn_is_the_nominal_stance_with_every_palm_resting_on_the_ground(standing):
    sp = standing.spawn
    gaps = standing._foot_gaps(probe_m=0.05)
    assert np.all(gaps >= 0.0) and np.all(gaps < 1e-4)  # on the ground, not inside it
    assert np.allclose(sp.feet_world_m[:, :2] - sp.base_pos_m[:2],
                       [[0.14, 0.14], [-0.14, 0.14], [-0.14, -0.14], [0.14, -0.14]], atol=1e-6)
    assert standing.gripper_states == (GripperState.HOLDING,) * 4
    assert sp.grasped


def test_spawn_pose_and_joints_put_pinocchios_feet_where_pybullets_feet_are(standing, model: RobotModel):
    sp = standing.spawn
    q = model.configuration(sp.joint_pos_rad, sp.base_pos_m, sp.base_quat_xyzw)
    assert np.allclose(model.feet_in_world(q), sp.feet_world_m, atol=1e-6)
    pos, quat = standing.base_pose()
    assert np.allclose(pos, sp.base_pos_m, atol=1e-6) and np.allclose(np.abs(quat @ sp.base_quat_xyzw), 1.0)
    assert standing.mass_kg == pytest.approx(model.total_mass_kg)


def test_spawn_with_yaw_and_away_from_the_origin_keeps_the_stance(small_terrain, model):
    w = World(small_terrain, spawn_xy_m=(0.03, -0.02), spawn_yaw_rad=0.5)
    try:
        sp = w.spawn
        q = model.configuration(sp.joint_pos_rad, sp.base_pos_m, sp.base_quat_xyzw)
        assert np.allclose(model.feet_in_world(q), w.feet_world_m(), atol=1e-6)
        c, s = np.cos(0.5), np.sin(0.5)
        lf = sp.base_pos_m[:2] + np.array([[c, -s], [s, c]]) @ [0.14, 0.14]
        assert np.allclose(sp.feet_world_m[0, :2], lf, atol=1e-6)
    finally:
        w.close()


@pytest.mark.slow
def test_robot_standing_with_four_grippers_at_asteroid_gravity_stays_put_for_60_s(small_terrain):
    w = World(small_terrain)
    try:
        pos0, _ = w.base_pose()
        feet0 = w.feet_world_m()
        peaks = []
        for _ in range(60):
            w.step(1000)
            peaks.append(w.take_hold_peak_n().max())
        pos1, _ = w.base_pose()
        assert w.t_s == pytest.approx(60.0)
        assert np.linalg.norm(pos1 - pos0) < 1e-4
        assert np.abs(w.feet_world_m() - feet0).max() < 1e-4
        assert w.attached.all() and not w.detachments
        assert max(peaks) < 0.01  # resting, not fighting the ground
    finally:
        w.close()


def test_a_kick_rings_down_instead_of_growing(small_terrain):
    """The hold spring next to the PD servos at a 1 ms step: the failure mode to rule out is growth."""
    w = World(small_terrain)
    try:
        p.resetBaseVelocity(w._robot, [0.002, 0.0, 0.002], [0.0, 0.0, 0.03], physicsClientId=w.client_id)
        w.step(200)
        first = w.take_hold_peak_n().max()
        w.step(1800)
        w.take_hold_peak_n()
        w.step(1000)
        late = w.take_hold_peak_n().max()
        assert 0.05 < first < 0.9 and not w.detachments
        assert late < 0.05 * first
    finally:
        w.close()


def _pull(world: World, limb: int, force_n: np.ndarray, seconds: float) -> None:
    world.set_test_force(limb, force_n)
    world.step(int(round(seconds / world.dt_s)))


def test_a_foot_pulled_off_harder_than_the_holding_force_detaches_with_the_event_recorded(small_terrain):
    w = World(small_terrain)
    try:
        n = small_terrain.normal(*w.spawn.feet_world_m[0, :2])
        for k in range(1, 301):  # ramp the pull along the outward normal at 0.5 N/s
            _pull(w, 0, 0.005 * k * n, 0.01)
            if w.detachments:
                break
        w.set_test_force(0, np.zeros(3))
        assert [e.limb for e in w.detachments] == ["lf"]
        ev = w.detachments[0]
        assert ev.magnitude_n > 0.9 and ev.normal_n < 0.0
        assert ev.magnitude_n < 1.2  # let go as soon as it crossed the limit (the pull ramps slowly)
        assert 0.0 < ev.t_s <= w.t_s
        assert w.gripper_states[0] is GripperState.EMPTY and w.gripper_states[1:] == (GripperState.HOLDING,) * 3
        assert np.all(w.hold_force_n[0] == 0.0)
        w.step(500)  # stays released: no new grasp without opening and closing
        assert w.gripper_states[0] is GripperState.EMPTY and len(w.detachments) == 1
    finally:
        w.close()


def test_a_foot_pulled_below_the_holding_force_or_pushed_into_the_ground_stays(small_terrain):
    w = World(small_terrain)
    try:
        n = small_terrain.normal(*w.spawn.feet_world_m[2, :2])
        _pull(w, 2, 0.7 * n, 2.0)
        assert not w.detachments and w.attached.all()
        held = w.hold_force_n[2]
        assert 0.5 < np.linalg.norm(held) < 0.9 and held @ n < 0  # the grasp carries most of the pull
        _pull(w, 2, -2.0 * n, 1.0)  # pushing into the ground never pulls the grasp off
        assert not w.detachments and w.attached.all()
    finally:
        w.close()


def test_at_one_g_the_weight_shows_up_as_upward_contact_force_on_the_feet():
    flat = HeightMap.flat(0.6, 0.01)
    w = World(flat, WorldParams(gravity_m_s2=ONE_G), grasped=False)
    try:
        w.step(1500)
        feet, other = w.contact_forces_n()
        weight = w.mass_kg * 9.81
        assert feet[:, 2].sum() == pytest.approx(weight, rel=0.03)
        assert np.all(feet[:, 2] > 0.15 * weight)  # every foot carries part of it, pushed up
        assert np.linalg.norm(other) == 0.0  # the base does not touch
        assert np.abs(feet[:, :2].sum(axis=0)).max() < 0.03 * weight
        _, qd, tau = w.joint_state()
        assert np.abs(qd).max() < 1e-3 and np.abs(tau).max() > 0.05  # the servos hold the weight
    finally:
        w.close()


def test_at_one_g_with_grippers_holding_ground_and_holds_together_carry_the_weight():
    w = World(HeightMap.flat(0.6, 0.01), WorldParams(gravity_m_s2=ONE_G, holding_force_n=100.0))
    try:
        w.step(1500)
        feet, _ = w.contact_forces_n()
        total = feet.sum(axis=0) + w.hold_force_n.sum(axis=0)
        assert total[2] == pytest.approx(w.mass_kg * 9.81, rel=0.03)
        assert np.all(w.hold_force_n[:, 2] > 0.0)  # the sagging feet are held up by their springs
    finally:
        w.close()


def _move_smoothly(world: World, q_from: np.ndarray, q_to: np.ndarray, seconds: float) -> None:
    """Servo setpoints along a cosine ramp (a step in the setpoint would kick the grasps off)."""
    n = int(round(seconds / 0.01))
    for k in range(1, n + 1):
        s = 0.5 - 0.5 * np.cos(np.pi * k / n)
        world.set_servos(q_from + s * (q_to - q_from))
        world.step(10)


def test_opening_releases_and_closing_in_the_air_grasps_nothing(small_terrain, model):
    prm = WorldParams(gripper_close_s=0.1, gripper_open_s=0.1)
    w = World(small_terrain, prm)
    try:
        w.command_gripper(0, GripperCommand.OPEN)
        assert w.gripper_states[0] is GripperState.OPENING and not w.attached[0]
        w.step(99)
        assert w.gripper_states[0] is GripperState.OPENING
        w.step(2)
        assert w.gripper_states[0] is GripperState.OPEN
        # lift the lf foot 3 cm with its servos (the other three hold the robot)
        sp = w.spawn
        lifted = model.feet_in_base(sp.joint_pos_rad)
        lifted[0, 2] += 0.03
        q_up = model.ik(lifted)
        _move_smoothly(w, sp.joint_pos_rad, q_up, 1.0)
        assert w.feet_world_m()[0, 2] > sp.feet_world_m[0, 2] + 0.025
        w.command_gripper(0, GripperCommand.CLOSE)
        assert w.gripper_states[0] is GripperState.CLOSING
        w.step(101)
        assert w.gripper_states[0] is GripperState.EMPTY and not w.attached[0]
        # back down, open, close on the ground: holding again
        _move_smoothly(w, q_up, sp.joint_pos_rad, 1.0)
        w.step(200)
        w.command_gripper(0, GripperCommand.OPEN)
        w.step(101)
        w.command_gripper(0, GripperCommand.CLOSE)
        w.step(101)
        assert w.gripper_states[0] is GripperState.HOLDING and w.attached.all()
        assert not w.detachments
    finally:
        w.close()


def test_a_setpoint_jump_kicks_the_grasps_off(small_terrain, model):
    """The paper's baseline failure mode, from servo dynamics alone: torque peaks when setpoints jump."""
    w = World(small_terrain)
    try:
        lifted = model.feet_in_base(w.spawn.joint_pos_rad)
        lifted[0, 2] += 0.03
        w.command_gripper(0, GripperCommand.OPEN)
        w.set_servos(model.ik(lifted))
        w.step(300)
        assert len(w.detachments) >= 1 and all(e.magnitude_n > 0.9 for e in w.detachments)
    finally:
        w.close()


def test_servo_torques_respect_the_torque_limit_and_torque_off_goes_limp(small_terrain):
    w = World(small_terrain, WorldParams(servo_torque_limit_nm=0.2))
    try:
        q0 = w.spawn.joint_pos_rad
        w.set_servos(q0 + 0.5)
        w.step(1)
        _, _, tau = w.joint_state()
        assert np.allclose(np.abs(tau), 0.2)
        w.set_servos(q0, torque_on=False)
        w.step(1)
        assert np.all(w.joint_state()[2] == 0.0)
    finally:
        w.close()


def test_setpoints_outside_the_joint_limits_are_clamped_like_servo_firmware(standing, model):
    target = np.full(12, 10.0)
    standing.set_servos(target)
    assert np.allclose(standing._q_des_l, model.upper_rad)
    standing.set_servos(standing.spawn.joint_pos_rad)


def test_world_time_is_steps_times_the_physics_step(standing):
    n0 = standing.steps
    standing.step(7)
    assert standing.steps == n0 + 7 and standing.t_s == pytest.approx((n0 + 7) * 0.001)


def test_bad_world_parameters_raise_sim_error():
    with pytest.raises(SimError):
        WorldParams(physics_dt_s=0.0)
    with pytest.raises(SimError):
        WorldParams(gravity_m_s2=(0.0, float("nan"), 0.0))
    with pytest.raises(SimError):
        WorldParams(urdf_path="/nonexistent.urdf")


def test_a_terrain_too_small_for_the_stance_is_refused():
    with pytest.raises(SimError):
        World(fractal_heightmap(0.64, 0.005, 0.03, 0.8, 1), foot_x_m=0.4, foot_y_m=0.4)


def test_at_one_g_ground_friction_on_the_feet_opposes_a_sideways_push():
    w = World(HeightMap.flat(0.6, 0.01), WorldParams(gravity_m_s2=ONE_G), grasped=False)
    try:
        w.step(1000)
        for i in range(4):
            w.set_test_force(i, np.array([1.0, 0.0, 0.0]))
        w.step(300)
        feet, _ = w.contact_forces_n()
        assert feet[:, 0].sum() == pytest.approx(-4.0, rel=0.05)  # static friction: 4 N back
        assert np.linalg.norm(w.base_twist()[0]) < 1e-3
    finally:
        w.close()
