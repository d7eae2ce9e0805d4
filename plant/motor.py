"""Motor + ESC + propeller model (airframe.md "Motor and propeller").

The ESC applies V_motor = u·V_terminal (u in 0..1).  Loaded steady-state speed
RPM_ss(V) = rpm_v3·V³ + rpm_v1·V; the rotor follows it with a first-order lag, separate time
constants up and down, discretised exactly: w += (w_ss − w)·(1 − e^(−dt/τ)).
Thrust F = C_T(RPM)·ρ·n²·D⁴ (N, along −z body), shaft torque Q(RPM) (N·m), motor current
I = Q/K_T (A).  The battery supplies the sum of the motor currents (as airframe.md's reference
figures do).  ``efficiency`` (0..1 per motor) scales thrust and torque: a fault-injection knob.
"""
from __future__ import annotations


from plant.airframe import MotorParams


class MotorModel:
    """Per-airframe motor/propeller curves with precomputed constants."""

    __slots__ = ("p", "kt", "d4")

    def __init__(self, p: MotorParams) -> None:
        self.p = p
        self.kt = p.kt_nm_per_a
        self.d4 = p.prop_diameter_m ** 4

    def rpm_ss(self, v: float) -> float:
        """Steady loaded speed (RPM) at motor voltage v (V), v clamped to 0..v_max."""
        if v <= 0.0:
            return 0.0
        if v > self.p.v_max:
            v = self.p.v_max
        return (self.p.rpm_v3 * v * v + self.p.rpm_v1) * v

    def ct(self, rpm: float) -> float:
        p = self.p
        return ((p.ct3 * rpm + p.ct2) * rpm + p.ct1) * rpm + p.ct0

    def thrust(self, rpm: float, rho: float) -> float:
        """Thrust (N) at rpm (RPM) and air density rho (kg/m³)."""
        n = rpm / 60.0
        return self.ct(rpm) * rho * n * n * self.d4

    def torque(self, rpm: float) -> float:
        """Shaft (drag) torque (N·m) at rpm."""
        p = self.p
        return ((p.q3 * rpm + p.q2) * rpm + p.q1) * rpm

    def current(self, rpm: float) -> float:
        """Motor current (A) = Q/K_T."""
        return self.torque(rpm) / self.kt

    def voltage_for_rpm(self, rpm: float) -> float:
        """Inverse of rpm_ss on 0..v_max (bisection; for trim, not for the hot path)."""
        lo, hi = 0.0, self.p.v_max
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if self.rpm_ss(mid) < rpm:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)
