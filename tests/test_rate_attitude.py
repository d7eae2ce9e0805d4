"""Rate controller (body-rate PIDs) and attitude controller (quaternion error → rate setpoints)."""
import math
import random

import pytest

from fc_firmware.control import quat as Q
from fc_firmware.control.attitude import PARAMS as ATT_PARAMS, AttitudeController, AttitudeParams
from fc_firmware.control.mixer import Mixer, MixerStatus
from fc_firmware.control.rate import PARAMS as RATE_PARAMS, RateController, RateParams
from fc_firmware.params import ParamRegistry

DT = 1 / 500


# --- rate controller -------------------------------------------------------------------------
def test_rate_error_sign_gives_torque_in_the_same_direction():
    rc = RateController()
    tr, tp, ty = rc.update(0.5, -0.5, 0.5, 0.0, 0.0, 0.0, DT)
    assert tr > 0 and tp < 0 and ty > 0


def test_rate_setpoints_limited_by_rate_max_params_in_deg_s():
    reg = ParamRegistry(RATE_PARAMS)
    rc = RateController(RateParams.from_registry(reg))
    rc.update(10.0, -10.0, 10.0, 0, 0, 0, DT)
    s = rc.status
    assert s.sp_p == pytest.approx(math.radians(220)) and s.sp_q == pytest.approx(-math.radians(220))
    assert s.sp_r == pytest.approx(math.radians(200)) and s.sp_limited
    reg.set("RATE_MAX_Y", 90.0)
    rc.set_params(RateParams.from_registry(reg))
    rc.update(0, 0, -10.0, 0, 0, 0, DT)
    assert rc.status.sp_r == pytest.approx(-math.radians(90))


def test_rate_and_attitude_tables_share_the_rate_max_definitions():
    reg = ParamRegistry(RATE_PARAMS)
    reg.add(ATT_PARAMS)  # the shared RATE_MAX_* definitions are identical
    assert len(reg) == len(RATE_PARAMS) + len(ATT_PARAMS) - 2


def test_mixer_saturation_blocks_rate_integrators_per_axis_and_direction():
    rc = RateController()
    sat = MixerStatus(roll_pos=True, pitch_neg=True, yaw_pos=True)
    for _ in range(200):
        rc.update(1.0, -1.0, -1.0, 0, 0, 0, DT, sat)
    assert rc.pid_roll.state.integral == 0.0  # positive roll blocked
    assert rc.pid_pitch.state.integral == 0.0  # negative pitch blocked
    assert rc.pid_yaw.state.integral < 0.0  # yaw blocked only positive; negative demand integrates
    for _ in range(200):
        rc.update(-1.0, 1.0, 1.0, 0, 0, 0, DT, sat)
    assert rc.pid_roll.state.integral < 0.0 and rc.pid_pitch.state.integral > 0.0


def test_nonfinite_rate_setpoint_becomes_zero_and_nonfinite_gyro_holds_output():
    rc = RateController()
    out = rc.update(0.3, 0.0, 0.0, 0.0, 0.0, 0.0, DT)
    tr, _, _ = rc.update(math.nan, 0.0, 0.0, 0.0, 0.0, 0.0, DT)
    assert rc.status.sp_p == 0.0 and rc.status.nonfinite == 1
    assert tr < out[0]
    held = rc.update(0.3, 0.0, 0.0, math.nan, 0.0, 0.0, DT)
    assert held[0] == tr and rc.status.roll.nonfinite == 1


def test_rate_feed_forward_adds_to_output():
    rc = RateController(RateParams(ff_roll=0.05))
    rc.update(1.0, 0, 0, 1.0, 0, 0, DT)  # zero error
    assert rc.status.roll.ff == pytest.approx(0.05) and rc.status.out_roll == pytest.approx(0.05)


def _roll_plant_step(sp=1.0, t_end=0.5):
    """Roll axis through the mixer: motor lag tau 0.035 s on the thrust differential, Ixx."""
    rc, mx = RateController(), Mixer()
    k = 4 * 0.11844 * 0.5 * 8.53 / 0.0034743  # rad/s^2 per unit achieved demand
    lag = w = 0.0
    hist = []
    for _ in range(int(t_end / DT)):
        tr, tp, ty = rc.update(sp, 0.0, 0.0, w, 0.0, 0.0, DT, mx.status)
        mx.update(tr, tp, ty, 0.214)
        for _ in range(10):
            lag += (mx.status.roll - lag) * (DT / 10) / 0.035
            w += k * lag * DT / 10
        hist.append(w)
    return hist


def test_roll_rate_step_through_mixer_and_motor_lag_is_fast_and_damped():
    h = _roll_plant_step()
    t_rise = next(i for i, w in enumerate(h) if w > 0.9) * DT
    assert t_rise < 0.12
    assert max(h) < 1.2
    assert h[-1] == pytest.approx(1.0, abs=0.06)


