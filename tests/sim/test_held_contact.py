"""A holding foot has one contact law, the paper's: the spring-damper to its anchor.

Bullet's own ground contact stays off for a foot while its gripper holds (otherwise the two fight:
the solver's position correction pushes the palm out of a slope, the hold pulls it back, and both
ratchet up with the servos doing nothing). A released palm gets its ground contact back once clear.
"""

import numpy as np
import pytest

from controller.backend import GripperCommand, GripperState
from sim.world import World, WorldParams


def test_a_holding_foot_pushed_into_the_ground_is_carried_by_its_hold_alone(small_terrain):
    w = World(small_terrain)
    try:
        w.set_test_force(0, np.array([0.0, 0.0, -0.5]))
        w.step(800)
        feet, _ = w.contact_forces_n()
        assert np.linalg.norm(feet[0]) == 0.0
        assert w.hold_force_n[0, 2] == pytest.approx(0.5, abs=0.05)  # the hold pushes back up
        assert w.gripper_states[0] is GripperState.HOLDING and not w.detachments
    finally:
        w.close()


def test_a_released_foot_pressed_down_meets_the_ground_again(small_terrain):
    w = World(small_terrain, WorldParams(gripper_open_s=0.05))
    try:
        w.command_gripper(0, GripperCommand.OPEN)
        w.step(100)
        assert w.gripper_states[0] is GripperState.OPEN
        w.set_test_force(0, np.array([0.0, 0.0, -0.3]))
        w.step(800)
        feet, _ = w.contact_forces_n()
        assert feet[0, 2] > 0.02  # the ground, not a hold, now pushes the palm up (the servos take the rest)
        assert w.hold_force_n[0] == pytest.approx(np.zeros(3))
    finally:
        w.close()
