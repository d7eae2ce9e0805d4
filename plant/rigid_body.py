"""6-DOF rigid body: quaternion attitude, Newton–Euler with the gyroscopic term, fixed-step RK4.

State (13 floats, a flat list): position NED (m) x y z, velocity NED (m/s) vx vy vz, attitude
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

# indices into the state list
PX, PY, PZ, VX, VY, VZ, QW, QX, QY, QZ, WX, WY, WZ = range(13)
STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "p", "q", "r")


class RigidBody:
    """Plain-float integrator for one airframe; ``coef`` holds the constants once."""

    __slots__ = ("m", "g", "ixx", "iyy", "izz", "kdrag", "gravity")

    def __init__(self, mass: float, g: float, ixx: float, iyy: float, izz: float,
                 rho: float, area: float, cd: float, gravity: bool = True) -> None:
        self.m = mass
        self.g = g
        self.ixx, self.iyy, self.izz = ixx, iyy, izz
        self.kdrag = 0.5 * rho * area * cd
        self.gravity = gravity

    def set_density(self, rho: float, area: float, cd: float) -> None:
        self.kdrag = 0.5 * rho * area * cd

    def derivative(self, s, thrust, mx, my, mz, wn, we, wd):
        """ds/dt as a 13-tuple for state s, thrust T (N), body moments (N·m), wind NED (m/s)."""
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

    def rk4(self, s: list, dt: float, thrust, mx, my, mz, wn=0.0, we=0.0, wd=0.0) -> None:
        """Advance s in place by dt (s) with inputs held; renormalises the quaternion.

        The forces do not depend on position, so the stages carry (v, q, ω) only and the
        position takes the RK4 average of the stage velocities.  Same scheme as calling
        :meth:`derivative` four times, written out for speed (the plant's hot path)."""
        m = self.m
        g = self.g if self.gravity else 0.0
        kd = self.kdrag / m
        tm = thrust / m
        ixx, iyy, izz = self.ixx, self.iyy, self.izz
        cx, cy, cz = (iyy - izz) / ixx, (izz - ixx) / iyy, (ixx - iyy) / izz
        ax0, ay0, az0 = mx / ixx, my / iyy, mz / izz
        sqrt = math.sqrt

        def f(vx, vy, vz, qw, qx, qy, qz, p, q, r):
            ax = -tm * 2.0 * (qx * qz + qw * qy)
            ay = -tm * 2.0 * (qy * qz - qw * qx)
            az = g - tm * (1.0 - 2.0 * (qx * qx + qy * qy))
            ux, uy, uz = vx - wn, vy - we, vz - wd
            k = kd * sqrt(ux * ux + uy * uy + uz * uz)
            return (ax - k * ux, ay - k * uy, az - k * uz,
                    -0.5 * (qx * p + qy * q + qz * r), 0.5 * (qw * p + qy * r - qz * q),
                    0.5 * (qw * q + qz * p - qx * r), 0.5 * (qw * r + qx * q - qy * p),
                    ax0 + cx * q * r, ay0 + cy * p * r, az0 + cz * p * q)

        x, y, z, v1x, v1y, v1z, qw, qx, qy, qz, p, q, r = s
        h = 0.5 * dt
        a1 = f(v1x, v1y, v1z, qw, qx, qy, qz, p, q, r)
        v2x, v2y, v2z = v1x + h * a1[0], v1y + h * a1[1], v1z + h * a1[2]
        a2 = f(v2x, v2y, v2z, qw + h * a1[3], qx + h * a1[4], qy + h * a1[5], qz + h * a1[6],
               p + h * a1[7], q + h * a1[8], r + h * a1[9])
        v3x, v3y, v3z = v1x + h * a2[0], v1y + h * a2[1], v1z + h * a2[2]
        a3 = f(v3x, v3y, v3z, qw + h * a2[3], qx + h * a2[4], qy + h * a2[5], qz + h * a2[6],
               p + h * a2[7], q + h * a2[8], r + h * a2[9])
        v4x, v4y, v4z = v1x + dt * a3[0], v1y + dt * a3[1], v1z + dt * a3[2]
        a4 = f(v4x, v4y, v4z, qw + dt * a3[3], qx + dt * a3[4], qy + dt * a3[5], qz + dt * a3[6],
               p + dt * a3[7], q + dt * a3[8], r + dt * a3[9])
        c = dt / 6.0
        s[0] = x + c * (v1x + 2.0 * (v2x + v3x) + v4x)
        s[1] = y + c * (v1y + 2.0 * (v2y + v3y) + v4y)
        s[2] = z + c * (v1z + 2.0 * (v2z + v3z) + v4z)
        st = [v1x, v1y, v1z, qw, qx, qy, qz, p, q, r]
        for i in range(10):
            st[i] += c * (a1[i] + 2.0 * (a2[i] + a3[i]) + a4[i])
        n = sqrt(st[3] * st[3] + st[4] * st[4] + st[5] * st[5] + st[6] * st[6])
        s[3], s[4], s[5] = st[0], st[1], st[2]
        s[6], s[7], s[8], s[9] = st[3] / n, st[4] / n, st[5] / n, st[6] / n
        s[10], s[11], s[12] = st[7], st[8], st[9]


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


def rotate_world_to_body(qw, qx, qy, qz, x, y, z):
    """Rᵀ(q)·v: a world-NED vector expressed in body FRD."""
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    return (r00 * x + r10 * y + r20 * z, r01 * x + r11 * y + r21 * z, r02 * x + r12 * y + r22 * z)
