"""Ruckig smoothing: what reaches the motors is jerk-limited, inside the limits, and finite."""

import numpy as np
import pytest

from controller.runtime.smoothing import JointSmoother, SmoothingError, SmoothingLimits

DT = 0.002
LIM = SmoothingLimits(2.0, 10.0, 100.0, np.full(3, -1.0), np.full(3, 1.0))


def follow(target, cycles, smoother=None):
    s = smoother or JointSmoother(3, DT, LIM)
    if smoother is None:
        s.reset(np.zeros(3))
    out = [s.update(target).copy() for _ in range(cycles)]
    return np.array(out), s


def test_a_step_in_the_target_becomes_a_jerk_limited_move():
    pos, _ = follow(np.array([0.8, -0.5, 0.1]), 1500)
    vel = np.diff(pos, axis=0) / DT
    acc = np.diff(vel, axis=0) / DT
    jerk = np.diff(acc, axis=0) / DT
    assert np.max(np.abs(vel)) <= 2.0 * 1.001
    assert np.max(np.abs(acc)) <= 10.0 * 1.01
    assert np.max(np.abs(jerk)) <= 100.0 * 1.05
    np.testing.assert_allclose(pos[-1], [0.8, -0.5, 0.1], atol=1e-9)


def test_a_target_outside_the_limits_is_approached_but_never_passed():
    pos, _ = follow(np.array([3.0, -3.0, 0.0]), 2000)
    assert np.all(pos <= 1.0) and np.all(pos >= -1.0)
    np.testing.assert_allclose(pos[-1], [1.0, -1.0, 0.0], atol=1e-9)


@pytest.mark.parametrize("bad, message", [
    (np.array([0.0, np.nan, 0.0]), "non-finite value at joint index \\[1\\]"),
    (np.array([0.0, np.inf, 0.0]), "non-finite"),
    (np.zeros(4), "expected 3 values"),
])
def test_bad_targets_are_refused_with_a_clear_error(bad, message):
    s = JointSmoother(3, DT, LIM)
    s.reset(np.zeros(3))
    with pytest.raises(SmoothingError, match=message):
        s.update(bad)


def sine_plan():
    t = np.arange(0, 2.0, DT)
    w = np.pi  # 0.5 Hz, 0.3 rad: peak 0.94 rad/s, 3 rad/s^2, 9 rad/s^3, all inside the limits
    ones = np.ones(3)
    return (0.3 * np.sin(w * t)[:, None] * ones, 0.3 * w * np.cos(w * t)[:, None] * ones,
            -0.3 * w * w * np.sin(w * t)[:, None] * ones)


def test_a_smooth_plan_within_the_limits_is_followed_closely():
    plan, vel, acc = sine_plan()
    s = JointSmoother(3, DT, LIM)
    s.reset(plan[0], vel[0])
    out = np.array([s.update(p, v, a).copy() for p, v, a in zip(plan[1:], vel[1:], acc[1:])])
    assert np.max(np.abs(out - plan[1:])) < 1e-3


def test_a_moving_target_without_its_acceleration_is_tracked_poorly():
    """Why the controller hands Ruckig the plan's acceleration: without it the same plan lags by ~0.2 rad."""
    plan, vel, _ = sine_plan()
    s = JointSmoother(3, DT, LIM)
    s.reset(plan[0], vel[0])
    out = np.array([s.update(p, v).copy() for p, v in zip(plan[1:], vel[1:])])
    assert np.max(np.abs(out - plan[1:])) > 0.05


def test_invalid_limits_are_refused():
    with pytest.raises(SmoothingError, match="max_jerk"):
        JointSmoother(3, DT, SmoothingLimits(2.0, 10.0, 0.0, np.full(3, -1.0), np.full(3, 1.0)))
