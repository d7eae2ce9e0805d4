"""quad-sitl plant: motors + ESCs + propellers, battery, drag and wind, the 6-DOF rigid body,
ground contact and the sensors of one quadcopter airframe.

Frames: world NED (x north, y east, z down; the ground is z = 0, flight is z < 0), body FRD
(x forward, y right, z down).  Attitude: unit quaternion (w, x, y, z), body-to-world.
Motor order 1..4 = rear-right CW, front-right CCW, front-left CW, rear-left CCW (airframe.md).
Units: SI inside (m, s, rad, N, N·m, V, A, Pa); RPM and Ah where a name says so.

The pure core (everything except ``plant.shell``, the process around it) reads no clock and
opens no socket: time advances only through :meth:`plant.sim.Plant.advance`.
"""
