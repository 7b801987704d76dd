"""`astroclimb terrain FILE`: what the planner will use of a scan, and one clear error for a file it cannot.

A synthetic scan of a rock field (sim.scan_synth: tilted 60 deg, noise, holes) is read into its terrain
frame; the targets are graspable cells of the same map scored afresh, and each target's two coordinates
are the same point in the two frames. The JSON's time is the sum of its stages.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main

ROOT = Path(__file__).resolve().parents[2]
GRASPABLE = str(ROOT / "controller" / "configs" / "hubrobo_graspable.toml")


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    path = tmp_path_factory.mktemp("scan") / "rocks.pcd"
    assert main(["terrain", str(path), "--synthesize", "--config", GRASPABLE, "--no-cache", "--json"]) == 0
    return path


def run_json(capsys, *argv: str) -> dict:
    capsys.readouterr()
    code = main(["terrain", *argv, "--json"])
    out = json.loads(capsys.readouterr().out)
    out["_code"] = code
    return out


def test_a_tilted_scan_is_put_in_its_plane_frame_and_its_targets_are_graspable(scan, capsys):
    r = run_json(capsys, str(scan), "--config", GRASPABLE)
    assert r["_code"] == 0 and r["format"] == "pcd-binary_compressed"
    assert abs(r["frame"]["normal_tilt_deg"] - 60.0) < 5.0  # the board was tilted 60 deg in the sensor's frame
    assert r["targets"] and all(t["score"] >= 0.9 for t in r["targets"])
    R = np.array(r["frame"]["rotation_rows"])
    o = np.array(r["frame"]["origin_input_m"])
    for t in r["targets"][:10]:  # input = R terrain + origin: the same point in both frames
        np.testing.assert_allclose(R @ np.array(t["xyz_terrain_m"]) + o, t["xyz_input_m"], atol=1e-9)
    assert r["time_s"] == pytest.approx(sum(r["stages_s"].values()))
    assert set(r["stages_s"]) == {"reading_s", "gridding_s", "scoring_s", "choosing_targets_s"}
    assert r["holes"]["cells"] > 0 and r["sha256"] and r["extent_m"][1] - r["extent_m"][0] > 1.0


def test_a_second_read_scores_from_the_cache(scan, capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("ASTROCLIMB_CACHE", str(tmp_path))
    first = run_json(capsys, str(scan), "--config", GRASPABLE)
    second = run_json(capsys, str(scan), "--config", GRASPABLE)
    assert list(tmp_path.glob("*.npz")) and first["targets"] == second["targets"]


def error_of(capsys, path: Path) -> str:
    capsys.readouterr()
    assert main(["terrain", str(path), "--json"]) == 2
    return json.loads(capsys.readouterr().out)["error"]


def test_an_empty_cloud_is_one_clear_error(tmp_path, capsys):
    from sim.scan_synth import write_pcd

    write_pcd(tmp_path / "empty.pcd", np.zeros((0, 3)), encoding="ascii", extra_fields=False)
    assert "empty.pcd" in error_of(capsys, tmp_path / "empty.pcd")


def test_a_cloud_of_nans_is_one_clear_error(tmp_path, capsys):
    from sim.scan_synth import write_ply

    write_ply(tmp_path / "nan.ply", np.full((50, 3), np.nan))
    msg = error_of(capsys, tmp_path / "nan.ply")
    assert "nan.ply" in msg and ("finite" in msg or "NaN" in msg)


def test_an_unknown_format_names_the_formats_it_reads(tmp_path, capsys):
    (tmp_path / "ground.xyz").write_text("0 0 0\n")
    msg = error_of(capsys, tmp_path / "ground.xyz")
    assert ".pcd" in msg and ".ply" in msg and ".npy" in msg


def test_a_cloud_too_small_for_the_robot_is_refused_before_a_walk(tmp_path, capsys):
    from sim.scan_synth import write_pcd

    g = np.linspace(-0.1, 0.1, 30)
    X, Y = np.meshgrid(g, g)
    write_pcd(tmp_path / "small.pcd", np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)]), encoding="binary")
    capsys.readouterr()
    assert main(["sim", "--terrain", str(tmp_path / "small.pcd"), "--cycles", "1", "--json", "--quiet"]) == 2
    assert "too small for the robot" in json.loads(capsys.readouterr().out)["error"]


def test_the_fractal_flags_do_not_go_with_a_terrain_file(scan, capsys):
    capsys.readouterr()
    assert main(["sim", "--terrain", str(scan), "--hurst", "0.3", "--json", "--quiet"]) == 2
    assert "--hurst" in json.loads(capsys.readouterr().out)["error"]
