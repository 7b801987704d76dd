"""The graspable world: what a closed spine gripper holds depends on the cell it closed on.

The model (sim/hold_field.py): holding_force_n x clip((score - floor) / (threshold - floor), 0, 1). A foot
set down at spawn holds fully (the robot is placed holding); every grasp after that holds what its
foothold's score gives, and the world breaks it past that limit, not past the full force. Rocks
(sim/rocks.py) are what gives HubRobo's gripper something to hold on a terrain.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.backend import GripperCommand, GripperState
from controller.ground.graspability import score_grid
from controller.terrain import HeightMap
from sim.hold_field import HoldField
from sim.rocks import scatter_rocks
from sim.world import SimError, World, WorldParams

FAST = WorldParams(gripper_close_s=0.05, gripper_open_s=0.05)
LF = 0


def field(score: float, size: float = 0.48, res: float = 0.002, **kw) -> HoldField:
    n = int(round(size / res)) + 1
    return HoldField(np.full((n, n), score, np.float32), (-size / 2, -size / 2), res, **kw)


def test_a_cell_at_the_threshold_holds_fully_one_at_the_floor_nothing_and_between_in_proportion():
    f = field(0.0, threshold=0.9, floor_score=0.5)
    assert f.fraction(0.95) == 1.0 and f.fraction(0.9) == 1.0
    assert f.fraction(0.5) == 0.0 and f.fraction(0.2) == 0.0
    assert f.fraction(0.7) == pytest.approx(0.5)
    assert field(0.7).holding_force_n(0.0, 0.0, 0.9) == pytest.approx(0.45)


def test_a_foothold_off_the_scored_grid_holds_nothing():
    assert field(1.0).holding_force_n(5.0, 0.0, 0.9) == 0.0


def test_a_malformed_field_is_refused():
    with pytest.raises(SimError, match="finite 2-D"):
        HoldField(np.full((3, 3), np.nan), (0.0, 0.0), 0.01)
    with pytest.raises(SimError, match="floor"):
        field(0.5, threshold=0.4, floor_score=0.5)


def test_the_spawn_holds_fully_and_a_grasp_after_it_holds_what_its_cell_gives():
    w = World(HeightMap.flat(0.48, 0.005), FAST, hold_field=field(0.7))
    try:
        assert w.hold_limits_n == [pytest.approx(0.9)] * 4  # placed holding
        w.command_gripper(LF, GripperCommand.OPEN)
        w.step(int(0.06 / w.dt_s))
        w.command_gripper(LF, GripperCommand.CLOSE)
        w.step(int(0.06 / w.dt_s))
        assert w.gripper_states[LF] is GripperState.HOLDING
        assert w.hold_limits_n[LF] == pytest.approx(0.45)
        # a pull of 0.6 N (under the full 0.9 N, over this cell's 0.45 N) breaks it, and the record says why
        w.set_test_force(LF, np.array([0.0, 0.0, 0.6]))
        w.step(int(0.2 / w.dt_s))
        first = w.detachments[0]  # (the free foot, still pulled, then drags the others off at their full 0.9 N)
        assert first.limb == "lf" and first.limit_n == pytest.approx(0.45)
        assert 0.45 < first.magnitude_n < 0.9
    finally:
        w.close()


def test_without_a_field_every_grasp_holds_the_full_force():
    w = World(HeightMap.flat(0.48, 0.005), FAST)
    try:
        w.set_test_force(LF, np.array([0.0, 0.0, 0.6]))
        w.step(int(0.2 / w.dt_s))
        assert not w.detachments and w.hold_limits_n[LF] == pytest.approx(0.9)
    finally:
        w.close()


def test_rocks_are_scattered_apart_deterministically_and_their_tops_are_graspable_for_hubrobo():
    flat = HeightMap.flat(0.6, 0.002)
    a = scatter_rocks(flat, 100.0, radius_m=0.025, height_m=0.025, spacing_m=0.08, seed=4)
    b = scatter_rocks(flat, 100.0, radius_m=0.025, height_m=0.025, spacing_m=0.08, seed=4)
    np.testing.assert_array_equal(a.z_m, b.z_m)
    assert a.z_m.max() == pytest.approx(0.025, abs=0.006) and a.z_m.min() == 0.0
    gm = score_grid(a.z_m, np.ones(a.z_m.shape, bool), a.resolution_m, a.origin_m)
    assert gm.graspable_mask.any()  # the lab's 90 % on the rock tops
    flat_gm = score_grid(flat.z_m, np.ones(flat.z_m.shape, bool), flat.resolution_m, flat.origin_m)
    assert not flat_gm.graspable_mask.any()  # and nowhere on the bare plane


def test_no_rocks_leaves_the_map_as_it_is():
    hm = HeightMap.flat(0.3, 0.005)
    assert scatter_rocks(hm, 0.0) is hm
