"""Estimator parameters (the registry table and the frozen params built from it) and the fixed
constants the filters share.  Units: s, rad, rad/s, m, m/s^2 (see each ParamDef)."""
from __future__ import annotations

import math
from dataclasses import dataclass

from fc_firmware.params import ParamDef, ParamFields, RegistryParams, flag

G = 9.81                     # m/s^2, as the plant (airframe.md)
CONV_LP_TAU = 0.2            # s: low-pass of the convergence error signals (attitude, baro)
RESET_S = 0.2                # s: still and off by ATT_RST_ANG this long before a tilt reset
SHOCK_ACC = 8.0 * G          # m/s^2: |f| above this is an IMU shock (an impact; the thrust gives < 5 g)
SHOCK_FAST_S = 2.0           # s: after a shock beyond the accelerometer's range, the vertical filter
SHOCK_TAU_FAC = 0.25         #    corrects with EKF_ALT_TAU times this (its bias learning paused)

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
    ParamDef("ATT_RST_ANG", 0.5, 0.05, 3.2, "rad", "Still, accel this far off the estimate: re-level (3.2 off)"),
    ParamDef("ATT_CONV_ERR", 0.035, 0.001, 0.5, "rad", "Tilt/heading error limit for converged"),
    ParamDef("EKF_CONV_S", 1.0, 0.0, 30.0, "s", "Errors must stay small this long for converged"),
    ParamDef("EKF_ALT_TAU", 2.0, 0.2, 20.0, "s", "Baro/accel complementary time constant"),
    ParamDef("EKF_ABIAS_MAX", 0.5, 0.0, 3.0, "m/s^2", "Vertical accelerometer bias estimate limit"),
    ParamDef("EKF_ALT_CONV", 0.3, 0.01, 10.0, "m", "Baro innovation limit for alt converged"),
    ParamDef("EKF_GPS_P_TAU", 1.0, 0.05, 30.0, "s", "GPS position correction time constant"),
    ParamDef("EKF_GPS_V_TAU", 0.5, 0.05, 30.0, "s", "GPS velocity correction time constant"),
    ParamDef("EKF_GPS_TOUT", 1.0, 0.1, 10.0, "s", "GPS older than this: horizontal not valid"),
)

_P = ParamFields(PARAMS)


@dataclass(frozen=True, slots=True)
class EstimatorParams(RegistryParams):
    """Estimator parameters (see PARAMS for units and meaning)."""

    use_truth: bool = _P("EKF_USE_TRUTH", flag)
    kp: float = _P("ATT_KP")
    ki: float = _P("ATT_KI")
    k_mag: float = _P("ATT_W_MAG")
    bias_max: float = _P("ATT_BIAS_MAX")
    acc_gate: float = _P("ATT_ACC_GATE")
    acc_comp: bool = _P("ATT_ACC_COMP", flag)
    mag_decl: float = _P("ATT_MAG_DECL")
    align_s: float = _P("ATT_ALIGN_S")
    gb_init: bool = _P("ATT_GB_INIT", flag)
    rst_ang: float = _P("ATT_RST_ANG")
    conv_err: float = _P("ATT_CONV_ERR")
    conv_s: float = _P("EKF_CONV_S")
    alt_tau: float = _P("EKF_ALT_TAU")
    abias_max: float = _P("EKF_ABIAS_MAX")
    alt_conv: float = _P("EKF_ALT_CONV")
    gps_p_tau: float = _P("EKF_GPS_P_TAU")
    gps_v_tau: float = _P("EKF_GPS_V_TAU")
    gps_tout: float = _P("EKF_GPS_TOUT")
