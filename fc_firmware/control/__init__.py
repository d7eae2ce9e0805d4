"""Control blocks: PID, rate, attitude and altitude controllers, mixer.

Body FRD, axis order roll/pitch/yaw; rates in rad/s; normalised torque and thrust demands
(dimensionless, about -1..1 and 0..1).  Each block: frozen params, slots state allocated once,
``update(..., dt)``, and a status struct filled every call.
"""
