"""GIA margin against hand-worked cases."""

import numpy as np
import pytest

from controller.stability import gia_margin

G1 = np.array([0.0, 0.0, -9.81])
SQUARE = np.array([[1.0, 1.0, 0.0], [-1.0, 1.0, 0.0], [-1.0, -1.0, 0.0], [1.0, -1.0, 0.0]])  # LF LH RH RF
ALL = np.ones(4, bool)


def square_margin_by_hand(d, h, mass, force, g):
    """Feet at (+-d, +-d, 0), CoM at (0, 0, h), at rest.

    Axis LF->LH: n = (G - a) x (G - b) = (0, 2 d h, 2 d^2)... |n| = 2 d sqrt(h^2 + d^2).
    The two other feet each give F * |(b - j) x (a - j)|_z = F * 2 (2 d)^2 / 2 ... = 4 d^2 F in total:
    RH: (b-j) x (a-j) = (0, 2d, 0) x (2d, 2d, 0) -> z = -4 d^2; RF: (-2d, 2d, 0) x (0, 2d, 0) -> z = -4 d^2.
    With the hold pointing down, each gives +4 d^2 F: M = 8 d^2 F.
    """
    n_norm = 2 * d * np.hypot(h, d)
    a_lim = 8 * d * d * force / (mass * n_norm)
    gi_along_n = -g * (2 * d * d) / n_norm  # gravity (0, 0, -g) . n / |n|
    return a_lim - gi_along_n


@pytest.mark.parametrize("h", [0.1, 0.5, 2.0])
def test_symmetric_stance_at_rest_in_one_g_has_the_closed_form_margin(h):
    com = np.array([0.0, 0.0, h])
    got = gia_margin(SQUARE, ALL, com, np.zeros(3), G1, mass_kg=2.0, holding_force_n=0.9)
    assert got == pytest.approx(square_margin_by_hand(1.0, h, 2.0, 0.9, 9.81), rel=1e-12)


def test_removing_a_grasp_lowers_the_margin():
    com = np.array([0.0, 0.0, 0.3])
    four = gia_margin(SQUARE, ALL, com, np.zeros(3), G1, 2.25, 0.9)
    three = gia_margin(SQUARE, np.array([True, True, True, False]), com, np.zeros(3), G1, 2.25, 0.9)
    assert three < four


def test_fewer_than_two_grasps_is_not_in_equilibrium():
    com = np.array([0.0, 0.0, 0.3])
    assert gia_margin(SQUARE, np.array([True, False, False, False]), com, np.zeros(3), G1, 2.25, 0.9) == 0.0
    assert gia_margin(SQUARE, np.zeros(4, bool), com, np.zeros(3), G1, 2.25, 0.9) == 0.0


def test_an_acceleration_the_grippers_cannot_hold_tumbles():
    """Microgravity, hold 0.9 N: a GIA (g - a_G) of 50 m/s^2 pointing away from the surface needs the
    grippers to pull far harder than they hold; sideways, it tips over an edge."""
    com = np.array([0.0, 0.0, 0.1])
    g = np.array([0.0, 0.0, -9.81e-6])
    calm = gia_margin(SQUARE * 0.14, ALL, com, np.zeros(3), g, 2.25, 0.9)
    violent = gia_margin(SQUARE * 0.14, ALL, com, np.array([0.0, 0.0, -50.0]), g, 2.25, 0.9)
    sideways = gia_margin(SQUARE * 0.14, ALL, com, np.array([50.0, 0.0, 0.0]), g, 2.25, 0.9)
    assert calm > 0 > violent
    assert sideways < 0
