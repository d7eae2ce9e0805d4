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

import numpy as np

from plant import kernel as k
from plant.airframe import BatteryParams
from plant.kernel import ocv_cell  # noqa: F401  (per-cell OCV, V; part of this module's API)


def _field(i: int, kind=float, doc: str = ""):
    def get(self):
        return kind(self.x[i])

    def set_(self, v):
        self.x[i] = float(v)
    return property(get, set_, doc=doc)


class Battery:
    """The pack's state lives in the float64 array ``x`` (layout ``plant.kernel.B_*``), which the
    plant's compiled substep loop updates in place; the attributes below read and write it."""

    __slots__ = ("p", "_ideal", "x", "c")

    soc = _field(k.B_SOC, doc="state of charge, 0..1")
    v_rc = _field(k.B_VRC, doc="RC-pair voltage (V)")
    current = _field(k.B_CUR, doc="last current drawn (A)")
    voltage = _field(k.B_VOLT, doc="terminal voltage after the last step (V)")
    overcurrent = _field(k.B_OC, bool, "the last draw was above max_current_a")
    overcurrent_events = _field(k.B_OC_EVENTS, int, "rising edges of overcurrent")
    charge_used_ah = _field(k.B_USED_AH, doc="charge delivered (Ah)")
    empty = _field(k.B_EMPTY, bool, "no charge left")

    def __init__(self, p: BatteryParams, ideal_voltage: float | None = None) -> None:
        self.p = p
        self._ideal = ideal_voltage
        c = np.zeros(7)
        c[k.BP_CELLS], c[k.BP_RS], c[k.BP_R1], c[k.BP_C1] = p.n_cells, p.r_series_ohm, p.r1_ohm, p.c1_farad
        c[k.BP_CAP_AS], c[k.BP_IMAX] = p.capacity_ah * 3600.0, p.max_current_a
        c[k.BP_IDEAL] = float("nan") if ideal_voltage is None else ideal_voltage
        self.c = c
        self.x = np.zeros(8)
        self.soc = p.initial_soc
        self.empty = self.soc <= 0.0
        self.voltage = self.terminal_voltage(0.0)

    @property
    def ideal_voltage(self) -> float | None:
        """An ideal source at this voltage (V), or None for the modelled pack."""
        return self._ideal

    @ideal_voltage.setter
    def ideal_voltage(self, v: float | None) -> None:
        self._ideal = v
        self.c[k.BP_IDEAL] = float("nan") if v is None else float(v)

    def open_circuit_voltage(self) -> float:
        return self.p.n_cells * ocv_cell(self.soc)

    def terminal_voltage(self, current: float) -> float:
        """Voltage at the pack terminals (V) while delivering ``current`` (A)."""
        return k.terminal_voltage(self.x, self.c, float(current))

    def step(self, current: float, dt: float) -> float:
        """Draw ``current`` (A, ≥ 0) for dt (s); returns the terminal voltage after the step."""
        return k.battery_step(self.x, self.c, float(current), float(dt))
