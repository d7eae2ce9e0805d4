"""The estimator's state (allocated once, reset in place) and its status (the outputs, filled
every tick).  Frames NED / FRD; units rad, rad/s, m, m/s, m/s^2."""
from __future__ import annotations

from dataclasses import dataclass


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
    # tilt reset: still, with the accelerometer far from the estimated down direction
    rst_time: float = 0.0           # s the condition has held
    tilt_reset: bool = False        # a tilt reset happened; the vertical filter resets (once)
    n_tilt_resets: int = 0
    # IMU shock (an impact): the last sample with |f| > SHOCK_ACC
    shock_t: float = -1.0           # s (state time), < 0: none yet
    shock_vz: float = 0.0           # m/s, NED: the vertical speed estimate just before it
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
    baro_last: float = 0.0          # m, the last valid baro (pressure) altitude
    alt_fast_until: float = -1.0    # s: the fast baro correction (after a shock) lasts until then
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
    n_tilt_resets: int = 0          # attitude re-levelled from the accelerometer (still, far off)
    shock_t: float = -1.0           # s (time_s clock): the last IMU shock (|f| > 8 g), < 0: none
    shock_vz: float = 0.0           # m/s NED: the vertical speed estimate just before that shock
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
