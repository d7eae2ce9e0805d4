"""The firmware's compiled core runs the same source as the interpreter: a recorded input sequence
through the estimator compiled (this process) and with NUMBA_DISABLE_JIT=1 (a subprocess) gives
the same status, tick by tick, to 1e-12."""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
G = 9.81


def sensor_sequence(seed: int, n: int) -> list[tuple]:
    """n ticks of (gyro rad/s, specific force m/s^2, mag, baro m, mag_new, baro_new, gps or None,
    truth or None) at 500 Hz: a swaying, climbing vehicle with noise, some non-finite and
    out-of-range samples, an impact, GPS at 10 Hz and truth samples at 25 Hz."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        t = k * 0.002
        roll, pitch = 0.15 * math.sin(1.3 * t), 0.1 * math.sin(0.7 * t + 1.0)
        droll, dpitch = 0.195 * math.cos(1.3 * t), 0.07 * math.cos(0.7 * t + 1.0)
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        gx, gy, gz = droll, cr * dpitch, -sr * dpitch   # body rates of the Euler rates (yaw held)
        ax = G * sp + 0.1 * rng.standard_normal()
        ay = -G * sr * cp + 0.1 * rng.standard_normal()
        az = -G * cr * cp + 0.1 * rng.standard_normal()
        gyro = (gx + 0.003 * rng.standard_normal(), gy + 0.003 * rng.standard_normal(), gz + 0.01)
        m1, m3 = cp * 0.21 - sp * 0.43, sp * 0.21 + cp * 0.43   # the field (0.21, 0, 0.43) in body axes
        mag = (m1 + 0.002 * rng.standard_normal(), sr * m3, cr * m3)
        baro = 488.0 - 0.5 * t + 0.05 * rng.standard_normal()
        if k % 397 == 100:
            ax = math.nan
        if k % 613 == 200:
            gyro = (math.inf, 0.0, 0.0)
        if k == 1700:
            az = -1000.0   # an impact beyond the accelerometer's range
        gps = None
        if k % 50 == 0:
            gps = (47.0 + 1e-6 * t, 8.0 + 2e-6 * t, 500.0 - 0.5 * t, 0.11, 0.15, 0.5, 3 if k % 1000 else 2)
        truth = None
        if k % 20 == 0:
            truth = ((math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0), gx, gy, gz, t, 2 * t, -0.5 * t,
                     1.0, 2.0, -0.5)
        out.append((*gyro, ax, ay, az, *mag, baro, k % 10 == 0, k % 10 == 5, gps, truth))
    return out


def run_sequence(seed: int = 3, n: int = 2500, use_truth: bool = False) -> list[list[float]]:
    """The estimator's status after each tick of :func:`sensor_sequence` (every field, as floats)."""
    from fc_firmware.estimator import Estimator, EstimatorParams

    est = Estimator(EstimatorParams(use_truth=use_truth))
    rows = []
    for (*s, mag_new, baro_new, gps, truth) in sensor_sequence(seed, n):
        if gps is not None:
            est.update_gps(*gps)
        if truth is not None:
            est.set_truth(*truth)
        st = est.update(0.002, *s, mag_new, baro_new)
        rows.append([float(getattr(st, f)) for f in st.dtype.names])
    return rows


