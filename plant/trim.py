"""Hover trim and linearisation of the airframe model.

Trim: level, ω = 0, v = 0, four equal motor commands with 4·F = m·g at the given battery
terminal voltage (11.4 V nominal).  Linear model: 16 states
x = [x, y, z, vx, vy, vz, roll, pitch, yaw, p, q, r, rpm1..rpm4] (NED m, m/s, ZYX rad, FRD
rad/s, RPM), inputs u = the four motor commands (0..1).  Motor speeds are states with the lag
τ_up (the rotor lag is asymmetric; linearising about hover takes the up constant).  Euler
angles are valid here because the model is only evaluated near level.  Jacobians by central
differences; eigenvalues with scipy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg, optimize

from plant.airframe import Airframe
from plant.motor import MotorModel
from plant.rigid_body import euler_to_quat

STATE_NAMES = ["x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r",
               "rpm1", "rpm2", "rpm3", "rpm4"]
INPUT_NAMES = ["u1", "u2", "u3", "u4"]


@dataclass(frozen=True)
class Trim:
    """Hover figures at battery terminal voltage ``voltage_v``."""

    voltage_v: float
    hover_rpm: float
    hover_thrust_n: float
    hover_torque_nm: float
    hover_motor_voltage_v: float
    hover_command: float
    hover_current_a: float
    hover_current_report_kt_a: float
    full_throttle_rpm: float
    full_throttle_thrust_n: float
    thrust_to_weight: float
    endurance_min: float


def hover_trim(af: Airframe | None = None, voltage_v: float = 11.4, rho: float | None = None) -> Trim:
    af = af or Airframe()
    mm = MotorModel(af.motor)
    rho = af.aero.rho if rho is None else rho
    weight = af.body.mass_kg * af.body.g_mps2
    f_hover = weight / 4.0
    rpm_max = mm.rpm_ss(voltage_v)
    if 4.0 * mm.thrust(rpm_max, rho) <= weight:
        raise ValueError(f"airframe cannot hover at {voltage_v} V")
    rpm = optimize.brentq(lambda w: mm.thrust(w, rho) - f_hover, 1.0, rpm_max, xtol=1e-10)
    v_motor = mm.voltage_for_rpm(rpm)
    q = mm.torque(rpm)
    current = 4.0 * q / mm.kt
    report_kt = 1.0 / af.motor.kv_rpm_per_v
    f_max = mm.thrust(rpm_max, rho)
    return Trim(voltage_v, rpm, mm.thrust(rpm, rho), q, v_motor, v_motor / voltage_v, current,
                4.0 * q / report_kt, rpm_max, f_max, 4.0 * f_max / weight,
                af.battery.capacity_ah / current * 60.0)


def continuous_dynamics(af: Airframe, voltage_v: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """dx/dt of the 16-state Euler-angle model (for linearisation near level only)."""
    mm = MotorModel(af.motor)
    b = af.body
    rho = af.aero.rho
    a = b.arm_a_m
    rpm = x[12:16]
    F = np.array([mm.thrust(w, rho) for w in rpm])
    Q = np.array([mm.torque(w) for w in rpm])
    T = F.sum()
    mx = a * ((F[2] + F[3]) - (F[0] + F[1]))
    my = a * ((F[1] + F[2]) - (F[0] + F[3]))
    mz = Q[1] + Q[3] - Q[0] - Q[2]
    roll, pitch, yaw = x[6:9]
    qw, qx, qy, qz = euler_to_quat(roll, pitch, yaw)
    v = x[3:6]
    acc = -T / b.mass_kg * np.array([2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)])
    acc[2] += b.g_mps2
    sp = float(np.linalg.norm(v))
    acc -= 0.5 * rho * af.aero.area_m2 * af.aero.cd * sp * v / b.mass_kg
    p, q, r = x[9:12]
    dp = (mx + (b.iyy - b.izz) * q * r) / b.ixx
    dq = (my + (b.izz - b.ixx) * p * r) / b.iyy
    dr = (mz + (b.ixx - b.iyy) * p * q) / b.izz
    cr, sr = math.cos(roll), math.sin(roll)
    cp, tp = math.cos(pitch), math.tan(pitch)
    droll = p + (q * sr + r * cr) * tp
    dpitch = q * cr - r * sr
    dyaw = (q * sr + r * cr) / cp
    wss = np.array([mm.rpm_ss(ui * voltage_v) for ui in u])
    dw = (wss - rpm) / af.motor.tau_up_s
    return np.concatenate([v, acc, [droll, dpitch, dyaw, dp, dq, dr], dw])


def linearise(af: Airframe | None = None, voltage_v: float = 11.4) -> dict:
    """Trim + A, B Jacobians + eigenvalues as a JSON-ready dict (see module docstring)."""
    af = af or Airframe()
    t = hover_trim(af, voltage_v)
    x0 = np.zeros(16)
    x0[12:16] = t.hover_rpm
    u0 = np.full(4, t.hover_command)
    f = lambda x, u: continuous_dynamics(af, voltage_v, x, u)  # noqa: E731
    A = np.zeros((16, 16))
    B = np.zeros((16, 4))
    for j in range(16):
        # velocities: tiny steps, since drag's |v|·v has a zero but kinked-looking slope at v = 0
        h = 1e-8 if 3 <= j < 6 else 1e-4 * max(1.0, abs(x0[j]))
        e = np.zeros(16)
        e[j] = h
        A[:, j] = (f(x0 + e, u0) - f(x0 - e, u0)) / (2 * h)
    for j in range(4):
        h = 1e-5
        e = np.zeros(4)
        e[j] = h
        B[:, j] = (f(x0, u0 + e) - f(x0, u0 - e)) / (2 * h)
    residual = float(np.abs(f(x0, u0)[:12]).max())
    eig = linalg.eigvals(A)
    eig = sorted(eig, key=lambda z: (round(z.real, 9), round(z.imag, 9)))
    out = {
        "voltage_v": voltage_v,
        "hover_rpm": t.hover_rpm,
        "hover_thrust_n": t.hover_thrust_n,
        "hover_torque_nm": t.hover_torque_nm,
        "hover_command": t.hover_command,
        "hover_motor_voltage_v": t.hover_motor_voltage_v,
        "hover_current_a": t.hover_current_a,
        "hover_current_report_kt_a": t.hover_current_report_kt_a,
        "full_throttle_rpm": t.full_throttle_rpm,
        "full_throttle_thrust_n": t.full_throttle_thrust_n,
        "thrust_to_weight": t.thrust_to_weight,
        "endurance_min": t.endurance_min,
        "trim_residual": residual,
        "state_names": STATE_NAMES,
        "input_names": INPUT_NAMES,
        "motor_lag_time_constant_s": af.motor.tau_up_s,
        "A": A.tolist(),
        "B": B.tolist(),
        "eigenvalues": [[float(z.real), float(z.imag)] for z in eig],
    }
    return out


__all__ = ["Trim", "hover_trim", "linearise", "continuous_dynamics", "STATE_NAMES", "INPUT_NAMES"]
