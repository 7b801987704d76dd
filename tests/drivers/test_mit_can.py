"""MIT-mode CAN: the reference vectors, packing round trips within one step, and a motor on a virtual bus."""

from __future__ import annotations

import itertools

import can
import pytest
from hypothesis import given, settings, strategies as st

from drivers.errors import NoReplyError
from drivers.mit_can import (ENTER_MOTOR_MODE, MIT_MODELS, MitGroup, MitMotor, MitRanges, pack_command, pack_reply,
                             unpack_command, unpack_reply)

REF = MitRanges("reference", 12.5, 50.0, 25.0)
H = bytes.fromhex


def test_reference_vectors():
    assert pack_command(REF, 0, 0, 0, 0, 0) == H("7F FF 7F F0 00 00 07 FF")
    assert pack_command(REF, 1, 0, 50, 1, 0) == H("8A 3C 7F F1 99 33 37 FF")
    r = unpack_reply(REF, H("01 7F FF 7F F7 FF"))
    assert r.motor_id == 1 and abs(r.position_rad) < 25 / 65535 and abs(r.velocity_rad_s) < 100 / 4095
    assert abs(r.torque_nm) < 50 / 4095
    assert pack_reply(REF, 1, 0, 0, 0) == H("01 7F FF 7F F7 FF")


def test_model_ranges():
    assert (MIT_MODELS["AK80-6"].v_max_rad_s, MIT_MODELS["AK80-6"].t_max_nm) == (22.5, 12.0)
    assert (MIT_MODELS["AK70-10"].v_max_rad_s, MIT_MODELS["AK70-10"].t_max_nm) == (50.0, 24.0)
    assert (MIT_MODELS["AK10-9"].v_max_rad_s, MIT_MODELS["AK10-9"].t_max_nm) == (50.0, 65.0)


def test_clamping():
    r = MIT_MODELS["AK80-6"]
    assert pack_command(r, 99, 99, 9999, 99, 99) == pack_command(r, 12.5, 22.5, 500, 5, 12)
    assert pack_command(r, -99, -99, -1, -1, -99) == pack_command(r, -12.5, -22.5, 0, 0, -12)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(list(MIT_MODELS.values())), st.floats(-1, 1), st.floats(-1, 1), st.floats(0, 1),
       st.floats(0, 1), st.floats(-1, 1))
def test_round_trip_within_one_step(r, a, b, c, d, e):
    x = (a * r.p_max_rad, b * r.v_max_rad_s, c * r.kp_max, d * r.kd_max, e * r.t_max_nm)
    steps = (2 * r.p_max_rad / 65535, 2 * r.v_max_rad_s / 4095, r.kp_max / 4095, r.kd_max / 4095, 2 * r.t_max_nm / 4095)
    back = unpack_command(r, pack_command(r, *x))
    assert all(abs(u - v) <= s * (1 + 1e-9) for u, v, s in zip(back, x, steps))
    rep = unpack_reply(r, pack_reply(r, 3, x[0], x[1], x[4]))
    assert abs(rep.position_rad - x[0]) <= steps[0] * (1 + 1e-9) and abs(rep.torque_nm - x[4]) <= steps[4] * (1 + 1e-9)


_channels = itertools.count()


@pytest.fixture
def buses():
    name = f"mit-test-{next(_channels)}"
    host = can.Bus(interface="virtual", channel=name)
    motor = can.Bus(interface="virtual", channel=name)
    yield host, motor
    host.shutdown()
    motor.shutdown()


def test_motor_on_a_virtual_bus(buses):
    host, motor_side = buses
    r = MIT_MODELS["AK70-10"]
    m = MitMotor(host, 2, "AK70-10", name="lf_knee", timeout_s=0.05)
    motor_side.send(can.Message(arbitration_id=0, data=pack_reply(r, 2, 0.5, 0.0, 1.0), is_extended_id=False))
    got = m.enter_motor_mode()
    assert abs(got.position_rad - 0.5) < 1e-3
    sent = motor_side.recv(0.1)
    assert sent.arbitration_id == 2 and bytes(sent.data) == ENTER_MOTOR_MODE
    m.command(1.0, 0.0, 50.0, 1.0, 0.0)
    assert bytes(motor_side.recv(0.1).data) == pack_command(r, 1.0, 0.0, 50.0, 1.0, 0.0)


def test_silent_motor_is_named_and_reported(buses):
    host, motor_side = buses
    m = MitMotor(host, 5, "AK80-6", name="rh_yaw", timeout_s=0.005)
    with pytest.raises(NoReplyError, match=r"CAN motor id 5 \(rh_yaw\)"):
        m.enter_motor_mode()
    other = MitMotor(host, 6, "AK80-6", timeout_s=0.005)
    group = MitGroup(host, [m, other])
    motor_side.send(can.Message(arbitration_id=0, data=pack_reply(other.ranges, 6, 0, 0, 0), is_extended_id=False))
    import time

    time.sleep(0.006)
    silent = group.exchange({5: (0, 0, 0, 0, 0), 6: (0, 0, 0, 0, 0)}, wait_s=0.003)
    assert silent == [m]
    with pytest.raises(ValueError, match="NaN"):
        m.command(float("nan"), 0, 0, 0, 0)


def test_a_reply_already_waiting_is_read_even_when_the_wait_is_over(buses):
    """A host descheduled past its wait (a busy robot computer) still takes the replies that arrived:
    the motor that answered is not silent, and its reply is its state."""
    host, motor_side = buses
    m = MitMotor(host, 6, "AK80-6", timeout_s=0.005)
    group = MitGroup(host, [m])
    motor_side.send(can.Message(arbitration_id=0, data=pack_reply(m.ranges, 6, 0, 0, 0), is_extended_id=False))
    assert group.exchange({6: (0, 0, 0, 0, 0)}, wait_s=0.0) == []
    assert m.last_reply_s is not None


def test_a_reply_is_taken_by_its_arbitration_id_not_by_its_first_byte(buses):
    """A command another node sends to motor 2 can start with the byte 0x02 (its position's high byte);
    only frames on the master ID are replies. A short frame on the master ID is ignored, not a crash."""
    host, motor_side = buses
    r = MIT_MODELS["AK70-10"]
    m = MitMotor(host, 2, "AK70-10", timeout_s=0.05)
    command_to_2 = bytes([0x02]) + pack_command(r, 1.0, 0.0, 50.0, 1.0, 0.0)[1:]
    motor_side.send(can.Message(arbitration_id=2, data=command_to_2, is_extended_id=False))  # not a reply
    motor_side.send(can.Message(arbitration_id=0, data=bytes([0x02, 0x80]), is_extended_id=False))  # short
    motor_side.send(can.Message(arbitration_id=0, data=pack_reply(r, 2, -0.25, 0.0, 0.0), is_extended_id=False))
    got = m.wait_reply()
    assert abs(got.position_rad + 0.25) < 1e-3
    assert m.ignored_frames == 1
