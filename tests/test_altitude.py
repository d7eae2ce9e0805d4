"""Altitude controller: NED signs, climb limits, hover feed-forward, tilt compensation, anti-windup."""
import math

import pytest

from fc_firmware.control.altitude import PARAMS, AltitudeController, AltitudeParams
from fc_firmware.control.mixer import MixerStatus
from fc_firmware.control.pid import PidParams
from fc_firmware.params import ParamRegistry

DT = 1 / 50
G = 9.81
ACC_PER_UNIT = 4 * 8.53 / 0.743  # m/s^2 per unit collective


def test_hover_feed_forward_at_zero_error():
    ac = AltitudeController()
    assert ac.update(-10.0, -10.0, 0.0, DT) == pytest.approx(0.214)
    assert ac.status.hover_ff == 0.214 and ac.status.climb_sp == 0.0


def test_ned_signs_below_setpoint_climbs_above_descends():
    ac = AltitudeController()
    assert ac.update(-5.0, -4.0, 0.0, DT) > 0.214  # setpoint 1 m higher (more negative z)
    assert ac.status.climb_sp == pytest.approx(1.2) and ac.status.alt == 4.0 and ac.status.alt_sp == 5.0
    ac.reset()
    assert ac.update(-3.0, -4.0, 0.0, DT) < 0.214
    ac.reset()
    assert ac.update(-4.0, -4.0, 1.0, DT) > 0.214  # sinking (vz > 0 down) → more thrust


def test_climb_and_descent_rate_limits_respected():
    ac = AltitudeController()
    ac.update(-100.0, 0.0, 0.0, DT)
    assert ac.status.climb_sp == pytest.approx(3.0) and ac.status.climb_limited
    ac.update(100.0, -50.0, 0.0, DT)
    assert ac.status.climb_sp == pytest.approx(-1.5) and ac.status.climb_limited
    ac.update_vz(-10.0, 0.0, DT)  # direct NED vz setpoint (10 m/s up) is limited too
    assert ac.status.climb_sp == pytest.approx(3.0) and ac.status.mode == 2
    ac.update_vz(0.7, 0.0, DT)
    assert ac.status.climb_sp == pytest.approx(-0.7) and not ac.status.climb_limited


def test_tilt_compensation_and_its_clamp():
    ac = AltitudeController()
    c30 = math.cos(math.radians(30))
    assert ac.update(-1.0, -1.0, 0.0, DT, tilt_cos=c30) == pytest.approx(0.214 / c30)
    assert not ac.status.tilt_clamped
    assert ac.update(-1.0, -1.0, 0.0, DT, tilt_cos=math.cos(math.radians(80))) == pytest.approx(0.214 * 2.0)
    assert ac.status.tilt_clamped and ac.status.tilt_factor == pytest.approx(2.0)
    # inverted: thrust only pushes down, so minimum collective and the integral held
    i_before = ac.pid_vz.state.integral
    assert ac.update(-5.0, -1.0, 0.0, DT, tilt_cos=-1.0) == pytest.approx(0.05)
    assert ac.status.inverted and ac.pid_vz.state.integral == i_before


def test_output_limits_and_integrator_does_not_wind_up_at_the_limit():
    ac = AltitudeController(AltitudeParams(vz=PidParams(p=0.15, i=0.5, n=20.0, i_max=5.0)))
    for _ in range(500):
        t = ac.update(-100.0, 0.0, 0.0, DT)  # far below, not moving: demand saturates
    assert t == pytest.approx(0.9) and ac.status.sat_pos
    i_sat = ac.pid_vz.state.integral
    assert 0.214 + i_sat <= 0.9 + 1e-9
    t = ac.update(-100.0, 0.0, -3.5, DT)  # now climbing faster than the limit: thrust drops at once
    assert t < 0.9


def test_mixer_thrust_saturation_blocks_integration_per_direction():
    ac = AltitudeController()
    up = MixerStatus(thrust_pos=True)
    for _ in range(100):
        ac.update(-1.0, 0.0, 0.0, DT, sat=up)
    assert ac.pid_vz.state.integral == 0.0
    down = MixerStatus(thrust_neg=True)
    for _ in range(100):
        ac.update(-1.0, 0.0, 0.0, DT, sat=down)
    assert ac.pid_vz.state.integral > 0.0


