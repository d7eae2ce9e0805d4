"""Aerodynamic drag and wind (world NED).

Drag = ½·ρ·|v_air|²·A·C_d opposing v_air = v − v_wind.  Wind = a constant vector, plus optional
turbulence (first-order Gauss–Markov per axis, σ in m/s, correlation time τ in s, from a seeded
numpy Generator), plus discrete gusts with a 1 − cos profile.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def isa_density(alt_m: float) -> float:
    """ISA troposphere air density (kg/m³) at geometric altitude alt_m (m AMSL)."""
    t = 288.15 - 0.0065 * alt_m
    return 1.225 * (t / 288.15) ** 4.2558


def isa_pressure_pa(alt_m: float) -> float:
    """ISA troposphere static pressure (Pa) at altitude alt_m (m AMSL)."""
    return 101325.0 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588


def isa_altitude_m(pressure_pa: float) -> float:
    """Inverse of :func:`isa_pressure_pa`."""
    return (1.0 - (pressure_pa / 101325.0) ** (1.0 / 5.25588)) / 2.25577e-5


@dataclass(frozen=True)
class Gust:
    """A 1 − cos gust: starts at t0_s, lasts duration_s, peak velocity (vn, ve, vd) m/s."""

    t0_s: float
    duration_s: float
    peak_ned: tuple[float, float, float]


@dataclass
class Wind:
    """Wind field, uniform in space.  ``velocity(t)`` returns (vn, ve, vd) in m/s, world NED."""

    mean_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence_sigma: float = 0.0
    turbulence_tau_s: float = 2.0
    gusts: tuple[Gust, ...] = ()
    seed: int = 0
    _state: list = field(default_factory=lambda: [0.0, 0.0, 0.0], repr=False)
    _rng: np.random.Generator | None = field(default=None, repr=False)
    _noise: list = field(default_factory=list, repr=False)
    _last_t: float = field(default=-1.0, repr=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    @property
    def active(self) -> bool:
        return bool(self.gusts) or self.turbulence_sigma > 0.0 or any(self.mean_ned)

    def velocity(self, t: float, dt: float) -> tuple[float, float, float]:
        """Wind at time t (s); dt (s) advances the turbulence state once per new t."""
        vn, ve, vd = self.mean_ned
        if self.turbulence_sigma > 0.0:
            if t != self._last_t:
                self._last_t = t
                if not self._noise:
                    self._noise = self._rng.standard_normal(3 * 1024).tolist()
                a = math.exp(-dt / self.turbulence_tau_s)
                b = self.turbulence_sigma * math.sqrt(1.0 - a * a)
                s = self._state
                for i in range(3):
                    s[i] = a * s[i] + b * self._noise.pop()
            vn += self._state[0]
            ve += self._state[1]
            vd += self._state[2]
        for g in self.gusts:
            if g.t0_s <= t < g.t0_s + g.duration_s:
                k = 0.5 * (1.0 - math.cos(2.0 * math.pi * (t - g.t0_s) / g.duration_s))
                vn += k * g.peak_ned[0]
                ve += k * g.peak_ned[1]
                vd += k * g.peak_ned[2]
        return vn, ve, vd
