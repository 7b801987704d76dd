"""The compiled per-cycle kernels compute what the numpy formulas they replace computed (written out
here as the reference), and the stage profile accounts for every update."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.planning.step import Trajectory
from controller.runtime.cycle_kernels import (GUARD_CLAMPED, GUARD_OK, GUARD_REJECTED, guard_command,
                                              monitor_filter, sample_trajectory)

RNG = np.random.default_rng(7)


def test_the_guard_clips_into_the_box_then_into_the_step_and_refuses_a_non_finite_wish():
    lower, upper, step = np.full(12, -1.0), np.full(12, 1.0), 0.01
    for _ in range(200):
        last = RNG.uniform(-1, 1, 12)
        wish = last + RNG.normal(0, 0.02, 12) * RNG.integers(0, 2, 12) + RNG.normal(0, 2.0) * (RNG.random() < 0.1)
        expect = np.clip(np.clip(wish, lower, upper), last - step, last + step)
        out, kept = np.zeros(12), last.copy()
        status = guard_command(wish, lower, upper, step, kept, out)
        np.testing.assert_array_equal(out, expect)
        np.testing.assert_array_equal(kept, expect)
        assert status == (GUARD_OK if np.array_equal(expect, wish) else GUARD_CLAMPED)
    last = np.zeros(12)
    wish = np.zeros(12)
    wish[4] = math.nan
    out = np.ones(12)
    assert guard_command(wish, lower, upper, step, last, out) == GUARD_REJECTED
    np.testing.assert_array_equal(out, last)


def test_the_monitor_filter_is_the_first_order_low_pass_it_replaced():
    a, dt = 0.2, 0.002
    at_rest = np.array([0.0, 0.0, 9.81])
    lin_ref, gyro_ref, ang_ref = np.zeros(3), np.zeros(3), np.zeros(3)
    lin, gyro, ang = np.zeros(3), np.zeros(3), np.zeros(3)
    for k in range(300):
        raw_lin, raw_gyro = RNG.normal(0, 0.3, 3) + at_rest, RNG.normal(0, 0.05, 3)
        x = raw_lin - at_rest
        if k == 0:
            lin_ref[:], gyro_ref[:], ang_ref[:] = x, raw_gyro, 0.0
        else:
            prev = gyro_ref.copy()
            lin_ref += a * (x - lin_ref)
            gyro_ref += a * (raw_gyro - gyro_ref)
            ang_ref += a * ((gyro_ref - prev) / dt - ang_ref)
        m_lin, m_ang = monitor_filter(raw_lin, raw_gyro, at_rest, a, dt, k > 0, lin, gyro, ang)
        np.testing.assert_allclose(lin, lin_ref, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(ang, ang_ref, rtol=1e-12, atol=1e-12)
        assert m_lin == pytest.approx(float(np.linalg.norm(lin_ref)), rel=1e-12)
        assert m_ang == pytest.approx(float(np.linalg.norm(ang_ref)), rel=1e-12)
    before = lin.copy()
    assert monitor_filter(np.array([math.nan, 0, 0]), np.zeros(3), at_rest, a, dt, True, lin, gyro, ang) == (-1.0, -1.0)
    np.testing.assert_array_equal(lin, before)  # a bad sample leaves the filter as it was


def interpolated(joints, vel, acc, dt, t):
    """The setpoint by hand, independent of the project's kernel: linear interpolation (np.interp) of
    samples every period; with accelerations, scipy's cubic Hermite spline and the accelerations np.interp'd."""
    from scipy.interpolate import CubicHermiteSpline

    times = np.arange(len(joints)) * dt
    if acc is None:
        p = np.array([np.interp(t, times, joints[:, j]) for j in range(joints.shape[1])])
        v = np.array([np.interp(t, times, vel[:, j]) for j in range(joints.shape[1])])
        k = min(int(t / dt), len(joints) - 2)
        return p, v, (vel[k + 1] - vel[k]) / dt
    spline = CubicHermiteSpline(times, joints, vel, axis=0)
    return spline(t), spline(t, 1), np.array([np.interp(t, times, acc[:, j]) for j in range(joints.shape[1])])


@pytest.mark.parametrize("with_acc", [True, False])
def test_a_trajectory_sample_is_the_interpolation_plus_the_fading_offset_scaled_by_the_clock(with_acc):
    k, n, dt = 40, 12, 0.02
    joints, vel = RNG.normal(0, 1, (k, n)), RNG.normal(0, 1, (k, n))
    acc = RNG.normal(0, 1, (k, n)) if with_acc else None
    traj = Trajectory(dt, joints, vel, np.zeros((k, 3)), np.zeros((k, 4)), acc)
    offset = RNG.normal(0, 0.01, n)
    p, v, a = np.zeros(n), np.zeros(n), np.zeros(n)
    for t in (0.0, 0.013, 0.4, 0.77, traj.duration_s, traj.duration_s + 0.5):
        keep, dkeep, ddkeep, scale, scale_dot = 0.7, -0.3, 0.1, 0.5, -2.5  # a clock slowing at 2.5 /s
        rp, rv, ra = interpolated(joints, vel, acc, dt, min(t, traj.duration_s))
        rp = rp + keep * offset
        ra = (ra + ddkeep * offset) * scale * scale + (rv + dkeep * offset) * scale_dot  # d/dt (v s) = a s^2 + v s'
        rv = (rv + dkeep * offset) * scale
        if t >= traj.duration_s:
            rv[:], ra[:] = 0.0, 0.0
        sample_trajectory(joints, vel, acc if with_acc else vel, with_acc, min(t, traj.duration_s), dt, scale,
                          scale_dot, offset, keep, dkeep, ddkeep, p, v, a)
        np.testing.assert_allclose(p, rp, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(v, rv, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(a, ra, rtol=1e-10, atol=1e-10)


def test_a_trajectory_with_accelerations_is_sampled_on_the_cubic_hermite_spline_of_its_samples_and_rates():
    """A base move comes every 20 ms with rates and accelerations: between samples its position is the
    cubic Hermite spline through them (scipy's, the reference) and its velocity that spline's slope, so
    the two agree (the position moves at the velocity given); the acceleration is interpolated."""
    from scipy.interpolate import CubicHermiteSpline

    k, n, dt = 30, 12, 0.02
    joints, vel, acc = RNG.normal(0, 1, (k, n)), RNG.normal(0, 1, (k, n)), RNG.normal(0, 1, (k, n))
    traj = Trajectory(dt, joints, vel, np.zeros((k, 3)), np.zeros((k, 4)), acc)
    spline = CubicHermiteSpline(np.arange(k) * dt, joints, vel, axis=0)
    p, v, a = np.zeros(n), np.zeros(n), np.zeros(n)
    zero = np.zeros(n)
    for t in (0.0, 0.013, 0.4, 0.411, 0.57, traj.duration_s):
        for sample in ("kernel", "python"):
            if sample == "kernel":
                sample_trajectory(joints, vel, acc, True, t, dt, 1.0, 0.0, zero, 0.0, 0.0, 0.0, p, v, a)
            else:
                traj.sample_into(t, p, v, a)
            np.testing.assert_allclose(p, spline(t), rtol=1e-10, atol=1e-12)
            if t < traj.duration_s or sample == "python":  # (the kernel puts the end at rest)
                np.testing.assert_allclose(v, spline(t, 1), rtol=1e-10, atol=1e-10)
            j = min(int(t / dt), k - 2)
            w = t / dt - j
            if t < traj.duration_s:
                np.testing.assert_allclose(a, (1 - w) * acc[j] + w * acc[j + 1], rtol=1e-12, atol=1e-12)


class StepClock:
    """A clock a test moves by hand: each call returns the time it was last set to."""

    def __init__(self) -> None:
        self.t_s = 100.0

    def __call__(self) -> float:
        return self.t_s


def test_the_stage_profile_times_each_stage_keeps_the_last_cycles_and_sums_to_the_update():
    """Cycle c (0..9) spends (c + 1) (k + 1) ms in stage k, and 50 ms between updates (outside them). A ring
    of 8 keeps cycles 2..9: stage k's times there are (k + 1) x 3..10 ms, so by hand its median and mean are
    (k + 1) x 6.5 ms and its 99th percentile (numpy's linear rule: rank 0.99 x 7 = 6.93 between 9 and 10)
    (k + 1) x 9.93 ms. Each row sums to its update's time; the gap between updates is nobody's."""
    from controller.runtime.profile import STAGES, StageProfile

    prof = StageProfile(capacity=8)
    clock = StepClock()
    prof._clock = clock  # the profile's time source (time.perf_counter): moved by hand here
    for c in range(10):
        clock.t_s += 0.050  # between updates
        prof.start()
        for k in range(len(STAGES)):
            clock.t_s += (c + 1) * (k + 1) * 1e-3
            prof.mark(k)
        prof.end()
    assert prof.count == 10
    stage_sum = sum(k + 1 for k in range(len(STAGES)))
    kept = sorted(prof.rows.sum(axis=1))  # cycles 8 and 9 overwrote the rows of cycles 0 and 1
    assert kept == pytest.approx([(c + 1) * stage_sum * 1e-3 for c in range(2, 10)], rel=1e-9)
    stats = prof.stats()
    assert list(stats) == list(STAGES)
    for k, name in enumerate(STAGES):
        assert stats[name]["p50_s"] == pytest.approx((k + 1) * 6.5e-3, rel=1e-9), name
        assert stats[name]["mean_s"] == pytest.approx((k + 1) * 6.5e-3, rel=1e-9), name
        assert stats[name]["p99_s"] == pytest.approx((k + 1) * 9.93e-3, rel=1e-9), name


def test_a_stage_marked_twice_in_a_cycle_adds_both_spans_and_a_new_cycle_starts_from_zero():
    from controller.runtime.profile import STAGE_INDEX, StageProfile

    prof = StageProfile(capacity=4)
    clock = StepClock()
    prof._clock = clock
    prof.start()
    clock.t_s += 0.002
    prof.mark(STAGE_INDEX["grip"])
    clock.t_s += 0.001
    prof.mark(STAGE_INDEX["target"])
    clock.t_s += 0.003
    prof.mark(STAGE_INDEX["grip"])
    prof.end()
    row = prof.rows[0]
    assert row[STAGE_INDEX["grip"]] == pytest.approx(0.005) and row[STAGE_INDEX["target"]] == pytest.approx(0.001)
    assert row.sum() == pytest.approx(0.006)
    for _ in range(4):  # the ring comes round to row 0 again: start() clears it before the cycle adds to it
        prof.start()
        prof.end()
    assert prof.rows[0].sum() == 0.0
