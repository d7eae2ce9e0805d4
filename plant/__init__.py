"""quad-sitl plant: motors + ESCs + propellers, battery, drag and wind, the 6-DOF rigid body,
ground contact and the sensors of one quadcopter airframe.

Frames: world NED (x north, y east, z down; the ground is z = 0, flight is z < 0), body FRD
(x forward, y right, z down).  Attitude: unit quaternion (w, x, y, z), body-to-world.
Motor order 1..4 = rear-right CW, front-right CCW, front-left CW, rear-left CCW (airframe.md).
Units: SI inside (m, s, rad, N, N·m, V, A, Pa); RPM and Ah where a name says so.

The pure core (everything except ``plant.shell``) reads no clock and opens no socket: time
advances only through :meth:`plant.sim.Plant.advance`.
"""
from plant.airframe import Airframe, AirframeError, load_airframe

__all__ = ["Airframe", "AirframeError", "load_airframe", "Plant"]


def __getattr__(name: str):
    # Plant on first use: importing it loads numba, which plant.shell's helpers (used by the
    # FC shell too) do not need
    if name == "Plant":
        from plant.sim import Plant
        return Plant
    raise AttributeError(f"module 'plant' has no attribute {name!r}")