def test_nonfinite_inputs_hold_thrust_and_leave_state():
    ac = AltitudeController()
    assert ac.update(-1.0, math.nan, 0.0, DT) == pytest.approx(0.214)  # before a good tick: hover
    t = ac.update(-2.0, -1.0, 0.0, DT)
    i = ac.pid_vz.state.integral
    assert ac.update(-2.0, -1.0, math.inf, DT) == t
    assert ac.update(-2.0, -1.0, 0.0, math.nan) == t
    assert ac.update_vz(0.0, math.nan, DT) == t
    assert ac.pid_vz.state.integral == i
    ac.update(math.nan, -1.0, 0.0, DT)  # NaN setpoint: last valid setpoint (2 m) kept
    assert ac.status.alt_sp == 2.0
    assert ac.status.nonfinite == 5


def test_single_pid_mode_uses_report_gains_scaled_by_full_thrust():
    reg = ParamRegistry(PARAMS)
    reg.set("ALT_MODE", 1)
    p = AltitudeParams.from_registry(reg)
    assert (p.single.p, p.single.i, p.single.d, p.single.n) == (3.0, 1.0, 0.001, 100.0)
    ac = AltitudeController(p)
    t = ac.update(-1.0, 0.0, 0.0, DT)  # 1 m error: 3 N P + 1 N/(m s)·1 m·dt I
    assert t == pytest.approx(0.214 + (3.0 + 1.0 * DT) / 34.12)
    assert ac.status.mode == 1


def _fly(ac, z_sp, t_end, z0=0.0, thr_err=1.0, dt=DT, tau=0.035, vz_sp=None):
    """Vertical point mass (NED) with first-order thrust lag; hover thrust scaled by thr_err."""
    z, vz, a_t = z0, 0.0, 0.214 * ACC_PER_UNIT
    zs, vzs = [], []
    for _ in range(int(t_end / dt)):
        T = ac.update(z_sp, z, vz, dt) if vz_sp is None else ac.update_vz(vz_sp, vz, dt)
        for _ in range(20):
            h = dt / 20
            a_t += (T * ACC_PER_UNIT / thr_err - a_t) * h / tau
            vz += (G - a_t) * h
            z += vz * h
        zs.append(z)
        vzs.append(vz)
    return zs, vzs


def test_closed_loop_step_up_is_well_damped_and_respects_climb_limit():
    ac = AltitudeController()
    zs, vzs = _fly(ac, -10.0, 20.0)
    assert min(vzs) > -3.0 * 1.04  # climb never more than 4 % faster than ALT_VEL_UP
    assert min(zs) > -10.0 - 0.5  # overshoot < 5 %
    assert zs[-1] == pytest.approx(-10.0, abs=0.05)


def test_closed_loop_descent_respects_descent_limit():
    ac = AltitudeController()
    zs, vzs = _fly(ac, 0.0, 20.0, z0=-10.0)
    assert max(vzs) < 1.5 * 1.04
    assert zs[-1] == pytest.approx(0.0, abs=0.05)


def test_integrator_removes_wrong_hover_thrust_estimate():
    ac = AltitudeController()
    zs, _ = _fly(ac, -5.0, 30.0, z0=-5.0, thr_err=1.2)  # vehicle needs 20 % more than ALT_THR_HOVER
    assert zs[-1] == pytest.approx(-5.0, abs=0.05)


def test_direct_climb_rate_setpoint_is_tracked():
    ac = AltitudeController()
    _, vzs = _fly(ac, 0.0, 5.0, vz_sp=-1.0)
    assert vzs[-1] == pytest.approx(-1.0, abs=0.05)


from hypothesis import given, settings, strategies as st  # noqa: E402

_f = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.booleans(), _f, _f, _f, st.one_of(_f, st.just(DT)), _f, st.booleans()), max_size=30),
       st.integers(0, 1))
def test_any_input_gives_bounded_finite_thrust_and_finite_state(ticks, mode):
    ac = AltitudeController(AltitudeParams(mode=mode))
    for direct, sp, z, vz, dt, tc, satp in ticks:
        sat = MixerStatus(thrust_pos=satp, thrust_neg=not satp)
        t = ac.update_vz(sp, vz, dt, tc, sat) if direct else ac.update(sp, z, vz, dt, tc, sat)
        assert math.isfinite(t) and 0.05 <= t <= 0.9
        for pid in (ac.pid_vz, ac.pid_single):
            assert math.isfinite(pid.state.integral) and math.isfinite(pid.state.d_filt)
        assert math.isfinite(ac.status.alt_sp)
