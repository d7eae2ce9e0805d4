"""The frame conventions both processes share: world NED, body FRD, attitude as the unit
quaternion (w, x, y, z) rotating body to world (as HIL_STATE_QUATERNION carries it)."""
from __future__ import annotations


def dcm(w: float, x: float, y: float, z: float) -> tuple:
    """The body-to-world rotation matrix R(q) of a unit quaternion, rows flattened:
    (r11, r12, r13, r21, r22, r23, r31, r32, r33); v_world = R·v_body, and the third row is the
    world's down axis expressed in body axes."""
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
            2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
