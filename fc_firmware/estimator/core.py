"""The estimator: input validation, the tick (alignment, attitude, vertical, horizontal) and the
status.  Frames NED / FRD; gyro rad/s, specific force m/s^2, mag any unit, baro and GPS altitude
m, GPS position deg; dt in s, an argument (see the package docstring)."""
from __future__ import annotations

import math

import numpy as np

from fc_firmware.compiled import copy_into, entry, jit, new_record, reset_record, struct
from fc_firmware.estimator.attitude import align, mahony_step, to_euler
from fc_firmware.estimator.horizontal import gps_correct, propagate
from fc_firmware.estimator.params import PARAMS, SHOCK_ACC, SHOCK_FAST_S, SHOCK_TAU_FAC, EstimatorParams
from fc_firmware.estimator.state import EstimatorState, EstimatorStatus
from fc_firmware.estimator.vertical import gains, vertical_step
from fc_firmware.params import ParamRegistry

_DT_MAX = 0.05               # s: dt is clamped to this (a stalled loop does not explode the filter)
_GYRO_MAX = 50.0             # rad/s: beyond any MEMS gyro range (2000 deg/s = 35 rad/s)
_ACC_MAX = 400.0             # m/s^2
_MAG_MAX = 100.0             # per axis, any unit: rejects overflow-sized readings
_ALT_MAX = 1.0e5             # m, baro and GPS altitude
_VEL_MAX = 1000.0            # m/s, GPS velocity


@jit(inline="always")
def _ok3(a: float, b: float, c: float, lim: float) -> bool:
    """All three inside (-lim, lim); False for NaN and inf (comparisons with NaN are False)."""
    return -lim < a < lim and -lim < b < lim and -lim < c < lim


@jit
def _fin_norm(a: float, b: float, c: float) -> float:
    """|(a, b, c)|, 0 if any is non-finite."""
    if math.isfinite(a) and math.isfinite(b) and math.isfinite(c):
        return math.sqrt(a * a + b * b + c * c)
    return 0.0


@jit
def truth_in(S, w: float, qx: float, qy: float, qz: float, p: float, q_: float, r: float, x: float, y: float,
             z: float, vx: float, vy: float, vz: float) -> bool:
    """Store a truth sample (see :meth:`Estimator.set_truth`) in the state record array ``S``;
    False (nothing stored) if a value is out of range or not finite."""
    if not (_ok3(w, qx, qy, 2.0) and _ok3(qz, p, q_, 1e3) and _ok3(r, x, y, 1e7)
            and _ok3(z, vx, vy, 1e7) and -1e7 < vz < 1e7):
        return False
    n = math.sqrt(w * w + qx * qx + qy * qy + qz * qz)
    if n < 1e-6:
        return False
    s = S[0]
    s.tqw, s.tqx, s.tqy, s.tqz = w / n, qx / n, qy / n, qz / n
    s.tp, s.tq, s.tr = p, q_, r
    s.tx, s.ty, s.tz = x, y, z
    s.tvx, s.tvy, s.tvz = vx, vy, vz
    s.truth_set = True
    return True


@jit
def gps_in(S, P, lat_deg: float, lon_deg: float, alt_m: float, vn: float, ve: float, vd: float,
           fix_type: int) -> bool:
    """One GPS sample (see :meth:`Estimator.update_gps`) into the state record array ``S`` with
    the params record array ``P``; False if it is out of range (not used, to be counted)."""
    s = S[0]
    if not (0 <= fix_type < 256):
        return False
    s.fix_type = fix_type
    if fix_type < 3:
        return True
    if not (-90.0 <= lat_deg <= 90.0 and -360.0 <= lon_deg <= 360.0
            and -_ALT_MAX < alt_m < _ALT_MAX and _ok3(vn, ve, vd, _VEL_MAX)):
        return False
    gps_correct(s, P[0], math.radians(lat_deg), math.radians(lon_deg), alt_m, vn, ve, vd)
    return True


