"""State estimator: attitude, altitude/vertical speed and local horizontal position.

Frames: world NED (x north, y east, z down), body FRD.  Attitude quaternion (w, x, y, z),
body-to-world (v_world = R(q) v_body).  Euler angles roll/pitch/yaw are ZYX, for display only.
Units: rad, rad/s, m, m/s, m/s^2; magnetometer in any unit (only its direction is used).

Three loosely coupled filters, all stepped by :meth:`Estimator.update` with dt as an argument:

* Attitude: a Mahony non-linear complementary filter on SO(3) (Mahony, Hamel, Pflimlin 2008,
  "Nonlinear complementary filters on the special orthogonal group"; the structure of PX4's
  ``attitude_estimator_q``).  Gyro integrated with the exact exponential map; the accelerometer
  corrects roll/pitch with gain ATT_KP, its weight reduced linearly to 0 as |f| departs from g by
  ATT_ACC_GATE (fraction of g); optionally the accelerometer is compensated for the vehicle's
  acceleration measured by GPS velocity differences (ATT_ACC_COMP, as PX4).  The magnetometer
  corrects yaw only: the measured field is rotated to the world frame and its horizontal heading
  error is applied as a rotation about the world vertical, so it cannot move roll/pitch
  (tilt-compensated).  Gyro bias is the integral term (gain ATT_KI, clamped to ATT_BIAS_MAX),
  learned only below 0.175 rad/s of rotation (PX4's gate).
  Alignment: the first valid accelerometer sample sets roll/pitch directly, the first valid
  magnetometer sample sets yaw directly; for ATT_ALIGN_S after that the gains are 10x and, if
  ATT_GB_INIT = 1 and the vehicle stayed still (|gyro| < 0.1 rad/s, ||f| - g| < 0.05 g), the mean
  gyro over that window becomes the initial gyro bias and the mean vertical specific force + g
  the initial vertical accelerometer bias (a firmware's power-on calibration).
* Vertical: a third-order complementary filter (z, vz, accelerometer bias along world z),
  ArduPilot's old AP_InertialNav structure with gains k1 = 3/tau, k2 = 3/tau^2, k3 = 1/tau^3
  (tau = EKF_ALT_TAU).  Input: specific force rotated to NED plus g; correction: baro altitude
  relative to home (the mean baro altitude over the first ATT_ALIGN_S of samples).
* Horizontal: north/east position and velocity relative to the first 3-D GPS fix (flat earth),
  propagated with the rotated accelerometer and pulled toward each GPS sample with first-order
  gains 1 - exp(-dt_gps / tau) (EKF_GPS_P_TAU, EKF_GPS_V_TAU).

Non-finite or out-of-range samples (|gyro| >= 50 rad/s, |f| >= 400 m/s^2, |alt| >= 1e5 m, ...)
never enter a filter state: they are skipped and counted per sensor.  dt <= 0, > 1 s or
non-finite skips the tick (counted); dt above 0.05 s advances the clock but integrates 0.05 s.
With EKF_USE_TRUTH = 1 the outputs are the truth given by :meth:`Estimator.set_truth` (for
controller studies); the filters keep running underneath so switching back is seamless.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from fc_firmware.params import ParamDef, ParamRegistry, reset_to_defaults

G = 9.81                     # m/s^2, as the plant (airframe.md)
EARTH_RADIUS_M = 6378137.0   # WGS-84 equatorial radius, flat-earth projection
_BIAS_SPIN_MAX = 0.175       # rad/s: gyro bias learned only below this rotation rate (PX4)
_INIT_GAIN = 10.0            # gain multiplier during the alignment window
_STILL_GYRO = 0.1            # rad/s: |gyro| below this during alignment counts as still
_STILL_ACC = 0.05            # fraction of g: ||f| - g| below this counts as still
_CONV_LP_TAU = 0.2           # s: low-pass of the convergence error signals
_ACC_COMP_TAU = 0.5          # s: low-pass of the GPS-derived acceleration
_DT_MAX = 0.05               # s: dt is clamped to this (a stalled loop does not explode the filter)
_GYRO_MAX = 50.0             # rad/s: beyond any MEMS gyro range (2000 deg/s = 35 rad/s)
_ACC_MAX = 400.0             # m/s^2
_MAG_MAX = 100.0             # per axis, any unit: rejects overflow-sized readings
_ALT_MAX = 1.0e5             # m, baro and GPS altitude
_VEL_MAX = 1000.0            # m/s, GPS velocity
_TWO_PI = 2.0 * math.pi

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("EKF_USE_TRUTH", 0, 0, 1, "", "Outputs are the simulator's truth, not the filter", "int"),
    ParamDef("ATT_KP", 1.0, 0.0, 20.0, "1/s", "Accelerometer (tilt) correction gain"),
    ParamDef("ATT_KI", 0.2, 0.0, 5.0, "1/s^2", "Gyro bias integral gain"),
    ParamDef("ATT_W_MAG", 0.5, 0.0, 10.0, "1/s", "Magnetometer (yaw) correction gain"),
    ParamDef("ATT_BIAS_MAX", 0.05, 0.0, 0.5, "rad/s", "Gyro bias estimate limit per axis"),
    ParamDef("ATT_ACC_GATE", 0.15, 0.01, 1.0, "", "Accel weight is 0 when ||f|/g - 1| reaches this"),
    ParamDef("ATT_ACC_COMP", 1, 0, 1, "", "Compensate accel with GPS-derived acceleration", "int"),
    ParamDef("ATT_MAG_DECL", 0.0, -math.pi, math.pi, "rad", "Magnetic declination (east positive)"),
    ParamDef("ATT_ALIGN_S", 0.5, 0.05, 10.0, "s", "Fast-alignment window after the first sample"),
    ParamDef("ATT_GB_INIT", 1, 0, 1, "", "Initial gyro/accel-z bias from a still alignment", "int"),
    ParamDef("ATT_CONV_ERR", 0.035, 0.001, 0.5, "rad", "Tilt/heading error limit for converged"),
    ParamDef("EKF_CONV_S", 1.0, 0.0, 30.0, "s", "Errors must stay small this long for converged"),
    ParamDef("EKF_ALT_TAU", 2.0, 0.2, 20.0, "s", "Baro/accel complementary time constant"),
    ParamDef("EKF_ABIAS_MAX", 0.5, 0.0, 3.0, "m/s^2", "Vertical accelerometer bias estimate limit"),
    ParamDef("EKF_ALT_CONV", 0.3, 0.01, 10.0, "m", "Baro innovation limit for alt converged"),
    ParamDef("EKF_GPS_P_TAU", 1.0, 0.05, 30.0, "s", "GPS position correction time constant"),
    ParamDef("EKF_GPS_V_TAU", 0.5, 0.05, 30.0, "s", "GPS velocity correction time constant"),
    ParamDef("EKF_GPS_TOUT", 1.0, 0.1, 10.0, "s", "GPS older than this: horizontal not valid"),
)


@dataclass(frozen=True, slots=True)
class EstimatorParams:
    """Estimator parameters (see PARAMS for units and meaning)."""

    use_truth: bool = False
    kp: float = 1.0
    ki: float = 0.2
    k_mag: float = 0.5
    bias_max: float = 0.05
    acc_gate: float = 0.15
    acc_comp: bool = True
    mag_decl: float = 0.0
    align_s: float = 0.5
    gb_init: bool = True
    conv_err: float = 0.035
    conv_s: float = 1.0
    alt_tau: float = 2.0
    abias_max: float = 0.5
    alt_conv: float = 0.3
    gps_p_tau: float = 1.0
    gps_v_tau: float = 0.5
    gps_tout: float = 1.0

    @classmethod
    def from_registry(cls, reg: ParamRegistry) -> "EstimatorParams":
        return cls(
            use_truth=reg["EKF_USE_TRUTH"] >= 0.5, kp=reg["ATT_KP"], ki=reg["ATT_KI"],
            k_mag=reg["ATT_W_MAG"], bias_max=reg["ATT_BIAS_MAX"], acc_gate=reg["ATT_ACC_GATE"],
            acc_comp=reg["ATT_ACC_COMP"] >= 0.5, mag_decl=reg["ATT_MAG_DECL"],
            align_s=reg["ATT_ALIGN_S"], gb_init=reg["ATT_GB_INIT"] >= 0.5,
            conv_err=reg["ATT_CONV_ERR"], conv_s=reg["EKF_CONV_S"], alt_tau=reg["EKF_ALT_TAU"],
            abias_max=reg["EKF_ABIAS_MAX"], alt_conv=reg["EKF_ALT_CONV"],
            gps_p_tau=reg["EKF_GPS_P_TAU"], gps_v_tau=reg["EKF_GPS_V_TAU"],
            gps_tout=reg["EKF_GPS_TOUT"],
        )


@dataclass(slots=True)
class EstimatorState:
    """Internal filter state (allocated once; reset in place)."""

    t: float = 0.0                  # s, simulated time since reset (sum of dt)
    aligned: bool = False           # roll/pitch set from the accelerometer
    yaw_aligned: bool = False       # yaw set from the magnetometer
    t_align: float = 0.0            # s, time of the tilt alignment
    fast: bool = False              # inside the alignment window
    qw: float = 1.0
    qx: float = 0.0
    qy: float = 0.0
    qz: float = 0.0
    bx: float = 0.0                 # gyro bias, rad/s, body
    by: float = 0.0
    bz: float = 0.0
    # stillness / gyro-bias initialisation during alignment
    still: bool = True
    gsum_x: float = 0.0
    gsum_y: float = 0.0
    gsum_z: float = 0.0
    gsum_n: int = 0
    # convergence monitors
    ex_lp: float = 0.0              # low-passed tilt error vector (body), rad
    ey_lp: float = 0.0
    ez_lp: float = 0.0
    yaw_err_lp: float = 0.0         # low-passed heading error, rad
    mag_recent: bool = False
    att_ok_time: float = 0.0        # s the attitude errors have been small
    # vertical
    alt_init: bool = False
    baro_sum: float = 0.0
    baro_n: int = 0
    asum_d: float = 0.0             # sum of vertical specific force + g over the init window
    asum_n: int = 0
    t_first_baro: float = 0.0
    home_alt: float = 0.0           # m, baro altitude at home
    z: float = 0.0                  # m, NED down, relative to home
    vz: float = 0.0
    baz: float = 0.0                # m/s^2, accelerometer bias along world z (down)
    t_last_baro: float = 0.0
    innov_lp: float = 0.0           # m, low-passed |baro innovation|
    alt_ok_time: float = 0.0
    # horizontal
    origin_set: bool = False
    lat0_rad: float = 0.0
    lon0_rad: float = 0.0
    cos_lat0: float = 1.0
    alt0: float = 0.0
    gps_fresh: bool = False
    t_last_gps: float = -1.0e9
    x: float = 0.0
    y: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    gvn: float = 0.0                # last GPS velocity, for the acceleration estimate
    gve: float = 0.0
    gvd: float = 0.0
    gan: float = 0.0                # low-passed GPS-derived acceleration, NED, m/s^2
    gae: float = 0.0
    gad: float = 0.0
    gacc_ok: bool = False
    fix_type: int = 0
    # last corrected body rates (held when a gyro sample is bad)
    p: float = 0.0
    q: float = 0.0
    r: float = 0.0
    # truth (EKF_USE_TRUTH)
    truth_set: bool = False
    tqw: float = 1.0
    tqx: float = 0.0
    tqy: float = 0.0
    tqz: float = 0.0
    tp: float = 0.0
    tq: float = 0.0
    tr: float = 0.0
    tx: float = 0.0
    ty: float = 0.0
    tz: float = 0.0
    tvx: float = 0.0
    tvy: float = 0.0
    tvz: float = 0.0


@dataclass(slots=True)
class EstimatorStatus:
    """Outputs, filled every tick.  Rates p, q, r are body rates (rad/s) with bias removed;
    q* is the attitude quaternion (w, x, y, z) body-to-world; x, y, z, v* are NED (m, m/s),
    x/y relative to the GPS origin, z relative to home; alt = -z (m above home)."""

    qw: float = 1.0
    qx: float = 0.0
    qy: float = 0.0
    qz: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    p: float = 0.0
    q: float = 0.0
    r: float = 0.0
    gyro_bias_x: float = 0.0
    gyro_bias_y: float = 0.0
    gyro_bias_z: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    alt: float = 0.0
    accel_bias_z: float = 0.0       # m/s^2, world z
    tilt_err: float = 0.0           # rad, low-passed accel-vs-estimate tilt error
    heading_err: float = 0.0        # rad, low-passed mag-vs-estimate heading error
    accel_weight: float = 0.0       # 0..1, trust given to the accelerometer this tick
    attitude_valid: bool = False
    attitude_converged: bool = False
    alt_valid: bool = False
    alt_converged: bool = False
    xy_valid: bool = False
    using_truth: bool = False
    origin_lat_deg: float = 0.0
    origin_lon_deg: float = 0.0
    origin_alt_m: float = 0.0       # m AMSL, GPS altitude of the origin fix
    home_baro_alt_m: float = 0.0    # m, baro (pressure) altitude of home
    gps_fix_type: int = 0
    time_s: float = 0.0
    n_bad_dt: int = 0
    n_bad_gyro: int = 0
    n_bad_accel: int = 0
    n_bad_mag: int = 0
    n_bad_baro: int = 0
    n_bad_gps: int = 0
    n_bad_truth: int = 0


def _ok3(a: float, b: float, c: float, lim: float) -> bool:
    """All three inside (-lim, lim); False for NaN and inf (comparisons with NaN are False)."""
    return -lim < a < lim and -lim < b < lim and -lim < c < lim


def _quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler (rad) -> quaternion (w, x, y, z), body-to-world."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def _tilt_from_accel(ax: float, ay: float, az: float) -> tuple[float, float]:
    """Roll, pitch (rad) from specific force in body FRD (at rest f = R^T (0, 0, -g))."""
    return math.atan2(-ay, -az), math.atan2(ax, math.sqrt(ay * ay + az * az))


def _yaw_from_mag(roll: float, pitch: float, mx: float, my: float, mz: float, decl: float) -> float:
    """Tilt-compensated heading (rad): the measured field levelled by roll/pitch."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    hx = cp * mx + sp * sr * my + sp * cr * mz
    hy = cr * my - sr * mz
    return _wrap_pi(math.atan2(-hy, hx) + decl)


