"""MAVLink 2 frames written straight into a uint8 buffer and read straight out of one (numba): the
compiled counterpart of ``simlink.codec``'s lean codec for both sides' every-frame messages, byte
for byte the same (tests/test_perf_codec.py and tests/test_plant_frame_compiled.py compare them).
The one module of simlink that imports numba: nothing else in simlink imports it.

A message is written in two steps: its payload fields at ``at + HEADER`` with the ``put_*``
writers (little endian, as MAVLink), then :func:`finish`, which cuts the payload's trailing zero
bytes (at least one kept), writes the header and the CRC-16/X.25 (over the header after the
magic, the payload and the message's crc_extra) and returns the index after the frame.
Message ids and crc_extra come from ``simlink.codec``'s Lean packers (the contract).

The FC's every-frame answer, HIL_ACTUATOR_CONTROLS, is written whole by :func:`write_actuators`.

Reading: :func:`read_actuators` takes the FC's every-frame answer (one HIL_ACTUATOR_CONTROLS)
straight out of the receive buffer, the compiled counterpart of ``simlink.codec.parse_actuators``;
:func:`read_sensor_frame` the plant's usual sensor frame (HIL_SENSOR, the ESC telemetry's RAW_RPM
when due, then the truth), the counterpart of ``simlink.codec``'s lean HIL_SENSOR and RAW_RPM
parsers for that datagram.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from simlink.codec import HIL_ACTUATOR_CONTROLS, HIL_SENSOR, HIL_STATE_QUATERNION, RAW_RPM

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


@njit(cache=True, inline="always")
def _payload_byte(buf, ln, k, at=0):
    """Byte k of the payload of the frame at buf[at:] (its payload buf[at + HEADER:][:ln]), zero
    past its end (MAVLink 2 cuts the payload's trailing zeros)."""
    return int(buf[at + HEADER + k]) if k < ln else 0


@njit(cache=True, inline="always")
def _payload_f32(buf, ln, k, at=0):
    """The float32 at payload byte k (little endian) of the frame at buf[at:], as a float64."""
    u = np.uint32(_payload_byte(buf, ln, k, at) | (_payload_byte(buf, ln, k + 1, at) << 8)
                  | (_payload_byte(buf, ln, k + 2, at) << 16) | (_payload_byte(buf, ln, k + 3, at) << 24))
    return np.float64(u.view(np.float32))


@njit(cache=True)
def read_actuators(buf, n, msg_id, crc_extra, out):
    """If buf[:n] is exactly one unsigned MAVLink 2 HIL_ACTUATOR_CONTROLS (id ``msg_id``) with a
    good CRC: its time_usec (µs, ≥ 0), with out[0:16] = controls, out[16] = mode, out[17] = flags;
    else -1 and out untouched.  Payload (wire order): time_usec u64, flags u64, controls float[16],
    mode u8 (81 bytes; fewer on the wire when it ends in zeros)."""
    if n < OVERHEAD or buf[0] != MAGIC_V2 or buf[2] != 0:
        return -1
    if (int(buf[7]) | (int(buf[8]) << 8) | (int(buf[9]) << 16)) != msg_id:
        return -1
    ln = int(buf[1])
    if ln + OVERHEAD != n:
        return -1
    end = HEADER + ln
    if crc16_x25(buf, 1, end, crc_extra) != (int(buf[end]) | (int(buf[end + 1]) << 8)):
        return -1
    if _payload_byte(buf, ln, 7) >= 0x80 or _payload_byte(buf, ln, 14) or _payload_byte(buf, ln, 15):
        return -1  # a time past int64 or flags past float64's integers: the generic parser takes it
    t = 0
    flags = 0
    for k in range(8):
        t |= _payload_byte(buf, ln, k) << (8 * k)
    for k in range(6):
        flags |= _payload_byte(buf, ln, 8 + k) << (8 * k)
    for c in range(16):
        out[c] = _payload_f32(buf, ln, 16 + 4 * c)
    out[16] = _payload_byte(buf, ln, 80)
    out[17] = flags
    return t


# HIL_ACTUATOR_CONTROLS's id and crc_extra (from the codec): constants to numba, and the plant's reader's arguments
ACT_ID, ACT_CRC = HIL_ACTUATOR_CONTROLS.id, HIL_ACTUATOR_CONTROLS.crc_extra[0]


@njit(cache=True)
def write_actuators(buf, t, m1, m2, m3, m4, mode, flags, seq, sysid, compid):
    """HIL_ACTUATOR_CONTROLS at buf[0:]: time_usec t (µs, ≥ 0), flags, controls m1..m4 (the
    motors) then twelve zeros, mode; returns its length.  Byte for byte ``simlink.codec.encode``
    of that message (sequence ``seq``, unsigned).  Payload (wire order): time_usec u64, flags u64,
    controls float[16], mode u8."""
    put_u64(buf, HEADER, t)
    put_u64(buf, HEADER + 8, flags)
    put_f32(buf, HEADER + 16, m1)
    put_f32(buf, HEADER + 20, m2)
    put_f32(buf, HEADER + 24, m3)
    put_f32(buf, HEADER + 28, m4)
    for k in range(HEADER + 32, HEADER + 80):
        buf[k] = 0
    put_u8(buf, HEADER + 80, mode)
    return finish(buf, 0, ACT_ID, ACT_CRC, 81, seq, sysid, compid)


# HIL_SENSOR's id and crc_extra, the truth's id (HIL_STATE_QUATERNION), RAW_RPM's id and crc_extra
SENSOR_ID, SENSOR_CRC, TRUTH_ID = HIL_SENSOR.id, HIL_SENSOR.crc_extra[0], HIL_STATE_QUATERNION.id
RPM_ID, RPM_CRC = RAW_RPM.id, RAW_RPM.crc_extra[0]
RPM_MAX = 4  # RAW_RPM frames the sensor frame may hold (one per motor)
SENSOR_RPM = 16  # read_sensor_frame's out: the RAW_RPM count there, then (index, frequency) pairs
SENSOR_VALUES = SENSOR_RPM + 1 + 2 * RPM_MAX  # 13 floats, fields_updated, id, the truth's offset, the RPMs


@njit(cache=True)
def read_sensor_frame(buf, n, out):
    """If buf[:n] is the plant's sensor frame, an unsigned MAVLink 2 HIL_SENSOR with a good CRC,
    then up to RPM_MAX unsigned MAVLink 2 RAW_RPM with good CRCs and index 0..3 (ESC telemetry,
    one frame in ten), then one MAVLink 2 HIL_STATE_QUATERNION ending the datagram (its CRC is not
    checked here: the truth is taken apart later, if at all): the HIL_SENSOR's time_usec (µs,
    < 2^63), with out[0:13] = xacc, yacc, zacc, xgyro, ygyro, zgyro, xmag, ymag, zmag,
    abs_pressure, diff_pressure, pressure_alt, temperature (float32 as float64), out[13] =
    fields_updated, out[14] = id, out[15] = the truth frame's offset, out[SENSOR_RPM] = the count
    of RAW_RPM and out[SENSOR_RPM + 1 + 2k], [.. + 2] = the k-th one's index and frequency (RPM);
    else -1 and out untouched.  Payloads (wire order): HIL_SENSOR time_usec u64, the 13 floats,
    fields_updated u32, id u8 (65 bytes); RAW_RPM frequency float, index u8 (5 bytes)."""
    if n <= 24 or buf[0] != MAGIC_V2 or buf[2] & 1 or buf[7] != SENSOR_ID or buf[8] or buf[9]:
        return -1
    ln = int(buf[1])
    i = OVERHEAD + ln  # the next frame: RAW_RPM or the truth
    rpm = 0
    while (i + HEADER <= n and buf[i] == MAGIC_V2
           and (int(buf[i + 7]) | (int(buf[i + 8]) << 8) | (int(buf[i + 9]) << 16)) == RPM_ID):
        lr = int(buf[i + 1])
        end = i + HEADER + lr
        if rpm == RPM_MAX or buf[i + 2] & 1 or end + 2 > n or _payload_byte(buf, lr, 4, i) >= RPM_MAX:
            return -1
        if crc16_x25(buf, i + 1, end, RPM_CRC) != (int(buf[end]) | (int(buf[end + 1]) << 8)):
            return -1
        rpm += 1
        i = end + 2
    if i + HEADER > n or buf[i] != MAGIC_V2 or buf[i + 7] != TRUTH_ID or buf[i + 8] or buf[i + 9]:
        return -1
    if i + OVERHEAD + int(buf[i + 1]) + (13 if buf[i + 2] & 1 else 0) != n:
        return -1
    end = HEADER + ln
    if crc16_x25(buf, 1, end, SENSOR_CRC) != (int(buf[end]) | (int(buf[end + 1]) << 8)):
        return -1
    if _payload_byte(buf, ln, 7) >= 0x80:
        return -1  # a time past int64: the generic parser takes it
    t = 0
    for k in range(8):
        t |= _payload_byte(buf, ln, k) << (8 * k)
    for f in range(13):
        out[f] = _payload_f32(buf, ln, 8 + 4 * f)
    out[13] = (_payload_byte(buf, ln, 60) | (_payload_byte(buf, ln, 61) << 8) | (_payload_byte(buf, ln, 62) << 16)
               | (_payload_byte(buf, ln, 63) << 24))
    out[14] = _payload_byte(buf, ln, 64)
    out[15] = i
    out[SENSOR_RPM] = rpm
    j = OVERHEAD + ln
    for k in range(rpm):
        lr = int(buf[j + 1])
        out[SENSOR_RPM + 1 + 2 * k] = _payload_byte(buf, lr, 4, j)
        out[SENSOR_RPM + 2 + 2 * k] = _payload_f32(buf, lr, 0, j)
        j += OVERHEAD + lr
    return t
