"""The flat-earth projection both processes and the ground tools agree on: positions in metres
north/east of a datum (NED x, y) ↔ latitude/longitude.  The plant reports GPS and truth with it,
the FC's estimator inverts it, telemetry and recordings use it again; one formula, so a vehicle
at the datum's (x, y) is where every side says it is.  Spherical earth of the WGS-84 equatorial
radius; good to centimetres within a few kilometres of the datum."""
from __future__ import annotations

import math

EARTH_RADIUS_M = 6378137.0
_TWO_PI = 2.0 * math.pi


def wrap_pi(a: float) -> float:
    """An angle (rad) wrapped to [-π, π] (returned unchanged when already there)."""
    if -math.pi <= a <= math.pi:
        return a
    return (a + math.pi) % _TWO_PI - math.pi


def ned_to_latlon(x: float, y: float, lat0_deg: float, lon0_deg: float) -> tuple[float, float]:
    """(x north, y east) in m from the datum (lat0, lon0 in degrees) → (lat, lon) in degrees."""
    lat = lat0_deg + math.degrees(x / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(y / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat, lon


def latlon_to_ned(lat_deg: float, lon_deg: float, lat0_deg: float, lon0_deg: float) -> tuple[float, float]:
    """(lat, lon) in degrees → (x north, y east) in m from the datum (lat0, lon0 in degrees)."""
    x = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    y = math.radians(wrap_deg(lon_deg - lon0_deg)) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return x, y


def wrap_deg(a: float) -> float:
    """An angle in degrees wrapped to [-180, 180] (unchanged when already there)."""
    if -180.0 <= a <= 180.0:
        return a
    return (a + 180.0) % 360.0 - 180.0


def latlon_rad_to_ned(lat: float, lon: float, lat0: float, lon0: float, cos_lat0: float) -> tuple[float, float]:
    """The same inverse in radians, the datum's cosine given (the estimator's per-fix form)."""
    return (lat - lat0) * EARTH_RADIUS_M, wrap_pi(lon - lon0) * EARTH_RADIUS_M * cos_lat0
