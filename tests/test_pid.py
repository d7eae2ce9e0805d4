"""PID block: discrete parallel form, anti-windup, non-finite rejection, rate independence."""
import math

import pytest
from hypothesis import given, settings, strategies as st

from fc_firmware.control.pid import Pid, PidParams


def first_order_step(pid: Pid, dt: float, t_end: float, k: float = 2.0, tau: float = 0.5, sp: float = 1.0):
    """Discrete (exact ZOH) first-order plant y' = (k·u − y)/tau under PID control; returns y history."""
    a = math.exp(-dt / tau)
    y = 0.0
    ys = []
    for _ in range(int(round(t_end / dt))):
        u = pid.update(sp, y, dt)
        y = a * y + (1.0 - a) * k * u
        ys.append(y)
    return ys


def test_p_only_step_on_first_order_plant_leaves_classic_offset():
    pid = Pid(PidParams(p=4.0, out_min=-100, out_max=100))
    ys = first_order_step(pid, 0.002, 5.0)
    assert ys[-1] == pytest.approx(8.0 / 9.0, rel=1e-6)  # P·K/(1 + P·K)


def test_pi_step_on_first_order_plant_removes_offset_without_overshoot_much():
    pid = Pid(PidParams(p=1.0, i=2.0, out_min=-100, out_max=100, i_max=100))
    ys = first_order_step(pid, 0.002, 10.0)
    assert ys[-1] == pytest.approx(1.0, abs=1e-4)
    assert max(ys) < 1.1


def test_status_terms_add_up_to_output_when_unsaturated():
    pid = Pid(PidParams(p=2.0, i=1.0, d=0.1, n=50.0, out_min=-100, out_max=100, i_max=100))
    pid.update(0.0, 0.0, 0.01)
    out = pid.update(1.0, 0.3, 0.01, ff=0.25)
    s = pid.status
    assert s.p + s.i + s.d + s.ff == pytest.approx(out)
    assert s.output == out and s.ff == 0.25
    assert not (s.sat_pos or s.sat_neg or s.i_limited)


def test_integral_uses_dt_so_the_same_ramp_at_any_rate():
    for dt in (1 / 250, 1 / 500, 1 / 1000):
        pid = Pid(PidParams(i=3.0, out_min=-100, out_max=100, i_max=100))
        for _ in range(int(round(1.0 / dt))):
            pid.update(0.5, 0.0, dt)
        assert pid.state.integral == pytest.approx(1.5, rel=1e-9)


def test_block_pos_holds_integral_growth_but_allows_unwinding():
    pid = Pid(PidParams(i=1.0, out_min=-10, out_max=10, i_max=10))
    for _ in range(100):
        pid.update(1.0, 0.0, 0.01, block_pos=True)
    assert pid.state.integral == 0.0
    assert pid.status.i_blocked
    for _ in range(100):
        pid.update(1.0, 0.0, 0.01, block_neg=True)  # negative block does not stop positive growth
    assert pid.state.integral == pytest.approx(1.0)
    for _ in range(50):
        pid.update(-1.0, 0.0, 0.01, block_pos=True)  # unwinding is allowed while blocked positive
    assert pid.state.integral == pytest.approx(0.5)


def test_block_neg_holds_negative_growth():
    pid = Pid(PidParams(i=1.0, out_min=-10, out_max=10, i_max=10))
    for _ in range(100):
        pid.update(-1.0, 0.0, 0.01, block_neg=True)
    assert pid.state.integral == 0.0
    for _ in range(100):
        pid.update(-1.0, 0.0, 0.01)
    assert pid.state.integral == pytest.approx(-1.0)


def test_output_limit_stops_integrator_windup_and_recovers_at_once():
    pid = Pid(PidParams(p=0.2, i=1.0, out_min=-0.5, out_max=0.5, i_max=10))
    for _ in range(5000):  # 50 s of large positive error
        out = pid.update(1.0, 0.0, 0.01)
    assert out == 0.5 and pid.status.sat_pos
    assert pid.state.integral == pytest.approx(0.5 - 0.2)  # stopped where the output hit the limit
    out = pid.update(-1.0, 0.0, 0.01)  # error reverses: output leaves saturation in one tick
    assert out == pytest.approx(0.3 - 0.2 - 0.01)  # no wound-up integral to unwind first
    assert not pid.status.sat_pos


def test_integrator_limit_clamps_and_flags():
    pid = Pid(PidParams(i=10.0, out_min=-100, out_max=100, i_max=0.3))
    for _ in range(100):
        pid.update(1.0, 0.0, 0.01)
    assert pid.state.integral == 0.3 and pid.status.i_limited


