"""Vertical filter: a third-order complementary filter on (z, vz, accelerometer bias along world z).

ArduPilot's old AP_InertialNav structure with gains k1 = 3/tau, k2 = 3/tau^2, k3 = 1/tau^3
(tau = EKF_ALT_TAU).  Input: specific force rotated to NED plus g; correction: baro altitude
relative to home (the mean baro altitude over the first ATT_ALIGN_S of samples; with
ATT_GB_INIT = 1 and a still alignment the mean vertical specific force + g over that window is
the initial accelerometer bias).  NED, z down, relative to home; m, m/s, m/s^2.

After a tilt reset of the attitude filter (still, the accelerometer far from the estimate) z is
set to the last baro altitude and vz to 0: the specific force was rotated with a wrong attitude
before it (after an inverted impact, 2 g of false acceleration), and a tau = 2 s correction
would take longer to undo it than the vehicle takes to fly off again.  The bias estimate learns
only from baro innovations under 1 m (in flight they stay under 0.3 m): a larger one is an
attitude or impact error, and learning it would leave a wrong bias after the reset.

An IMU shock beyond the accelerometer's range (an impact: 2.7 m/s stopped within one 2-ms frame
is 1300 m/s^2) loses that sample's velocity change, so the estimate keeps descending after the
vehicle has stopped; for SHOCK_FAST_S after it the correction uses EKF_ALT_TAU / 4 and the bias
is not learned (the vertical uncertainty inflated, as an EKF does on accelerometer clipping).
"""
from __future__ import annotations

from fc_firmware.compiled import jit
from fc_firmware.estimator.params import CONV_LP_TAU, EstimatorParams, G
from fc_firmware.estimator.state import EstimatorState

_BIAS_INNOV_MAX = 1.0        # m: the bias learns only from baro innovations smaller than this


@jit
def gains(tau: float) -> tuple[float, float, float]:
    """(k1, k2, k3) = (3/tau, 3/tau^2, 1/tau^3) for the time constant tau (s)."""
    return 3.0 / tau, 3.0 / (tau * tau), 1.0 / (tau * tau * tau)


@jit
def vertical_step(s: EstimatorState, p: EstimatorParams, k: tuple[float, float, float], dt: float,
                  acc_ok: bool, ax: float, ay: float, az: float, baro_ok: bool, baro_alt: float) -> None:
    """One step: home initialisation, then propagation with the specific force (m/s^2, body FRD)
    and, with a baro sample (pressure altitude, m), the correction with gains ``k = gains(tau)``."""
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
            s.baro_last = baro_alt
            s.vz = 0.0
            s.baz = 0.0
            if p.gb_init and s.still and s.asum_n > 0:
                lim = p.abias_max
                s.baz = max(-lim, min(lim, s.asum_d / s.asum_n))
            s.t_last_baro = s.t
            s.innov_lp = 0.0
            s.alt_ok_time = 0.0
        return
    if s.tilt_reset:
        # the attitude was re-levelled: what was integrated with it is wrong; the vehicle is
        # still, so vz = 0, and z is the baro's (the bias estimate, learned before, is kept)
        s.tilt_reset = False
        s.z = -(s.baro_last - s.home_alt)
        s.vz = 0.0
        s.innov_lp = 0.0
        s.alt_ok_time = 0.0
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
        s.baro_last = baro_alt
        k1, k2, k3 = k
        dtb = s.t - s.t_last_baro
        s.t_last_baro = s.t
        dt_sample = dtb  # time since the previous baro sample (the innovation's period)
        if dtb > 0.2:
            dtb = 0.2
        if k1 * dtb > 1.0:
            dtb = 1.0 / k1
        err = -(baro_alt - s.home_alt) - s.z
        lim = p.abias_max
        if -_BIAS_INNOV_MAX < err < _BIAS_INNOV_MAX and s.t >= s.alt_fast_until:  # not a bias
            s.baz = max(-lim, min(lim, s.baz - k3 * err * dtb))
        s.vz += k2 * err * dtb
        s.z += k1 * err * dtb
        a_lp = dt_sample / (CONV_LP_TAU + dt_sample)
        s.innov_lp += a_lp * (abs(err) - s.innov_lp)
        if s.innov_lp < p.alt_conv:
            s.alt_ok_time += dt_sample
        else:
            s.alt_ok_time = 0.0