# --- attitude controller ---------------------------------------------------------------------
@pytest.mark.parametrize("axis,gain", [(0, 6.0), (1, 6.0), (2, 3.0)])
def test_small_offset_gives_rate_setpoint_back_towards_setpoint(axis, gain):
    ac = AttitudeController()
    e = [0.0, 0.0, 0.0]
    e[axis] = 0.05
    q = Q.from_euler(*e)  # vehicle rotated +0.05 rad about one axis, setpoint level
    rates = ac.update(Q.IDENTITY, q)
    assert rates[axis] == pytest.approx(-gain * 0.05, rel=0.01)
    for j in range(3):
        if j != axis:
            assert rates[j] == pytest.approx(0.0, abs=1e-9)
    rates = ac.update(q, Q.IDENTITY)  # setpoint rotated, vehicle level: positive
    assert rates[axis] == pytest.approx(gain * 0.05, rel=0.01)


def test_yaw_error_of_180_deg_is_handled_and_picks_the_short_way():
    ac = AttitudeController(AttitudeParams(max_y=100.0))
    r = ac.update(Q.from_euler(0, 0, math.pi), Q.IDENTITY)
    assert all(math.isfinite(x) for x in r)
    assert r[0] == pytest.approx(0.0, abs=1e-9) and r[1] == pytest.approx(0.0, abs=1e-9)
    k = 3.0 / 0.4
    assert abs(r[2]) == pytest.approx(k * 2 * math.sin(0.4 * math.pi / 2), rel=1e-6)
    r_a = ac.update(Q.from_euler(0, 0, math.radians(179)), Q.IDENTITY)[2]
    r_b = ac.update(Q.from_euler(0, 0, math.radians(181)), Q.IDENTITY)[2]
    assert r_a > 0 > r_b


def test_double_cover_gives_the_same_rates():
    ac = AttitudeController()
    rnd = random.Random(3)
    for _ in range(50):
        qs = Q.from_euler(rnd.uniform(-1, 1), rnd.uniform(-1, 1), rnd.uniform(-3, 3))
        q = Q.from_euler(rnd.uniform(-1, 1), rnd.uniform(-1, 1), rnd.uniform(-3, 3))
        ref = ac.update(qs, q)
        for a, b in ((qs, tuple(-c for c in q)), (tuple(-c for c in qs), q), (tuple(-c for c in qs), tuple(-c for c in q))):
            assert ac.update(a, b) == pytest.approx(ref, abs=1e-9)


def test_non_unit_or_nan_setpoint_rejected_keeps_last_valid():
    ac = AttitudeController()
    q = Q.IDENTITY
    assert ac.update((math.nan, 0, 0, 0), q) == (0.0, 0.0, 0.0)  # nothing valid yet: hold attitude
    good = Q.from_euler(0.1, 0, 0)
    ref = ac.update(good, q)
    assert ac.update((2.0, 0.0, 0.0, 0.0), q) == ref
    assert ac.update((math.inf, 0.0, 0.0, 0.0), q) == ref
    assert ac.update((0.0, 0.0, 0.0, 0.0), q) == ref
    assert ac.status.rejected_sp == 4
    slightly = tuple(c * 1.005 for c in good)  # within tolerance: normalised and accepted
    assert ac.update(slightly, q) == pytest.approx(ref)


def test_nonfinite_attitude_estimate_gives_feed_forward_only():
    ac = AttitudeController()
    r = ac.update(Q.IDENTITY, (math.nan, 0, 0, 0), rate_ff=(0.1, 0.0, 0.2))
    assert r == (0.1, 0.0, 0.2) and ac.status.nonfinite == 1


def test_rate_feed_forward_and_world_yaw_rate_added_and_limits_applied():
    ac = AttitudeController()
    assert ac.update(Q.IDENTITY, Q.IDENTITY, rate_ff=(0.1, -0.2, 0.3)) == pytest.approx((0.1, -0.2, 0.3))
    assert ac.update(Q.IDENTITY, Q.IDENTITY, yaw_rate_ff=0.5) == pytest.approx((0.0, 0.0, 0.5))
    tilted = Q.from_euler(0.5, 0, 0)
    r = ac.update(tilted, tilted, yaw_rate_ff=1.0)  # rolled: world yaw rate seen partly on body pitch
    assert r == pytest.approx((0.0, math.sin(0.5), math.cos(0.5)), abs=1e-9)  # (−sinθ, sinφcosθ, cosφcosθ)·ψ̇
    r = ac.update(Q.from_euler(3.0, 0, 0), Q.IDENTITY)
    assert r[0] == pytest.approx(math.radians(220)) and ac.status.limited


