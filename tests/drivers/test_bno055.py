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
