"""MAVLink 2 frames written straight into a uint8 buffer (numba): the compiled counterpart of
``simlink.codec.mav2_frame`` for the plant's every-frame messages, byte for byte the same
(tests/test_perf_codec.py and tests/test_plant_frame_compiled.py compare them).

A message is written in two steps: its payload fields at ``at + HEADER`` with the ``put_*``
writers (little endian, as MAVLink), then :func:`finish`, which cuts the payload's trailing zero
bytes (at least one kept), writes the header and the CRC-16/X.25 (over the header after the
magic, the payload and the message's crc_extra) and returns the index after the frame.
Message ids and crc_extra come from ``simlink.codec``'s Lean packers (the contract).
"""
from __future__ import annotations

import numpy as np
from numba import njit

HEADER = 10  # magic, len, incompat flags, compat flags, seq, sysid, compid, msgid (3 bytes)
OVERHEAD = HEADER + 2  # header + CRC
MAGIC_V2 = 0xFD


@njit(cache=True, inline="always")
def put_u8(buf, i, v):
    """One byte at buf[i]."""
    buf[i] = v & 0xFF


@njit(cache=True, inline="always")
def put_u16(buf, i, v):
    """A 16-bit integer (signed values as two's complement) at buf[i:i+2]."""
    buf[i] = v & 0xFF
    buf[i + 1] = (v >> 8) & 0xFF


@njit(cache=True, inline="always")
def put_u32(buf, i, v):
    """A 32-bit integer (signed values as two's complement) at buf[i:i+4]."""
    buf[i] = v & 0xFF
    buf[i + 1] = (v >> 8) & 0xFF
    buf[i + 2] = (v >> 16) & 0xFF
    buf[i + 3] = (v >> 24) & 0xFF


@njit(cache=True, inline="always")
def put_u64(buf, i, v):
    """A 64-bit unsigned integer (v ≥ 0) at buf[i:i+8]."""
    for k in range(8):
        buf[i + k] = (v >> (8 * k)) & 0xFF


@njit(cache=True, inline="always")
def put_f32(buf, i, v):
    """v rounded to float32 (to nearest, as struct's 'f') at buf[i:i+4]."""
    put_u32(buf, i, np.float32(v).view(np.uint32))


@njit(cache=True)
def crc16_x25(buf, start, end, crc_extra):
    """CRC-16/MCRF4XX (MAVLink's X.25) of buf[start:end] followed by the byte crc_extra."""
    crc = 0xFFFF
    for i in range(start, end + 1):
        b = int(buf[i]) if i < end else crc_extra
        t = (b ^ crc) & 0xFF
        t = (t ^ (t << 4)) & 0xFF
        crc = ((crc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF
    return crc


@njit(cache=True)
def finish(buf, at, msg_id, crc_extra, payload_len, seq, sysid, compid):
    """Close the frame whose payload (payload_len bytes) is at buf[at + HEADER:]: trailing zeros
    cut (one kept), header and CRC written.  Returns the index just after the frame."""
    p0 = at + HEADER
    n = payload_len
    while n > 1 and buf[p0 + n - 1] == 0:
        n -= 1
    buf[at] = MAGIC_V2
    buf[at + 1] = n
    buf[at + 2] = 0
    buf[at + 3] = 0
    buf[at + 4] = seq & 0xFF
    buf[at + 5] = sysid & 0xFF
    buf[at + 6] = compid & 0xFF
    buf[at + 7] = msg_id & 0xFF
    buf[at + 8] = (msg_id >> 8) & 0xFF
    buf[at + 9] = (msg_id >> 16) & 0xFF
    end = p0 + n
    put_u16(buf, end, crc16_x25(buf, at + 1, end, crc_extra))
    return end + 2
