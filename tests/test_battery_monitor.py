"""Tests for fc_firmware.battery_monitor with a synthetic 3S pack (V, A, Ohm, mAh, s)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fc_firmware.battery_monitor import (PARAMS, BatteryLevel, BatteryMonitor, BatteryParams,
                                         LevelMonitor)
from fc_firmware.params import ParamRegistry

CAP = 3830.0


class Pack:
    """3S pack: linear cell OCV 3.5 V (empty) .. 4.2 V (full), series resistance R."""

    def __init__(self, r=0.02, soc=1.0, cap_mah=CAP):
        self.r, self.soc, self.cap = r, soc, cap_mah

    def step(self, dt, i):
        v = 3.0 * (3.5 + 0.7 * self.soc) - i * self.r
        self.soc -= i * dt / 3.6 / self.cap
        return v


def test_bind_follows_registry_and_reads_int_flag_as_bool():
    reg = ParamRegistry(PARAMS)
    mon = BatteryMonitor()
    mon.bind(reg)
    reg.set("BAT_V_SCALE_EN", 1)
    assert mon.params.v_scale_en is True


def test_constant_14A_for_10_minutes_consumes_2333mAh():
    mon = BatteryMonitor()
    pack = Pack()
    for _ in range(6000):
        mon.update(0.1, pack.step(0.1, 14.0), 14.0)
    assert mon.status.mah_used == pytest.approx(14.0 * 600.0 / 3.6, rel=0.005)
    assert mon.status.current_filt == pytest.approx(14.0)


def test_coulomb_count_does_not_assume_10Hz():
    rng = np.random.default_rng(1)
    mon = BatteryMonitor()
    pack = Pack()
    t = 0.0
    while t < 600.0:
        dt = float(rng.uniform(0.05, 0.15))
        t += dt
        mon.update(dt, pack.step(dt, 14.0), 14.0)
    assert mon.status.mah_used == pytest.approx(14.0 * t / 3.6, rel=0.005)


def test_low_critical_emergency_raised_at_the_right_consumed_charge():
    dt, i = 0.1, 14.0
    mon = BatteryMonitor()
    pack = Pack()
    first = {}
    while mon.status.level < BatteryLevel.EMERGENCY and mon.status.mah_used < CAP:
        st = mon.update(dt, pack.step(dt, i), i)
        if st.level not in first:
            first[st.level] = st.mah_used
    assert mon.status.initial_soc == 1.0
    assert first[BatteryLevel.LOW] == pytest.approx(0.85 * CAP, rel=0.03)
    assert first[BatteryLevel.CRITICAL] == pytest.approx(0.93 * CAP, rel=0.03)
    assert first[BatteryLevel.EMERGENCY] == pytest.approx(0.95 * CAP, rel=0.03)
    # and not before its persistence time had elapsed below the threshold
    assert first[BatteryLevel.LOW] >= 0.85 * CAP + i * 2.0 / 3.6 - i * dt / 3.6


def test_short_dip_below_threshold_does_not_raise_and_timer_restarts():
    lv = LevelMonitor(persist_s=2.0)
    dt = 0.1
    for _ in range(15):                       # 1.5 s below LOW
        assert lv.update(dt, 0.14) == BatteryLevel.OK
    lv.update(dt, 0.16)                       # recovers: timer restarts
    for _ in range(15):
        assert lv.update(dt, 0.14) == BatteryLevel.OK
    levels = [lv.update(dt, 0.14) for _ in range(10)]
    assert levels[-1] == BatteryLevel.LOW


def test_raised_level_needs_hysteresis_to_clear():
    lv = LevelMonitor(low_thr=0.15, hyst=0.02, persist_s=2.0)
    for _ in range(21):
        lv.update(0.1, 0.10)
    assert lv.level == BatteryLevel.LOW
    assert lv.update(0.1, 0.16) == BatteryLevel.LOW     # above threshold, inside hysteresis
    assert lv.update(0.1, 0.1699) == BatteryLevel.LOW
    assert lv.update(0.1, 0.18) == BatteryLevel.OK      # above threshold + hysteresis


def test_emergency_below_all_thresholds_reports_highest_level():
    lv = LevelMonitor(persist_s=1.0)
    for _ in range(11):
        lv.update(0.1, 0.01)
    assert lv.level == BatteryLevel.EMERGENCY


def test_resistance_estimate_converges_near_30mOhm_on_current_steps():
    rng = np.random.default_rng(2)
    mon = BatteryMonitor()               # starts from BAT_R_INTERNAL = 0.02
    pack = Pack(r=0.03)
    dt = 0.1
    for k in range(600):
        i = 20.0 if (k // 10) % 2 else 5.0       # 5 A <-> 20 A every second
        i_meas = i + 0.1 * rng.standard_normal()
        v_meas = pack.step(dt, i) + 0.01 * rng.standard_normal()
        mon.update(dt, v_meas, i_meas)
    st = mon.status
    assert st.n_r_updates > 20
    assert st.r_est == pytest.approx(0.03, abs=0.003)
    # sag-compensated voltage then recovers the open-circuit voltage
    ocv = 3.0 * (3.5 + 0.7 * pack.soc)
    assert st.v_comp == pytest.approx(ocv, abs=0.1)


def test_resistance_unchanged_without_current_steps():
    mon = BatteryMonitor()
    pack = Pack(r=0.03)
    for _ in range(300):
        mon.update(0.1, pack.step(0.1, 14.0), 14.0)
    assert mon.status.r_est == 0.02 and mon.status.n_r_updates == 0


def test_initial_soc_from_sag_compensated_cell_voltage():
    mon = BatteryMonitor(BatteryParams(r_internal=0.02))
    st = mon.update(0.1, 11.4 - 20.0 * 0.02, 20.0)      # 3.8 V/cell open-circuit under 20 A
    assert st.initial_soc == pytest.approx((3.8 - 3.5) / (4.05 - 3.5))
    assert st.remaining == pytest.approx(st.initial_soc - 20.0 * 0.1 / 3.6 / CAP)


def test_nan_inf_and_nonsense_inputs_skipped_and_counted():
    mon = BatteryMonitor()
    assert mon.update(0.1, math.nan, 1.0).valid is False           # nothing before a good one
    pack = Pack()
    bad = [(math.nan, 14.0), (12.0, math.inf), (-1.0, 14.0), (0.0, 14.0), (12.0, -50.0),
           (100.0, 14.0), (12.0, math.nan)]
    n_bad = 1
    for k in range(100):
        v = pack.step(0.1, 14.0)
        if k % 10 == 5:
            bv, bi = bad[(k // 10) % len(bad)]
            st = mon.update(0.1, bv, bi)
            n_bad += 1
        else:
            st = mon.update(0.1, v, 14.0)
        for x in (st.voltage_filt, st.current_filt, st.mah_used, st.r_est, st.v_comp,
                  st.remaining, st.thrust_scale, st.time_remaining_s):
            assert math.isfinite(x)
    mon.update(math.nan, 12.0, 14.0)
    mon.update(-0.1, 12.0, 14.0)
    n_bad += 2
    assert mon.status.n_rejected == n_bad
    assert 11.0 < mon.status.voltage_filt < 12.7
    # rejected samples keep the charge counter running on the last good current
    assert mon.status.mah_used == pytest.approx(14.0 * 10.0 / 3.6, rel=1e-9)


def test_thrust_scale_at_least_one_and_rising_as_voltage_sags():
    mon = BatteryMonitor(BatteryParams(v_scale_en=True, v_filt_hz=5.0))
    scales = []
    for v in np.linspace(12.6, 10.0, 200):
        for _ in range(5):
            st = mon.update(0.1, float(v), 14.0)
        scales.append(st.thrust_scale)
    assert min(scales) >= 1.0
    assert all(b >= a for a, b in zip(scales, scales[1:]))
    assert scales[0] == 1.0                                   # full pack above nominal
    assert scales[-1] == pytest.approx(11.4 / mon.status.voltage_filt, rel=1e-6)
    assert scales[-1] > 1.1
    off = BatteryMonitor()
    assert off.update(0.1, 10.0, 14.0).thrust_scale == 1.0


def test_thrust_scale_clamped_at_max():
    mon = BatteryMonitor(BatteryParams(v_scale_en=True, scale_max=1.2))
    assert mon.update(0.1, 6.0, 5.0).thrust_scale == 1.2


def test_voltage_filter_step_response_independent_of_rate():
    out = {}
    for dt in (0.05, 0.1, 0.2):
        mon = BatteryMonitor(BatteryParams(v_filt_hz=0.5))
        mon.update(dt, 12.0, 0.0)
        for _ in range(int(round(1.0 / dt))):
            st = mon.update(dt, 11.0, 0.0)
        out[dt] = st.voltage_filt
    expect = 12.0 - (1.0 - math.exp(-2 * math.pi * 0.5 * 1.0))
    for v in out.values():
        assert v == pytest.approx(expect, abs=1e-9)


def test_time_remaining_estimate():
    mon = BatteryMonitor()
    pack = Pack()
    for _ in range(50):
        st = mon.update(0.1, pack.step(0.1, 14.0), 14.0)
    assert st.time_remaining_s == pytest.approx(st.remaining * CAP * 3.6 / 14.0, rel=1e-6)
    idle = BatteryMonitor()
    assert idle.update(0.1, 12.0, 0.0).time_remaining_s == -1.0


def test_arming_ok_uses_filtered_cell_voltage():
    mon = BatteryMonitor()
    assert not mon.arming_ok()
    mon.update(0.1, 3 * 3.7, 0.5)
    assert mon.arming_ok()
    assert not mon.arming_ok(3.8)
    low = BatteryMonitor()
    low.update(0.1, 3 * 3.55, 0.5)
    assert not low.arming_ok()


def test_voltage_blend_pulls_remaining_slowly_toward_voltage_soc():
    v = 3 * 3.775                      # soc_v = 0.5
    pure = BatteryMonitor()
    blend = BatteryMonitor(BatteryParams(soc_blend=0.01))
    # initial SoC came from a wrong reading (pack full), then the voltage says half
    pure.update(0.1, 12.6, 0.0)
    blend.update(0.1, 12.6, 0.0)
    for _ in range(3000):              # 300 s, no current
        pure.update(0.1, v, 0.0)
        blend.update(0.1, v, 0.0)
    assert pure.status.remaining == 1.0
    assert blend.status.remaining == pytest.approx(0.5 + 0.5 * math.exp(-3.0), abs=0.02)


def test_reset_forgets_the_pack():
    mon = BatteryMonitor()
    for _ in range(100):
        mon.update(0.1, 11.0, 20.0)
    mon.reset()
    st = mon.status
    assert not st.valid and st.mah_used == 0.0 and st.level == BatteryLevel.OK
    assert st.r_est == mon.params.r_internal


from hypothesis import given, settings, strategies as hs   # noqa: E402

_any_float = hs.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=100, deadline=None)
@given(hs.lists(hs.tuples(_any_float, _any_float, _any_float), min_size=1, max_size=50))
def test_arbitrary_inputs_never_raise_or_leave_non_finite_state(samples):
    mon = BatteryMonitor(BatteryParams(v_scale_en=True))
    for dt, v, i in samples:
        mon.update(0.1, 12.0, 10.0)
        mon.update(dt, v, i)
    for obj in (mon.state, mon.status):
        for name in type(obj).__slots__:
            assert math.isfinite(getattr(obj, name)), name
    assert 0.0 <= mon.status.remaining <= 1.0 and mon.status.thrust_scale >= 1.0