def run_control_sequence(seed: int = 5, n: int = 2500) -> list[list[float]]:
    """Rate controller → mixer (saturating at times, its flags fed back), a standalone PID, the
    attitude controller, the position controller and the altitude controller (both structures,
    and climb-rate setpoints) on random setpoints and measurements with some non-finite values:
    every output, status field and PID state after each tick."""
    from fc_firmware.control.altitude import AltitudeController, AltitudeParams
    from fc_firmware.control.attitude import AttitudeController
    from fc_firmware.control.mixer import Mixer, MixerParams
    from fc_firmware.control.pid import Pid, PidParams
    from fc_firmware.control.position import PositionController
    from fc_firmware.control.rate import RateController

    rng = np.random.default_rng(seed)
    rc, mx, ac = RateController(), Mixer(MixerParams(airmode=bool(seed % 2))), AttitudeController()
    pc, alts = PositionController(), (AltitudeController(), AltitudeController(AltitudeParams(mode=1)))
    pid = Pid(PidParams(p=0.5, i=2.0, d=0.01, n=50.0, out_min=-0.3, out_max=0.8, i_max=0.5))
    rows = []
    for k in range(n):
        sp = rng.normal(0.0, 3.0, 3)
        meas = rng.normal(0.0, 1.0, 3)
        if k % 211 == 7:
            sp[k % 3] = math.nan
        if k % 307 == 11:
            meas[0] = math.inf
        tq = rc.update(*sp, *meas, 0.002, mx.status_array)
        thrust = 0.5 + 0.5 * math.sin(0.01 * k)
        u = mx.update(*tq, thrust, k % 500 != 0, 1.0 + 0.3 * math.sin(0.003 * k))
        out = pid.update(sp[0], meas[0], 0.002 if k % 401 else math.nan, k % 3 == 0, k % 5 == 0, 0.01)
        q_sp, q = rng.normal(0.0, 1.0, 4), rng.normal(0.0, 1.0, 4)
        q_sp /= np.linalg.norm(q_sp) * (1.0 if k % 13 else 1.02)  # some setpoints off unit norm
        if k % 97 == 3:
            q_sp[2] = math.nan
        if k % 7 == 0:   # near the setpoint, and upside-down
            q = q_sp + rng.normal(0.0, 0.05, 4) if k % 14 else np.array([0.0, 1.0, 0.0, 0.0])
        rates = ac.update(tuple(q_sp), tuple(q), tuple(rng.normal(0.0, 0.2, 3)), 0.3 if k % 2 else 0.0)
        row = [*tq, *u, out]
        for st in (rc.status.roll, rc.status.pitch, rc.status.yaw, pid.status, pid.state, mx.status):
            row += [float(getattr(st, f)) for f in st.dtype.names]
        row += [float(getattr(rc.status, f)) for f in ("sp_p", "sp_q", "sp_r", "sp_limited", "nonfinite")]
        row += [*rates] + [float(getattr(ac.status, f)) for f in ac.status.dtype.names]
        pos = rng.normal(0.0, 5.0, 8)
        if k % 101 == 5:
            pos[k % 8] = math.nan
        if k % 3:
            rp = pc.update(*pos[:6], pos[6], 0.01, 0.3 * pos[7], -0.2 * pos[7], vel_max=None if k % 5 else 2.0,
                           ax_ff=0.1 * pos[0], vel_limit=None if k % 7 else 3.0)
        else:
            rp = pc.update_velocity(*pos[:4], pos[6], 0.01)
        row += [*rp] + [float(getattr(pc.status, f)) for f in pc.status.dtype.names]
        row += [float(getattr(p.state, f)) for p in (pc.pid_x, pc.pid_y) for f in p.state.dtype.names]
        for alt in alts:
            z_sp, z, vz, tc = rng.normal(-5.0, 3.0), rng.normal(-5.0, 3.0), rng.normal(0.0, 2.0), rng.uniform(-0.2, 1.0)
            if k % 89 == 4:
                z = math.nan
            t = (alt.update(z_sp, z, vz, 0.01, tc, mx.status_array, 0.1 * vz) if k % 4
                 else alt.update_vz(z_sp / 5.0, vz, 0.01, tc, mx.status))
            row += [t] + [float(getattr(alt.status, f)) for f in alt.status.dtype.names]
            row += [float(getattr(p.state, f)) for p in (alt.pid_vz, alt.pid_single) for f in p.state.dtype.names]
        rows.append(row)
    return rows


def run_flight_sequence(seed: int = 2) -> list[list[float]]:
    """A whole in-process flight (plant and firmware): disarmed until the estimator is ready, a
    takeoff to 3 m, the sensor frames stopped for 0.3 s 3 s later (the IMU failsafe's blind
    descent), frames back: after each tick the motor commands, torque demands, body-rate
    setpoint, collective, the estimate and the blind-descent flag."""
    from gcs_tools.inproc import InProcessSim

    s = InProcessSim(seed=seed)
    rows = []

    def step(sensor: bool = True) -> None:
        s.sensor_enabled = sensor
        s.step()
        e = s.fw.est.status
        rows.append([*s.fw.motor.tolist(), *s.fw.torque.tolist(), *s.fw.rate_sp.tolist(), float(s.fw.collective),
                     e.x, e.y, e.z, e.vz, e.qw, e.qx, e.qy, e.qz, float(s.fw.failsafe.blind_descent)])

    while not s.fw.arm()[0]:
        step()
    assert s.fw.takeoff(3.0)[0]
    for k in range(2000):
        step(not 1500 <= k < 1650)
    return rows


def _interpreted(use_truth: bool, what: str = "run_sequence") -> list[list[float]]:
    call = f"{what}(use_truth={use_truth})" if what == "run_sequence" else f"{what}()"
    code = (f"import json, sys; sys.path.insert(0, sys.argv[1]); from test_compiled_core import {what}; "
            f"print(json.dumps({call}))")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code, str(Path(__file__).parent)], env=env, capture_output=True,
                         text=True, timeout=300, check=True)
    return json.loads(out.stdout)


