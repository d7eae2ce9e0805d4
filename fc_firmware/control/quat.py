"""Small quaternion helpers on plain-float tuples (no numpy; safe for the per-tick path).

Quaternions are ``(w, x, y, z)`` Hamilton, unit, body-to-world (world NED, body FRD):
``v_world = q ⊗ v_body ⊗ q*``.  Euler angles are ZYX (yaw ψ, then pitch θ, then roll φ), radians,
for display and for setpoints given as angles; control itself never uses them.
"""
from __future__ import annotations

import math

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)


def mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product a ⊗ b (apply b first, then a, for body-to-world chains)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def conj(q: Quat) -> Quat:
    """Conjugate (the inverse of a unit quaternion)."""
    return (q[0], -q[1], -q[2], -q[3])


def norm(q: Quat) -> float:
    """Euclidean norm."""
    return math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])


def normalise(q: Quat) -> Quat:
    """Unit quaternion in the direction of ``q``; identity if ``q`` is zero or not finite."""
    n = norm(q)
    if not (n > 1e-12 and math.isfinite(n)):
        return IDENTITY
    inv = 1.0 / n
    return (q[0] * inv, q[1] * inv, q[2] * inv, q[3] * inv)


def canonical(q: Quat) -> Quat:
    """The one of ``q`` / ``-q`` with w >= 0 (first non-zero component positive): removes the double cover."""
    for c in q:
        if c > 0.0:
            return q
        if c < 0.0:
            return (-q[0], -q[1], -q[2], -q[3])
    return q


def from_euler(roll: float, pitch: float, yaw: float) -> Quat:
    """Quaternion from ZYX Euler angles (rad): q = Rz(yaw) ⊗ Ry(pitch) ⊗ Rx(roll)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def to_euler(q: Quat) -> Vec3:
    """ZYX Euler angles (roll, pitch, yaw) in rad from a unit quaternion; pitch clamped to ±π/2."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(1.0 if s > 1.0 else (-1.0 if s < -1.0 else s))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def from_axis_angle(ax: float, ay: float, az: float, angle: float) -> Quat:
    """Rotation of ``angle`` rad about the unit axis (ax, ay, az)."""
    s = math.sin(0.5 * angle)
    return (math.cos(0.5 * angle), ax * s, ay * s, az * s)


def rotate(q: Quat, v: Vec3) -> Vec3:
    """v rotated by q: body → world for a body-to-world q."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 (q_vec × v); v' = v + w t + q_vec × t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def rotate_inv(q: Quat, v: Vec3) -> Vec3:
    """v rotated by q*: world → body for a body-to-world q."""
    return rotate((q[0], -q[1], -q[2], -q[3]), v)


def dcm_z(q: Quat) -> Vec3:
    """Third column of R(q): the body z axis (FRD down) expressed in the world frame."""
    w, x, y, z = q
    return (2.0 * (w * y + x * z), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z)


def tilt_cos(q: Quat) -> float:
    """cos of the tilt angle between body z and world z: R33 = cos(roll)·cos(pitch)."""
    w, x, y, z = q
    return w * w - x * x - y * y + z * z


def from_two_vectors(src: Vec3, dst: Vec3, eps: float = 1e-5) -> Quat:
    """Shortest rotation taking direction ``src`` to direction ``dst`` (PX4's Quaternion(src, dst)).

    For opposite vectors the rotation is 180° about an axis perpendicular to ``src``.
    """
    sx, sy, sz = src
    dx, dy, dz = dst
    cx = sy * dz - sz * dy
    cy = sz * dx - sx * dz
    cz = sx * dy - sy * dx
    dot = sx * dx + sy * dy + sz * dz
    if math.sqrt(cx * cx + cy * cy + cz * cz) < eps and dot < 0.0:
        ax, ay, az = abs(sx), abs(sy), abs(sz)
        if ax < ay:
            ex, ey, ez = (1.0, 0.0, 0.0) if ax < az else (0.0, 0.0, 1.0)
        else:
            ex, ey, ez = (0.0, 1.0, 0.0) if ay < az else (0.0, 0.0, 1.0)
        cx = sy * ez - sz * ey
        cy = sz * ex - sx * ez
        cz = sx * ey - sy * ex
        w = 0.0
    else:
        w = dot + math.sqrt((sx * sx + sy * sy + sz * sz) * (dx * dx + dy * dy + dz * dz))
    return normalise((w, cx, cy, cz))


def angle_between(a: Quat, b: Quat) -> float:
    """Rotation angle (rad, 0..π) between two unit attitudes, double-cover safe."""
    d = abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
    return 2.0 * math.acos(1.0 if d > 1.0 else d)


class compiled:  # noqa: N801 (a namespace)
    """The helpers above compiled (:func:`fc_firmware.compiled.jit`), for compiled blocks to
    call; Python code calls the plain ones.  The same source: each is ``jit`` of the function
    above, its own calls to helpers bound to their compiled twins."""

    from fc_firmware.compiled import jit as _jit

    mul = _jit(mul, inline="always")
    conj = _jit(conj, inline="always")
    norm = _jit(norm, inline="always")
    normalise = _jit(normalise, uses={"norm": norm})
    canonical = _jit(canonical)
    from_euler = _jit(from_euler)
    to_euler = _jit(to_euler)
    rotate = _jit(rotate, inline="always")
    rotate_inv = _jit(rotate_inv, uses={"rotate": rotate})
    dcm_z = _jit(dcm_z, inline="always")
    from_two_vectors = _jit(from_two_vectors, uses={"normalise": normalise})
    del _jit
