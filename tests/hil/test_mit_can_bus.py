"""The emulated MIT-mode CAN actuators: the firmware's answers, the first-order follow, the hooks."""

from __future__ import annotations

import itertools
import math

import can
import pytest

from drivers.mit_can import (ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, MIT_MODELS, SET_ZERO, MitMotor, pack_command,
                             unpack_reply)
from hil.mit_can_bus import EmulatedMitActuator, MitCanBus

R = MIT_MODELS["AK70-10"]
_channels = itertools.count()


@pytest.fixture
def rig():
    name = f"mit-emu-{next(_channels)}"
    host = can.Bus(interface="virtual", channel=name)
    motors = MitCanBus(name, [EmulatedMitActuator(1, "AK70-10", position_rad=0.5, time_constant_s=0.02, step_s=0.002),
                              EmulatedMitActuator(2, "AK70-10")])
    yield host, motors
    host.shutdown()
    motors.close()


def ask(host, motors, can_id, data):
    host.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
    motors.poll(0.1)
    msg = host.recv(0.1)
    return None if msg is None else (msg.arbitration_id, unpack_reply(R, bytes(msg.data)))


def test_special_frames_and_the_reply(rig):
    host, motors = rig
    arb, r = ask(host, motors, 1, ENTER_MOTOR_MODE)
    assert arb == 0 and r.motor_id == 1 and abs(r.position_rad - 0.5) < 1e-3 and motors[1].motor_mode
    assert motors[1].command[2:] == (0.0, 0.0, 0.0)  # enters limp
    _, r = ask(host, motors, 1, SET_ZERO)
    assert abs(r.position_rad) < 1e-3 and motors[1].zeros == 1
    ask(host, motors, 1, EXIT_MOTOR_MODE)
    assert not motors[1].motor_mode and motors[1].exits == 1
    assert host.recv(0.0) is None  # motor 2 heard nothing addressed to it and said nothing


def test_commands_follow_first_order_only_in_motor_mode(rig):
    host, motors = rig
    cmd = pack_command(R, 1.0, 0.0, 50.0, 1.0, 0.0)
    _, r = ask(host, motors, 1, cmd)  # out of motor mode: answered, ignored
    assert abs(r.position_rad - 0.5) < 1e-3 and motors[1].commands == 1
    ask(host, motors, 1, ENTER_MOTOR_MODE)
    _, r = ask(host, motors, 1, cmd)
    expected = 0.5 + 0.5 * (1 - math.exp(-0.002 / 0.02))
    assert abs(r.position_rad - expected) < 1e-3 and r.velocity_rad_s > 0
    for _ in range(200):
        _, r = ask(host, motors, 1, cmd)
    assert abs(r.position_rad - 1.0) < 1e-3 and abs(r.velocity_rad_s) < 0.05
    p, v, kp, kd, t = motors[1].command
    assert abs(p - 1.0) < 1e-3 and abs(kp - 50.0) < 0.2 and abs(kd - 1.0) < 0.01


def test_hooks_silent_switch_and_long_replies(rig):
    host, motors = rig
    m = motors[2]
    m.dynamics = None  # driven from outside (physics): the reply reports what the hook set
    m.set_state(position_rad=-0.7, velocity_rad_s=3.0, torque_nm=-4.0)
    _, r = ask(host, motors, 2, ENTER_MOTOR_MODE)
    ask(host, motors, 2, pack_command(R, 1.0, 0.0, 50.0, 1.0, 0.0))
    _, r = ask(host, motors, 2, pack_command(R, 1.0, 0.0, 50.0, 1.0, 0.0))
    assert abs(r.position_rad + 0.7) < 1e-3 and abs(r.velocity_rad_s - 3.0) < 0.03 and abs(r.torque_nm + 4.0) < 0.02
    m.temperature_c, m.error = 55.0, 1
    host.send(can.Message(arbitration_id=2, data=EXIT_MOTOR_MODE, is_extended_id=False))
    motors.poll(0.1)
    msg = host.recv(0.1)
    assert len(msg.data) == 8 and msg.data[6] == 95 and msg.data[7] == 1
    m.silent = True
    assert ask(host, motors, 2, ENTER_MOTOR_MODE) is None and not m.motor_mode
    assert motors.frames_to(2)[-1] == ENTER_MOTOR_MODE  # logged all the same


def test_threaded_responder_serves_a_blocking_driver(rig):
    host, motors = rig
    motors.start()
    m = MitMotor(host, 1, "AK70-10", name="lf_knee", timeout_s=0.5)
    assert abs(m.enter_motor_mode().position_rad - 0.5) < 1e-3
    motors.stop()
    assert motors[1].motor_mode
