"""Mixer: motor signs, desaturation priority (roll/pitch kept, yaw first given up, throttle the knob)."""
import math

import pytest
from hypothesis import given, settings, strategies as st

from fc_firmware.control.mixer import K_AXIS, PARAMS, Mixer, MixerParams
from fc_firmware.params import ParamRegistry

A = 0.11844  # lever arm, m
C_Q = 0.013  # reaction torque / thrust, m


def torques(s):
    """Body torques (per unit full thrust) from the mixer's thrust-space outputs, airframe.md formulas."""
    mx = A * ((s.t3 + s.t4) - (s.t1 + s.t2))
    my = A * ((s.t2 + s.t3) - (s.t1 + s.t4))
    mz = C_Q * (s.t2 + s.t4 - s.t1 - s.t3)
    return mx, my, mz


def ts(m):
    s = m.status
    return (s.t1, s.t2, s.t3, s.t4)


def test_pure_thrust_gives_equal_commands_and_no_flags():
    m = Mixer()
    u = m.update(0.0, 0.0, 0.0, 0.5)
    assert ts(m) == (0.5, 0.5, 0.5, 0.5)
    assert u[0] == u[1] == u[2] == u[3] == pytest.approx(m.thrust_to_command(0.5))
    assert m.command_to_thrust(u[0]) == pytest.approx(0.5)
    assert not m.status.saturated


def test_hover_thrust_maps_near_the_plants_hover_command():
    m = Mixer()
    assert m.thrust_to_command(0.214) == pytest.approx(0.351, abs=0.002)  # plant: 0.359


@pytest.mark.parametrize("axis,up,down", [(0, (3, 4), (1, 2)), (1, (2, 3), (1, 4)), (2, (2, 4), (1, 3))])
def test_each_axis_alone_moves_the_right_motors_with_the_right_sign(axis, up, down):
    m = Mixer()
    dem = [0.0, 0.0, 0.0]
    dem[axis] = 0.2
    m.update(*dem, 0.5)
    t = ts(m)
    for i in up:
        assert t[i - 1] == pytest.approx(0.5 + K_AXIS * 0.2)
    for i in down:
        assert t[i - 1] == pytest.approx(0.5 - K_AXIS * 0.2)
    tq = torques(m.status)
    assert tq[axis] > 0.0
    for j in range(3):
        if j != axis:
            assert tq[j] == pytest.approx(0.0, abs=1e-12)
    assert sum(t) == pytest.approx(2.0)  # collective unchanged
    assert not m.status.saturated
    m.update(*[-d for d in dem], 0.5)
    assert torques(m.status)[axis] < 0.0


def test_roll_and_pitch_beyond_range_are_scaled_together_keeping_ratio():
    m = Mixer()
    u = m.update(2.0, -1.0, 0.0, 0.5)
    s = m.status
    assert s.pitch / s.roll == pytest.approx(-0.5)
    assert s.roll_pos and s.pitch_neg and not s.roll_neg and not s.pitch_pos
    assert s.unalloc_roll > 0 and s.unalloc_pitch < 0
    assert s.saturated
    assert max(ts(m)) == pytest.approx(1.0) and min(ts(m)) == pytest.approx(m.t_idle)
    assert all(0.0 <= x <= 1.0 for x in u)


def test_yaw_beyond_headroom_is_reduced_with_roll_pitch_untouched():
    m = Mixer()
    m.update(0.3, 0.2, 1.0, 0.5)
    s = m.status
    assert s.roll == pytest.approx(0.3) and s.pitch == pytest.approx(0.2)
    assert not (s.roll_pos or s.roll_neg or s.pitch_pos or s.pitch_neg)
    assert s.yaw_pos and not s.yaw_neg
    assert 0.0 < s.yaw < 1.0
    assert s.unalloc_yaw == pytest.approx(1.0 - s.yaw)
    assert min(ts(m)) == pytest.approx(m.t_idle)  # yaw used all the headroom there was (motor 1 at idle)
    m.update(0.3, 0.2, -1.0, 0.5)
    assert m.status.yaw_neg and m.status.roll == pytest.approx(0.3)


def test_throttle_at_zero_without_airmode_gives_idle_and_no_torque():
    m = Mixer(MixerParams(airmode=False))
    u = m.update(0.8, 0.0, 0.5, 0.0)
    assert u == pytest.approx((0.05,) * 4)  # MOT_SPIN_MIN
    s = m.status
    assert s.roll == 0.0 and s.roll_pos and s.thrust_neg and s.yaw_pos


def test_throttle_at_zero_with_airmode_raises_collective_for_roll():
    m = Mixer(MixerParams(airmode=True))
    u = m.update(0.8, 0.0, 0.0, 0.0)
    s = m.status
    assert s.roll == pytest.approx(0.8) and not s.roll_pos
    assert s.thrust > 0.0 and s.thrust_neg
    assert min(ts(m)) == pytest.approx(m.t_idle)
    assert torques(s)[0] > 0.0
    assert all(0.05 - 1e-12 <= x <= 1.0 for x in u)


