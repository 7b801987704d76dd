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


def test_a_smooth_plan_within_the_limits_is_followed_exactly():
    plan, vel, acc = sine_plan()
    s = JointSmoother(3, DT, LIM)
    s.reset(plan[0], vel[0])
    out = np.array([s.update(p, v, a).copy() for p, v, a in zip(plan[1:], vel[1:], acc[1:])])
    assert np.max(np.abs(out - plan[1:])) < 1e-6


def test_a_moving_target_without_its_acceleration_lags_a_little():
    """Without the plan's acceleration the command still follows (its velocity carries it), a few
    mrad behind where the plan accelerates: the controller hands the smoother the acceleration too."""
    plan, vel, _ = sine_plan()
    s = JointSmoother(3, DT, LIM)
    s.reset(plan[0], vel[0])
    out = np.array([s.update(p, v).copy() for p, v in zip(plan[1:], vel[1:])])
    assert 1e-4 < np.max(np.abs(out - plan[1:])) < 5e-3


def _derivatives(pos):
    vel = np.diff(pos, axis=0) / DT
    acc = np.diff(vel, axis=0) / DT
    return vel, acc, np.diff(acc, axis=0) / DT


def test_a_joint_just_behind_a_moving_target_closes_the_gap_without_swinging_past():
    """1 mrad behind a target moving at 0.6 rad/s (the case a walk met at the end of a swing): the
    error only shrinks. Chasing the target as a state to reach, Ruckig's time-optimal way from there
    overshoots and comes back, and the joint swung ~0.11 rad off the plan."""
    t = np.arange(0.0, 0.6, DT)
    p = 0.44 + 0.62 * t - 0.47 * t * t - 5.0 / 6.0 * t ** 3
    v = 0.62 - 0.94 * t - 2.5 * t * t
    a = -0.94 - 5.0 * t
    lim = SmoothingLimits(4.8, 10.0, 100.0, np.full(1, -3.0), np.full(1, 3.0))
    s = JointSmoother(1, DT, lim)
    s.reset(np.array([p[0] - 1e-3]), np.array([v[0]]))
    out = np.array([s.update(p[k:k + 1], v[k:k + 1], a[k:k + 1])[0] for k in range(1, len(t))])
    err = np.abs(out - p[1:])
    assert err.max() <= 1e-3 + 1e-9
    assert err[-1] < 1e-9
    _, _, jerk = _derivatives(np.concatenate([[p[0] - 1e-3], out]))
    assert np.abs(jerk).max() <= 100.0 * 1.05


def test_a_jump_in_a_moving_target_is_absorbed_within_the_limits():
    """Mid-plan the target jumps by 0.2 rad (a new plan that does not start where the old one ends):
    the command stays jerk-, acceleration- and velocity-limited and then runs on the new plan."""
    plan, vel, acc = sine_plan()
    plan = plan.copy()
    plan[500:] += 0.2
    s = JointSmoother(3, DT, LIM)
    s.reset(plan[0], vel[0])
    out = np.array([s.update(p, v, a).copy() for p, v, a in zip(plan[1:], vel[1:], acc[1:])])
    v_out, a_out, j_out = _derivatives(np.vstack([plan[:1], out]))
    assert np.abs(v_out).max() <= 2.0 * 1.01
    assert np.abs(a_out).max() <= 10.0 * 1.02
    assert np.abs(j_out).max() <= 100.0 * 1.05
    assert np.abs(out[-200:] - plan[-200:]).max() < 1e-6


def test_invalid_limits_are_refused():
    with pytest.raises(SmoothingError, match="max_jerk"):
        JointSmoother(3, DT, SmoothingLimits(2.0, 10.0, 0.0, np.full(3, -1.0), np.full(3, 1.0)))


