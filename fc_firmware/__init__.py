"""quad-sitl flight-controller firmware.

Frames: world NED (x north, y east, z down), body FRD (x forward, y right, z down).
Attitude: unit quaternion (w, x, y, z), body-to-world.  Axis order everywhere: roll, pitch, yaw
(body x, y, z).  Units: SI (m, s, rad, N, V, A) unless a name carries another unit
(``rate_dps``, ``alt_m``, ``v_mV``).

The pure core (everything in this package except ``fc_firmware.shell``) reads no clock, opens no
socket and prints nothing: time arrives as the sensor frame's ``time_usec``, dt is an argument.
"""