def test_low_collective_without_airmode_raises_collective_only_by_its_height_above_idle():
    m = Mixer(MixerParams(airmode=False))
    m.update(0.8, 0.0, 0.0, 0.15)
    s = m.status
    assert s.thrust == pytest.approx(2 * 0.15 - m.t_idle) and s.thrust_neg
    assert s.roll == pytest.approx((s.thrust - m.t_idle) / K_AXIS) and s.roll_pos
    assert min(ts(m)) == pytest.approx(m.t_idle)


def test_hover_collective_without_airmode_keeps_full_roll_by_raising_a_little():
    m = Mixer(MixerParams(airmode=False))
    m.update(0.5, 0.0, 0.0, 0.214)
    s = m.status
    assert s.roll == pytest.approx(0.5) and not s.roll_pos
    assert s.thrust == pytest.approx(m.t_idle + K_AXIS * 0.5) and s.thrust_neg


def test_throttle_at_one_with_large_torque_lowers_collective_to_keep_roll():
    for airmode in (False, True):
        m = Mixer(MixerParams(airmode=airmode))
        u = m.update(-0.8, 0.0, 0.0, 1.0)
        s = m.status
        assert s.roll == pytest.approx(-0.8) and not s.roll_neg
        assert s.thrust == pytest.approx(1.0 - K_AXIS * 0.8) and s.thrust_pos
        assert max(u) == pytest.approx(1.0)


def test_thrust_clipped_at_top_is_flagged():
    m = Mixer()
    m.update(0.0, 0.0, 0.0, 1.7)
    assert m.status.thrust_pos and m.status.thrust == 1.0


def test_disarmed_outputs_zero_and_armed_idle_is_spin_min():
    m = Mixer()
    assert m.update(0.5, 0.5, 0.5, 0.5, armed=False) == (0.0, 0.0, 0.0, 0.0)
    assert m.update(0.0, 0.0, 0.0, 0.0, armed=True) == pytest.approx((0.05,) * 4)


def test_nan_inputs_are_treated_as_zero_and_counted():
    m = Mixer()
    u = m.update(math.nan, 0.0, math.inf, 0.5)
    assert ts(m) == (0.5, 0.5, 0.5, 0.5)
    assert m.status.nonfinite == 2
    u = m.update(0.0, 0.0, 0.0, math.nan, thrust_scale=math.nan)
    assert u == pytest.approx((0.05,) * 4)
    assert m.status.nonfinite == 4


def test_thrust_scale_multiplies_collective_and_torque():
    m = Mixer()
    m.update(0.1, 0.0, 0.0, 0.3, thrust_scale=1.2)
    s = m.status
    assert (s.t1 + s.t2 + s.t3 + s.t4) / 4 == pytest.approx(0.36)
    assert s.t3 - s.t2 == pytest.approx(2 * K_AXIS * 0.1 * 1.2)
    assert s.roll == pytest.approx(0.1) and s.thrust == pytest.approx(0.3)  # reported unscaled


def test_thrust_model_inverse_round_trips():
    for f in (0.0, 0.3, 0.6, 1.0):
        m = Mixer(MixerParams(thr_mdl_fac=f))
        for t in (0.0, 0.01, 0.214, 0.5, 0.99, 1.0):
            assert m.command_to_thrust(m.thrust_to_command(t)) == pytest.approx(t, abs=1e-12)


def test_params_from_registry():
    reg = ParamRegistry(PARAMS)
    reg.set("MC_AIRMODE", 1)
    reg.set("MOT_SPIN_MIN", 0.1)
    p = MixerParams.from_registry(reg)
    assert p.airmode and p.spin_min == 0.1 and p.thr_mdl_fac == 0.6


def test_report_case_2_roll_2_pitch_10_stays_in_range():
    for airmode in (False, True):
        m = Mixer(MixerParams(airmode=airmode))
        for thr in (0.0, 0.214, 0.5, 1.0):
            u = m.update(2.0, 10.0, 0.0, thr)
            assert all(0.0 <= x <= 1.0 and math.isfinite(x) for x in u)
            if thr > 0.1 or airmode:
                assert m.status.pitch / m.status.roll == pytest.approx(5.0)


demand = st.one_of(st.floats(-20, 20), st.floats(allow_nan=True, allow_infinity=True))


@settings(max_examples=500, deadline=None)
@given(demand, demand, demand, demand, st.booleans(), st.one_of(st.just(1.0), st.floats(allow_nan=True)))
def test_outputs_always_in_unit_range_and_finite(r, p, y, t, airmode, scale):
    m = Mixer(MixerParams(airmode=airmode))
    u = m.update(r, p, y, t, thrust_scale=scale)
    assert all(math.isfinite(x) and 0.0 <= x <= 1.0 for x in u)
    s = m.status
    assert all(math.isfinite(v) for v in (s.roll, s.pitch, s.yaw, s.thrust))
    # no axis is ever given more than demanded, nor the opposite sign
    for dem, ach in ((r, s.roll), (p, s.pitch), (y, s.yaw)):
        if math.isfinite(dem):
            assert abs(ach) <= abs(dem) * (1 + 1e-9) + 1e-12
            assert ach * dem >= 0.0
