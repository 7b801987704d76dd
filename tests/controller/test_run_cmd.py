"""`astroclimb run` on real hardware: refuses clearly when the hardware is not there, commands nothing."""

import subprocess
import sys

import numpy as np
import pytest

from controller.cli.run_cmd import start_frame_stance
from controller.config import CONFIG_DIR


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "controller.cli", "run", *args], capture_output=True, text=True)


def test_a_setup_without_hardware_is_refused_naming_the_section():
    proc = run_cli()
    assert proc.returncode == 2
    assert proc.stderr.strip().endswith("hardware: missing: this setup has no [hardware] section")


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
