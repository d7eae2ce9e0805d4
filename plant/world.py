"""Many vehicles in one world: N airframes on one clock (``quad-sitl up --count N``).

Each vehicle is a :class:`plant.sim.Plant` of its own (its airframe, its seeded noise stream,
its wind and faults) in the NED frame of its own home; the homes are ``spacing`` metres apart
towards the east of the first one (:func:`fleet_homes`), so vehicle i's world position is its
plant's position plus ``(0, i * spacing, 0)``.  The vehicles do not touch each other: two whose
rotor discs come closer than the sum of their radii (half the diagonal plus a propeller's
radius: 0.54 m for two reference airframes) are reported once as a collision
(:meth:`World.collisions`), and fly through each other.

The world is the pure core of the plant process's many-vehicle loop
(``plant.shell.world_loop``): no sockets, no clocks, no printing.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from simlink.geo import ned_to_latlon
from simlink.protocol import phase_us

if TYPE_CHECKING:  # plant.sim (numba) only where vehicles are built: the launcher needs fleet_homes alone
    from plant.sim import Plant

DEFAULT_SPACING_M = 5.0  # --spacing: homes this far apart, east of the first
REARM_FACTOR = 1.5  # a pair is reported again only after it separated beyond 1.5 x the contact distance


def fleet_homes(home: tuple[float, float, float], count: int,
                spacing_m: float = DEFAULT_SPACING_M) -> list[tuple[float, float, float]]:
    """The homes of ``count`` vehicles: the first at ``home`` (lat, lon deg, alt m AMSL), vehicle i
    ``i * spacing_m`` east of it (the flat-earth projection of ``simlink.geo``), same altitude.
    The plant and the launcher (each FC's ``--home``) both take them from here."""
    lat0, lon0, alt0 = (float(x) for x in home)
    out = []
    for i in range(count):
        if i == 0:
            out.append((lat0, lon0, alt0))
        else:
            lat, lon = ned_to_latlon(0.0, i * spacing_m, lat0, lon0)
            out.append((lat, lon, alt0))
    return out


def vehicle_radius_m(plant: "Plant") -> float:
    """Half the diagonal plus one propeller's radius: the disc the rotors sweep."""
    af = plant.af
    return 0.5 * af.body.diag_m + 0.5 * af.motor.prop_diameter_m


@dataclass(frozen=True)
class Collision:
    """Vehicles ``i`` and ``j`` (0-based) came within ``distance_m`` (centres) at ``t_us``."""
    i: int
    j: int
    distance_m: float
    t_us: int


class World:
    """N plants on one clock, each in its home's frame, ``offsets`` (NED m) from the first."""

    def __init__(self, plants: list["Plant"], offsets_ned: list[tuple[float, float, float]] | None = None) -> None:
        if not plants:
            raise ValueError("a world needs at least one vehicle")
        self.plants = list(plants)
        n = len(self.plants)
        if offsets_ned is None:
            offsets_ned = [(0.0, 0.0, 0.0)] * n
        if len(offsets_ned) != n:
            raise ValueError(f"{n} vehicles but {len(offsets_ned)} offsets")
        self.offsets = np.array(offsets_ned, dtype=float).reshape(n, 3)
        radii = np.array([vehicle_radius_m(p) for p in self.plants])
        self.contact_m = radii[:, None] + radii[None, :]  # centre distance at which two touch
        self._pos = np.zeros((n, 3))
        self._iu = np.triu_indices(n, 1)
        self._touching = np.zeros((n, n), dtype=bool)

    @classmethod
    def build(cls, count: int, home: tuple[float, float, float], spacing_m: float = DEFAULT_SPACING_M,
              airframes=None, seeds=None, winds=None, physics_hz: float = 1000.0) -> "World":
        """``count`` vehicles at :func:`fleet_homes`; ``airframes``, ``seeds`` and ``winds`` one per
        vehicle (None: the reference airframe, seed i, no wind)."""
        from plant.sim import Plant
        homes = fleet_homes(home, count, spacing_m)
        plants = []
        for i in range(count):
            af = airframes[i] if airframes is not None else None
            seed = seeds[i] if seeds is not None else i
            wind = winds[i] if winds is not None else None
            plants.append(Plant(af, seed=seed, home=homes[i], physics_hz=physics_hz, wind=wind, phase_us=phase_us(i)))
        return cls(plants, [(0.0, i * spacing_m, 0.0) for i in range(count)])

    def __len__(self) -> int:
        return len(self.plants)

    @property
    def homes(self) -> list[tuple[float, float, float]]:
        return [p.home for p in self.plants]

    def positions(self) -> np.ndarray:
        """World positions (N, 3), NED m from the first home (a view reused between calls)."""
        pos = self._pos
        for i, p in enumerate(self.plants):
            pos[i] = p.state[0:3]
        pos += self.offsets
        return pos

    def advance(self, dt: float) -> None:
        """Every vehicle dt seconds on (in process; the plant process steps each on its answer)."""
        for p in self.plants:
            p.advance(dt)

    def collisions(self, t_us: int | None = None) -> list[Collision]:
        """The pairs that came into contact since the last call (each contact reported once; a
        pair is reported again only after it separated beyond 1.5 x its contact distance)."""
        n = len(self.plants)
        if n < 2:
            return []
        pos = self.positions()
        d = np.sqrt(((pos[:, None, :] - pos[None, :, :]) ** 2).sum(axis=2))
        close = d < self.contact_m
        touching = self._touching
        new = close & ~touching
        touching |= close
        touching &= d < REARM_FACTOR * self.contact_m
        if not new[self._iu].any():
            return []
        t = self.plants[0].time_us if t_us is None else t_us
        return [Collision(int(i), int(j), float(d[i, j]), t)
                for i, j in zip(*self._iu) if new[i, j]]

    def min_separation_m(self) -> float:
        """The smallest centre distance between two vehicles now (inf for one vehicle)."""
        n = len(self.plants)
        if n < 2:
            return math.inf
        pos = self.positions()
        d = np.sqrt(((pos[:, None, :] - pos[None, :, :]) ** 2).sum(axis=2))
        return float(d[self._iu].min())
