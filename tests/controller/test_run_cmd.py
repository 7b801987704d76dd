"""`astroclimb run` on real hardware: refuses clearly when the hardware is not there, commands nothing."""

import subprocess
import sys

import numpy as np
import pytest

from controller.cli.run_cmd import start_frame_stance
from controller.config import CONFIG_DIR


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "controller.cli", "run", *args], capture_output=True, text=True)


@pytest.mark.slow
def test_a_setup_without_hardware_is_refused_naming_the_section():
    proc = run_cli()
    assert proc.returncode == 2
    assert proc.stderr.strip().endswith("hardware: missing: this setup has no [hardware] section")


@pytest.mark.slow
def test_a_missing_serial_port_is_one_error_line_naming_the_port(tmp_path):
    cfg = tmp_path / "robot.toml"
    cfg.write_text(f'extends = "{CONFIG_DIR / "hubrobo_hardware.toml"}"\n'
                   f'[hardware.buses.main]\nport = "{tmp_path / "nope"}"\n')
    proc = run_cli("--config", str(cfg), "--no-rt")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(tmp_path / "nope") in lines[0]


def test_the_walks_world_frame_is_the_start_up_pose(model):
    joints = model.ik(model.nominal_feet_base(0.14, 0.14, 0.11))
    stance = start_frame_stance(model, joints)
    np.testing.assert_allclose(stance.base_quat_xyzw, [0, 0, 0, 1])
    assert stance.feet_world_m[:, 2].mean() == pytest.approx(0.0, abs=1e-12)
    assert stance.base_pos_m[2] == pytest.approx(0.11)


@pytest.mark.slow
def test_run_records_telemetry_without_ground_truth(tmp_path, model):
    """On a robot there is no ground truth: `run --rerun save` records commands, encoders, the gait and
    the loop, and the contact-force series stays empty instead of failing."""
    import argparse

    from rerun.chunk import RrdReader

    from controller.cli.telemetry_args import telemetry_maker
    from controller.cli.walk import run_walk
    from controller.config import load_config
    from controller.terrain import HeightMap
    from tests.controller.runtime.fakes import FakeBackend, FakePlanner

    cfg = load_config()
    rate = cfg.loop.rate_hz
    path = tmp_path / "robot.rrd"
    args = argparse.Namespace(rerun="save", rerun_path=path, rerun_url=None, rerun_bind="127.0.0.1", rerun_hz=100.0)
    joints = model.ik(model.nominal_feet_base(cfg.stance.foot_x_m, cfg.stance.foot_y_m, cfg.stance.height_m))
    backend = FakeBackend(joints, 1.0 / rate)
    initial = start_frame_stance(model, joints)
    make = telemetry_maker(args, cfg)
    result = run_walk(cfg, backend, initial, lambda: FakePlanner(1.0 / rate), steps=1, rate_hz=rate, paced=False,
                      progress=False, make_telemetry=make, telemetry_context={"terrain": HeightMap.flat(1.0, 0.01)},
                      max_s=2.0)
    assert result.telemetry["rows_logged"] > 50 and result.telemetry["rows_dropped"] == 0
    rows = {}
    for c in RrdReader(path).stream().to_chunks():
        if not c.is_static:
            rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    assert any(e.startswith("/joints/") for e in rows)
    assert rows.get("/gait/phase", 0) > 50 and rows.get("/loop/timing_s", 0) > 50
    assert rows.get("/contact/max_force_n", 0) == 0  # no truth on a robot: nothing invented
    assert telemetry_maker(argparse.Namespace(rerun="off"), cfg) is None


def test_port_overrides_point_each_named_device_elsewhere_and_refuse_unknown_names():
    """`run --port main=/dev/pts/7 --port imu=/dev/pts/8`: the ports `hil emulate` prints, without a new file."""
    from controller.cli.run_cmd import with_ports
    from controller.config import load_config
    from controller.errors import ConfigError
    from drivers.setup import parse_hardware

    cfg = load_config(CONFIG_DIR / "hubrobo_hardware.toml")
    setup = with_ports(parse_hardware(cfg.hardware, cfg.source), ["main=/dev/pts/7", "imu=/dev/pts/8"])
    assert setup.bus("main").port == "/dev/pts/7" and setup.imu.port == "/dev/pts/8"
    can_cfg = load_config(CONFIG_DIR / "hubrobo_can.toml")
    can = with_ports(parse_hardware(can_cfg.hardware, can_cfg.source), ["legs=virtual:hil-legs"])
    assert (can.can[0].interface, can.can[0].channel) == ("virtual", "hil-legs")
    for bad, match in (("aux=/dev/pts/1", "no device 'aux'.*known: main, imu"), ("main", "NAME=PATH"),
                       ):
        with pytest.raises(ConfigError, match=match):
            with_ports(setup, [bad])
    with pytest.raises(ConfigError, match="INTERFACE:CHANNEL"):
        with_ports(parse_hardware(can_cfg.hardware, can_cfg.source), ["legs=can0"])
