"""Horizontal filter: north/east position and velocity relative to the first 3-D GPS fix.

Flat earth (``simlink.geo``), propagated with the rotated accelerometer and pulled toward each GPS
sample with first-order gains 1 - exp(-dt_gps / tau) (EKF_GPS_P_TAU, EKF_GPS_V_TAU).  The GPS
velocity differences, low-passed, are the vehicle's acceleration that the attitude filter may
remove from the accelerometer (ATT_ACC_COMP).  NED; rad, m, m/s, m/s^2.
"""
from __future__ import annotations

import math

from fc_firmware.compiled import jit
from fc_firmware.estimator.params import EstimatorParams
from fc_firmware.estimator.state import EstimatorState
from simlink import geo

latlon_rad_to_ned = jit(geo.latlon_rad_to_ned, uses={"wrap_pi": jit(geo.wrap_pi)})

_ACC_COMP_TAU = 0.5          # s: low-pass of the GPS-derived acceleration


@jit
def gps_correct(s: EstimatorState, p: EstimatorParams, lat: float, lon: float, alt_m: float,
                vn: float, ve: float, vd: float) -> None:
    """One valid 3-D fix: lat, lon (rad), alt (m AMSL), NED velocity (m/s), at time ``s.t``.
    The first fix sets the origin; a first fix after an outage resets to the measurement."""
    if not s.origin_set:
        s.origin_set = True
        s.lat0_rad, s.lon0_rad, s.alt0 = lat, lon, alt_m
        s.cos_lat0 = math.cos(lat)
    pn, pe = latlon_rad_to_ned(lat, lon, s.lat0_rad, s.lon0_rad, s.cos_lat0)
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


@jit
def propagate(s: EstimatorState, dt: float, acc_ok: bool, ax: float, ay: float, az: float) -> None:
    """Dead-reckon north/east with the specific force (m/s^2, body FRD) rotated to NED."""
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
