"""The [hardware] table: the shipped sample parses; every bad key is one line naming file and key."""

from __future__ import annotations

import copy
import tomllib

import pytest

from controller.config import CONFIG_DIR, load_config
from drivers.errors import HardwareConfigError
from drivers.setup import JOINT_NAMES, parse_hardware

SAMPLE = CONFIG_DIR / "hubrobo_hardware.toml"


@pytest.fixture
def table():
    return tomllib.loads(SAMPLE.read_text())["hardware"]


def test_sample_config_parses():
    cfg = load_config(SAMPLE)
    s = parse_hardware(cfg.hardware, cfg.source)
    assert [j.name for j in s.joints] == list(JOINT_NAMES)
    assert sorted(j.id for j in s.joints) == list(range(1, 13))
    assert [g.id for g in s.grippers] == [13, 14, 15, 16]
    assert s.buses[0].baud_bps == 4_000_000 and s.imu is not None and s.imu.port == "/dev/ttyAMA0"


@pytest.mark.parametrize("edit, message", [
    (lambda t: t["joints"]["lf_knee"].__setitem__("id", 300),
     "robot.toml: hardware.joints.lf_knee.id: expected a whole number 0..252, got 300"),
    (lambda t: t["joints"]["lf_knee"].__setitem__("idd", 3), "robot.toml: hardware.joints.lf_knee.idd: unknown key"),
    (lambda t: t["joints"].pop("rh_pitch"), "robot.toml: hardware.joints.rh_pitch: missing"),
    (lambda t: t["joints"]["rf_yaw"].__setitem__("id", 1), "robot.toml: hardware.joints.rf_yaw.id: ID 1 on main is already used"),
    (lambda t: t["joints"]["lf_yaw"].__setitem__("direction", 0), "robot.toml: hardware.joints.lf_yaw.direction: expected one of -1, 1"),
    (lambda t: t["joints"]["lf_yaw"].__setitem__("model", "MX-28"), "robot.toml: hardware.joints.lf_yaw.model: expected one of"),
    (lambda t: t["buses"]["main"].__setitem__("baud_bps", 12345), "robot.toml: hardware.buses.main.baud_bps: expected one of"),
    (lambda t: t["grippers"]["lf"].__setitem__("current_limit_a", -1), "robot.toml: hardware.grippers.lf.current_limit_a: expected a number"),
    (lambda t: t["grippers"].pop("rh"), "robot.toml: hardware.grippers.rh: missing"),
    (lambda t: t["imu"].__setitem__("mode", "AMG"), "robot.toml: hardware.imu.mode: expected one of 'IMU', 'NDOF'"),
    (lambda t: t["joints"]["lf_yaw"].__setitem__("max_rad", -2.0), "robot.toml: hardware.joints.lf_yaw.max_rad: expected a number > min_rad"),
    (lambda t: t.__setitem__("retries", True), "robot.toml: hardware.retries: expected a whole number 0..10, got True"),
])
def test_errors_name_file_and_key(table, edit, message):
    t = copy.deepcopy(table)
    edit(t)
    with pytest.raises(HardwareConfigError) as e:
        parse_hardware(t, "robot.toml")
    assert str(e.value).startswith(message) and "\n" not in str(e.value)


def test_no_hardware_section():
    with pytest.raises(HardwareConfigError, match="hubrobo.toml: hardware: missing"):
        parse_hardware(None, "hubrobo.toml")