@jit
def tick(S, P, ST, K, dt: float, gx: float, gy: float, gz: float, ax: float, ay: float, az: float,
         mx: float, my: float, mz: float, baro_alt_m: float, mag_valid: bool, baro_valid: bool) -> None:
    """One estimator tick on the record arrays ``S`` (state), ``P`` (params), ``ST`` (status)
    and ``K`` (the vertical gains: normal, then after a shock); see :meth:`Estimator.update`."""
    s = S[0]
    p = P[0]
    st = ST[0]
    if not (0.0 < dt <= 1.0):
        st.n_bad_dt += 1
        return
    s.t += dt
    if dt > _DT_MAX:
        dt = _DT_MAX

    gyro_ok = _ok3(gx, gy, gz, _GYRO_MAX)
    if not gyro_ok:
        st.n_bad_gyro += 1
    acc_ok = _ok3(ax, ay, az, _ACC_MAX)
    if not acc_ok:
        st.n_bad_accel += 1
    fn = math.sqrt(ax * ax + ay * ay + az * az) if acc_ok else 0.0
    if s.alt_init and (fn if acc_ok else _fin_norm(ax, ay, az)) > SHOCK_ACC:
        s.shock_t = s.t      # an impact (out-of-range samples included): vz before it
        s.shock_vz = s.vz
        if not acc_ok:       # its velocity change is lost: trust the baro more for a while
            s.alt_fast_until = s.t + SHOCK_FAST_S
    if acc_ok and fn < 1e-3:
        acc_ok = False   # free fall / dead sensor: no direction to use
    mag_ok = False
    if mag_valid:
        if _ok3(mx, my, mz, _MAG_MAX):
            mag_ok = (mx * mx + my * my + mz * mz) > 1e-12
        else:
            st.n_bad_mag += 1
    baro_ok = False
    if baro_valid:
        if -_ALT_MAX < baro_alt_m < _ALT_MAX:
            baro_ok = True
        else:
            st.n_bad_baro += 1

    if s.gps_fresh and s.t - s.t_last_gps > p.gps_tout:
        s.gps_fresh = False
        s.gacc_ok = False

    if not s.aligned or (mag_ok and not s.yaw_aligned):
        align(s, p, acc_ok, ax, ay, az, fn, mag_ok, mx, my, mz)

    acc_w = 0.0
    if s.aligned:
        acc_w = mahony_step(s, p, dt, gyro_ok, gx, gy, gz, acc_ok, ax, ay, az, fn, mag_ok, mx, my, mz)
    if s.t < s.alt_fast_until:
        k = (K[3], K[4], K[5])
    else:
        k = (K[0], K[1], K[2])
    vertical_step(s, p, k, dt, acc_ok, ax, ay, az, baro_ok, baro_alt_m)
    propagate(s, dt, acc_ok, ax, ay, az)
    st.accel_weight = acc_w
    fill_status(s, p, st)


@jit
def fill_status(s, p, st) -> None:
    """The status record ``st`` from the state record ``s`` (params record ``p``)."""
    st.time_s = s.t
    st.gyro_bias_x, st.gyro_bias_y, st.gyro_bias_z = s.bx, s.by, s.bz
    st.accel_bias_z = s.baz
    st.n_tilt_resets = s.n_tilt_resets
    st.shock_t, st.shock_vz = s.shock_t, s.shock_vz
    st.tilt_err = math.sqrt(s.ex_lp * s.ex_lp + s.ey_lp * s.ey_lp + s.ez_lp * s.ez_lp)
    st.heading_err = abs(s.yaw_err_lp)
    st.origin_lat_deg = math.degrees(s.lat0_rad)
    st.origin_lon_deg = math.degrees(s.lon0_rad)
    st.origin_alt_m = s.alt0
    st.home_baro_alt_m = s.home_alt
    st.gps_fix_type = s.fix_type
    if p.use_truth and s.truth_set:
        st.using_truth = True
        w, x, y, z = s.tqw, s.tqx, s.tqy, s.tqz
        st.p, st.q, st.r = s.tp, s.tq, s.tr
        st.x, st.y, st.z = s.tx, s.ty, s.tz
        st.vx, st.vy, st.vz = s.tvx, s.tvy, s.tvz
        st.attitude_valid = True
        st.attitude_converged = True
        st.alt_valid = True
        st.alt_converged = True
        st.xy_valid = True
    else:
        st.using_truth = False
        w, x, y, z = s.qw, s.qx, s.qy, s.qz
        st.p, st.q, st.r = s.p, s.q, s.r
        st.x, st.y, st.z = s.x, s.y, s.z
        st.vx, st.vy, st.vz = s.vx, s.vy, s.vz
        st.attitude_valid = s.aligned
        st.attitude_converged = s.aligned and not s.fast and s.att_ok_time >= p.conv_s
        st.alt_valid = s.alt_init
        st.alt_converged = s.alt_init and s.alt_ok_time >= p.conv_s
        st.xy_valid = s.origin_set and s.gps_fresh
    st.alt = -st.z
    st.qw, st.qx, st.qy, st.qz = w, x, y, z
    st.roll, st.pitch, st.yaw = to_euler((w, x, y, z))


