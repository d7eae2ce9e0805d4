"""6-DOF rigid body: quaternion attitude, Newton–Euler with the gyroscopic term, fixed-step RK4.

State (13 floats, a flat float64 array): position NED (m) x y z, velocity NED (m/s) vx vy vz, attitude
quaternion body-to-world qw qx qy qz, body rates FRD (rad/s) p q r.

  m·dv/dt = R(q)·[0, 0, −T]ᵀ + m·[0, 0, g]ᵀ + F_drag       (world NED)
  I·dω/dt = M − ω × (I·ω)                                  (body FRD, diagonal I)
  dq/dt   = ½·q ⊗ [0, ω]
The quaternion is renormalised after every step (the report integrated Euler rates, singular
at pitch ±90°; this model has no such singularity).  Inputs (total thrust T, moments M, wind)
are held over the step.
"""
from __future__ import annotations

import math

import numpy as np


# indices into the state list
PX, PY, PZ, VX, VY, VZ, QW, QX, QY, QZ, WX, WY, WZ = range(13)
STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "p", "q", "r")


class RigidBody:
    """One airframe's rigid body; ``c`` holds its constants for the compiled integrator."""

    __slots__ = ("m", "g", "ixx", "iyy", "izz", "rho", "gravity", "c")

    def __init__(self, mass: float, g: float, ixx: float, iyy: float, izz: float,
                 rho: float, area: float, cd: float, gravity: bool = True) -> None:
        self.m = mass
        self.g = g
        self.ixx, self.iyy, self.izz = ixx, iyy, izz
        self.rho = rho
        self.gravity = gravity
        from plant import kernel  # here, not at import: the frame helpers below need no numba
        c = np.zeros(6)
        c[kernel.BC_M], c[kernel.BC_G], c[kernel.BC_KA] = mass, g if gravity else 0.0, area * cd
        c[kernel.BC_IXX], c[kernel.BC_IYY], c[kernel.BC_IZZ] = ixx, iyy, izz
        self.c = c

    @property
    def kdrag(self) -> float:
        """½·ρ·A·Cd (kg/m): drag force = kdrag·|u|·u against the air-relative velocity u."""
        from plant.kernel import BC_KA
        return 0.5 * self.rho * self.c[BC_KA]

    def derivative(self, s, thrust, mx, my, mz, wn, we, wd):
        """ds/dt as a 13-tuple for state s, thrust T (N), body moments (N·m), wind NED (m/s).
        The textbook form, for checks; the plant integrates with :meth:`rk4`."""
        qw, qx, qy, qz = s[6], s[7], s[8], s[9]
        p, q, r = s[10], s[11], s[12]
        vx, vy, vz = s[3], s[4], s[5]
        m = self.m
        # thrust along −z_body in world: −T · third column of R(q)
        ax = -thrust * 2.0 * (qx * qz + qw * qy) / m
        ay = -thrust * 2.0 * (qy * qz - qw * qx) / m
        az = -thrust * (1.0 - 2.0 * (qx * qx + qy * qy)) / m
        if self.gravity:
            az += self.g
        ux, uy, uz = vx - wn, vy - we, vz - wd
        sp = math.sqrt(ux * ux + uy * uy + uz * uz)
        if sp > 0.0:
            k = self.kdrag * sp / m
            ax -= k * ux
            ay -= k * uy
            az -= k * uz
        ixx, iyy, izz = self.ixx, self.iyy, self.izz
        dp = (mx + (iyy - izz) * q * r) / ixx
        dq = (my + (izz - ixx) * p * r) / iyy
        dr = (mz + (ixx - iyy) * p * q) / izz
        return (vx, vy, vz, ax, ay, az,
                -0.5 * (qx * p + qy * q + qz * r),
                0.5 * (qw * p + qy * r - qz * q),
                0.5 * (qw * q + qz * p - qx * r),
                0.5 * (qw * r + qx * q - qy * p),
                dp, dq, dr)

    def rk4(self, s, dt: float, thrust, mx, my, mz, wn=0.0, we=0.0, wd=0.0) -> None:
        """Advance s (13 floats, a list or float64 array) in place by dt (s) with the inputs
        held; renormalises the quaternion (``plant.kernel.rk4``)."""
        from plant import kernel
        x = s if isinstance(s, np.ndarray) else np.array(s, dtype=np.float64)
        kernel.rk4(x, float(dt), float(thrust), float(mx), float(my), float(mz),
                   float(wn), float(we), float(wd), self.c, float(self.rho))
        if x is not s:
            s[:] = x.tolist()


def quat_to_euler(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) in rad from a body-to-world quaternion."""
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    sp = 2.0 * (qw * qy - qz * qx)
    pitch = math.asin(1.0 if sp > 1.0 else (-1.0 if sp < -1.0 else sp))
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return roll, pitch, yaw


def euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Body-to-world quaternion (w, x, y, z) from ZYX Euler angles (rad)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)

