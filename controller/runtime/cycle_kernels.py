"""Compiled per-cycle kernels of the command guard and the IMU monitor.

On 3 or 12 values a numpy call costs its wrapper (~1 us each), not its arithmetic: the guard's clip,
step limit and checks were ~10 numpy calls a cycle and the monitor's filter ~15. One compiled pass
each does the same arithmetic in a few microseconds (numba, cached on disk like the planner's).
Arrays in are float64 and C-contiguous (``controller.kernel_arrays.kernel_array``).
"""

from __future__ import annotations

import math

from numba import njit

from controller.planning.trajectory_kernel import interpolate_into

GUARD_OK, GUARD_CLAMPED, GUARD_REJECTED = 0, 1, 2


@njit(cache=True)
def guard_command(wish, lower, upper, max_step, last, out):  # pragma: no cover (compiled)
    """The safe command for ``wish``: inside [lower, upper] and within ``max_step`` of ``last``,
    written to ``out`` and into ``last``. A wish with any non-finite value is refused whole (``out``
    and ``last`` hold the last command). Returns GUARD_OK, GUARD_CLAMPED (some value moved) or
    GUARD_REJECTED."""
    n = wish.shape[0]
    for k in range(n):
        if not math.isfinite(wish[k]):
            for j in range(n):
                out[j] = last[j]
            return GUARD_REJECTED
    moved = False
    for k in range(n):
        v = min(max(wish[k], lower[k]), upper[k])
        v = min(max(v, last[k] - max_step), last[k] + max_step)
        if v != wish[k]:
            moved = True
        out[k] = v
        last[k] = v
    return GUARD_CLAMPED if moved else GUARD_OK


@njit(cache=True)
def monitor_filter(lin_raw, gyro_raw, at_rest, a, period_s, primed, lin, gyro, ang_acc):  # pragma: no cover
    """One IMU sample into the monitor's first-order low-pass filters (in place): the linear acceleration
    less its at-rest reading, the angular velocity, and the angular acceleration as the filtered rate's
    difference. Returns (|linear acceleration| m/s^2, |angular acceleration| rad/s^2), or (-1, -1) for
    a sample with a non-finite value (not used, the filters keep their state). ``primed`` False starts
    the filters at this sample."""
    for k in range(3):
        if not (math.isfinite(lin_raw[k]) and math.isfinite(gyro_raw[k])):
            return -1.0, -1.0
    for k in range(3):
        x = lin_raw[k] - at_rest[k]
        if not primed:
            lin[k] = x
            gyro[k] = gyro_raw[k]
            ang_acc[k] = 0.0
        else:
            lin[k] += a * (x - lin[k])
            prev = gyro[k]
            gyro[k] += a * (gyro_raw[k] - gyro[k])
            ang_acc[k] += a * ((gyro[k] - prev) / period_s - ang_acc[k])
    return (math.sqrt(lin[0] * lin[0] + lin[1] * lin[1] + lin[2] * lin[2]),
            math.sqrt(ang_acc[0] * ang_acc[0] + ang_acc[1] * ang_acc[1] + ang_acc[2] * ang_acc[2]))


@njit(cache=True)
def sample_trajectory(joints, vel, acc, has_acc, t_s, dt_s, scale, scale_dot, offset, keep, dkeep, ddkeep,
                      out_p, out_v, out_a):  # pragma: no cover (compiled)
    """A plan's setpoint at ``t_s`` (clamped to its ends; between samples by
    :func:`controller.planning.trajectory_kernel.interpolate_into`: linear, or cubic Hermite), plus
    a fading start offset (``keep * offset``, with its rates), with velocity and acceleration scaled by
    the trajectory clock's rate ``scale`` (a slowed or paused clock) and, on the acceleration, the
    rate's own change ``scale_dot`` (1/s: a clock slowing down decelerates along the path). ``acc`` is used when
    ``has_acc``; otherwise the acceleration is the velocities' difference. At or past the end the
    target is at rest. Into out_p, out_v, out_a (n,). The per-cycle sample: as numpy calls on 12 values
    it was ~10 calls and their temporaries."""
    interpolate_into(joints, vel, acc, has_acc, t_s, dt_s, out_p, out_v, out_a, True)
    at_end = t_s >= (joints.shape[0] - 1) * dt_s
    s2 = scale * scale
    for j in range(joints.shape[1]):
        v = out_v[j]
        out_p[j] += keep * offset[j]
        if at_end:
            out_v[j] = 0.0
            out_a[j] = 0.0
        else:
            out_v[j] = (v + dkeep * offset[j]) * scale
            out_a[j] = (out_a[j] + ddkeep * offset[j]) * s2 + (v + dkeep * offset[j]) * scale_dot