def _same(a: list, b: list) -> None:
    a, b = np.array(a), np.array(b)
    assert a.shape == b.shape and a.shape[0] >= 2000
    both_nan = np.isnan(a) & np.isnan(b)
    err = np.where(both_nan, 0.0, np.abs(a - b) / np.maximum(1.0, np.abs(b)))
    k = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() <= 1e-12, f"tick {k[0]}, field {k[1]}: compiled {a[k]!r}, interpreted {b[k]!r}"


def test_the_compiled_estimator_equals_the_interpreted_one():
    compiled = run_sequence()
    _same(compiled, _interpreted(False))
    # the sequence exercises the paths: converged, a shock seen, bad samples counted
    names = list(__import__("fc_firmware.estimator", fromlist=["EstimatorStatus"]).EstimatorStatus.__slots__)
    seen = dict(zip(names, np.max(np.array(compiled), axis=0)))
    last = dict(zip(names, compiled[-1]))
    assert seen["attitude_converged"] and last["alt_valid"] and last["xy_valid"]
    assert last["shock_t"] > 0 and last["n_bad_accel"] >= 6 and last["n_bad_gyro"] >= 4


def test_the_compiled_estimator_equals_the_interpreted_one_on_truth():
    _same(run_sequence(use_truth=True), _interpreted(True))


def test_the_compiled_rate_loop_mixer_pid_and_attitude_controller_equal_the_interpreted_ones():
    compiled = run_control_sequence()
    _same(compiled, _interpreted(False, "run_control_sequence"))
    a = np.array(compiled)
    from fc_firmware.control.mixer import MixerStatus
    from fc_firmware.control.pid import PidState, PidStatus
    sat = 8 + 4 * len(PidStatus.__slots__) + len(PidState.__slots__) + MixerStatus.__slots__.index("saturated")
    assert 0 < a[:, sat].sum() < len(a)  # it saturated at times, not always


def test_a_whole_flight_compiled_equals_the_interpreted_one():
    """The firmware's tick (estimator, the control chain: attitude → rate → mixer, in every branch:
    disarmed, landed at idle, flying, blind descent) and the plant, compiled and interpreted."""
    compiled = run_flight_sequence()
    _same(compiled, _interpreted(False, "run_flight_sequence"))
    a = np.array(compiled)
    k0 = len(a) - 2000  # the takeoff's tick
    assert k0 > 100 and a[:k0, :4].max() == 0.0 and a[k0 + 50:k0 + 1500, :4].min() > 0.1  # disarmed, flying
    assert a[k0 + 1500:k0 + 1650, -1].max() == 1.0 and a[:k0 + 1500, -1].max() == 0.0  # the blind descent
    blind = a[k0 + 1500:k0 + 1650][a[k0 + 1500:k0 + 1650, -1] == 1.0, :4]
    assert len(blind) >= 40 and np.ptp(blind, axis=1).max() == 0.0 and blind.min() > 0.1  # one fixed command
    assert -a[k0 + 1499, 13] > 2.5  # at about 3 m when the frames stopped


def test_the_interpreter_switch_really_interprets():
    """NUMBA_DISABLE_JIT=1 leaves the tick a plain Python function (the debugging path)."""
    code = "from fc_firmware.estimator import core; print(type(core.tick).__name__)"
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "function"
    from fc_firmware.estimator import core
    assert type(core.tick).__name__ == "CPUDispatcher"


def test_a_status_view_reads_its_parts_and_the_records_fields_and_refuses_to_overwrite_a_part():
    """``StatusView``: the parts are what was given (read-only), a field read or written through
    the view is the block's record itself, anything else is refused; no Python ``__getattr__`` on
    the way (a read through one cost 0.9 µs, 0.2 without)."""
    import pytest

    from fc_firmware.control.altitude import AltitudeController
    from fc_firmware.control.rate import RateController

    rc = RateController()
    v = rc.status
    assert v.roll is rc.pid_roll.status and v.yaw is rc.pid_yaw.status
    assert not hasattr(type(v), "__getattr__")
    v.sp_p = 0.25
    assert rc._O["sp_p"][0] == 0.25 and v.sp_p == 0.25
    rc._O["sp_q"][0] = -1.5
    assert v.sp_q == -1.5
    with pytest.raises(AttributeError):
        v.roll = rc.pid_pitch.status
    with pytest.raises(AttributeError):
        v.not_a_field = 1.0
    alt = AltitudeController()
    assert alt.status.vz_pid is alt.pid_vz.status and type(alt.status) is not type(v)
    assert alt.status.dtype == alt._rec[4].dtype
