"""Battery model: coulomb counting, terminal voltage drop, over-current, empty pack."""
import math

import pytest

from plant.airframe import BatteryParams
from plant.battery import Battery, ocv_cell


def test_constant_14A_for_10_minutes_uses_2333_mAh():
    b = Battery(BatteryParams())
    for _ in range(6000):
        b.step(14.0, 0.1)
    assert b.charge_used_ah == pytest.approx(2.3333, rel=0.005)
    assert b.soc == pytest.approx(1.0 - 2.3333 / 3.830, rel=0.005)


def test_terminal_voltage_below_ocv_by_the_modelled_drop():
    p = BatteryParams()
    b = Battery(p)
    for _ in range(600):
        b.step(14.0, 0.1)
    ocv = b.open_circuit_voltage()
    v_rc_expected = 14.0 * p.r1_ohm * (1.0 - math.exp(-60.0 / (p.r1_ohm * p.c1_farad)))
    assert b.v_rc == pytest.approx(v_rc_expected, rel=1e-3)
    assert ocv - b.voltage == pytest.approx(14.0 * p.r_series_ohm + v_rc_expected, rel=1e-6)
    assert b.voltage < ocv


def test_100A_raises_overcurrent_flag():
    b = Battery(BatteryParams())
    b.step(50.0, 0.01)
    assert not b.overcurrent
    b.step(100.0, 0.01)
    assert b.overcurrent and b.overcurrent_events == 1
    b.step(10.0, 0.01)
    assert not b.overcurrent


def test_empty_battery_collapses_and_soc_never_negative():
    b = Battery(BatteryParams(initial_soc=0.01))
    for _ in range(2000):
        b.step(20.0, 0.1)
    assert b.soc == 0.0 and b.empty
    assert b.voltage == 0.0


def test_ocv_curve_full_nominal_and_knee():
    assert ocv_cell(1.0) == pytest.approx(4.10, abs=0.01)
    assert ocv_cell(0.5) == pytest.approx(3.80, abs=0.01)
    assert ocv_cell(0.02) < 3.3
    assert all(ocv_cell(a / 100) < ocv_cell((a + 1) / 100) for a in range(100))


def test_ideal_source_holds_voltage_but_counts_charge():
    b = Battery(BatteryParams(), ideal_voltage=11.4)
    for _ in range(100):
        b.step(30.0, 0.1)
    assert b.voltage == 11.4 and b.charge_used_ah == pytest.approx(30 * 10 / 3600)


def test_nan_current_counts_as_zero():
    b = Battery(BatteryParams())
    b.step(float("nan"), 0.1)
    assert math.isfinite(b.voltage) and b.charge_used_ah == 0.0