def test_tilt_is_corrected_before_yaw():
    """PX4's reduced attitude: the tilt part of the command is the shortest rotation of the thrust
    axis onto the setpoint's, and only ATT_YAW_W of the yaw error is mixed in after it.

    Setpoint: roll 0.3 rad and yaw 2 rad from level (vehicle level, yaw 0).  The design's error is
    qe = q_red ⊗ q_z(w·ψ) (w = ATT_YAW_W = 0.4, ψ = 2 rad the yaw left after the tilt), so
    2·vec(qe) has a roll/pitch part of length 2·sin(0.3/2) exactly (a yaw rotation after the tilt
    only turns it) pointing w·ψ/2 = 0.4 rad away from the shortest tilt axis e_z × e_z,sp.
    A naive full-error controller (no tilt priority) turns it by ψ/2 = 1.0 rad, and one using the
    angle of the full error (α·axis instead of 2·sin(α/2)·axis) makes it 1.19× as long: both fail.
    """
    ac = AttitudeController()
    r_tilt = ac.update(Q.from_euler(0.3, 0, 0), Q.IDENTITY)
    r_both = ac.update(Q.from_euler(0.3, 0, 2.0), Q.IDENTITY)
    tilt_mag = math.hypot(r_tilt[0], r_tilt[1])
    both_mag = math.hypot(r_both[0], r_both[1])
    assert both_mag == pytest.approx(tilt_mag, rel=1e-3)  # the design gives 1.000 (naive angle form 1.19)
    assert tilt_mag == pytest.approx(6.0 * 2 * math.sin(0.15), rel=1e-9)  # ATT_RLL_P·2·sin(θ/2)
    ezd = Q.dcm_z(Q.from_euler(0.3, 0, 2.0))  # setpoint thrust axis (world = body: vehicle level)
    axis = math.atan2(ezd[0], -ezd[1])  # direction of e_z × e_z,sp (roll, pitch)
    turned = math.remainder(math.atan2(r_both[1], r_both[0]) - axis, 2 * math.pi)
    assert turned == pytest.approx(-0.4 * 2.0 / 2, abs=0.01)  # ATT_YAW_W·ψ/2 (naive: ψ/2 = 1.0 rad)


def test_ideal_rate_tracking_converges_from_random_attitudes():
    """Kinematics only (ω = rate setpoint): the controller drives any attitude to the setpoint."""
    ac = AttitudeController()
    rnd = random.Random(7)
    for _ in range(20):
        qs = Q.normalise(tuple(rnd.gauss(0, 1) for _ in range(4)))
        q = Q.normalise(tuple(rnd.gauss(0, 1) for _ in range(4)))
        dt = 1 / 250
        for _ in range(int(6.0 / dt)):
            p, qq, r = ac.update(qs, q)
            q = Q.normalise(Q.mul(q, Q.from_axis_angle(*_axis(p, qq, r), math.sqrt(p * p + qq * qq + r * r) * dt)))
        assert Q.angle_between(q, qs) < 1e-3


def _axis(p, q, r):
    n = math.sqrt(p * p + q * q + r * r)
    return (p / n, q / n, r / n) if n > 0 else (1.0, 0.0, 0.0)


# --- quaternion helpers ----------------------------------------------------------------------
def test_quat_euler_round_trip_and_rotation():
    for e in ((0.1, -0.2, 0.3), (-1.0, 0.5, 3.0), (0.0, 0.0, -2.5)):
        assert Q.to_euler(Q.from_euler(*e)) == pytest.approx(e)
    q = Q.from_euler(0, 0, math.pi / 2)  # yaw 90°: body x (forward) points east
    assert Q.rotate(q, (1, 0, 0)) == pytest.approx((0, 1, 0), abs=1e-12)
    assert Q.rotate_inv(q, (0, 1, 0)) == pytest.approx((1, 0, 0), abs=1e-12)
    q = Q.from_euler(0.3, 0.2, 0.1)
    assert Q.dcm_z(q) == pytest.approx(Q.rotate(q, (0, 0, 1)))
    assert Q.tilt_cos(q) == pytest.approx(math.cos(0.3) * math.cos(0.2))
    assert Q.mul(q, Q.conj(q)) == pytest.approx(Q.IDENTITY)
    assert Q.rotate(Q.from_two_vectors((0, 0, 1), (0, 0, -1)), (0, 0, 1)) == pytest.approx((0, 0, -1), abs=1e-12)


from hypothesis import given, settings, strategies as st  # noqa: E402

_f = st.floats(allow_nan=True, allow_infinity=True)
_q = st.tuples(_f, _f, _f, _f)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(_q, _q, st.tuples(_f, _f, _f), _f), max_size=20))
def test_attitude_any_input_gives_finite_limited_rates(ticks):
    ac = AttitudeController()
    for qs, q, ff, yff in ticks:
        r = ac.update(qs, q, ff, yff)
        assert all(math.isfinite(x) for x in r)
        assert abs(r[0]) <= math.radians(220) + 1e-12 and abs(r[2]) <= math.radians(200) + 1e-12
        assert all(math.isfinite(x) for x in (ac.status.sp_w, ac.status.sp_x, ac.status.sp_y, ac.status.sp_z))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(_f, _f, _f, _f, _f, _f, st.one_of(_f, st.just(DT))), max_size=20))
def test_rate_any_input_gives_finite_bounded_torque(ticks):
    rc = RateController()
    for sp_p, sp_q, sp_r, p, q, r, dt in ticks:
        out = rc.update(sp_p, sp_q, sp_r, p, q, r, dt)
        assert all(math.isfinite(x) and abs(x) <= 1.0 for x in out)
        for pid in (rc.pid_roll, rc.pid_pitch, rc.pid_yaw):
            assert math.isfinite(pid.state.integral) and math.isfinite(pid.state.d_filt)