def _entries():
    """The entry points of the estimator's compiled functions (compiled or loaded now)."""
    S, P, ST = new_record(EstimatorState), new_record(EstimatorParams), new_record(EstimatorStatus)
    return (entry(tick, S, P, ST, np.zeros(6), *([0.0] * 11), True, True),
            entry(gps_in, S, P, *([0.0] * 6), 3),
            entry(truth_in, S, *([0.0] * 13)))


_tick, _gps_in, _truth_in = _entries()


class Estimator:
    """Attitude + vertical + horizontal estimator; see the package docstring.

    ``update`` once per firmware tick (250 Hz .. 1 kHz), ``update_gps`` per GPS sample,
    ``set_truth`` per truth sample (only used when EKF_USE_TRUTH = 1).  Read ``status``: the
    status record's fields by name (:func:`fc_firmware.compiled.struct`, always the last tick's;
    about 0.2 µs a read, and nothing to copy per tick).  The filters are compiled (:mod:`fc_firmware.compiled`):
    ``state`` is the state record (fields of :class:`EstimatorState`), read and written by name.
    """

    def __init__(self, params: EstimatorParams | None = None) -> None:
        self.params = params if params is not None else EstimatorParams()
        self._S = new_record(EstimatorState)
        self._ST = new_record(EstimatorStatus)
        self._P = new_record(EstimatorParams, self.params)
        self._K = np.zeros(6)
        self.state = struct(self._S)
        self.status = struct(self._ST)
        self.set_params(self.params)

    # --- parameters --------------------------------------------------------------------------
    def set_params(self, params: EstimatorParams) -> None:
        """Install new parameters; derives the vertical filter gains."""
        self.params = params
        copy_into(self._P, params)
        self._K[:3] = gains(params.alt_tau)
        self._K[3:] = gains(params.alt_tau * SHOCK_TAU_FAC)

    def bind(self, reg: ParamRegistry) -> None:
        """Follow the registry: new params whenever one of PARAMS changes."""
        reg.subscribe(lambda r: self.set_params(EstimatorParams.from_registry(r)),
                      [d.name for d in PARAMS])

    def reset(self) -> None:
        """Forget everything (attitude, bias, home, GPS origin, counters); realign on next sample."""
        reset_record(self._S, EstimatorState)
        reset_record(self._ST, EstimatorStatus)

    def _count(self, name: str) -> None:
        self._ST[name][0] += 1

    # --- inputs ------------------------------------------------------------------------------
    def set_truth(self, q, p: float, q_: float, r: float, x: float, y: float, z: float,
                  vx: float, vy: float, vz: float) -> None:
        """Truth from the simulator: q = (w, x, y, z) body-to-world, body rates (rad/s), NED
        position (m, z relative to the ground start) and velocity (m/s)."""
        if not _truth_in(self._S, float(q[0]), float(q[1]), float(q[2]), float(q[3]), float(p), float(q_),
                        float(r), float(x), float(y), float(z), float(vx), float(vy), float(vz)):
            self._count("n_bad_truth")

    def update_gps(self, lat_deg: float, lon_deg: float, alt_m: float,
                   vn: float, ve: float, vd: float, fix_type: int) -> None:
        """One GPS sample: position (deg, deg, m AMSL), NED velocity (m/s), fix type (3 = 3-D).

        Timestamped with the estimator's simulated time (the time of the last ``update``)."""
        fix = int(fix_type) if 0 <= fix_type < 256 else -1
        if not _gps_in(self._S, self._P, float(lat_deg), float(lon_deg), float(alt_m), float(vn), float(ve),
                      float(vd), fix):
            self._count("n_bad_gps")

    # --- the tick ----------------------------------------------------------------------------
    def update(self, dt: float, gx: float, gy: float, gz: float, ax: float, ay: float, az: float,
               mx: float, my: float, mz: float, baro_alt_m: float,
               mag_valid: bool, baro_valid: bool):
        """One tick: gyro (rad/s, FRD), specific force (m/s^2, FRD), mag (any unit, FRD),
        baro pressure altitude (m); ``*_valid`` say whether mag/baro carry a new sample."""
        _tick(self._S, self._P, self._ST, self._K, dt, gx, gy, gz, ax, ay, az, mx, my, mz, baro_alt_m, mag_valid,
              baro_valid)  # numbers of any kind: the entry point converts them (float64, bool)
        return self.status
