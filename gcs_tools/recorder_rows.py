"""Messages kept as rows and decoded by the column: what lets the recorder take a 50 Hz stream for
the cost of one list append per message.

``Rows(name)`` keeps each message's frame as it came (``get_msgbuf()``: the lean parser's bytes or
pymavlink's); :meth:`Rows.take` turns the rows kept so far into one numpy structured array with
the message's wire layout and pymavlink's field names (``a["q"]`` is an (N, 4) float32 column,
``a["name"]`` the char[] as bytes without trailing NULs), and forgets them.  MAVLink 2's
truncated trailing zero bytes are put back, MAVLink 1 frames are read as well.
"""
from __future__ import annotations

import math

import numpy as np

from simlink import mavlink
from simlink.codec import message_class, wire_layout
from simlink.geo import EARTH_RADIUS_M

_NP = {"float": "<f4", "double": "<f8", "int8_t": "i1", "uint8_t": "u1", "int16_t": "<i2", "uint16_t": "<u2",
       "int32_t": "<i4", "uint32_t": "<u4", "int64_t": "<i8", "uint64_t": "<u8"}


def wire_dtype(cls) -> np.dtype:
    """The numpy dtype of a pymavlink message class's payload, in wire order, extensions included."""
    out = []
    for name, t, alen, _ in wire_layout(cls):
        if t == "char":
            out.append((name, f"S{alen or 1}"))
        elif alen:
            out.append((name, _NP[t], (alen,)))
        else:
            out.append((name, _NP[t]))
    dt = np.dtype(out)
    if dt.itemsize != cls.unpacker.size:  # pragma: no cover (a layout this does not know)
        raise ValueError(f"{cls.msgname}: cannot map its wire layout")
    return dt


class Rows:
    """The frames of one message type, kept until :meth:`take` decodes them as columns."""

    __slots__ = ("name", "dtype", "size", "frames", "_mav")

    def __init__(self, name: str) -> None:
        cls = message_class(name)
        self.name = name
        self.dtype = wire_dtype(cls)
        self.size = self.dtype.itemsize
        self.frames: list = []
        self._mav = None  # packs messages built here, which have no frame yet

    def add(self, m) -> None:
        """Keep the message's frame (a message built here and never sent is packed first)."""
        buf = m.get_msgbuf()
        if not buf:
            if self._mav is None:
                self._mav = mavlink.MAVLink(None)
            buf = m.pack(self._mav)
        self.frames.append(buf)

    def take(self) -> np.ndarray:
        """The kept rows as a structured array (in arrival order); the buffer is emptied."""
        frames, self.frames = self.frames, []
        size = self.size
        parts = []
        for b in frames:
            start = 10 if b[0] == 0xFD else 6  # MAVLink 2 or 1 header
            n = b[1]
            parts.append(b[start:start + size] if n >= size else b[start:start + n] + bytes(size - n))
        return np.frombuffer(b"".join(parts), dtype=self.dtype)


def quat_to_euler_columns(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZYX Euler angles (roll, pitch, yaw) in rad of (N, 4) body-to-world quaternions (w, x, y, z):
    the column form of :func:`plant.rigid_body.quat_to_euler`, term for term."""
    qw, qx, qy, qz = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    pitch = np.arcsin(np.clip(2.0 * (qw * qy - qz * qx), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return roll, pitch, yaw


def euler_to_quat_columns(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N, 4) body-to-world quaternions (w, x, y, z) of ZYX Euler angles (rad): the column form
    of :func:`plant.rigid_body.euler_to_quat`, term for term."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.column_stack((cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy))


def latlon_to_ned_columns(lat_deg: np.ndarray, lon_deg: np.ndarray, lat0_deg: float,
                          lon0_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """x north, y east (m) from the datum (lat0, lon0 in degrees) of arrays of latitudes and
    longitudes (degrees): the column form of :func:`simlink.geo.latlon_to_ned`, the same
    operations in the same order, so the same values to the bit (its wrap of the longitude
    difference to [-180, 180] included)."""
    d = np.asarray(lon_deg, dtype=np.float64) - lon0_deg
    d = np.where((d >= -180.0) & (d <= 180.0), d, (d + 180.0) % 360.0 - 180.0)
    x = np.radians(np.asarray(lat_deg, dtype=np.float64) - lat0_deg) * EARTH_RADIUS_M
    return x, np.radians(d) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
