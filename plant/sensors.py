"""Sensor models as a flight controller's drivers deliver them.

Gyro (rad/s, body FRD), accelerometer (specific force, m/s², body FRD: it reads (0, 0, −g) at
rest), magnetometer (gauss, body FRD), barometer (absolute pressure in hPa, temperature in °C,
pressure altitude in m), GPS (lat/lon deg, alt m AMSL, NED velocity m/s), battery voltage (V)
and current (A).  Each has white noise and a constant bias drawn once at start from a seeded
``numpy.random.Generator``; ``noise=False`` makes them exact.  Noise is drawn in blocks and
consumed as plain floats, so a sample costs no numpy call.
"""
from __future__ import annotations

import numpy as np

from plant.airframe import SensorParams



class NoiseSource:
    """Standard-normal floats from a seeded Generator, drawn 4096 at a time."""

    __slots__ = ("rng", "enabled", "_buf", "_i")

    def __init__(self, rng: np.random.Generator, enabled: bool = True) -> None:
        self.rng = rng
        self.enabled = enabled
        self._buf: list[float] = []
        self._i = 0

    def normal(self, sigma: float) -> float:
        if not self.enabled or sigma == 0.0:
            return 0.0
        if self._i >= len(self._buf):
            self._buf = self.rng.standard_normal(4096).tolist()
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return sigma * v


class SensorBiases:
    """Constant biases (drawn once): gyro (rad/s), accel (m/s²), baro (hPa)."""

    __slots__ = ("gyro", "accel", "baro_hpa")

    def __init__(self, p: SensorParams, noise: NoiseSource) -> None:
        self.gyro = tuple(noise.normal(p.gyro_bias) for _ in range(3))
        self.accel = tuple(noise.normal(p.accel_bias) for _ in range(3))
        self.baro_hpa = noise.normal(0.5)
