"""The two-arm robot standing on one pinch of the air table (docs/air-table.md, "A lone pinch"): the
probe a comparison of the planners on this robot rests on.

The world is built from ``zerog_arms.toml``; its servos hold the spawn's joints, the front pinch opens, and
the rear shoulder's command steps by a small angle, then stays. Nothing else acts in the table's plane, so
whatever the platform does after the step is the world's own doing: the controller plays no part.

What a physical rig does is known without a simulator. Internal torques (the servos) cannot change the
robot's angular momentum about the post; only the pinch's torque about it can. So on a free pivot (a
pinch that resists no turn) the step reorients the platform a little and it stops: the momentum about the
post stays zero. And a pinch whose friction exceeds the step's torque holds the gripper: the platform's
angle is then the gripper's less the joints' (a planar chain), so it turns by about the step (what the
servos' static errors leave of it) and stays there."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pybullet as p

from controller.backend import GripperCommand
from controller.config import CONFIG_DIR, load_config
from sim.air_table import angle_about_y

FREE_STEP_RAD = 0.02  # the rear shoulder's command step on a free pivot: 1.1 deg
HELD_STEP_RAD = 0.004  # on the shipped pinch: 0.04 N m of servo torque (kp 10), under its 0.1 N m friction
FRONT, REAR_SHOULDER = 0, 2  # limb 0 is the front arm; joints: front shoulder, elbow, rear shoulder, elbow


def _turn_after_step_deg(step_rad: float, pinch_torque_nm: float | None = None) -> list[float]:
    """The platform's turn about the table's normal (deg, from just before the step), each 0.5 s for 5 s."""
    from controller.cli import sim_setup

    cfg = load_config(CONFIG_DIR / "zerog_arms.toml")
    if pinch_torque_nm is not None:
        air = dataclasses.replace(cfg.sim.air_table, pinch_torque_nm=pinch_torque_nm)
        cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, air_table=air))
    world = sim_setup.build_sim(cfg).world
    try:
        def angle_deg() -> float:
            q = p.getBasePositionAndOrientation(world._robot, physicsClientId=world._cid)[1]
            return math.degrees(angle_about_y(q))

        q = np.array(world.spawn.joint_pos_rad)
        world.set_servos(q)
        world.step(500)
        world.command_gripper(FRONT, GripperCommand.OPEN)
        world.step(600)  # opened (0.5 s) and settled: the rear pinch alone holds the robot
        before = angle_deg()
        q[REAR_SHOULDER] += step_rad
        world.set_servos(q)
        turns = []
        for _ in range(10):
            world.step(500)
            turns.append(angle_deg() - before)
        assert not world.detachments, "the rear pinch let go: the probe measures a robot that stays held"
        return turns
    finally:
        world.close()


def test_on_a_free_pivot_a_servo_step_reorients_the_platform_and_it_stops():
    turns = _turn_after_step_deg(FREE_STEP_RAD, pinch_torque_nm=1e-6)
    assert 0.1 < abs(turns[-1]) < 2 * math.degrees(FREE_STEP_RAD)  # reoriented by the step, less than twice it
    assert max(turns[4:]) - min(turns[4:]) < 0.05  # and still over the last 2.5 s (deg)


def test_a_pinch_holding_its_turn_keeps_the_platform_within_twice_the_step():
    """Held, the platform turns by about the step and rings a little about it on the hold's light damping
    (the paper's 1 N s/m): never twice the step. Before the heading fix (sim.air_table.angle_about_y) the
    rear pinch's clamp read noise for its angle, and the platform ratcheted 13 deg round it in 5 s."""
    turns = _turn_after_step_deg(HELD_STEP_RAD)
    assert max(abs(t) for t in turns) < 2 * math.degrees(HELD_STEP_RAD)  # the step is 0.23 deg
