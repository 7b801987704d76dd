"""Ground truth over a long walk: a bounded history keeps the newest samples and the summary of all.

Keeping every 500 Hz sample costs 832 bytes each, 1.5 GB an hour (the soak benchmark found the world's
process grow 301 MB in 45 gait cycles). With ``history`` the truth keeps a ring of the newest samples;
its summary (peak hold force, lowest GIA margin, peak body contact, distance, duration) is still of every
sample, the same to the bit as a truth that kept them all, on the same walk.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.backend import Command, GripperCommand
from sim.backend import ImuParams, SimBackend
from sim.truth import GroundTruth
from sim.world import World, WorldParams

PERIOD_S = 0.002
PERIODS = 400


def _walk(terrain, history):
    """Open a gripper and swing its limb, close it again: the hold and contact forces peak early,
    long before the end, so a short history has overwritten the peak by then."""
    world = World(terrain, WorldParams(gripper_close_s=0.05, gripper_open_s=0.05))
    truth = GroundTruth(world, history=history)
    b = SimBackend(world, ImuParams(), on_period=truth.record)
    try:
        b.open(PERIOD_S)
        q0 = b.spawn.joint_pos_rad
        for k in range(PERIODS):
            q = q0 + 0.05 * np.sin(2 * np.pi * k / 200) * (np.arange(12) < 3) * (k < 200)
            g = GripperCommand.OPEN if k == 5 else GripperCommand.CLOSE if k == 150 else GripperCommand.KEEP
            b.write(Command(joint_pos_rad=q, grippers=(g,) + (GripperCommand.KEEP,) * 3))
            b.read()
        return truth.summary(), truth.arrays(), truth.latest
    finally:
        b.close()


@pytest.fixture(scope="module")
def walks(small_terrain):
    return {h: _walk(small_terrain, h) for h in (None, 50, 10_000)}


def test_a_bounded_history_summarises_every_sample_to_the_bit(walks):
    everything, _, _ = walks[None]
    bounded, _, _ = walks[50]
    assert bounded == everything
    assert bounded.samples == PERIODS + 1  # the first sample, at spawn, and one a period


def test_the_peak_was_overwritten_and_still_counts(walks):
    """The check above means something only if the peaks lie outside the kept samples."""
    everything, all_rows, _ = walks[None]
    _, kept, _ = walks[50]
    assert kept["max_hold_force_n"].max() < everything.max_hold_force_n
    assert all_rows["max_hold_force_n"].max() == everything.max_hold_force_n


def test_a_bounded_history_keeps_the_newest_samples_oldest_first(walks):
    _, all_rows, _ = walks[None]
    _, kept, _ = walks[50]
    for k, v in all_rows.items():
        assert np.array_equal(kept[k], v[-50:]), k
    assert np.all(np.diff(kept["t_s"]) > 0)


def test_a_history_longer_than_the_walk_keeps_everything(walks):
    everything, all_rows, latest = walks[None]
    summary, kept, latest_kept = walks[10_000]
    assert summary == everything
    for k, v in all_rows.items():
        assert np.array_equal(kept[k], v), k
    assert latest_kept.t_s == latest.t_s and np.array_equal(latest_kept.feet_m, latest.feet_m)


def test_the_latest_sample_is_the_newest_after_the_ring_wraps(walks):
    _, all_rows, latest = walks[None]
    _, _, latest_kept = walks[50]
    assert latest_kept.t_s == latest.t_s == all_rows["t_s"][-1]
    assert np.array_equal(latest_kept.hold_force_n, latest.hold_force_n)


@pytest.mark.parametrize("history", [0, 1, 2.5, "10"])
def test_a_history_is_a_whole_number_of_at_least_two_samples(small_terrain, history):
    world = World(small_terrain, WorldParams())
    try:
        with pytest.raises(ValueError, match="history must be a whole number of samples >= 2"):
            GroundTruth(world, history=history)
    finally:
        world.close()
