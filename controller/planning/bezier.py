"""The LRST swing curve: a 7th-degree Bezier with P0 = P1 = P2 = start and P5 = P6 = P7 = end.

Tripling the end points makes velocity and acceleration zero at both ends whatever P3, P4 are, so the
optimizer is free in those six numbers only. Values and derivatives are analytic and vectorised.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np

DEGREE = 7
_BINOM = np.array([comb(DEGREE, j) for j in range(DEGREE + 1)], dtype=float)


def bernstein(s: np.ndarray, degree: int = DEGREE) -> np.ndarray:
    """(N, degree + 1) Bernstein basis at normalised times s in [0, 1]."""
    s = np.asarray(s, dtype=float)[:, None]
    j = np.arange(degree + 1)
    binom = np.array([comb(degree, k) for k in range(degree + 1)], dtype=float)
    return binom * s ** j * (1.0 - s) ** (degree - j)


def basis(s: np.ndarray, order: int = 0) -> np.ndarray:
    """(N, 8) weights of the 8 control points in the curve (order 0) or its s-derivatives (1, 2).

    Derivatives of a Bezier are Bezier curves of the control-point differences; expressed back on
    the original 8 points they are fixed linear combinations, built here once per call.
    """
    if order == 0:
        return bernstein(s)
    if order == 1:
        b = bernstein(s, DEGREE - 1) * DEGREE  # weights of (P_{j+1} - P_j)
        out = np.zeros((b.shape[0], DEGREE + 1))
        out[:, 1:] += b
        out[:, :-1] -= b
        return out
    if order == 2:
        b = bernstein(s, DEGREE - 2) * DEGREE * (DEGREE - 1)  # weights of (P_{j+2} - 2 P_{j+1} + P_j)
        out = np.zeros((b.shape[0], DEGREE + 1))
        out[:, 2:] += b
        out[:, 1:-1] -= 2.0 * b
        out[:, :-2] += b
        return out
    raise ValueError(f"order must be 0, 1 or 2, got {order}")


def control_points(start_m: np.ndarray, end_m: np.ndarray, p3_m: np.ndarray, p4_m: np.ndarray) -> np.ndarray:
    """(8, 3) control points of the swing curve."""
    s, e = np.asarray(start_m, float), np.asarray(end_m, float)
    return np.array([s, s, s, np.asarray(p3_m, float), np.asarray(p4_m, float), e, e, e])


@dataclass(frozen=True)
class SwingCurve:
    """The swing foot path over ``duration_s``: position, velocity, acceleration at times t (vectorised)."""

    points_m: np.ndarray  # (8, 3)
    duration_s: float

    def _s(self, t_s: np.ndarray) -> np.ndarray:
        return np.clip(np.atleast_1d(np.asarray(t_s, dtype=float)) / self.duration_s, 0.0, 1.0)

    def position(self, t_s: np.ndarray) -> np.ndarray:
        """(N, 3) m."""
        return basis(self._s(t_s), 0) @ self.points_m

    def velocity(self, t_s: np.ndarray) -> np.ndarray:
        """(N, 3) m/s."""
        return basis(self._s(t_s), 1) @ self.points_m / self.duration_s

    def acceleration(self, t_s: np.ndarray) -> np.ndarray:
        """(N, 3) m/s^2."""
        return basis(self._s(t_s), 2) @ self.points_m / self.duration_s ** 2