def test_a_plan_within_the_limits_needs_no_solver_and_a_jerkier_one_gets_it():
    """Following a plan that one period of jerk-limited motion can track, the command is the plan
    itself, without Ruckig (the loop's cheapest cycle); a target whose acceleration steps faster than
    the jerk limit allows goes through Ruckig, and what comes out stays jerk-limited."""
    plan, vel, acc = sine_plan()
    s = JointSmoother(3, DT, LIM)
    s.reset(plan[0], vel[0])
    out = np.array([s.update(p, v, a).copy() for p, v, a in zip(plan[1:], vel[1:], acc[1:])])
    assert s.ruckig_cycles <= 2 and s.on_target_cycles >= len(plan) - 3
    assert np.abs(_derivatives(out)[2]).max() <= 100.0 * 1.05
    # the same plan with its acceleration held over 40 ms steps: jumps of ~0.4 rad/s^2 in one period
    # (a jerk of ~190 rad/s^3 > 100) are Ruckig's, and the command stays within the jerk limit
    held = acc.copy()
    held[:] = acc[(np.arange(len(acc)) // 20) * 20]
    s = JointSmoother(3, DT, LIM)
    s.reset(plan[0], vel[0])
    out = np.array([s.update(p, v, a).copy() for p, v, a in zip(plan[1:], vel[1:], held[1:])])
    assert s.ruckig_cycles >= (len(plan) - 1) // 20 - 1
    assert np.abs(_derivatives(out)[2]).max() <= 100.0 * 1.05


def test_random_jumping_targets_never_fail_and_stay_jerk_limited():
    """Targets that jump every 80 ms to random states (any velocity and acceleration within the
    limits, many riding them) and move on as their state says: Ruckig never refuses, the command stays
    in the box and jerk-limited; its velocity may pass the limit while it corrects a jump under a target
    already moving near that limit, by at most ~30 % (the guard's per-cycle step limit stays the hard
    cap), its acceleration by at most 10 %."""
    rng = np.random.default_rng(11)
    s = JointSmoother(3, DT, LIM)
    s.reset(np.zeros(3))
    out = []
    for k in range(3000):
        if k % 40 == 0:  # a jump to a new state, then the target moves as its state says
            p = rng.uniform(-1.2, 1.2, 3)
            v = rng.choice([-2.0, 2.0, 0.0], 3) * rng.uniform(0.0, 1.0, 3)
            a = rng.choice([-10.0, 10.0], 3) * rng.uniform(0.5, 1.0, 3)
        p = p + v * DT + 0.5 * a * DT * DT
        v = v + a * DT
        a = np.where(np.abs(v) >= 2.0, 0.0, a)
        v = np.clip(v, -2.0, 2.0)
        out.append(s.update(p, v, a).copy())
    pos = np.array(out)
    vel, acc, jerk = _derivatives(pos)
    assert np.all(pos >= -1.0) and np.all(pos <= 1.0)
    # where the box clamps the command, its stop is the box's, not the smoother's: judge the rest
    free = np.abs(pos) < 1.0 - 1e-9
    free3 = free[:-2] & free[1:-1] & free[2:]
    free4 = free3[:-1] & free[3:]
    assert np.abs(vel).max() <= 2.0 * 1.3
    assert np.abs(acc[free3]).max() <= 10.0 * 1.1 * 1.02
    assert np.abs(jerk[free4]).max() <= 100.0 * 1.05


def test_read_only_and_strided_targets_are_taken_like_any_other():
    """A target handed as a read-only or strided view (a slice of a plan) smooths like a copy of it."""
    plan, vel, acc = sine_plan()
    a, b = JointSmoother(3, DT, LIM), JointSmoother(3, DT, LIM)
    a.reset(plan[0], vel[0])
    b.reset(plan[0], vel[0])
    wide = np.repeat(plan, 2, axis=1)  # every other column is the plan: a strided view
    for k in range(1, 50):
        ro = plan[k].copy()
        ro.flags.writeable = False
        np.testing.assert_array_equal(a.update(ro, vel[k], acc[k]), b.update(wide[k, ::2], vel[k], acc[k]))


def test_the_limits_follow_the_pace_so_a_faster_plan_passes_unchanged():
    """At [gait] time_scale 2 every planned acceleration is 1/f^2 and every jerk 1/f^3 of the paper's
    pace's (f = pace_factor): the acceleration and jerk limits grow alike and the velocity limit (the
    servos') stays. Held at the paper's limits, the same plan comes out lagging, then overshooting,
    which is what made a 2x swing strike the rock."""
    from controller.config import config_from_table
    from controller.runtime.params import smoothing_limits

    slow, fast = config_from_table({}), config_from_table({"gait": {"time_scale": 2.0}})
    f = fast.gait.pace_factor
    box = (np.full(3, -1.0), np.full(3, 1.0))
    lim1, lim2 = smoothing_limits(slow, *box), smoothing_limits(fast, *box)
    assert lim2.max_velocity_rad_s == lim1.max_velocity_rad_s
    assert lim2.max_acceleration_rad_s2 == pytest.approx(lim1.max_acceleration_rad_s2 / f ** 2)
    assert lim2.max_jerk_rad_s3 == pytest.approx(lim1.max_jerk_rad_s3 / f ** 3)
    # a plan near the paper's limits (0.05 rad at w: jerk 0.9 j_max, acceleration 0.74 a_max), sped up by
    # 1/f (its velocity, 1.3 rad/s, still inside the servos' 3)
    amp = 0.05
    w = (0.9 * lim1.max_jerk_rad_s3 / amp) ** (1 / 3) / f
    t = np.arange(0.0, 2 * np.pi / w, DT)
    plan = [amp * np.sin(w * t)[:, None] * np.ones(3), amp * w * np.cos(w * t)[:, None] * np.ones(3),
            -amp * w * w * np.sin(w * t)[:, None] * np.ones(3)]
    assert amp * w < lim2.max_velocity_rad_s
    for lim, follows in ((lim2, True), (lim1, False)):
        s = JointSmoother(3, DT, lim)
        s.reset(plan[0][0], plan[1][0])
        out = np.array([s.update(p, v, a).copy() for p, v, a in zip(*(x[1:] for x in plan))])
        off = np.abs(out - plan[0][1:]).max()
        assert (off < 1e-6) == follows, off


def test_a_shift_of_the_command_is_taken_back_jerk_limited_not_in_one_step():
    """A hold check's draw rides on the smoothed command; cancelled, it is handed to the smoother (shift)
    so the command comes back to its target within the jerk limit."""
    s = JointSmoother(3, DT, LIM)
    s.reset(np.zeros(3))
    s.shift(np.array([0.002, -0.001, 0.0]))
    np.testing.assert_allclose(s.position_rad, [0.002, -0.001, 0.0])
    pos, _ = follow(np.zeros(3), 400, s)
    pos = np.vstack([[0.002, -0.001, 0.0], pos])
    jerk = np.diff(pos, n=3, axis=0) / DT ** 3
    assert np.max(np.abs(jerk)) <= 100.0 * 1.05
    assert np.max(np.abs(np.diff(pos, axis=0)[0])) < 1e-6  # the first period barely moves
    np.testing.assert_allclose(pos[-1], 0.0, atol=1e-9)
