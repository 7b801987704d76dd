"""`astroclimb check-config`: the first command an operator runs when wiring a robot. Every shipped setup
checks out, text and JSON, with its [hardware] read by the drivers; a wrong wiring is one error line."""

from __future__ import annotations

import json

import pytest

from controller.cli import main
from controller.config import CONFIG_DIR

SHIPPED = sorted(CONFIG_DIR.glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_every_shipped_setup_checks_out_as_text_and_as_json(path, capsys):
    assert main(["check-config", "--config", str(path)]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"{path}: ok")
    assert main(["check-config", "--config", str(path), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["ok"] is True
    assert result["config"]["grip"]["holding_force_n"] == 0.9
    if "hardware" in path.read_text():
        hw = result["hardware"]
        assert hw["joints"] == 12 and hw["grippers"] == 4
        assert hw["dynamixel_joints"] + hw["mit_joints"] == 12
        assert "[hardware]  (checked by the drivers)" in text
    else:
        assert result["hardware"] is None


def test_a_hardware_table_without_joints_is_one_line_naming_the_key(tmp_path, capsys):
    cfg = tmp_path / "robot.toml"
    cfg.write_text(f'extends = "{CONFIG_DIR / "hubrobo.toml"}"\n[hardware]\n')
    assert main(["check-config", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "hardware.joints: missing" in err[0] and str(cfg) in err[0]
