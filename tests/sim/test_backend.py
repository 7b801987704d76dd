"""SimBackend: the controller's Backend interface over the world, lockstep and reproducible."""

import ast
from pathlib import Path

import numpy as np
import pytest

from controller.backend import (Backend, BackendError, Command, GripperCommand, GripperState,
                                RobotState)
from controller.errors import AstroclimbError
from sim.backend import CommandError, ImuParams, SimBackend
from sim.truth import GroundTruth
from sim.world import World, WorldParams

PERIOD_S = 0.002


def _make(terrain, imu=ImuParams(), params=WorldParams(gripper_close_s=0.05, gripper_open_s=0.05)):
    world = World(terrain, params)
    truth = GroundTruth(world)
    return SimBackend(world, imu, on_period=truth.record), truth


@pytest.fixture()
def backend(small_terrain):
    b, _ = _make(small_terrain)
    yield b
    b.close()


def test_sim_backend_is_a_backend(backend):
    assert isinstance(backend, Backend) and backend.lockstep


def test_open_returns_the_spawn_stance_at_time_zero_with_four_grippers_holding(backend):
    st = backend.open(PERIOD_S)
    assert isinstance(st, RobotState) and st.valid and st.t_s == 0.0
    assert np.allclose(st.joint_pos_rad, backend.spawn.joint_pos_rad, atol=1e-9)
    assert st.grippers == (GripperState.HOLDING,) * 4
    assert st.joint_pos_rad.shape == st.joint_vel_rad_s.shape == st.joint_effort_nm.shape == (12,)
    # at rest the accelerometer reads minus gravity in the base frame: +9.81e-6 up
    assert np.allclose(st.imu.linear_acc_m_s2, [0.0, 0.0, 9.81e-6], atol=1e-12)


def test_each_write_advances_exactly_one_control_period(backend):
    backend.open(PERIOD_S)
    cmd = Command(joint_pos_rad=backend.spawn.joint_pos_rad)
    for k in range(1, 6):
        backend.write(cmd)
        assert backend.read().t_s == pytest.approx(k * PERIOD_S, abs=1e-12)
    assert backend.world.steps == 10
    assert backend.read().t_s == backend.read().t_s  # reading does not advance time


def test_a_commanded_setpoint_moves_the_joint_and_shows_as_effort_towards_it(backend):
    backend.open(PERIOD_S)
    q = backend.spawn.joint_pos_rad.copy()
    q[3] += 0.02  # lh yaw, a small move the grasps take
    backend.write(Command(joint_pos_rad=q))
    assert backend.read().joint_effort_nm[3] > 0.1
    for _ in range(250):
        backend.write(Command(joint_pos_rad=q, joint_vel_rad_s=np.zeros(12)))
    st = backend.read()
    assert abs(st.joint_pos_rad[3] - backend.spawn.joint_pos_rad[3]) > 0.002  # moved towards the setpoint


def test_gripper_commands_round_trip_to_reported_states(backend):
    backend.open(PERIOD_S)
    q = backend.spawn.joint_pos_rad
    open_rh = (GripperCommand.KEEP, GripperCommand.KEEP, GripperCommand.OPEN, GripperCommand.KEEP)
    backend.write(Command(joint_pos_rad=q, grippers=open_rh))
    assert backend.read().grippers[2] is GripperState.OPENING
    for _ in range(30):
        backend.write(Command(joint_pos_rad=q))
    assert backend.read().grippers == (GripperState.HOLDING, GripperState.HOLDING, GripperState.OPEN,
                                       GripperState.HOLDING)
    close_rh = (GripperCommand.KEEP, GripperCommand.KEEP, GripperCommand.CLOSE, GripperCommand.KEEP)
    backend.write(Command(joint_pos_rad=q, grippers=close_rh))
    assert backend.read().grippers[2] is GripperState.CLOSING
    for _ in range(30):
        backend.write(Command(joint_pos_rad=q))
    assert backend.read().grippers == (GripperState.HOLDING,) * 4


NAN = np.full(12, np.nan)


@pytest.mark.parametrize("make_cmd", [
    lambda q: Command(joint_pos_rad=np.where(np.arange(12) == 4, np.nan, q)),
    lambda q: Command(joint_pos_rad=q[:11]),
    lambda q: Command(joint_pos_rad=np.append(q, 0.0)),
    lambda q: Command(joint_pos_rad=q, joint_vel_rad_s=np.full(12, np.inf)),
    lambda q: Command(joint_pos_rad=q, joint_vel_rad_s=np.zeros(3)),
    lambda q: Command(joint_pos_rad=q, grippers=(GripperCommand.OPEN,) * 3),
    lambda q: Command(joint_pos_rad=q, grippers=("open",) * 4),
    lambda q: Command(joint_pos_rad=q, torque_on="yes"),
    lambda q: Command(joint_pos_rad=["a"] * 12),
    lambda q: q,
], ids=["nan-pos", "short", "long", "inf-vel", "short-vel", "3-grippers", "str-grippers", "torque-str",
        "str-pos", "not-a-command"])
