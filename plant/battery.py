"""Battery pack: OCV(SoC), series resistance plus one RC pair, coulomb counting.

Per-cell open-circuit voltage from Chen & Rincón-Mora, "Accurate electrical battery model
capable of predicting runtime and I-V performance", IEEE Trans. Energy Conversion 21(2), 2006:
  OCV(s) = −1.031·e^(−35 s) + 3.685 + 0.2156 s − 0.1178 s² + 0.3201 s³   (V, s = SoC 0..1)
which gives 4.10 V full, 3.80 V at half charge (the report's nominal) and a steep knee below
10 %.  Terminal voltage V = N·OCV(SoC) − I·R_series − V_rc with dV_rc/dt = I/C1 − V_rc/(R1·C1).
Empty pack: SoC stops at 0 (never negative) and the terminal voltage collapses to 0 (no charge
left to deliver).  Current above max_current_a sets ``overcurrent`` (reported, not clipped).
``ideal_voltage`` makes it an ideal source at that voltage (charge still counted).
"""
from __future__ import annotations

import math

from plant.airframe import BatteryParams


def ocv_cell(soc: float) -> float:
    """Open-circuit voltage of one cell (V) at state of charge soc (0..1, clamped)."""
    s = 0.0 if soc < 0.0 else (1.0 if soc > 1.0 else soc)
    return -1.031 * math.exp(-35.0 * s) + 3.685 + s * (0.2156 + s * (-0.1178 + 0.3201 * s))


class Battery:
    """State: soc (0..1), v_rc (V), current (A, last draw), terminal voltage (V)."""

    __slots__ = ("p", "ideal_voltage", "soc", "v_rc", "current", "voltage", "overcurrent",
                 "overcurrent_events", "charge_used_ah", "empty", "_cap_as")

    def __init__(self, p: BatteryParams, ideal_voltage: float | None = None) -> None:
        self.p = p
        self.ideal_voltage = ideal_voltage
        self._cap_as = p.capacity_ah * 3600.0
        self.soc = p.initial_soc
        self.v_rc = 0.0
        self.current = 0.0
        self.overcurrent = False
        self.overcurrent_events = 0
        self.charge_used_ah = 0.0
        self.empty = self.soc <= 0.0
        self.voltage = self.terminal_voltage(0.0)

    def open_circuit_voltage(self) -> float:
        return self.p.n_cells * ocv_cell(self.soc)

    def terminal_voltage(self, current: float) -> float:
        """Voltage at the pack terminals (V) while delivering ``current`` (A)."""
        if self.ideal_voltage is not None:
            return self.ideal_voltage
        if self.empty:
            return 0.0
        v = self.open_circuit_voltage() - current * self.p.r_series_ohm - self.v_rc
        return v if v > 0.0 else 0.0

    def step(self, current: float, dt: float) -> float:
        """Draw ``current`` (A, ≥ 0) for dt (s); returns the terminal voltage after the step."""
        if not current > 0.0:  # also catches NaN
            current = 0.0
        if self.empty and self.ideal_voltage is None:
            current = 0.0
        self.current = current
        oc = current > self.p.max_current_a
        if oc and not self.overcurrent:
            self.overcurrent_events += 1
        self.overcurrent = oc
        dq = current * dt
        self.charge_used_ah += dq / 3600.0
        self.soc -= dq / self._cap_as
        if self.soc <= 0.0:
            self.soc = 0.0
            self.empty = True
        p = self.p
        if p.r1_ohm > 0.0 and p.c1_farad > 0.0:
            tau = p.r1_ohm * p.c1_farad
            k = math.exp(-dt / tau)
            self.v_rc = self.v_rc * k + current * p.r1_ohm * (1.0 - k)
        self.voltage = self.terminal_voltage(current)
        return self.voltage
