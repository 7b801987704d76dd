"""The gait machine of a goal-directed walk: each step's limb is the one its plan chose, and the walk ends
when the goal is reached rather than after a fixed number of steps."""

from __future__ import annotations

from controller.backend import GripperState
from controller.runtime.gait import GaitInputs, GaitStateMachine, GaitTimeouts, Phase

H, O = GripperState.HOLDING, GripperState.OPEN
LIMBS = ("lf", "lh", "rh", "rf")


def tick(m: GaitStateMachine, t: float, grippers=(H, H, H, H), **kw) -> Phase:
    kw.setdefault("plan_ready", True)
    return m.tick(GaitInputs(t_s=t, grippers=grippers, init_reached=True, **kw))


def test_without_a_choice_the_limb_is_the_gait_orders():
    m = GaitStateMachine(("lh", "rh", "lf", "rf"), LIMBS, 80, GaitTimeouts(1.0, 1.0, 2, 0.0))
    assert m.limb == "lh" and m.limb_index == 1


def test_the_limb_a_plan_chose_swings_in_its_step():
    m = GaitStateMachine(("lh", "rh", "lf", "rf"), LIMBS, 80, GaitTimeouts(1.0, 1.0, 2, 0.0))
    m.choose(0, "rf")
    assert m.limb == "rf" and m.limb_index == 3
    tick(m, 0.0)
    assert m.phase is Phase.RELEASE
    assert tick(m, 0.1, (H, H, H, O)) is Phase.SWING  # rf's gripper opened: its swing starts


def test_a_goal_reached_between_steps_ends_the_walk_at_once_with_its_reason():
    m = GaitStateMachine(("lh", "rh", "lf", "rf"), LIMBS, 80, GaitTimeouts(1.0, 1.0, 2, 0.0))
    m.finish(0.0, "goal reached: base 1.0 mm from it")
    assert m.phase is Phase.DONE and m.transitions[-1].cause.startswith("goal reached")


def test_a_goal_reached_during_a_step_ends_the_walk_when_its_base_move_ends():
    m = GaitStateMachine(("lh", "rh", "lf", "rf"), LIMBS, 80, GaitTimeouts(1.0, 1.0, 2, 0.0))
    m.choose(0, "lh")
    tick(m, 0.0)
    tick(m, 0.1, (H, O, H, H))
    assert m.phase is Phase.SWING
    m.finish(0.2, "goal reached: base 2.0 mm from it")
    assert m.phase is Phase.SWING  # the step under way finishes first
    assert tick(m, 1.0, (H, O, H, H), trajectory_done=True) is Phase.GRASP
    assert tick(m, 1.1) is Phase.BASE_MOVE
    assert tick(m, 2.0, trajectory_done=True) is Phase.DONE
    assert m.step == 1 and m.transitions[-1].cause == "goal reached: base 2.0 mm from it"
