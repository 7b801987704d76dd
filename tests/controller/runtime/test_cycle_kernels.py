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
        rp, rv, ra = np.zeros(n), np.zeros(n), np.zeros(n)
        traj.sample_into(min(t, traj.duration_s), rp, rv, ra)
        rp += keep * offset
        ra = (ra + ddkeep * offset) * scale * scale + (rv + dkeep * offset) * scale_dot  # d/dt (v s) = a s^2 + v s'
        rv = (rv + dkeep * offset) * scale
        if t >= traj.duration_s:
            rv[:], ra[:] = 0.0, 0.0
        sample_trajectory(joints, vel, acc if with_acc else vel, with_acc, min(t, traj.duration_s), dt, scale,
                          scale_dot, offset, keep, dkeep, ddkeep, p, v, a)
        np.testing.assert_allclose(p, rp, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(v, rv, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(a, ra, rtol=1e-12, atol=1e-12)


def test_the_stage_profile_keeps_one_row_per_update_and_every_stage():
    from controller.runtime.profile import STAGES, StageProfile

    prof = StageProfile(capacity=8)
    for _ in range(10):
        prof.start()
        for k in range(len(STAGES)):
            prof.mark(k)
        prof.end()
    stats = prof.stats()
    assert prof.count == 10 and list(stats) == list(STAGES)
    assert all(v["p50_s"] >= 0.0 and v["p99_s"] >= v["p50_s"] for v in stats.values())

