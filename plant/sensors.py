"""Sensor models as a flight controller's drivers deliver them.

Gyro (rad/s, body FRD), accelerometer (specific force, m/s², body FRD: it reads (0, 0, −g) at
rest), magnetometer (gauss, body FRD), barometer (absolute pressure in hPa, temperature in °C,
pressure altitude in m), GPS (lat/lon deg, alt m AMSL, NED velocity m/s), battery voltage (V)
and current (A).  Each has white noise and a constant bias drawn once at start from a seeded
``numpy.random.Generator``; ``noise=False`` makes them exact.  Noise is drawn in blocks and
consumed in order by the compiled sensors of ``plant.frame`` and the slower Python ones alike.
"""
from __future__ import annotations

import numpy as np

from plant.airframe import SensorParams
from plant.frame import NOISE_RESERVE, NS_END, NS_ON, NS_POS, normal

BLOCK = 4096  # standard normals drawn from the Generator at a time



class NoiseSource:
    """Standard normals from a seeded Generator, drawn 4096 at a time into a float64 block that
    the compiled sensors (``plant.frame``) and the Python ones read through one cursor, in one
    order.  A new block is appended after the unread values as soon as fewer than
    ``NOISE_RESERVE`` are left, so a compiled step never runs dry; the values come in the same
    sequence as drawing 4096 each time the previous 4096 are used up."""

    __slots__ = ("rng", "buf", "ns")

    def __init__(self, rng: np.random.Generator, enabled: bool = True) -> None:
        self.rng = rng
        self.buf = np.zeros(BLOCK + NOISE_RESERVE)
        self.ns = np.zeros(3, dtype=np.int64)  # plant.frame.NS_* layout
        self.ns[NS_ON] = 1 if enabled else 0
        if enabled:
            self.refill()

    @property
    def enabled(self) -> bool:
        return bool(self.ns[NS_ON])

    def refill(self) -> None:
        """Move the unread values to the front and append the Generator's next 4096."""
        ns, buf = self.ns, self.buf
        pos, end = int(ns[NS_POS]), int(ns[NS_END])
        left = end - pos
        buf[:left] = buf[pos:end].copy()
        self.rng.standard_normal(out=buf[left:left + BLOCK])
        ns[NS_POS], ns[NS_END] = 0, left + BLOCK

    def normal(self, sigma: float) -> float:
        """sigma × the next standard normal (0, nothing drawn, when off or sigma is 0)."""
        v = float(normal(self.buf, self.ns, sigma))
        self.keep_reserve()
        return v

    def keep_reserve(self) -> None:
        """After draws outside the compiled step: refill when fewer than NOISE_RESERVE are left."""
        ns = self.ns
        if ns[NS_ON] and ns[NS_END] - ns[NS_POS] < NOISE_RESERVE:
            self.refill()


class SensorBiases:
    """Constant biases (drawn once): gyro (rad/s), accel (m/s²), baro (hPa)."""

    __slots__ = ("gyro", "accel", "baro_hpa")

    def __init__(self, p: SensorParams, noise: NoiseSource) -> None:
        self.gyro = tuple(noise.normal(p.gyro_bias) for _ in range(3))
        self.accel = tuple(noise.normal(p.accel_bias) for _ in range(3))
        self.baro_hpa = noise.normal(0.5)
