"""The flight array (DEBUG_FLOAT_ARRAY "FLIGHT", ``simlink.protocol.FLIGHT_ARRAY_FIELDS``): its
58 values gathered by one compiled call from the blocks' record arrays, and its MAVLink 2 frame
made from their bytes as float32.

The recorder asks for it at 50 Hz; as Python (some thirty reads of status views and a 58-float
``struct.pack``) it cost about 12 µs a message in a loop and 35 µs in a flight, where the caches
are cold between two messages: about half of what the FC's telemetry cost with a recorder.  The
frame's float32s are the C casts of the same float64 values, as struct's packing rounds them (a
value beyond float32's range is inf here, where the packing raised OverflowError).
"""
from __future__ import annotations

import math
import struct

import numpy as np

from fc_firmware.compiled import entry, jit, new_record
from fc_firmware.control.altitude import VZ, AltitudeOut
from fc_firmware.control.chain import X_LEN, X_MOTOR, X_RATES
from fc_firmware.control.mixer import MixerStatus
from fc_firmware.control.pid import PidStatus
from fc_firmware.estimator.state import EstimatorStatus
from simlink import mavlink
from simlink.codec import mav2_frame
from simlink.protocol import FA_HOME, FLIGHT_ARRAY_FIELDS, FLIGHT_ARRAY_ID, FLIGHT_ARRAY_NAME

N = 58  # DEBUG_FLOAT_ARRAY's data: every one used
assert len(FLIGHT_ARRAY_FIELDS) == N and FA_HOME == N - 5
_CLS = mavlink.MAVLink_debug_float_array_message
_HEAD = struct.Struct("<QH10s")  # the wire order: time_usec, array_id, name; then data (an extension)
_CRC_EXTRA = bytes((_CLS.crc_extra,))


@jit
def gather(out, out32, RST, AST, AO, EST, MST, X, rpm1: float, rpm2: float, rpm3: float, rpm4: float, qw: float,
           qx: float, qy: float, qz: float, collective: float, x_sp: float, y_sp: float, yaw_sp: float,
           tx: float, ty: float, tz: float, tqw: float, tqx: float, tqy: float, tqz: float) -> None:
    """The flight array's values into ``out`` (float64, N; as float32 into ``out32``) in
    FLIGHT_ARRAY_FIELDS order: the rate PIDs' terms (RST, rows roll, pitch, yaw) and the climb-rate
    PID's (AST, row VZ), the motor speeds (RPM, NaN where not known yet), the motor commands and
    the body-rate setpoint (the control chain's X), the mixer's saturation (MST), the estimate
    (EST), the attitude setpoint (qw..qz), the collective (clipped to 0..1 as Python's
    max(0, min(1, c)) clips, NaN to 1), the position and heading setpoints and, from the altitude
    controller's output AO, the altitude and climb-rate setpoints as NED z and vz; then the plant's
    truth (tx, ty, tz m NED from home; tqw..tqz body → NED; NaN before the first)."""
    for k in range(3):
        r = RST[k]
        out[3 * k], out[3 * k + 1], out[3 * k + 2] = r.p, r.i, r.d
    v = AST[VZ]
    out[9], out[10], out[11] = v.p, v.i, v.d
    out[12], out[13], out[14], out[15] = rpm1, rpm2, rpm3, rpm4
    for k in range(4):
        out[16 + k] = X[X_MOTOR + k]
    out[20] = 1.0 if MST[0].saturated else 0.0
    e = EST[0]
    out[21], out[22], out[23], out[24], out[25], out[26] = e.roll, e.pitch, e.yaw, e.p, e.q, e.r
    out[27], out[28], out[29], out[30], out[31], out[32] = e.x, e.y, e.z, e.vx, e.vy, e.vz
    out[33], out[34], out[35], out[36] = qw, qx, qy, qz
    for k in range(3):
        out[37 + k] = X[X_RATES + k]
    c = collective if collective < 1.0 else 1.0
    out[40] = c if c > 0.0 else 0.0
    a = AO[0]
    out[41], out[42], out[43], out[44], out[45] = x_sp, y_sp, -a.alt_sp, -a.climb_sp, yaw_sp
    out[46], out[47], out[48], out[49], out[50], out[51], out[52] = tx, ty, tz, tqw, tqx, tqy, tqz
    for k in range(FA_HOME):  # (the home after them is set once, by FlightArray)
        out32[k] = out[k]  # as C casts: nearest, inf beyond float32's range (numpy's cast would warn)


_gather = entry(gather, np.zeros(N), np.zeros(N, np.float32), new_record(PidStatus, n=3), new_record(PidStatus, n=2),
                new_record(AltitudeOut), new_record(EstimatorStatus), new_record(MixerStatus), np.zeros(X_LEN),
                *([0.0] * 19))
_NO_TRUTH = (math.nan,) * 7


def home_values(home) -> tuple:
    """The flight array's last five values for ``home`` (lat deg, lon deg, alt m AMSL): each of
    lat and lon as a float32 and the float32 nearest to what it left (their sum is the angle to
    ~1e-13 deg), and the altitude."""
    lat_hi, lon_hi = float(np.float32(home[0])), float(np.float32(home[1]))
    return lat_hi, float(np.float32(home[0] - lat_hi)), lon_hi, float(np.float32(home[1] - lon_hi)), float(home[2])


class FlightArray:
    """The flight array of one firmware with its home (lat deg, lon deg, alt m AMSL):
    :meth:`values` (a list, for a message object) and :meth:`frame` (the MAVLink 2 frame), both
    from one compiled gathering into a reused array."""

    __slots__ = ("fw", "out", "_f32")

    def __init__(self, fw, home) -> None:
        self.fw = fw
        self.out = np.zeros(N)  # the values, float64
        self._f32 = np.zeros(N, np.float32)  # as they travel
        self.out[FA_HOME:] = self._f32[FA_HOME:] = home_values(home)

    def _fill(self, rpm, truth) -> None:
        fw = self.fw
        _, alt_st, _, _, alt_out = fw.alt._rec  # (the blocks' arrays of now: a reboot makes new ones)
        r = [math.nan if m is None else float(m.frequency) for m in rpm]
        q = fw.q_sp
        sp = fw.sp
        t = truth or _NO_TRUTH
        _gather(self.out, self._f32, fw.rate._ST, alt_st, alt_out, fw.est._ST, fw.mixer.status_array, fw.chain.x,
                r[0], r[1], r[2], r[3], q[0], q[1], q[2], q[3], float(fw.collective), sp.x, sp.y, sp.yaw,
                t[0], t[1], t[2], t[3], t[4], t[5], t[6])

    def values(self, rpm, truth=None) -> list:
        """The N values as Python floats; ``rpm``: the four RAW_RPM (or None); ``truth``: the
        plant's (x, y, z m NED from home, qw, qx, qy, qz) or None."""
        self._fill(rpm, truth)
        return self.out.tolist()

    def frame(self, t_us: int, rpm, truth, mav) -> bytes:
        """The DEBUG_FLOAT_ARRAY frame at simulated time t_us (µs) with mav's next sequence
        number, system and component: the bytes pymavlink packs of the same values (unsigned)."""
        self._fill(rpm, truth)
        payload = _HEAD.pack(t_us, FLIGHT_ARRAY_ID, FLIGHT_ARRAY_NAME) + self._f32.tobytes()
        seq = mav.seq
        mav.seq = (seq + 1) & 0xFF
        return mav2_frame(_CLS.id, _CRC_EXTRA, payload, seq, mav.srcSystem, mav.srcComponent)
