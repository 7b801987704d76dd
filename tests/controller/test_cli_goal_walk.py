"""`astroclimb sim --goal`: a real walk in the simulated world to a goal, judged by the world's truth; and
a spawn on ground too rough to stand on where it was asked, moved to where it stands."""

from __future__ import annotations

import json

import pytest

from controller.cli import main


@pytest.mark.slow
def test_sim_walks_to_a_goal_and_the_world_agrees_it_is_there(capsys):
    code = main(["sim", "--hurst", "0.5", "--goal", "0.06,-0.04", "--quiet", "--json"])
    r = json.loads(capsys.readouterr().out)
    g = r["goal"]
    assert code == 0 and r["final_phase"] == "done", r["hold_reason"]
    assert g["reached"] and g["judged_by"] == "truth" and g["error_m"] <= 0.01
    assert g["estimate"]["error_m"] <= 0.01
    assert r["detachments"] == []
    assert g["steps"] == len(r["footholds"]) and all(f["gain_m"] > 0 for f in r["footholds"])
    assert r["transitions"][-1]["cause"].startswith("goal reached")


@pytest.mark.slow
def test_a_goal_not_reached_within_the_step_limit_exits_3_and_says_why(capsys):
    code = main(["sim", "--hurst", "0.5", "--goal", "0.3,0.0", "--max-steps", "2", "--quiet", "--json"])
    g = json.loads(capsys.readouterr().out)["goal"]
    assert code == 3 and not g["reached"] and g["why_not"].startswith("step limit")


@pytest.mark.slow
def test_a_spawn_on_ground_it_cannot_stand_on_starts_nearby_and_says_where():
    from controller.cli.sim_setup import build_sim
    from controller.config import DEFAULT_CONFIG, load_config

    setup = build_sim(load_config(DEFAULT_CONFIG), terrain_seed=304, hurst=0.1)
    try:
        spawn = setup.spawn
        assert spawn.requested_xy_m == (0.0, 0.0)
        assert "started" in spawn.search_note and spawn.base_pos_m[:2].tolist() != [0.0, 0.0]
    finally:
        setup.backend.close()


GRASPABLE = str(__import__("pathlib").Path(__file__).resolve().parents[2] / "controller" / "configs"
                / "hubrobo_graspable.toml")


@pytest.mark.slow
def test_in_the_graspable_world_the_goal_is_reached_on_graspable_footholds_only(capsys):
    code = main(["sim", "--config", GRASPABLE, "--goal", "0.08,0.05", "--quiet", "--json"])
    r = json.loads(capsys.readouterr().out)
    assert code == 0 and r["goal"]["reached"], r["goal"]["why_not"]
    assert r["detachments"] == []
    assert r["footholds"] and all(f["graspability"] >= 0.9 for f in r["footholds"])


@pytest.mark.slow
def test_in_the_graspable_world_the_fixed_stride_loses_the_foot_that_lands_where_nothing_holds(capsys):
    main(["sim", "--config", GRASPABLE, "--cycles", "1", "--quiet", "--json"])
    r = json.loads(capsys.readouterr().out)
    weak = [d for d in r["detachments"] if d["limit_n"] < r["holding_force_n"]]
    assert weak, r["detachments"]  # broken below the full force: the cell could not hold
    assert r["final_phase"] != "done" or r["grip_losses"]


@pytest.mark.slow
def test_a_scan_and_the_height_map_it_was_taken_of_walk_to_the_goal_alike(tmp_path, capsys):
    scan = tmp_path / "ground.pcd"
    assert main(["terrain", str(scan), "--synthesize", "--hurst", "0.5", "--json"]) == 0
    capsys.readouterr()
    walks = {}
    for name, path in (("scan", scan), ("map", tmp_path / "ground.pcd.truth.npy")):
        main(["sim", "--terrain", str(path), "--goal", "0.05,0.03", "--quiet", "--json"])
        walks[name] = json.loads(capsys.readouterr().out)
    s, m = walks["scan"]["goal"], walks["map"]["goal"]
    assert s["reached"] and m["reached"]
    assert abs(s["error_m"] - m["error_m"]) <= 0.005 and abs(s["steps"] - m["steps"]) <= 1
    assert walks["scan"]["terrain"]["provenance"]["format"] == "pcd-binary_compressed"
