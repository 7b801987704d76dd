"""X-series units against the published figures, and the control tables' model differences."""

from __future__ import annotations

import math

from drivers.dynamixel import models as m


def test_published_units():
    assert math.isclose(m.ticks_to_rad(4096), 2 * math.pi)
    assert math.isclose(math.degrees(m.ticks_to_rad(1)), 0.088, abs_tol=1e-3)  # 0.088 deg per tick
    assert math.isclose(m.velocity_to_rad_s(1), 0.229 * 2 * math.pi / 60)  # 0.229 rpm
    assert math.isclose(m.velocity_to_rad_s(1000) * 60 / (2 * math.pi), 229.0)
    assert math.isclose(m.current_to_a(1000), 2.69)  # 2.69 mA per unit
    assert math.isclose(m.load_to_fraction(1000), 1.0)  # 0.1 % per unit
    assert math.isclose(m.return_delay_to_s(250), 500e-6)  # 2 us per unit, default 500 us
    for x in (-3.0, -0.1, 0.0, 0.7, 3.1):
        assert abs(m.ticks_to_rad(m.rad_to_ticks(x)) - x) <= m.RAD_PER_TICK / 2
        assert abs(m.current_to_a(m.a_to_current(x / 3)) - x / 3) <= 2.69e-3 / 2
        assert abs(m.velocity_to_rad_s(m.rad_s_to_velocity(x)) - x) <= m.RAD_S_PER_UNIT / 2


def test_models():
    assert m.MODELS["XM430-W350"].model_number == 1020 and m.MODELS["XL430-W250"].model_number == 1060
    assert m.BY_NUMBER[1030].name == "XM430-W210" and m.model_name(9) == "unknown (9)"
    xl, xm = m.XL430_W250, m.XM430_W350
    assert m.OperatingMode.CURRENT_BASED_POSITION in xm.modes and m.OperatingMode.CURRENT_BASED_POSITION not in xl.modes
    assert m.OperatingMode.CURRENT not in xl.modes
    assert "goal_current" in xm.table and "goal_current" not in xl.table
    assert xm.reg("present_current").address == xl.reg("present_load").address == 126
    assert xm.reg("goal_position") == m.Register(116, 4, signed=True)
    assert m.describe_hardware_error(0x24) == ("overheat", "overheating + overload")
