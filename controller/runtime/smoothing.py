"""Jerk-limited smoothing of joint setpoints with Ruckig, plus the checks Ruckig does not make.

Ruckig (community edition) does not check list lengths or NaN, and ignores position limits; a bad
input can raise from inside it. So every target is validated and clamped to the joint limits first,
and every output is checked again before the caller may send it to a motor.

Ruckig smooths the *tracking error*, not the joint state. Handed a moving target as a state to reach
(position with a velocity), Ruckig plans the time-optimal way to arrive at that state as if it stood
still there; from just behind it at the same speed that way is to overshoot and come back, and a
joint 1 mrad behind a 0.6 rad/s target swung 0.11 rad off before it caught up (a walk lost a gripper
to one such swing). Here the target is taken to move on at its own velocity and acceleration over
each period, and Ruckig brings the error between the command and it to rest at zero: a plan that
is itself within the limits comes out unchanged, and a jump in the target (a new plan, a changed
time scale) is absorbed by a jerk-limited error that dies away.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from ruckig import InputParameter, OutputParameter, Result, Ruckig, RuckigError, Synchronization

from controller.errors import AstroclimbError
from controller.kernel_arrays import kernel_array


def clip_into(values: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float, out: np.ndarray) -> np.ndarray:
    """``np.clip`` without its wrapper overhead (~3x cheaper on 12 values; this runs every cycle)."""
    np.maximum(values, lo, out=out)
    return np.minimum(out, hi, out=out)


def all_finite(values: np.ndarray) -> bool:
    """True when no value is NaN or infinite (a sum is non-finite iff a term is, or it overflows)."""
    return math.isfinite(float(np.add.reduce(values)))


class SmoothingError(AstroclimbError):
    """A setpoint could not be smoothed (bad input, or Ruckig failed): the caller must hold."""


@dataclass(frozen=True)
class SmoothingLimits:
    """Per-joint kinematic limits (all joints share them) and the position box to stay in."""

    max_velocity_rad_s: float
    max_acceleration_rad_s2: float
    max_jerk_rad_s3: float
    lower_rad: np.ndarray  # (n,) already shrunk by the safety margin
    upper_rad: np.ndarray


class JointSmoother:
    """Online jerk-limited tracking of a moving joint target, one control period per :meth:`update`:
    Ruckig brings the error to the target (moving on at its own velocity and acceleration) to rest."""

    def __init__(self, n_joints: int, period_s: float, limits: SmoothingLimits) -> None:
        if not (np.isfinite(period_s) and period_s > 0):
            raise SmoothingError(f"control period must be > 0 s, got {period_s}")
        for name in ("max_velocity_rad_s", "max_acceleration_rad_s2", "max_jerk_rad_s3"):
            value = getattr(limits, name)
            if not (np.isfinite(value) and value > 0):
                raise SmoothingError(f"smoothing limit {name} must be > 0, got {value}")
        if np.shape(limits.lower_rad) != (n_joints,) or np.shape(limits.upper_rad) != (n_joints,) \
                or np.any(limits.lower_rad >= limits.upper_rad):
            raise SmoothingError("smoothing position limits must be (n,) arrays with lower < upper")
        self.n = n_joints
        self.limits = limits
        self._otg = Ruckig(n_joints, period_s)
        self._inp = InputParameter(n_joints)
        self._out = OutputParameter(n_joints)
        self.period_s = float(period_s)
        self._inp.synchronization = Synchronization.No  # each joint tracks its own target as fast as allowed
        zero = [0.0] * n_joints
        self._inp.target_position, self._inp.target_velocity, self._inp.target_acceleration = zero, zero, zero
        self._inp.max_jerk = [limits.max_jerk_rad_s3] * n_joints
        self.position_rad = np.zeros(n_joints)
        self.velocity_rad_s = np.zeros(n_joints)
        self.acceleration_rad_s2 = np.zeros(n_joints)
        self._target = np.zeros(n_joints)
        self._target_vel = np.zeros(n_joints)
        self._target_acc = np.zeros(n_joints)
        self._buf = np.zeros(n_joints)  # scratch: the loop allocates little
        self._zeros = np.zeros(n_joints)
        self._lower = kernel_array(limits.lower_rad)
        self._upper = kernel_array(limits.upper_rad)
        self._err = np.zeros((7, n_joints))  # error state (p, v, a) and its limits (v+, v-, a+, a-)
        self.ruckig_cycles = 0  # periods Ruckig planned (an error to correct)
        self.on_target_cycles = 0  # periods the command was on its target already (no Ruckig call)
        _error_state(self._zeros, self._zeros, self._zeros, self.position_rad, self.velocity_rad_s,
                     self.acceleration_rad_s2, self._lower, self._upper, 1.0,
                     1.0, 1.0, 1.0, self._target.copy(), self._target_vel.copy(), self._target_acc.copy(),
                     self._err.copy())  # load (or compile) the kernel now, not on the first cycle

    def reset(self, position_rad: np.ndarray, velocity_rad_s: np.ndarray | None = None) -> None:
        """Start from a measured state (at rest unless a velocity is given); position clamped to the limits."""
        pos = self._checked(position_rad, "reset position")
        vel = np.zeros(self.n) if velocity_rad_s is None else self._checked(velocity_rad_s, "reset velocity")
        clip_into(pos, self.limits.lower_rad, self.limits.upper_rad, self.position_rad)
        vmax = self.limits.max_velocity_rad_s
        clip_into(vel, -vmax, vmax, self.velocity_rad_s)
        self.acceleration_rad_s2[:] = 0.0

    def shift(self, delta_rad: np.ndarray) -> None:
        """Move the command's position by ``delta_rad`` (velocity and acceleration kept), clamped to the
        limits: a motion that was added to the command after smoothing (a hold check's draw) and now ends
        is taken over here, so the way back from it is jerk-limited, not a step."""
        delta = self._checked(delta_rad, "shift")
        np.add(self.position_rad, delta, out=self._buf)
        clip_into(self._buf, self.limits.lower_rad, self.limits.upper_rad, self.position_rad)

    def update(self, target_rad: np.ndarray, target_vel_rad_s: np.ndarray | None = None,
               target_acc_rad_s2: np.ndarray | None = None) -> np.ndarray:
        """Advance one period toward the target; returns the new (smoothed, in-limits) position.

        Give the target's velocity and acceleration when following a plan: a plan inside the limits is
        then reproduced exactly, while a moving target given with zero acceleration lags. The target is
        clamped into the joint limits (and its velocity and acceleration to the limits) first. The
        command's jerk stays within the limit; its velocity and acceleration within theirs, or within
        110 % of them while an error is corrected under a target that itself rides its limit. Raises
        SmoothingError for the wrong length or NaN/inf.
        """
        target = self._shaped(target_rad, "target position")
        vel = self._zeros if target_vel_rad_s is None else self._shaped(target_vel_rad_s, "target velocity")
        acc = self._zeros if target_acc_rad_s2 is None else self._shaped(target_acc_rad_s2, "target acceleration")
        lim, e = self.limits, self._err
        bad = _error_state(target, vel, acc, self.position_rad, self.velocity_rad_s, self.acceleration_rad_s2,
                           self._lower, self._upper, lim.max_velocity_rad_s, lim.max_acceleration_rad_s2,
                           lim.max_jerk_rad_s3, self.period_s, self._target, self._target_vel, self._target_acc, e)
        if bad >= 0:  # checked inside the kernel, before anything was changed
            what = ("target position", "target velocity", "target acceleration")[bad // self.n]
            raise SmoothingError(f"{what}: non-finite value at joint index {[bad % self.n]}")
        if bad == _ON_TARGET:  # the target is one jerk-limited period away: the command is the target
            self.on_target_cycles += 1
            self.position_rad[:] = self._target  # clamped into the box by the kernel
            self.velocity_rad_s[:] = self._target_vel
            self.acceleration_rad_s2[:] = self._target_acc
            return self.position_rad
        self.ruckig_cycles += 1
        inp = self._inp
        inp.current_position, inp.current_velocity, inp.current_acceleration = e[0].tolist(), e[1].tolist(), e[2].tolist()
        inp.max_velocity, inp.min_velocity = e[3].tolist(), e[4].tolist()
        inp.max_acceleration, inp.min_acceleration = e[5].tolist(), e[6].tolist()
        try:
            result = self._otg.update(self._inp, self._out)
        except (RuckigError, RuntimeError, ValueError) as exc:  # ValueError: codes the enum lacks
            raise SmoothingError(f"Ruckig rejected the target: {exc}") from exc
        if result not in (Result.Working, Result.Finished):
            raise SmoothingError(f"Ruckig failed with {result}")
        b = self._buf
        b[:] = self._out.new_position
        if not all_finite(b):
            raise SmoothingError("Ruckig produced a non-finite position")
        b += self._target
        clip_into(b, self.limits.lower_rad, self.limits.upper_rad, self.position_rad)
        self.velocity_rad_s[:] = self._out.new_velocity
        self.velocity_rad_s += self._target_vel
        self.acceleration_rad_s2[:] = self._out.new_acceleration
        self.acceleration_rad_s2 += self._target_acc
        return self.position_rad

    def _shaped(self, values: np.ndarray, what: str) -> np.ndarray:
        """(n,) float64, contiguous and writeable; finiteness is the kernel's to check."""
        arr = kernel_array(values)
        if arr.shape != (self.n,):
            raise SmoothingError(f"{what}: expected {self.n} values, got shape {arr.shape}")
        return arr

    def _checked(self, values: np.ndarray, what: str) -> np.ndarray:
        """(n,) float64, contiguous and writeable (one compiled kernel type: no compile mid-loop)."""
        arr = kernel_array(values)
        if arr.shape != (self.n,):
            raise SmoothingError(f"{what}: expected {self.n} values, got shape {arr.shape}")
        if not all_finite(arr):
            bad = np.flatnonzero(~np.isfinite(arr)).tolist()
            raise SmoothingError(f"{what}: non-finite value at joint index {bad}")
        return arr


_ON_TARGET = -2  # _error_state: every joint's error is below what a jerk-limited period can tell apart
ON_TARGET_FRACTION = 0.25  # tolerance, of what the jerk limit moves in one period: j dt^3 (p), j dt^2 (v)


@njit(cache=True)
def _error_state(target, vel, acc, pos, cur_vel, cur_acc, lower, upper, vmax, amax, jmax, dt, tp, tv, ta, err
                 ):  # pragma: no cover
    """The target clamped into the limits (tp, tv, ta), and Ruckig's input err (7, n): the command's
    error to that target taken one period back along its own velocity and acceleration (p, v, a), and
    the error's velocity and acceleration limits (max, min), which are the command's less what the
    target already uses, never under a tenth of them (a target riding its limit must still leave
    room to correct an error). One compiled pass: as two dozen numpy calls on 12 values it was ~40 us
    of the loop's cycle. Returns -1, or (before writing anything) the first non-finite input as
    ``which * n + joint`` (which: 0 position, 1 velocity, 2 acceleration).

    Returns -2 (``_ON_TARGET``) when the clamped target is where one period of constant jerk J,
    |J| <= the limit, takes the command from its state now: the error is then (-J dt^3 / 6, J dt^2 / 2,
    -J dt), up to ``ON_TARGET_FRACTION`` of the limit's own one-period figures in position (j dt^3) and
    velocity (j dt^2), i.e. 2e-7 rad and 1e-4 rad/s here. A plan inside the limits, followed, is that
    on most cycles; Ruckig would reproduce it, and the caller sends the target itself instead, saving
    the solver call and its list conversions (smoothing's p50 went from 36 to 11 us in a walk)."""
    n = target.shape[0]
    for k in range(n):
        if not np.isfinite(target[k]):
            return k
        if not np.isfinite(vel[k]):
            return n + k
        if not np.isfinite(acc[k]):
            return 2 * n + k
    for k in range(target.shape[0]):
        p = min(max(target[k], lower[k]), upper[k])
        v = min(max(vel[k], -vmax), vmax)
        a = min(max(acc[k], -amax), amax)
        # no feed-forward toward a limit the target is pinned at
        if (p <= lower[k] and v < 0.0) or (p >= upper[k] and v > 0.0):
            v = 0.0
        if p <= lower[k] or p >= upper[k]:
            a = 0.0
        # a target state a jerk-limited command can reach and stay in the limits after: |v| + a^2 / (2 j)
        # <= v_max (accelerating, it would pass v_max after the target; decelerating, it was above
        # v_max just before it), so the acceleration is scaled down where it is not
        room = np.sqrt(2.0 * jmax * max(vmax - abs(v), 0.0))
        a = min(max(a, -room), room)
        tp[k], tv[k], ta[k] = p, v, a
        err[0, k] = pos[k] - (p - v * dt + 0.5 * a * dt * dt)
        err[1, k] = cur_vel[k] - (v - a * dt)
        err[2, k] = cur_acc[k] - a
        err[3, k] = max(vmax - v, 0.1 * vmax)
        err[4, k] = -max(vmax + v, 0.1 * vmax)
        err[5, k] = max(amax - a, 0.1 * amax)
        err[6, k] = -max(amax + a, 0.1 * amax)
    # on target: the target is where one period of constant jerk J, |J| <= j, takes the command
    # (err = (-J dt^3 / 6, J dt^2 / 2, -J dt)), up to ON_TARGET_FRACTION of j's own one-period figures
    tol_v = ON_TARGET_FRACTION * jmax * dt * dt
    tol_p = tol_v * dt
    for k in range(n):
        jerk = -err[2, k] / dt
        if abs(jerk) > jmax:
            return -1
        if abs(err[1, k] - 0.5 * jerk * dt * dt) > tol_v:
            return -1
        if abs(err[0, k] + jerk * dt * dt * dt / 6.0) > tol_p:
            return -1
    return _ON_TARGET
