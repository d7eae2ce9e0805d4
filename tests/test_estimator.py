"""Tests for fc_firmware.estimator: synthetic noisy sensors from a known truth (NED / FRD)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fc_firmware.estimator import PARAMS, G, Estimator, EstimatorParams
from fc_firmware.params import ParamRegistry

B_NED = np.array([0.21, 0.0, 0.43])   # gauss
HOME_AMSL = 120.0                      # m, baro pressure altitude of the ground


# --- tiny truth / sensor generator ----------------------------------------------------------
def q_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def q_from_euler(roll, pitch, yaw):
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def q_to_R(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def q_step(q, w_body, dt):
    n = np.linalg.norm(w_body)
    if n < 1e-15:
        return q
    h = 0.5 * n * dt
    dq = np.concatenate(([math.cos(h)], math.sin(h) * np.asarray(w_body) / n))
    q = q_mul(q, dq)
    return q / np.linalg.norm(q)


def att_err_deg(st, q_true):
    d = abs(st.qw * q_true[0] + st.qx * q_true[1] + st.qy * q_true[2] + st.qz * q_true[3])
    return math.degrees(2.0 * math.acos(min(1.0, d)))


def euler_of(q):
    w, x, y, z = q
    return (math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
            math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
            math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def ang_diff_deg(a, b):
    return abs(math.degrees((a - b + math.pi) % (2 * math.pi) - math.pi))


class Sensors:
    """Noisy IMU + mag + baro from the truth; seeded numpy Generator."""

    def __init__(self, seed, gyro_bias=(0.02, -0.015, 0.01), acc_bias=(0.03, -0.02, 0.05),
                 gyro_sd=0.005, acc_sd=0.05, mag_sd=0.003, baro_sd=0.08):
        self.rng = np.random.default_rng(seed)
        self.gb = np.asarray(gyro_bias, float)
        self.ab = np.asarray(acc_bias, float)
        self.gsd, self.asd, self.msd, self.bsd = gyro_sd, acc_sd, mag_sd, baro_sd

    def sample(self, q, w_body, a_ned=(0.0, 0.0, 0.0), alt=0.0):
        R = q_to_R(q)
        n = self.rng.standard_normal(10)
        g = np.asarray(w_body) + self.gb + self.gsd * n[0:3]
        f = R.T @ (np.asarray(a_ned) - np.array([0.0, 0.0, G])) + self.ab + self.asd * n[3:6]
        m = R.T @ B_NED + self.msd * n[6:9]
        baro = HOME_AMSL + alt + self.bsd * n[9]
        return (*g.tolist(), *f.tolist(), *m.tolist(), float(baro))


def run_rest(est, sens, q_true, seconds, dt, check=None):
    n = int(round(seconds / dt))
    for i in range(n):
        gx, gy, gz, ax, ay, az, mx, my, mz, b = sens.sample(q_true, (0.0, 0.0, 0.0))
        st = est.update(dt, gx, gy, gz, ax, ay, az, mx, my, mz, b, True, True)
        if check is not None:
            check((i + 1) * dt, st)
    return est.status


# --- parameters -----------------------------------------------------------------------------
def test_use_truth_int_parameter_reads_as_bool():
    reg = ParamRegistry(PARAMS)
    assert EstimatorParams.from_registry(reg).use_truth is False
    reg.set("EKF_USE_TRUTH", 1)
    assert EstimatorParams.from_registry(reg).use_truth is True


def test_bind_follows_registry_changes():
    reg = ParamRegistry(PARAMS)
    est = Estimator()
    est.bind(reg)
    reg.set("ATT_KP", 2.5)
    assert est.params.kp == 2.5


# --- attitude ---------------------------------------------------------------------------------
@pytest.mark.parametrize("dt", [0.004, 0.002, 0.001])
def test_at_rest_converges_within_2s_with_roll_pitch_error_below_half_degree(dt):
    q_true = q_from_euler(math.radians(3.0), math.radians(-2.0), math.radians(40.0))
    est = Estimator()
    sens = Sensors(seed=1)
    t_conv = []

    def check(t, st):
        if st.attitude_converged and not t_conv:
            t_conv.append(t)

    run_rest(est, sens, q_true, 2.0, dt, check)
    assert t_conv and t_conv[0] < 2.0
    worst = 0.0

    def check2(t, st):
        nonlocal worst
        r, p, _ = euler_of(q_true)
        worst = max(worst, ang_diff_deg(st.roll, r), ang_diff_deg(st.pitch, p))
        assert st.attitude_converged

    run_rest(est, sens, q_true, 3.0, dt, check2)
    assert worst < 0.5


@pytest.mark.parametrize("gb_init", [True, False])
def test_gyro_bias_estimated_within_3mrad_after_30s(gb_init):
    q_true = q_from_euler(0.02, -0.01, 1.0)
    est = Estimator(EstimatorParams(gb_init=gb_init))
    sens = Sensors(seed=2, gyro_bias=(0.02, -0.018, 0.015))
    st = run_rest(est, sens, q_true, 30.0, 0.002)
    err = np.array([st.gyro_bias_x, st.gyro_bias_y, st.gyro_bias_z]) - sens.gb
    assert np.max(np.abs(err)) < 0.003
    assert att_err_deg(st, q_true) < 0.5


def test_tracks_90dps_roll_spin_through_inverted_without_nan():
    dt = 0.002
    q_true = q_from_euler(0.0, 0.0, math.radians(30.0))
    est = Estimator()
    sens = Sensors(seed=3)
    run_rest(est, sens, q_true, 2.0, dt)          # on the ground first, as a vehicle would be
    w = np.array([math.radians(90.0), 0.0, 0.0])
    worst_late = 0.0
    saw_inverted = False
    n = int(round(5.0 / dt))
    for i in range(n):
        q_true = q_step(q_true, w, dt)
        s = sens.sample(q_true, w)
        st = est.update(dt, *s[:10], True, True)
        assert all(math.isfinite(v) for v in (st.qw, st.qx, st.qy, st.qz, st.roll, st.p))
        if abs(euler_of(q_true)[0]) > math.radians(170.0):
            saw_inverted = True
            assert abs(st.roll) > math.radians(165.0)
        if i * dt > 1.0:
            worst_late = max(worst_late, att_err_deg(st, q_true))
        assert abs(st.p - w[0]) < 0.05
    assert saw_inverted
    assert worst_late < 2.0
    assert att_err_deg(est.status, q_true) < 2.0


@pytest.mark.parametrize("yaw_deg", [120.0, -75.0, 179.0])
def test_yaw_from_mag_tilt_compensated(yaw_deg):
    q_true = q_from_euler(math.radians(8.0), math.radians(-6.0), math.radians(yaw_deg))
    est = Estimator()
    st = run_rest(est, Sensors(seed=4), q_true, 3.0, 0.002)
    assert ang_diff_deg(st.yaw, math.radians(yaw_deg)) < 1.0
    assert att_err_deg(st, q_true) < 1.0


def test_mag_disturbance_moves_yaw_but_not_roll_pitch():
    dt = 0.002
    q_true = q_from_euler(math.radians(5.0), math.radians(4.0), 0.3)
    est = Estimator()
    sens = Sensors(seed=5)
    run_rest(est, sens, q_true, 3.0, dt)
    r0, p0, y0 = est.status.roll, est.status.pitch, est.status.yaw
    # a magnetic disturbance: the measured field tilted 40 deg about body x and 30 deg in yaw
    Rd = q_to_R(q_from_euler(math.radians(40.0), 0.0, math.radians(30.0)))
    for _ in range(int(5.0 / dt)):
        s = list(sens.sample(q_true, (0.0, 0.0, 0.0)))
        s[6:9] = (Rd @ np.array(s[6:9])).tolist()
        st = est.update(dt, *s, True, True)
        assert ang_diff_deg(st.roll, r0) < 0.5 and ang_diff_deg(st.pitch, p0) < 0.5
    assert ang_diff_deg(est.status.yaw, y0) > 10.0


def test_accel_weight_zero_when_specific_force_far_from_g():
    est = Estimator()
    sens = Sensors(seed=6)
    q_true = q_from_euler(0.0, 0.0, 0.0)
    run_rest(est, sens, q_true, 2.0, 0.002)
    st = est.update(0.002, 0.0, 0.0, 0.0, 0.0, 0.0, -1.3 * G, 0.21, 0.0, 0.43, HOME_AMSL, True, True)
    assert st.accel_weight == 0.0
    st = est.update(0.002, 0.0, 0.0, 0.0, 0.0, 0.0, -1.05 * G, 0.21, 0.0, 0.43, HOME_AMSL, True, True)
    assert 0.0 < st.accel_weight < 1.0


def test_gps_acceleration_compensation_keeps_tilt_during_sustained_acceleration():
    """Pitched 10 deg nose-down, accelerating north at g*tan(10 deg): the accelerometer alone
    says 'level'; with GPS velocity the filter keeps the true tilt."""
    dt = 0.002
    pitch = math.radians(-10.0)
    q_true = q_from_euler(0.0, pitch, 0.0)
    a_n = G * math.tan(-pitch)
    results = {}
    for comp in (True, False):
        est = Estimator(EstimatorParams(acc_comp=comp))
        sens = Sensors(seed=7)
        run_rest(est, sens, q_from_euler(0.0, 0.0, 0.0), 1.0, dt)
        est.state.qw, est.state.qx, est.state.qy, est.state.qz = q_true   # start at the true tilt
        for i in range(int(6.0 / dt)):
            t = (i + 1) * dt
            s = sens.sample(q_true, (0.0, 0.0, 0.0), a_ned=(a_n, 0.0, 0.0))
            est.update(dt, *s, True, True)
            if i % 20 == 0:   # 25 Hz GPS
                lat = 47.0 + math.degrees(0.5 * a_n * t * t / 6378137.0)
                est.update_gps(lat, 8.0, 500.0, a_n * t, 0.0, 0.0, 3)
        results[comp] = ang_diff_deg(est.status.pitch, pitch)
    assert results[True] < 1.0
    assert results[False] > 5.0


# --- vertical ---------------------------------------------------------------------------------
def climb_profile(t):
    """Rest 3 s, then a smooth climb of 10 m over 6 s (raised cosine velocity), then hold."""
    t0, T, H = 3.0, 6.0, 10.0
    if t < t0:
        return 0.0, 0.0, 0.0
    if t > t0 + T:
        return H, 0.0, 0.0
    u = (t - t0) / T
    alt = H * (u - math.sin(2 * math.pi * u) / (2 * math.pi))
    v_up = H / T * (1 - math.cos(2 * math.pi * u))
    a_up = H / T * (2 * math.pi / T) * math.sin(2 * math.pi * u)
    return alt, v_up, a_up


def test_vertical_climb_tracks_altitude_within_30cm_and_speed_within_30cmps():
    dt = 0.002
    est = Estimator()
    sens = Sensors(seed=8, acc_bias=(0.02, 0.01, 0.15))
    q_true = q_from_euler(0.01, -0.01, 0.5)
    worst_z = worst_v = 0.0
    for i in range(int(14.0 / dt)):
        t = (i + 1) * dt
        alt, v_up, a_up = climb_profile(t)
        s = sens.sample(q_true, (0.0, 0.0, 0.0), a_ned=(0.0, 0.0, -a_up), alt=alt)
        st = est.update(dt, *s, True, True)
        assert math.isfinite(st.z) and math.isfinite(st.vz)
        if t > 2.5:
            assert st.alt_valid and st.alt_converged
            worst_z = max(worst_z, abs(st.alt - alt))
            worst_v = max(worst_v, abs(st.vz - (-v_up)))
    assert worst_z < 0.3
    assert worst_v < 0.3
    assert abs(est.status.z + est.status.alt) == 0.0
    assert abs(est.status.home_baro_alt_m - HOME_AMSL) < 0.05


def test_baro_at_lower_rate_than_tick_still_tracks():
    dt = 0.001
    est = Estimator()
    sens = Sensors(seed=9)
    q_true = q_from_euler(0.0, 0.0, 0.0)
    worst = 0.0
    for i in range(int(14.0 / dt)):
        t = (i + 1) * dt
        alt, v_up, a_up = climb_profile(t)
        s = sens.sample(q_true, (0.0, 0.0, 0.0), a_ned=(0.0, 0.0, -a_up), alt=alt)
        st = est.update(dt, *s, True, i % 20 == 0)     # baro at 50 Hz
        if t > 3.0:
            worst = max(worst, abs(st.alt - alt))
    assert worst < 0.3


# --- horizontal -------------------------------------------------------------------------------
def test_gps_position_and_velocity_relative_to_first_fix():
    dt = 0.002
    est = Estimator()
    sens = Sensors(seed=10)
    rng = np.random.default_rng(11)
    q_true = q_from_euler(0.0, 0.0, 0.0)
    run_rest(est, sens, q_true, 1.0, dt)
    assert not est.status.xy_valid
    lat0, lon0 = 47.3977, 8.5456
    vn, ve = 2.0, -1.0
    for i in range(int(10.0 / dt)):
        t = (i + 1) * dt
        s = sens.sample(q_true, (0.0, 0.0, 0.0))
        est.update(dt, *s, True, True)
        if i % 100 == 0:                                    # 5 Hz GPS, 0.3 m / 0.05 m/s noise
            pn = vn * t + 0.3 * rng.standard_normal()
            pe = ve * t + 0.3 * rng.standard_normal()
            lat = lat0 + math.degrees(pn / 6378137.0)
            lon = lon0 + math.degrees(pe / (6378137.0 * math.cos(math.radians(lat0))))
            est.update_gps(lat, lon, 500.0, vn + 0.05 * rng.standard_normal(),
                           ve + 0.05 * rng.standard_normal(), 0.0, 3)
            if i == 0:
                t_first = t
    st = est.status
    assert st.xy_valid
    assert abs(st.origin_lat_deg - lat0) < 1e-4 and abs(st.origin_lon_deg - lon0) < 1e-4
    t_end = int(10.0 / dt) * dt
    assert abs(st.x - vn * (t_end - t_first)) < 1.0
    assert abs(st.y - ve * (t_end - t_first)) < 1.0
    assert abs(st.vx - vn) < 0.3 and abs(st.vy - ve) < 0.3
    run_rest(est, sens, q_true, 1.5, dt)          # GPS stops: horizontal no longer valid
    assert not est.status.xy_valid


def test_gps_without_3d_fix_is_ignored():
    est = Estimator()
    est.update(0.002, 0, 0, 0, 0, 0, -G, 0.21, 0, 0.43, HOME_AMSL, True, True)
    est.update_gps(47.0, 8.0, 500.0, 0.0, 0.0, 0.0, 2)
    est.update(0.002, 0, 0, 0, 0, 0, -G, 0.21, 0, 0.43, HOME_AMSL, True, True)
    assert not est.status.xy_valid and est.status.gps_fix_type == 2


# --- robustness -------------------------------------------------------------------------------
def test_nan_and_inf_samples_are_skipped_and_counted():
    dt = 0.002
    est = Estimator()
    sens = Sensors(seed=12)
    q_true = q_from_euler(0.05, 0.02, 0.7)
    counts = dict(gyro=0, accel=0, mag=0, baro=0, dt=0)
    for i in range(int(6.0 / dt)):
        s = list(sens.sample(q_true, (0.0, 0.0, 0.0)))
        d = dt
        if i % 37 == 5:
            s[1] = math.nan; counts["gyro"] += 1
        if i % 41 == 7:
            s[5] = math.inf; counts["accel"] += 1
        if i % 43 == 9:
            s[7] = -math.inf; counts["mag"] += 1
        if i % 47 == 11:
            s[9] = math.nan; counts["baro"] += 1
        if i % 501 == 13:
            d = math.nan; counts["dt"] += 1
        st = est.update(d, *s, True, True)
        for v in (st.qw, st.qx, st.qy, st.qz, st.p, st.q, st.r, st.z, st.vz,
                  st.gyro_bias_x, st.gyro_bias_y, st.gyro_bias_z, st.accel_bias_z):
            assert math.isfinite(v)
    est.update_gps(math.nan, 8.0, 500.0, 0.0, 0.0, 0.0, 3)
    est.set_truth((1.0, 0.0, 0.0, math.nan), 0, 0, 0, 0, 0, 0, 0, 0, 0)
    st = est.status
    assert (st.n_bad_gyro, st.n_bad_accel, st.n_bad_mag, st.n_bad_baro, st.n_bad_dt) == (
        counts["gyro"], counts["accel"], counts["mag"], counts["baro"], counts["dt"])
    assert st.n_bad_gps == 1 and st.n_bad_truth == 1
    assert att_err_deg(st, q_true) < 0.5
    assert abs(st.alt) < 0.3
    assert st.attitude_converged and st.alt_converged


def test_invalid_flags_mean_unused_not_counted():
    est = Estimator()
    st = est.update(0.002, 0, 0, 0, 0, 0, -G, math.nan, math.nan, math.nan, math.nan, False, False)
    assert st.n_bad_mag == 0 and st.n_bad_baro == 0
    assert st.attitude_valid and not st.alt_valid


def test_use_truth_outputs_equal_truth_and_filter_keeps_running():
    dt = 0.002
    est = Estimator(EstimatorParams(use_truth=True))
    sens = Sensors(seed=13)
    q_true = q_from_euler(0.1, -0.2, 0.3)
    est.set_truth(tuple(q_true.tolist()), 0.1, 0.2, 0.3, 1.0, 2.0, -3.0, 0.4, 0.5, -0.6)
    st = run_rest(est, sens, q_from_euler(0.0, 0.0, 0.0), 2.0, dt)
    assert st.using_truth
    assert (st.qw, st.qx, st.qy, st.qz) == pytest.approx(tuple(q_true))
    assert (st.p, st.q, st.r, st.x, st.y, st.z, st.vx, st.vy, st.vz) == (
        0.1, 0.2, 0.3, 1.0, 2.0, -3.0, 0.4, 0.5, -0.6)
    assert st.alt == 3.0
    r, p, y = euler_of(q_true)
    assert st.roll == pytest.approx(r) and st.pitch == pytest.approx(p) and st.yaw == pytest.approx(y)
    est.set_params(dataclasses.replace(est.params, use_truth=False))
    est.update(dt, *sens.sample(q_from_euler(0.0, 0.0, 0.0), (0, 0, 0)), True, True)
    assert not est.status.using_truth
    assert abs(est.status.roll) < math.radians(0.5) and abs(est.status.pitch) < math.radians(0.5)


def test_reset_forgets_alignment_home_and_counters():
    est = Estimator()
    sens = Sensors(seed=14)
    run_rest(est, sens, q_from_euler(0.0, 0.0, 0.0), 2.0, 0.002)
    est.update(math.nan, *sens.sample(q_from_euler(0, 0, 0), (0, 0, 0)), True, True)
    est.reset()
    st = est.status
    assert not st.attitude_valid and not st.attitude_converged and not st.alt_valid
    assert st.n_bad_dt == 0 and est.state.t == 0.0
    run_rest(est, sens, q_from_euler(0.3, 0.0, 0.0), 2.0, 0.002)
    assert abs(est.status.roll - 0.3) < math.radians(0.5)


def test_vertical_accel_bias_learned_by_the_filter_without_still_init():
    est = Estimator(EstimatorParams(gb_init=False))
    sens = Sensors(seed=15, acc_bias=(0.0, 0.0, 0.2))
    st = run_rest(est, sens, q_from_euler(0.0, 0.0, 0.0), 30.0, 0.002)
    assert abs(st.accel_bias_z - 0.2) < 0.03
    assert abs(st.alt) < 0.1 and abs(st.vz) < 0.1


from hypothesis import given, settings, strategies as hs   # noqa: E402

_any_float = hs.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=60, deadline=None)
@given(hs.lists(hs.tuples(*([_any_float] * 11), hs.booleans(), hs.booleans()), min_size=1, max_size=40),
       hs.tuples(*([_any_float] * 6), hs.integers(-5, 300)))
def test_arbitrary_inputs_never_raise_or_leave_non_finite_state(ticks, gps):
    est = Estimator()
    for k, t in enumerate(ticks):
        est.update(0.002, 0.0, 0.0, 0.0, 0.0, 0.0, -G, 0.21, 0.0, 0.43, HOME_AMSL, True, True)
        est.update(*t)
        if k == 0:
            est.update_gps(*gps)
    for name in est.state.dtype.names:
        v = getattr(est.state, name)
        assert math.isfinite(v), name
    for name in est.status.dtype.names:
        assert math.isfinite(getattr(est.status, name)), name
