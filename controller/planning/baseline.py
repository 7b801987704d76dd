"""The paper's baseline swing: a regular polynomial, no optimization.

A quintic-in-time straight line from start to end (zero velocity and acceleration at both ends) plus
the height bump 64 tau^3 (1 - tau)^3 h_sw, which peaks at exactly h_sw above the chord at mid-swing
and also starts and ends at rest. The baseline planner adds no base motion during the swing and no
collision lift (see :mod:`controller.planning.ramp`).
"""

from __future__ import annotations

import numpy as np


def baseline_swing(start_m: np.ndarray, end_m: np.ndarray, step_height_m: float, duration_s: float,
                   t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Foot positions (N, 3) and velocities (N, 3) of the baseline swing at times t (world frame)."""
    start, end = np.asarray(start_m, float), np.asarray(end_m, float)
    tau = np.clip(np.asarray(t_s, float) / duration_s, 0.0, 1.0)
    s = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)
    ds = 30.0 * tau ** 2 * (1.0 - tau) ** 2 / duration_s
    bump = 64.0 * tau ** 3 * (1.0 - tau) ** 3
    dbump = 64.0 * 3.0 * tau ** 2 * (1.0 - tau) ** 2 * (1.0 - 2.0 * tau) / duration_s
    up = np.array([0.0, 0.0, step_height_m])
    pos = start + s[:, None] * (end - start) + bump[:, None] * up
    vel = ds[:, None] * (end - start) + dbump[:, None] * up
    return pos, vel
