"""The IMU reaction monitor, sample by sample: what it filters, what it grades, how long it holds a level.

On an asteroid the grippers, not gravity, hold the robot down, so the base's own accelerations are what
pulls on them. The monitor grades the larger of two signals against its own thresholds each:

- the linear acceleration (low-pass filtered at ``filter_hz``),
- the angular acceleration, derived from the gyro (filtered, differentiated, filtered again),

into NORMAL < WARN < SLOW < STOP. A level rises at once and is held for ``hold_s`` after the signal
drops, so one spike does not make the gait flicker. A sample it cannot trust is not evidence: it
changes neither the level nor the filter.

The limits are the shipped config's, at the shipped loop rate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.backend import ImuSample
from controller.config import load_config
from controller.runtime.monitor import MonitorLimits, Reaction, ReactionMonitor

CFG = load_config()
M = CFG.monitor
LIMITS = MonitorLimits(M.lin_warn_m_s2, M.lin_slow_m_s2, M.lin_stop_m_s2,
                       M.ang_warn_rad_s2, M.ang_slow_rad_s2, M.ang_stop_rad_s2, M.filter_hz)
DT = 1.0 / CFG.loop.rate_hz
RC = 1.0 / (2.0 * math.pi * M.filter_hz)  # the first-order filter's time constant for the cut-off
ZERO = np.zeros(3)


def imu(lin=ZERO, gyro=ZERO, valid=True) -> ImuSample:
    return ImuSample(np.asarray(lin, dtype=float), np.asarray(gyro, dtype=float), valid)


def along_x(value: float) -> np.ndarray:
    return np.array([value, 0.0, 0.0])


def monitor(limits: MonitorLimits = LIMITS, period_s: float = DT) -> ReactionMonitor:
    return ReactionMonitor(limits, period_s)


def turn_at(mon: ReactionMonitor, ang_acc_rad_s2: float, seconds: float) -> list[Reaction]:
    """Feed a base that spins up about z at a constant angular acceleration; the levels, sample by sample."""
    n = int(round(seconds / mon.period_s))
    return [mon.update(k * mon.period_s, imu(gyro=[0.0, 0.0, ang_acc_rad_s2 * k * mon.period_s]))
            for k in range(n)]


# ---------------------------------------------------------------------------------- the angular path
@pytest.mark.parametrize("band, expected", [
    ((0.0, M.ang_warn_rad_s2), Reaction.NORMAL),
    ((M.ang_warn_rad_s2, M.ang_slow_rad_s2), Reaction.WARN),
    ((M.ang_slow_rad_s2, M.ang_stop_rad_s2), Reaction.SLOW),
    ((M.ang_stop_rad_s2, 2.0 * M.ang_stop_rad_s2), Reaction.STOP),
])
def test_the_angular_acceleration_from_the_gyro_is_graded_on_its_own_thresholds(band, expected):
    """A base spinning up at alpha rad/s^2 is graded by alpha against the ang_* limits alone: the linear
    signal stays zero (every alpha here is far above the lin_* limits, so grading it on those would
    stop the robot every time)."""
    alpha = sum(band) / 2.0
    mon = monitor()
    levels = turn_at(mon, alpha, seconds=0.3)  # ~40 filter time constants: settled
    assert mon.lin_acc_m_s2 == 0.0
    assert mon.ang_acc_rad_s2 == pytest.approx(alpha, rel=1e-6)  # the derivative of the gyro, settled
    assert levels[-1] is expected
    assert max(levels) is expected  # the filter's settling does not overshoot into a higher level


def test_a_steady_turn_is_no_angular_acceleration():
    """It is the change of the angular velocity that needs grip, not the velocity itself."""
    mon = monitor()
    spin = [0.0, 0.0, 3.0]  # rad/s, far above every ang_* limit in number
    levels = [mon.update(k * DT, imu(gyro=spin)) for k in range(200)]
    assert set(levels) == {Reaction.NORMAL} and mon.ang_acc_rad_s2 == 0.0


def test_the_larger_of_the_two_signals_decides():
    mon = monitor()
    lin = along_x((M.lin_warn_m_s2 + M.lin_slow_m_s2) / 2)  # WARN on its own
    alpha = (M.ang_slow_rad_s2 + M.ang_stop_rad_s2) / 2  # SLOW on its own
    for k in range(150):
        level = mon.update(k * DT, imu(lin=lin, gyro=[0.0, 0.0, alpha * k * DT]))
    assert level is Reaction.SLOW


# ---------------------------------------------------------------------------------- the filter
def test_the_linear_filter_is_first_order_with_the_configured_cut_off():
    """Step response of the low-pass: exactly y_n = X (1 - (1 + dt/RC)^-n) sample by sample at the loop
    rate (RC = 1 / (2 pi filter_hz)), which is the continuous X (1 - exp(-t/RC)) as dt -> 0."""
    step = 0.1  # m/s^2, below every limit: this is about the signal, not the level
    mon = monitor()
    mon.update(0.0, imu())  # primed at rest
    a = DT / (DT + RC)
    for n in range(1, 40):
        mon.update(n * DT, imu(lin=along_x(step)))
        assert mon.lin_acc_m_s2 == pytest.approx(step * (1.0 - (1.0 - a) ** n), rel=1e-12), n


def test_the_filter_approaches_the_continuous_closed_form_at_a_fine_period():
    """Sampled fine enough, the monitor's filter is the analogue first-order low-pass of the cut-off:
    63 % of a step after one time constant, 95 % after three."""
    fine_dt = RC / 200.0
    step = 0.1
    mon = monitor(period_s=fine_dt)
    mon.update(0.0, imu())
    worst = 0.0
    for n in range(1, 5 * 200 + 1):
        mon.update(n * fine_dt, imu(lin=along_x(step)))
        worst = max(worst, abs(mon.lin_acc_m_s2 - step * (1.0 - math.exp(-n * fine_dt / RC))))
        if n == 200:
            assert mon.lin_acc_m_s2 / step == pytest.approx(1.0 - math.exp(-1.0), abs=0.005)
        if n == 600:
            assert mon.lin_acc_m_s2 / step == pytest.approx(1.0 - math.exp(-3.0), abs=0.005)
    assert worst < 0.005 * step  # the discretisation error at dt = RC/200


def test_the_first_sample_primes_the_filter_instead_of_ramping_from_zero():
    """A monitor (re)started on a moving robot does not see a false step from zero."""
    mon = monitor()
    mon.update(0.0, imu(lin=along_x(0.2)))
    assert mon.lin_acc_m_s2 == pytest.approx(0.2)


# ---------------------------------------------------------------------------------- hysteresis
def test_a_level_rises_at_once_is_held_for_hold_s_after_the_signal_drops_then_falls():
    mon = monitor()
    spike = along_x(2.0 * M.lin_stop_m_s2)
    record = []  # (t, level, filtered linear acceleration)
    for k in range(int(1.5 / DT)):
        t = k * DT
        level = mon.update(t, imu(lin=spike if 0.1 <= t < 0.15 else ZERO))
        record.append((t, level, mon.lin_acc_m_s2))
    over = [t for t, _, lin in record if lin >= M.lin_stop_m_s2]
    first_over, last_over = over[0], over[-1]
    hold = LIMITS.hold_s
    # up: at once, through each level as the filtered signal climbs; STOP on the very sample over its limit
    assert all(level is Reaction.NORMAL for t, level, lin in record if t < 0.1)
    assert all(level < Reaction.STOP for t, level, _ in record if t < first_over)
    # held: from the crossing until hold_s after the last sample over the threshold ...
    held = [level for t, level, _ in record if first_over <= t < last_over + hold - DT / 2]
    assert held and set(held) == {Reaction.STOP}
    # ... then down, to what the signal says now (it has long decayed to nothing)
    after = [level for t, level, _ in record if t >= last_over + hold + DT / 2]
    assert after and set(after) == {Reaction.NORMAL}
    assert [e.level for e in mon.events] == [Reaction.WARN, Reaction.SLOW, Reaction.STOP, Reaction.NORMAL]
    stop, fall = mon.events[2], mon.events[3]
    assert stop.t_s == pytest.approx(first_over)
    assert fall.t_s == pytest.approx(last_over + hold, abs=DT)
    assert stop.lin_acc_m_s2 >= M.lin_stop_m_s2  # an event carries the signal behind it


def test_a_new_spike_within_hold_s_restarts_the_hold_without_a_flicker():
    mon = monitor()
    spike = along_x(2.0 * M.lin_stop_m_s2)
    hold = LIMITS.hold_s
    spikes = [(0.1, 0.12), (0.1 + 0.6 * hold, 0.12 + 0.6 * hold)]  # the second before the first's hold ends
    levels = []
    for k in range(int((0.2 + 0.6 * hold + 0.2) / DT)):
        t = k * DT
        on = any(a <= t < b for a, b in spikes)
        levels.append((t, mon.update(t, imu(lin=spike if on else ZERO))))
    assert [e.level for e in mon.events][-1] is Reaction.STOP  # never fell in between
    first_stop = next(k for k, (_, level) in enumerate(levels) if level is Reaction.STOP)
    assert all(level is Reaction.STOP for _, level in levels[first_stop:])


def test_a_level_falls_to_the_band_the_signal_settles_in():
    """From STOP the signal settles in the WARN band: after hold_s the level is WARN, not NORMAL."""
    mon = monitor()
    warn = along_x((M.lin_warn_m_s2 + M.lin_slow_m_s2) / 2)
    spike = along_x(2.0 * M.lin_stop_m_s2)
    for k in range(int(1.5 / DT)):
        t = k * DT
        mon.update(t, imu(lin=spike if 0.1 <= t < 0.15 else warn))
    assert [e.level for e in mon.events] == [Reaction.WARN, Reaction.SLOW, Reaction.STOP, Reaction.WARN]
    assert mon.level is Reaction.WARN


# ---------------------------------------------------------------------------------- samples it cannot trust
@pytest.mark.parametrize("bad", [
    imu(lin=along_x(50.0), valid=False),  # the driver says the IMU is stale or missing
    imu(lin=[np.nan, 0.0, 0.0]),
    imu(lin=[0.0, np.inf, 0.0]),
    imu(gyro=[0.0, 0.0, np.nan]),
    imu(gyro=[-np.inf, 0.0, 0.0]),
], ids=["invalid", "nan-lin", "inf-lin", "nan-gyro", "inf-gyro"])
def test_an_invalid_or_non_finite_sample_changes_neither_the_level_nor_the_filter(bad):
    """Two monitors see the same trustworthy samples; one also gets a bad sample every third cycle.
    Both end with the same level, filter state and events: the bad samples were ignored whole."""
    clean, noisy = monitor(), monitor()
    lin = along_x((M.lin_slow_m_s2 + M.lin_stop_m_s2) / 2)
    for k in range(300):
        t = k * DT
        good = imu(lin=lin if 0.2 <= t < 0.4 else ZERO, gyro=[0.0, 0.0, 2.0 * t])
        if k % 3 == 1:
            before = (noisy.level, noisy.lin_acc_m_s2, noisy.ang_acc_rad_s2, len(noisy.events))
            assert noisy.update(t, bad) is before[0]
            assert (noisy.level, noisy.lin_acc_m_s2, noisy.ang_acc_rad_s2, len(noisy.events)) == before
            continue
        assert noisy.update(t, good) is clean.update(t, good)
        assert noisy.lin_acc_m_s2 == clean.lin_acc_m_s2 and noisy.ang_acc_rad_s2 == clean.ang_acc_rad_s2
    assert Reaction.SLOW in [e.level for e in clean.events]  # the scenario did grade something
    assert noisy.events == clean.events


def test_a_bad_sample_during_a_stop_keeps_the_stop():
    mon = monitor()
    for k in range(20):
        mon.update(k * DT, imu(lin=along_x(2.0 * M.lin_stop_m_s2)))
    assert mon.level is Reaction.STOP
    for k in range(20, 20 + int(2 * LIMITS.hold_s / DT)):
        assert mon.update(k * DT, imu(valid=False)) is Reaction.STOP  # silence is not "all clear"