def test_derivative_on_measurement_has_no_setpoint_kick_but_on_error_does():
    meas = Pid(PidParams(d=0.1, n=100.0, out_min=-100, out_max=100, d_on_meas=True))
    err = Pid(PidParams(d=0.1, n=100.0, out_min=-100, out_max=100, d_on_meas=False))
    for pid in (meas, err):
        pid.update(0.0, 0.0, 0.002)
    assert meas.update(1.0, 0.0, 0.002) == 0.0
    assert err.update(1.0, 0.0, 0.002) > 1.0  # D·N/(1+N·dt) = 10/1.2
    # both see a measurement rise as a negative derivative
    assert meas.update(1.0, 0.1, 0.002) < 0.0


@pytest.mark.parametrize("n_dt", [1.0, 10.0, 1000.0, 1e6])
def test_derivative_filter_stable_and_non_ringing_for_large_n_dt(n_dt):
    dt = 0.004
    pid = Pid(PidParams(d=0.01, n=n_dt / dt, out_min=-1e9, out_max=1e9, d_on_meas=False))
    pid.update(0.0, 0.0, dt)
    first = pid.update(1.0, 0.0, dt)  # unit step in error
    assert 0.0 < first <= 0.01 / dt + 1e-12  # never beyond the plain difference D·Δe/dt
    prev = first
    for _ in range(200):
        d = pid.update(1.0, 0.0, dt)
        assert 0.0 <= d <= prev  # monotone decay, no sign flips
        prev = d
    # alternating error (worst case for an unstable discretisation) stays bounded
    for k in range(1000):
        d = pid.update(1.0 if k % 2 else -1.0, 0.0, dt)
        assert abs(d) <= 2 * 0.01 / dt + 1e-9


def _rate_loop_response(dt, t_end=0.6, sub=1e-4):
    """Roll-rate-like plant: motor lag tau then integrator K, simulated with fine substeps; ZOH controller."""
    k_plant, tau = 582.0, 0.035
    pid = Pid(PidParams(p=0.04, i=0.08, d=0.0008, n=100.0, out_min=-1, out_max=1, i_max=0.3))
    m = w = 0.0
    n_sub = int(round(dt / sub))
    h = dt / n_sub
    out = {}
    t = 0.0
    for k in range(int(round(t_end / dt))):
        u = pid.update(1.0, w, dt)
        for _ in range(n_sub):
            m += (u - m) * h / tau
            w += k_plant * m * h
        t = (k + 1) * dt
        out[round(t * 1000)] = w  # key: ms
    return out


def test_closed_loop_response_is_the_same_at_250_500_1000_hz():
    r250, r500, r1000 = (_rate_loop_response(dt) for dt in (1 / 250, 1 / 500, 1 / 1000))
    keys = [k for k in r250 if k in r500 and k in r1000]
    assert len(keys) > 100
    for k in keys:
        assert abs(r250[k] - r1000[k]) < 0.06
        assert abs(r500[k] - r1000[k]) < 0.03
    assert max(r1000.values()) < 1.15  # type-2 loop: some overshoot, then the integral settles
    assert r1000[600] == pytest.approx(1.0, abs=0.06)


def test_reset_clears_state():
    pid = Pid(PidParams(p=1, i=1, d=0.1, out_min=-10, out_max=10, i_max=10))
    for _ in range(10):
        pid.update(1.0, 0.2, 0.01)
    pid.reset()
    assert pid.state.integral == 0.0 and pid.state.d_filt == 0.0 and not pid.state.primed
    assert pid.status.output == 0.0


def test_nonfinite_tick_returns_last_output_and_leaves_state():
    pid = Pid(PidParams(p=1, i=1, d=0.1, out_min=-10, out_max=10, i_max=10))
    assert pid.update(math.nan, 0.0, 0.01) == 0.0  # before any good tick: 0
    good = pid.update(1.0, 0.0, 0.01)
    snap = (pid.state.integral, pid.state.d_filt, pid.state.x_prev)
    for args in ((math.nan, 0, 0.01), (1, math.inf, 0.01), (1, 0, math.nan), (1, 0, 0.0), (1, 0, -1.0)):
        assert pid.update(*args) == good
    assert pid.update(1.0, 0.0, 0.01, ff=math.nan) == good
    assert (pid.state.integral, pid.state.d_filt, pid.state.x_prev) == snap
    assert pid.status.nonfinite == 7


any_float = st.floats(allow_nan=True, allow_infinity=True)
tick = st.tuples(any_float, any_float, st.one_of(any_float, st.floats(1e-4, 0.1)), st.booleans(), st.booleans(),
                 st.one_of(st.just(0.0), any_float))


@settings(max_examples=200, deadline=None)
@given(st.lists(tick, min_size=1, max_size=40))
def test_nan_and_inf_never_enter_state(ticks):
    pid = Pid(PidParams(p=1.5, i=2.0, d=0.05, n=80.0, out_min=-1, out_max=1, i_max=0.5))
    for sp, y, dt, bp, bn, ff in ticks:
        out = pid.update(sp, y, dt, bp, bn, ff)
        assert math.isfinite(out) and -1.0 <= out <= 1.0
        s = pid.state
        assert all(math.isfinite(v) for v in (s.integral, s.d_filt, s.x_prev, s.output))
        assert abs(s.integral) <= 0.5