def test_bad_commands_raise_a_project_error_and_never_reach_a_motor(backend, make_cmd):
    backend.open(PERIOD_S)
    q = backend.spawn.joint_pos_rad.copy()
    before = backend.read()
    setpoints = list(backend.world._q_des_l)
    with pytest.raises(CommandError) as info:
        backend.write(make_cmd(q))
    assert isinstance(info.value, BackendError) and isinstance(info.value, AstroclimbError)
    assert str(info.value)
    after = backend.read()
    assert after.t_s == before.t_s and backend.world._q_des_l == setpoints
    assert after.grippers == (GripperState.HOLDING,) * 4


def test_using_the_backend_out_of_order_raises_backend_error(small_terrain):
    b, _ = _make(small_terrain)
    with pytest.raises(BackendError):
        b.read()
    with pytest.raises(BackendError):
        b.write(Command(joint_pos_rad=b.spawn.joint_pos_rad))
    with pytest.raises(BackendError):
        b.open(0.0015)  # not a whole number of 1 ms physics steps
    b.open(0.004)
    b.close()
    b.close()  # twice is fine
    with pytest.raises(BackendError):
        b.read()


def test_imu_bias_and_seeded_noise_show_up_and_repeat(small_terrain):
    imu = ImuParams(accel_noise_m_s2=0.01, gyro_noise_rad_s=0.001, accel_bias_m_s2=(0.1, 0.0, 0.0), seed=5)
    readings = []
    for _ in range(2):
        b, _ = _make(small_terrain, imu)
        try:
            b.open(PERIOD_S)
            acc = []
            for _ in range(200):
                b.write(Command(joint_pos_rad=b.spawn.joint_pos_rad))
                acc.append(b.read().imu.linear_acc_m_s2)
            readings.append(np.array(acc))
        finally:
            b.close()
    assert np.array_equal(readings[0], readings[1])
    assert readings[0][:, 0].mean() == pytest.approx(0.1, abs=0.003)
    assert readings[0][:, 1].std() == pytest.approx(0.01, rel=0.2)


def test_imu_reads_one_g_up_when_standing_at_one_g(small_terrain):
    from controller.terrain import HeightMap

    b, _ = _make(HeightMap.flat(0.6, 0.01), params=WorldParams(gravity_m_s2=(0.0, 0.0, -9.81)))
    try:
        b.open(PERIOD_S)
        for _ in range(500):
            b.write(Command(joint_pos_rad=b.spawn.joint_pos_rad))
        acc = b.read().imu.linear_acc_m_s2
        assert acc[2] == pytest.approx(9.81, abs=0.05) and np.abs(acc[:2]).max() < 0.05
    finally:
        b.close()


def _scenario(terrain):
    """Open a gripper, swing the joints a little, close it again, with a noisy IMU: a small walk."""
    b, truth = _make(terrain, ImuParams(accel_noise_m_s2=0.01, seed=2))
    try:
        b.open(PERIOD_S)
        q0 = b.spawn.joint_pos_rad
        states = []
        for k in range(600):
            q = q0 + 0.03 * np.sin(2 * np.pi * k / 600) * (np.arange(12) < 3)
            g = GripperCommand.OPEN if k == 10 else GripperCommand.CLOSE if k == 550 else GripperCommand.KEEP
            b.write(Command(joint_pos_rad=q, grippers=(g,) + (GripperCommand.KEEP,) * 3))
            st = b.read()
            states.append(np.concatenate([st.joint_pos_rad, st.joint_vel_rad_s, st.imu.linear_acc_m_s2]))
        return truth.arrays(), np.array(states), truth.detachments
    finally:
        b.close()


def test_two_runs_of_the_same_scenario_give_identical_ground_truth(small_terrain):
    truth_a, states_a, det_a = _scenario(small_terrain)
    truth_b, states_b, det_b = _scenario(small_terrain)
    assert truth_a.keys() == truth_b.keys()
    for key in truth_a:
        assert np.array_equal(truth_a[key], truth_b[key]), key
    assert np.array_equal(states_a, states_b)
    assert len(det_a) == len(det_b)
    assert np.ptp(truth_a["feet_m"][:, 0, 2]) > 0.001  # the scenario did move something


def test_sim_imports_nothing_of_the_controller_but_its_interfaces():
    allowed = ("controller.backend", "controller.terrain", "controller.robot", "controller.stability",
               "controller.errors")
    for path in Path(__file__).resolve().parents[2].joinpath("sim").glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            for name in names:
                if name.startswith("controller"):
                    assert name.startswith(allowed), f"{path.name} imports {name}"
