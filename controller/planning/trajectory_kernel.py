"""A trajectory's setpoint between its samples, compiled (numba): the one rule both the control loop's
per-cycle sample (:func:`controller.runtime.cycle_kernels.sample_trajectory`) and
:meth:`controller.planning.step.Trajectory.sample_into` use.

- Samples every control period (a swing, no accelerations given): positions and velocities are
  interpolated linearly, the acceleration is the velocities' difference.
- Sparser samples with accelerations (a base move every 20 ms): position and velocity are the cubic
  Hermite spline through the samples and their rates, the acceleration is interpolated linearly.
  Linear interpolation of both there disagrees with itself (the position moves at the chord's rate,
  not at the velocity given, by up to a/8 dt), and a jerk-limited smoother fed the two corrected that
  error on every cycle.

Numba caches a kernel by its own file: after editing this one, a stale cache of the kernel that inlines
it (``sample_trajectory``) is cleared by touching that kernel's file or removing ``__pycache__``.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, inline="always")  # inlined into the loop's sample_trajectory: no call between them
def interpolate_into(joints, vel, acc, has_acc, t_s, dt_s, out_p, out_v, out_a, want_acc):  # pragma: no cover
    """The setpoint at ``t_s`` (clamped to the samples' span) into out_p, out_v (n,) and, when
    ``want_acc``, out_a. joints, vel (K, n) and, when ``has_acc``, acc (K, n): samples ``dt_s`` apart."""
    last = joints.shape[0] - 1
    k_f = min(max(t_s / dt_s, 0.0), last * 1.0)
    k = min(int(k_f), last - 1)
    w = k_f - k
    w2, w3 = w * w, w * w * w
    h00, h10, h01, h11 = 2.0 * w3 - 3.0 * w2 + 1.0, w3 - 2.0 * w2 + w, 3.0 * w2 - 2.0 * w3, w3 - w2
    d00, d10, d01, d11 = 6.0 * (w2 - w), 3.0 * w2 - 4.0 * w + 1.0, 6.0 * (w - w2), 3.0 * w2 - 2.0 * w
    for j in range(joints.shape[1]):
        if has_acc:  # cubic Hermite through the samples and their rates; the acceleration interpolated
            p0, p1, v0, v1 = joints[k, j], joints[k + 1, j], vel[k, j], vel[k + 1, j]
            out_p[j] = h00 * p0 + h10 * dt_s * v0 + h01 * p1 + h11 * dt_s * v1
            out_v[j] = (d00 * p0 + d01 * p1) / dt_s + d10 * v0 + d11 * v1
            if want_acc:
                out_a[j] = acc[k, j] * (1.0 - w) + w * acc[k + 1, j]
        else:
            out_p[j] = joints[k, j] * (1.0 - w) + w * joints[k + 1, j]
            out_v[j] = vel[k, j] * (1.0 - w) + w * vel[k + 1, j]
            if want_acc:
                out_a[j] = (vel[k + 1, j] - vel[k, j]) / dt_s
