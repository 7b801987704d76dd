"""BNO055 over its UART protocol: set-up, SI units, error statuses and retries, the non-blocking poll."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.bno055 import Bno055
from drivers.errors import ImuError, NoReplyError
from tests.drivers.fakes import FakeBno055


def imu(dev: FakeBno055, **kw) -> Bno055:
    return Bno055(dev, sleep=lambda s: None, **kw)


def test_open_configures_mode_and_units():
    dev = FakeBno055()
    imu(dev, mode="NDOF").open()
    assert dev.regs[0x3D] == 0x0C and dev.regs[0x3B] == 0x00
    assert dev.requests[0] == bytes.fromhex("AA 01 00 01")  # chip ID read first


def test_sample_in_si_units():
    dev = FakeBno055()
    dev.set_sample(gyro_lsb=(16, 32, -160), quat_lsb=(1 << 14, 0, 0, 0), lin_lsb=(100, -250, 981))
    r = imu(dev).open().read_sample()
    np.testing.assert_allclose(r.angular_vel_rad_s, np.radians([1.0, 2.0, -10.0]))
    np.testing.assert_allclose(r.linear_acc_m_s2, [1.0, -2.5, 9.81])
    np.testing.assert_allclose(r.quaternion_wxyz, [1, 0, 0, 0])


def test_wrong_chip_and_error_statuses():
    with pytest.raises(ImuError, match="chip ID 0x00"):
        imu(FakeBno055(chip_id=0)).open()
    dev = FakeBno055()
    b = imu(dev, retries=2).open()
    dev.fail_next = [0x07, 0x07]  # bus overrun twice, then fine: retried
    b.read_sample()
    assert b.errors == 2
    dev.fail_next = [0x04]  # invalid address: not retried
    with pytest.raises(ImuError, match=r"imu \(BNO055\).*0x04 \(invalid register address\)") as e:
        b.read_sample()
    assert e.value.status == 0x04
    dev.silent = True
    with pytest.raises(NoReplyError, match="imu"):
        b.read_sample()


def test_poll_never_blocks_and_counts_errors():
    dev = FakeBno055()
    dev.set_sample(lin_lsb=(50, 0, 0))
    b = imu(dev).open()
    assert b.poll() is None  # request sent, nothing collected yet
    r = b.poll()
    assert r is not None and math.isclose(r.linear_acc_m_s2[0], 0.5)
    dev.fail_next = [0x02]
    b.poll()
    b.poll()
    assert b.errors == 1 and "0x02" in b.last_error


def _reply(gyro=(0, 0, 0), quat=(1 << 14, 0, 0, 0), lin=(0, 0, 0)) -> bytes:
    """A read reply of the 26 sample bytes, from the datasheet's layout: BB, length, then gyro, euler,
    quaternion and linear acceleration as little-endian int16 (euler zero)."""
    import struct

    return bytes((0xBB, 26)) + struct.pack("<13h", *gyro, 0, 0, 0, *quat, *lin)


def test_a_noise_byte_inside_a_reply_is_refused_not_read_as_a_shifted_sample():
    dev = FakeBno055()
    b = imu(dev).open()
    dev.silent = True  # from here the test puts on the line what the sensor sent, noise included
    assert b.poll() is None  # the request goes out
    good = _reply(gyro=(16, 0, 0), lin=(100, 0, 0))
    dev._rx += good[:9] + b"\x5a" + good[9:]  # one byte of line noise inside the gyro/euler fields
    assert b.poll() is None
    assert b.latest is None and b.errors == 1 and "shifted or garbled" in b.last_error
    dev._rx += good  # the next reply is whole
    r = b.poll()
    assert r is not None and math.isclose(r.linear_acc_m_s2[0], 1.0)


def test_a_sensor_that_reset_to_config_mode_reads_zeros_that_are_refused():
    dev = FakeBno055()
    b = imu(dev).open()
    dev.set_sample(quat_lsb=(0, 0, 0, 0))  # after a reset: CONFIG mode, every data register zero
    with pytest.raises(ImuError, match="CONFIG mode"):
        b.read_sample()
    assert b.poll() is None and b.poll() is None and b.latest is None
    assert "CONFIG mode" in b.last_error
