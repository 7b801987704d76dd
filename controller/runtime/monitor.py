"""IMU reaction monitor: watches the base accelerations the robot's own motion causes.

On an asteroid the grippers, not gravity, hold the robot down; a base acceleration a needs about
M a of grip. The monitor low-pass filters the IMU's linear acceleration (with the expected reading at
rest, -g in the base frame, removed) and angular velocity, derives the angular acceleration, and
grades the larger of the two against the configured limits: NORMAL, WARN (log), SLOW (time-scale the
rest of the swing), STOP (hold, grippers closed). A level is held for ``hold_s`` after the signal
drops, so one spike does not make the gait flicker.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from controller.backend import ImuSample
from controller.runtime.smoothing import all_finite


class Reaction(enum.IntEnum):
    """Monitor levels, ordered: a higher level overrides a lower one."""

    NORMAL = 0
    WARN = 1
    SLOW = 2
    STOP = 3


@dataclass(frozen=True)
class MonitorLimits:
    """Thresholds (base frame magnitudes) and filtering."""

    lin_warn_m_s2: float
    lin_slow_m_s2: float
    lin_stop_m_s2: float
    ang_warn_rad_s2: float
    ang_slow_rad_s2: float
    ang_stop_rad_s2: float
    filter_hz: float
    hold_s: float = 0.5


@dataclass(frozen=True)
class MonitorEvent:
    """A change of level, with the signals behind it."""

    t_s: float
    level: Reaction
    lin_acc_m_s2: float
    ang_acc_rad_s2: float


class ReactionMonitor:
    """Grades each IMU sample; keeps the filtered signals for telemetry."""

    def __init__(self, limits: MonitorLimits, period_s: float,
                 gravity_base_m_s2: np.ndarray | None = None) -> None:
        self.limits = limits
        self.period_s = period_s
        rc = 1.0 / (2.0 * math.pi * limits.filter_hz)
        self._a = period_s / (period_s + rc)  # first-order low-pass coefficient
        self._at_rest = np.zeros(3) if gravity_base_m_s2 is None else -np.asarray(gravity_base_m_s2, float)
        self._lin = np.zeros(3)
        self._gyro = np.zeros(3)
        self._gyro_prev = np.zeros(3)
        self._ang_acc = np.zeros(3)
        self._primed = False
        self.level = Reaction.NORMAL
        self._level_since_s = -math.inf
        self._raw_level = Reaction.NORMAL
        self.lin_acc_m_s2 = 0.0  # filtered magnitudes, for telemetry
        self.ang_acc_rad_s2 = 0.0
        self.events: list[MonitorEvent] = []

    def reset(self) -> None:
        """Forget the filter state (after a stop, or when the IMU came back)."""
        self._primed = False
        self.level = Reaction.NORMAL
        self._level_since_s = -math.inf

    def update(self, t_s: float, imu: ImuSample) -> Reaction:
        """Filter one sample and return the level in force now. Invalid or non-finite samples are ignored."""
        if not imu.valid or not (all_finite(imu.linear_acc_m_s2) and all_finite(imu.angular_vel_rad_s)):
            return self.level
        a = self._a
        lin = np.asarray(imu.linear_acc_m_s2) - self._at_rest
        gyro = np.asarray(imu.angular_vel_rad_s)
        if not self._primed:
            self._lin[:] = lin
            self._gyro[:] = gyro
            self._gyro_prev[:] = gyro
            self._ang_acc[:] = 0.0
            self._primed = True
        else:
            self._lin += a * (lin - self._lin)
            self._gyro_prev[:] = self._gyro
            self._gyro += a * (gyro - self._gyro)
            self._ang_acc += a * ((self._gyro - self._gyro_prev) / self.period_s - self._ang_acc)
        self.lin_acc_m_s2 = math.sqrt(float(self._lin @ self._lin))
        self.ang_acc_rad_s2 = math.sqrt(float(self._ang_acc @ self._ang_acc))
        lim = self.limits
        raw = max(grade(self.lin_acc_m_s2, lim.lin_warn_m_s2, lim.lin_slow_m_s2, lim.lin_stop_m_s2),
                  grade(self.ang_acc_rad_s2, lim.ang_warn_rad_s2, lim.ang_slow_rad_s2, lim.ang_stop_rad_s2))
        self._raw_level = raw
        if raw >= self.level:
            if raw > self.level:
                self._set(t_s, raw)
            self._level_since_s = t_s
        elif t_s - self._level_since_s >= lim.hold_s:
            self._set(t_s, raw)
            self._level_since_s = t_s
        return self.level

    def _set(self, t_s: float, level: Reaction) -> None:
        self.level = level
        self.events.append(MonitorEvent(t_s, level, self.lin_acc_m_s2, self.ang_acc_rad_s2))


def grade(value: float, warn: float, slow: float, stop: float) -> Reaction:
    """The level ``value`` reaches against increasing warn, slow and stop thresholds (the IMU monitor's
    and the hold-force guard's rule)."""
    if value >= stop:
        return Reaction.STOP
    if value >= slow:
        return Reaction.SLOW
    if value >= warn:
        return Reaction.WARN
    return Reaction.NORMAL
