"""`astroclimb sim --goal`: a real walk in the simulated world to a goal, judged by the world's truth; and
a spawn on ground too rough to stand on where it was asked, moved to where it stands."""

from __future__ import annotations

import json

import pytest

from controller.cli import main


@pytest.mark.slow
def test_sim_walks_to_a_goal_and_the_world_agrees_it_is_there(capsys):
    code = main(["sim", "--hurst", "0.5", "--goal", "0.12,-0.08", "--quiet", "--json"])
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