def _wrap_pi(a: float) -> float:
    if -math.pi <= a <= math.pi:
        return a
    return (a + math.pi) % _TWO_PI - math.pi


class Estimator:
    """Attitude + vertical + horizontal estimator; see the module docstring.

    ``update`` once per firmware tick (250 Hz .. 1 kHz), ``update_gps`` per GPS sample,
    ``set_truth`` per truth sample (only used when EKF_USE_TRUTH = 1).  Read ``status``.
    """

    def __init__(self, params: EstimatorParams | None = None) -> None:
        self.params = params if params is not None else EstimatorParams()
        self.state = EstimatorState()
        self.status = EstimatorStatus()
        self._k1 = self._k2 = self._k3 = 0.0
        self._acc_w = 0.0
        self.set_params(self.params)

    # --- parameters --------------------------------------------------------------------------
    def set_params(self, params: EstimatorParams) -> None:
        """Install new parameters; derives the vertical filter gains."""
        self.params = params
        tau = params.alt_tau
        self._k1 = 3.0 / tau
        self._k2 = 3.0 / (tau * tau)
        self._k3 = 1.0 / (tau * tau * tau)

    def bind(self, reg: ParamRegistry) -> None:
        """Follow the registry: new params whenever one of PARAMS changes."""
        reg.subscribe(lambda r: self.set_params(EstimatorParams.from_registry(r)),
                      [d.name for d in PARAMS])

    def reset(self) -> None:
        """Forget everything (attitude, bias, home, GPS origin, counters); realign on next sample."""
        reset_to_defaults(self.state)
        reset_to_defaults(self.status)

    # --- inputs ------------------------------------------------------------------------------
    def set_truth(self, q, p: float, q_: float, r: float, x: float, y: float, z: float,
                  vx: float, vy: float, vz: float) -> None:
        """Truth from the simulator: q = (w, x, y, z) body-to-world, body rates (rad/s), NED
        position (m, z relative to the ground start) and velocity (m/s)."""
        w, qx, qy, qz = q[0], q[1], q[2], q[3]
        if not (_ok3(w, qx, qy, 2.0) and _ok3(qz, p, q_, 1e3) and _ok3(r, x, y, 1e7)
                and _ok3(z, vx, vy, 1e7) and -1e7 < vz < 1e7):
            self.status.n_bad_truth += 1
            return
        n = math.sqrt(w * w + qx * qx + qy * qy + qz * qz)
        if n < 1e-6:
            self.status.n_bad_truth += 1
            return
        s = self.state
        s.tqw, s.tqx, s.tqy, s.tqz = w / n, qx / n, qy / n, qz / n
        s.tp, s.tq, s.tr = p, q_, r
        s.tx, s.ty, s.tz = x, y, z
        s.tvx, s.tvy, s.tvz = vx, vy, vz
        s.truth_set = True

    def update_gps(self, lat_deg: float, lon_deg: float, alt_m: float,
                   vn: float, ve: float, vd: float, fix_type: int) -> None:
        """One GPS sample: position (deg, deg, m AMSL), NED velocity (m/s), fix type (3 = 3-D).

        Timestamped with the estimator's simulated time (the time of the last ``update``)."""
        s = self.state
        p = self.params
        if not (0 <= fix_type < 256):
            self.status.n_bad_gps += 1
            return
        s.fix_type = int(fix_type)
        if fix_type < 3:
            return
        if not (-90.0 <= lat_deg <= 90.0 and -360.0 <= lon_deg <= 360.0
                and -_ALT_MAX < alt_m < _ALT_MAX and _ok3(vn, ve, vd, _VEL_MAX)):
            self.status.n_bad_gps += 1
            return
        lat = math.radians(lat_deg)
        lon = math.radians(lon_deg)
        if not s.origin_set:
            s.origin_set = True
            s.lat0_rad, s.lon0_rad, s.alt0 = lat, lon, alt_m
            s.cos_lat0 = math.cos(lat)
        dlon = _wrap_pi(lon - s.lon0_rad)
        pn = (lat - s.lat0_rad) * EARTH_RADIUS_M
        pe = dlon * EARTH_RADIUS_M * s.cos_lat0
        dt_g = s.t - s.t_last_gps
        if not s.gps_fresh or dt_g > p.gps_tout:
            # first fix or a fix after an outage: reset to the measurement
            s.x, s.y, s.vx, s.vy = pn, pe, vn, ve
            s.gan = s.gae = s.gad = 0.0
            s.gacc_ok = False
        elif dt_g > 0.0:
            kp = 1.0 - math.exp(-dt_g / p.gps_p_tau)
            kv = 1.0 - math.exp(-dt_g / p.gps_v_tau)
            s.x += kp * (pn - s.x)
            s.y += kp * (pe - s.y)
            s.vx += kv * (vn - s.vx)
            s.vy += kv * (ve - s.vy)
            ka = 1.0 - math.exp(-dt_g / _ACC_COMP_TAU)
            s.gan += ka * ((vn - s.gvn) / dt_g - s.gan)
            s.gae += ka * ((ve - s.gve) / dt_g - s.gae)
            s.gad += ka * ((vd - s.gvd) / dt_g - s.gad)
            s.gacc_ok = True
        else:
            return  # a second sample at the same instant carries no new timing information
        s.gvn, s.gve, s.gvd = vn, ve, vd
        s.t_last_gps = s.t
        s.gps_fresh = True

    # --- the tick ----------------------------------------------------------------------------
    def update(self, dt: float, gx: float, gy: float, gz: float, ax: float, ay: float, az: float,
               mx: float, my: float, mz: float, baro_alt_m: float,
               mag_valid: bool, baro_valid: bool) -> EstimatorStatus:
        """One tick: gyro (rad/s, FRD), specific force (m/s^2, FRD), mag (any unit, FRD),
        baro pressure altitude (m); ``*_valid`` say whether mag/baro carry a new sample."""
        s = self.state
        p = self.params
        st = self.status
        if not (0.0 < dt <= 1.0):
            st.n_bad_dt += 1
            return st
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

        # ---- alignment ----
        if not s.aligned:
            if acc_ok and abs(fn / G - 1.0) < 0.5:
                roll, pitch = _tilt_from_accel(ax, ay, az)
                yaw = 0.0
                if mag_ok:
                    yaw = _yaw_from_mag(roll, pitch, mx, my, mz, p.mag_decl)
                    s.yaw_aligned = True
                s.qw, s.qx, s.qy, s.qz = _quat_from_euler(roll, pitch, yaw)
                s.aligned = True
                s.fast = True
                s.t_align = s.t
                s.still = True
                s.gsum_x = s.gsum_y = s.gsum_z = 0.0
                s.gsum_n = 0
        elif mag_ok and not s.yaw_aligned:
            w, x, y, z = s.qw, s.qx, s.qy, s.qz
            roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
            pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
            yaw = _yaw_from_mag(roll, pitch, mx, my, mz, p.mag_decl)
            s.qw, s.qx, s.qy, s.qz = _quat_from_euler(roll, pitch, yaw)
            s.yaw_aligned = True

        acc_w = 0.0
        if s.aligned:
            self._attitude(dt, gyro_ok, gx, gy, gz, acc_ok, ax, ay, az, fn, mag_ok, mx, my, mz)
            acc_w = self._acc_w
        self._vertical(dt, acc_ok, ax, ay, az, baro_ok, baro_alt_m)
        self._horizontal(dt, acc_ok, ax, ay, az)
        st.accel_weight = acc_w
        self._fill_status()
        return st

    # --- blocks ------------------------------------------------------------------------------
    def _attitude(self, dt, gyro_ok, gx, gy, gz, acc_ok, ax, ay, az, fn, mag_ok, mx, my, mz):
        s = self.state
        p = self.params
        if s.fast and s.t - s.t_align >= p.align_s:
            s.fast = False
            if p.gb_init and s.still and s.gsum_n > 0:
                lim = p.bias_max
                s.bx = max(-lim, min(lim, s.gsum_x / s.gsum_n))
                s.by = max(-lim, min(lim, s.gsum_y / s.gsum_n))
                s.bz = max(-lim, min(lim, s.gsum_z / s.gsum_n))
        gain = _INIT_GAIN if s.fast else 1.0

        w, x, y, z = s.qw, s.qx, s.qy, s.qz
        # rotation matrix rows (body-to-world)
        r11 = 1.0 - 2.0 * (y * y + z * z)
        r12 = 2.0 * (x * y - w * z)
        r13 = 2.0 * (x * z + w * y)
        r21 = 2.0 * (x * y + w * z)
        r22 = 1.0 - 2.0 * (x * x + z * z)
        r23 = 2.0 * (y * z - w * x)
        r31 = 2.0 * (x * z - w * y)       # third row: world "down" expressed in body
        r32 = 2.0 * (y * z + w * x)
        r33 = 1.0 - 2.0 * (x * x + y * y)

        # accelerometer: measured down direction vs estimated down, cross product error
        eax = eay = eaz = 0.0
        acc_w = 0.0
        if acc_ok:
            fx, fy, fz = ax, ay, az
            if p.acc_comp and s.gacc_ok:
                # subtract the vehicle's own acceleration (GPS), rotated into body: R^T a
                an, ae, ad = s.gan, s.gae, s.gad
                fx -= r11 * an + r21 * ae + r31 * ad
                fy -= r12 * an + r22 * ae + r32 * ad
                fz -= r13 * an + r23 * ae + r33 * ad
            fnc = math.sqrt(fx * fx + fy * fy + fz * fz)
            if fnc > 1e-3:
                acc_w = 1.0 - abs(fnc / G - 1.0) / p.acc_gate
                if acc_w > 0.0:
                    inv = -1.0 / fnc
                    dx, dy, dz = fx * inv, fy * inv, fz * inv
                    eax = dy * r33 - dz * r32
                    eay = dz * r31 - dx * r33
                    eaz = dx * r32 - dy * r31
                    # convergence monitor: unweighted tilt error, low-passed
                    a = dt / (_CONV_LP_TAU + dt)
                    s.ex_lp += a * (eax - s.ex_lp)
                    s.ey_lp += a * (eay - s.ey_lp)
                    s.ez_lp += a * (eaz - s.ez_lp)
                    eax *= acc_w
                    eay *= acc_w
                    eaz *= acc_w
                else:
                    acc_w = 0.0
        self._acc_w = acc_w

        # magnetometer: heading error as a rotation about world down, mapped to body
        emx = emy = emz = 0.0
        if mag_ok:
            hx = r11 * mx + r12 * my + r13 * mz
            hy = r21 * mx + r22 * my + r23 * mz
            hz = r31 * mx + r32 * my + r33 * mz
            if hx * hx + hy * hy > 0.01 * (hx * hx + hy * hy + hz * hz):
                yaw_err = _wrap_pi(p.mag_decl - math.atan2(hy, hx))
                emx, emy, emz = yaw_err * r31, yaw_err * r32, yaw_err * r33
                a = dt / (_CONV_LP_TAU + dt)
                s.yaw_err_lp += a * (yaw_err - s.yaw_err_lp)
                s.mag_recent = True

        if not gyro_ok:
            return  # hold attitude; no propagation without a rate sample

        if s.fast:
            gn = math.sqrt(gx * gx + gy * gy + gz * gz)
            if gn > _STILL_GYRO or (acc_ok and abs(fn / G - 1.0) > _STILL_ACC):
                s.still = False
            s.gsum_x += gx
            s.gsum_y += gy
            s.gsum_z += gz
            s.gsum_n += 1

        rp = gx - s.bx
        rq = gy - s.by
        rr = gz - s.bz
        s.p, s.q, s.r = rp, rq, rr

        kp = p.kp * gain
        km = p.k_mag * gain
        # gyro bias: integral of the correction error (not while aligning or spinning fast)
        if not s.fast and p.ki > 0.0 and (rp * rp + rq * rq + rr * rr) < _BIAS_SPIN_MAX * _BIAS_SPIN_MAX:
            k = p.ki * dt
            lim = p.bias_max
            s.bx = max(-lim, min(lim, s.bx - k * (eax + emx)))
            s.by = max(-lim, min(lim, s.by - k * (eay + emy)))
            s.bz = max(-lim, min(lim, s.bz - k * (eaz + emz)))

        wx = rp + kp * eax + km * emx
        wy = rq + kp * eay + km * emy
        wz = rr + kp * eaz + km * emz
        # exact exponential map: q <- q * exp(0.5 * w * dt)
        wn = math.sqrt(wx * wx + wy * wy + wz * wz)
        half = 0.5 * wn * dt
        if wn > 1e-12:
            c = math.cos(half)
            k = math.sin(half) / wn
        else:
            c = 1.0
            k = 0.5 * dt
        dw, dx, dy, dz = c, wx * k, wy * k, wz * k
        nw = w * dw - x * dx - y * dy - z * dz
        nx = w * dx + x * dw + y * dz - z * dy
        ny = w * dy - x * dz + y * dw + z * dx
        nz = w * dz + x * dy - y * dx + z * dw
        n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        if nw < 0.0:
            n = -n   # keep w >= 0 (same rotation)
        s.qw, s.qx, s.qy, s.qz = nw / n, nx / n, ny / n, nz / n

        # convergence timer
        e_tilt = math.sqrt(s.ex_lp * s.ex_lp + s.ey_lp * s.ey_lp + s.ez_lp * s.ez_lp)
        ok = (not s.fast) and e_tilt < p.conv_err
        if s.mag_recent and abs(s.yaw_err_lp) >= p.conv_err:
            ok = False
        if acc_w > 0.5 or not ok:
            s.att_ok_time = s.att_ok_time + dt if ok else 0.0

    def _vertical(self, dt, acc_ok, ax, ay, az, baro_ok, baro_alt):
        s = self.state
        p = self.params
        if not s.alt_init:
            if not baro_ok:
                return
            if s.baro_n == 0:
                s.t_first_baro = s.t
            s.baro_sum += baro_alt
            s.baro_n += 1
            if acc_ok and s.aligned:
                w, x, y, z = s.qw, s.qx, s.qy, s.qz
                s.asum_d += (2.0 * (x * z - w * y) * ax + 2.0 * (y * z + w * x) * ay
                             + (1.0 - 2.0 * (x * x + y * y)) * az) + G
                s.asum_n += 1
            if s.t - s.t_first_baro >= p.align_s:
                s.home_alt = s.baro_sum / s.baro_n
                s.alt_init = True
                s.z = -(baro_alt - s.home_alt)
                s.vz = 0.0
                s.baz = 0.0
                if p.gb_init and s.still and s.asum_n > 0:
                    lim = p.abias_max
                    s.baz = max(-lim, min(lim, s.asum_d / s.asum_n))
                s.t_last_baro = s.t
                s.innov_lp = 0.0
                s.alt_ok_time = 0.0
            return
        # propagate with specific force rotated to NED, plus gravity, minus the bias estimate
        a = 0.0
        if acc_ok and s.aligned:
            w, x, y, z = s.qw, s.qx, s.qy, s.qz
            fd = (2.0 * (x * z - w * y) * ax + 2.0 * (y * z + w * x) * ay
                  + (1.0 - 2.0 * (x * x + y * y)) * az)
            a = fd + G - s.baz
        s.z += s.vz * dt + 0.5 * a * dt * dt
        s.vz += a * dt
        if baro_ok:
            dtb = s.t - s.t_last_baro
            s.t_last_baro = s.t
            dt_sample = dtb  # time since the previous baro sample (the innovation's period)
            if dtb > 0.2:
                dtb = 0.2
            if self._k1 * dtb > 1.0:
                dtb = 1.0 / self._k1
            err = -(baro_alt - s.home_alt) - s.z
            lim = p.abias_max
            s.baz = max(-lim, min(lim, s.baz - self._k3 * err * dtb))
            s.vz += self._k2 * err * dtb
            s.z += self._k1 * err * dtb
            a_lp = dt_sample / (_CONV_LP_TAU + dt_sample)
            s.innov_lp += a_lp * (abs(err) - s.innov_lp)
            if s.innov_lp < p.alt_conv:
                s.alt_ok_time += dt_sample
            else:
                s.alt_ok_time = 0.0

    def _horizontal(self, dt, acc_ok, ax, ay, az):
        s = self.state
        if not s.origin_set:
            return
        an = ae = 0.0
        if acc_ok and s.aligned:
            w, x, y, z = s.qw, s.qx, s.qy, s.qz
            an = (1.0 - 2.0 * (y * y + z * z)) * ax + 2.0 * (x * y - w * z) * ay + 2.0 * (x * z + w * y) * az
            ae = 2.0 * (x * y + w * z) * ax + (1.0 - 2.0 * (x * x + z * z)) * ay + 2.0 * (y * z - w * x) * az
        s.x += s.vx * dt + 0.5 * an * dt * dt
        s.y += s.vy * dt + 0.5 * ae * dt * dt
        s.vx += an * dt
        s.vy += ae * dt

    def _fill_status(self) -> None:
        s = self.state
        p = self.params
        st = self.status
        st.time_s = s.t
        st.gyro_bias_x, st.gyro_bias_y, st.gyro_bias_z = s.bx, s.by, s.bz
        st.accel_bias_z = s.baz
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
            st.attitude_valid = st.attitude_converged = True
            st.alt_valid = st.alt_converged = True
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
        st.roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        st.pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
        st.yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
