"""The command guard: the last gate before the motors. Whatever the plan and the smoother wished, what is
sent is finite, inside the joint limits (shrunk by the planners' margin), and at most ``max_step_rad``
from the last command on every joint.

- A wish with a NaN or an infinity is refused whole: the last command is sent again (the robot holds
  where it was told to be), and the refusal is counted in ``rejected``.
- A wish outside a joint's limits is clamped to the limit; one further than a step away is approached a
  step per cycle. Each is counted in ``clamped``.
- The step cap applies to each joint on its own: a joint that jumps does not slow the others.

Limits and step are the shipped config's.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.config import load_config
from controller.runtime.safety import CommandGuard, SafetyLimits

CFG = load_config()
STEP = CFG.safety.max_joint_step_rad


@pytest.fixture()
def guard(model):
    margin = CFG.robot.joint_limit_margin_rad
    g = CommandGuard(SafetyLimits(model.lower_rad + margin, model.upper_rad - margin, STEP,
                                  CFG.safety.max_missed_reads))
    g.reset(mid(g))
    return g


def mid(g: CommandGuard) -> np.ndarray:
    return 0.5 * (g.limits.lower_rad + g.limits.upper_rad)


def test_a_wish_inside_the_limits_and_within_a_step_passes_unchanged(guard):
    wish = guard.last_rad + np.linspace(-0.9, 0.9, 12) * STEP
    out = guard.safe(wish)
    np.testing.assert_array_equal(out, wish)
    np.testing.assert_array_equal(guard.last_rad, wish)
    assert guard.clamped == 0 and guard.rejected == 0


# ---------------------------------------------------------------------------------- non-finite wishes
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_setpoint_repeats_the_last_command_and_counts_as_rejected(guard, bad):
    sent = guard.safe(guard.last_rad + 0.5 * STEP).copy()  # the last command actually sent
    wish = sent + 0.5 * STEP
    wish[4] = bad  # one joint only: the whole command is refused, not just that joint
    out = guard.safe(wish)
    np.testing.assert_array_equal(out, sent)
    np.testing.assert_array_equal(guard.last_rad, sent)
    assert guard.rejected == 1 and guard.clamped == 0
    # the next good wish is rate limited from the command that was really sent
    out = guard.safe(sent + 0.5 * STEP)
    np.testing.assert_allclose(out, sent + 0.5 * STEP)


def test_a_run_of_nan_setpoints_holds_the_robot_where_it_was_every_cycle(guard):
    held = guard.last_rad.copy()
    for _ in range(10):
        np.testing.assert_array_equal(guard.safe(np.full(12, np.nan)), held)
    assert guard.rejected == 10


def test_a_command_of_the_wrong_size_is_refused_like_a_nan(guard):
    held = guard.last_rad.copy()
    np.testing.assert_array_equal(guard.safe(np.zeros(11)), held)
    assert guard.rejected == 1


# ---------------------------------------------------------------------------------- joint limits
def test_a_setpoint_past_a_joint_limit_is_clamped_to_the_limit(guard):
    lo, hi = guard.limits.lower_rad, guard.limits.upper_rad
    start = mid(guard)
    start[2] = hi[2] - 0.5 * STEP  # within a step of the knee's upper limit ...
    start[7] = lo[7] + 0.5 * STEP  # ... and of another joint's lower one
    guard.reset(start)
    wish = start.copy()
    wish[2] = hi[2] + 1.0  # far beyond
    wish[7] = lo[7] - 1.0
    out = guard.safe(wish)
    assert out[2] == hi[2] and out[7] == lo[7]
    others = np.ones(12, bool)
    others[[2, 7]] = False
    np.testing.assert_array_equal(out[others], start[others])
    assert guard.clamped == 1 and guard.rejected == 0


def test_a_far_setpoint_past_a_limit_is_approached_a_step_a_cycle_and_never_passed(guard):
    hi = guard.limits.upper_rad
    wish = guard.last_rad.copy()
    wish[5] = hi[5] + 2.0
    trace = [guard.safe(wish)[5] for _ in range(int((hi[5] - guard.last_rad[5]) / STEP) + 20)]
    assert max(trace) == hi[5] and trace[-1] == hi[5]
    assert np.max(np.diff(trace)) <= STEP + 1e-15


def test_reset_takes_the_measured_position_into_the_limits(guard):
    lo, hi = guard.limits.lower_rad, guard.limits.upper_rad
    measured = mid(guard)
    measured[0] = hi[0] + 0.3  # a joint found outside the margin at start-up
    guard.reset(measured)
    assert guard.last_rad[0] == hi[0] and np.all(guard.last_rad >= lo)


# ---------------------------------------------------------------------------------- the rate limit
def test_each_joints_step_is_capped_on_its_own(guard):
    last = guard.last_rad.copy()
    wish = last.copy()
    wish[0] += 10 * STEP  # a jump up
    wish[5] -= 3 * STEP  # a jump down
    wish[9] += 0.25 * STEP  # a small step: not slowed by the others' jumps
    out = guard.safe(wish)
    assert out[0] == pytest.approx(last[0] + STEP, abs=1e-15)
    assert out[5] == pytest.approx(last[5] - STEP, abs=1e-15)
    assert out[9] == wish[9]
    untouched = np.ones(12, bool)
    untouched[[0, 5, 9]] = False
    np.testing.assert_array_equal(out[untouched], last[untouched])
    assert guard.clamped == 1


def test_a_jump_in_the_plan_reaches_the_motors_as_a_ramp_of_whole_steps(guard):
    last = guard.last_rad.copy()
    wish = last + 0.2  # a 0.2 rad jump on every joint: 4 steps of 0.05 rad
    sent = np.array([guard.safe(wish).copy() for _ in range(6)])
    steps = np.diff(np.vstack([last, sent]), axis=0)
    n = int(np.ceil(0.2 / STEP - 1e-9))
    np.testing.assert_allclose(steps[:n - 1], STEP, atol=1e-12)
    np.testing.assert_allclose(sent[n - 1:], np.broadcast_to(wish, sent[n - 1:].shape), atol=1e-12)
    assert np.max(np.abs(steps)) <= STEP + 1e-12
