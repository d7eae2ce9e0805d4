"""The plant's per-frame work, compiled (numba): one call integrates the frame and samples the
sensors (:func:`step`, :func:`step_arena` on the plant's arena), one call packs the every-frame
messages (:func:`pack`), others sample and pack the slower ones.

Sensors (units as ``plant.sensors``): accelerometer (m/s², body FRD, specific force) and gyro
(rad/s, body FRD) every frame, the mean over the frame's substeps; magnetometer (gauss, body FRD)
and barometer (hPa, °C, m) when their period has passed.  Each reading is truth + constant
bias + white noise; the noise is ``sigma * z`` with z the next standard normal of the plant's
noise block (:class:`plant.sensors.NoiseSource`), consumed in a fixed order: accel x y z, gyro
x y z (not while the gyro is stuck), mag x y z (when due), baro (when due and not frozen).
The slower messages come due at 10 Hz (HIL_GPS: :func:`gps_sample`, :func:`pack_gps`;
BATTERY_STATUS: :func:`battery_sample`, :func:`pack_battery`; both by :func:`pack_due`; they
draw from the same block after the frame's, GPS first) and 50 Hz (RAW_RPM, :func:`pack_rpm`:
no noise).

Array layouts are the ``*_I`` index names below; the functions are pure, on float64 arrays
owned by :class:`plant.sim.Plant` (schedules and the noise cursor in int64), cached on disk.
``NUMBA_DISABLE_JIT=1`` runs this same source interpreted.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from plant import kernel
from plant.aero import isa_pressure_pa
from simlink.mav2 import HEADER, finish, put_f32, put_u16, put_u32, put_u64, put_u8
from simlink.codec import BATTERY_STATUS, HIL_GPS, HIL_SENSOR, HIL_STATE_QUATERNION, RAW_RPM
from simlink.frames import dcm
from simlink.geo import ned_to_latlon
from simlink.protocol import HIL_SENSOR_BARO, HIL_SENSOR_IMU, HIL_SENSOR_MAG

# the shared formulas, compiled from their one source
_dcm = njit(cache=True, inline="always")(dcm)
_ned_to_latlon = njit(cache=True)(ned_to_latlon)
_isa_pressure_pa = njit(cache=True)(isa_pressure_pa)

# sensor state sn[]: accel (m/s², FRD), gyro (rad/s, FRD), mag (gauss, FRD), baro pressure (hPa),
# pressure altitude (m), temperature (°C), HIL_SENSOR fields_updated bits, the frame's mean
# acceleration (m/s², NED, dv/dt), the last motor current (A), fault flags (1 = on)
(SN_AX, SN_AY, SN_AZ, SN_GX, SN_GY, SN_GZ, SN_MX, SN_MY, SN_MZ, SN_BARO_HPA, SN_BARO_ALT,
 SN_BARO_TEMP, SN_FIELDS, SN_AWX, SN_AWY, SN_AWZ, SN_CURRENT, SN_GYRO_STUCK, SN_BARO_FROZEN,
 SN_GPS_LOST) = range(20)
SN_SIZE = 20
# sensor constants sp[]: white noise σ of accel (m/s²), gyro (rad/s), mag (gauss), baro (hPa);
# earth field (gauss, NED); biases of accel (m/s²), gyro (rad/s), baro (hPa); home latitude,
# longitude (deg), altitude (m AMSL); gravity (m/s²); GPS: σ of the wandering position error and
# of its white part (m), of the velocity (m/s), the wandering error's step coefficient exp(-1/(rate
# × tau)); battery sensor: σ of voltage (V) and current (A), number of cells
(SP_ACC_NOISE, SP_GYRO_NOISE, SP_MAG_NOISE, SP_BARO_NOISE, SP_MAG_N, SP_MAG_E, SP_MAG_D,
 SP_BA_X, SP_BA_Y, SP_BA_Z, SP_BG_X, SP_BG_Y, SP_BG_Z, SP_B_BARO, SP_HOME_LAT, SP_HOME_LON,
 SP_HOME_ALT, SP_G, SP_GPS_POS, SP_GPS_WHITE, SP_GPS_VEL, SP_GPS_A, SP_VOLT_NOISE, SP_CURR_NOISE,
 SP_CELLS) = range(25)
SP_SIZE = 25
# schedule sc[] (int64, µs of simulated time): next mag, baro, GPS, battery, ESC sample; their periods
(SC_NEXT_MAG, SC_NEXT_BARO, SC_NEXT_GPS, SC_NEXT_BATT, SC_NEXT_ESC, SC_MAG_US, SC_BARO_US,
 SC_GPS_US, SC_BATT_US, SC_ESC_US) = range(10)
SC_SIZE = 10
# noise cursor ns[] (int64): next unread index of the block, end of the valid values, enabled flag
NS_POS, NS_END, NS_ON = range(3)
# the draws one step may make (accel 3, gyro 3, mag 3, baro 1), or the slower messages of a frame
# after it (GPS 9, battery 2); the block always holds more
NOISE_RESERVE = 16
# step()'s result: bits of the slower messages that came due, and the noise block running low
DUE_GPS, DUE_BATT, DUE_ESC, NOISE_LOW = 1, 2, 4, 8
DUE_SLOW = DUE_GPS | DUE_BATT | DUE_ESC  # a slower message came due: the frame holds more than the two
# truth tq[]: HIL_STATE_QUATERNION's integer fields: lat, lon (degE7), alt (mm AMSL), vx vy vz
# (cm/s, NED), xacc yacc zacc (mG, body FRD)
TQ_LAT, TQ_LON, TQ_ALT, TQ_VX, TQ_VY, TQ_VZ, TQ_XACC, TQ_YACC, TQ_ZACC = range(9)
TQ_SIZE = 9
# the plant's float64 arena a[]: the arrays step() works on, each a view of one array the plant
# holds, so that a frame's call takes one array, not fourteen: true state (plant.rigid_body
# layout), rotor speeds (RPM), commands, motor efficiencies, thrusts (N), torques (N·m), battery
# state and constants (plant.kernel B_*, BP_*), body constants (BC_*), motor constants, ground
# constants, ground state (GS_*), sensor state sn[], sensor constants sp[]: start offsets, sizes
A_SIZES = (13, 4, 4, 4, 4, 4, 8, 7, 6, 13, 9, 5, SN_SIZE, SP_SIZE)
(A_STATE, A_RPM, A_CMD, A_EFF, A_THRUST, A_TORQUE, A_BX, A_BC, A_BODY, A_MC, A_GC, A_GS, A_SN,
 A_SP) = (sum(A_SIZES[:i]) for i in range(len(A_SIZES)))
A_SIZE = sum(A_SIZES)
A_SIZE_AT = dict(zip((A_STATE, A_RPM, A_CMD, A_EFF, A_THRUST, A_TORQUE, A_BX, A_BC, A_BODY, A_MC, A_GC, A_GS,
                      A_SN, A_SP), A_SIZES))
# a GPS fix go[] (int64): HIL_GPS's fields in the constructor's order
GO_SIZE = 15
# a battery reading bo[] (int64): cell voltage (mV, every cell), current (cA), over-current flag
BO_MV, BO_CA, BO_OC = range(3)
BO_SIZE = 3

_HS_ID, _HS_EXTRA, _HS_LEN = HIL_SENSOR.id, HIL_SENSOR.crc_extra[0], HIL_SENSOR.struct.size
_HQ_ID, _HQ_EXTRA, _HQ_LEN = HIL_STATE_QUATERNION.id, HIL_STATE_QUATERNION.crc_extra[0], HIL_STATE_QUATERNION.struct.size
_RR_ID, _RR_EXTRA, _RR_LEN = RAW_RPM.id, RAW_RPM.crc_extra[0], RAW_RPM.struct.size
_GP_ID, _GP_EXTRA, _GP_LEN = HIL_GPS.id, HIL_GPS.crc_extra[0], HIL_GPS.struct.size
_BS_ID, _BS_EXTRA, _BS_LEN = BATTERY_STATUS.id, BATTERY_STATUS.crc_extra[0], BATTERY_STATUS.struct.size


@njit(cache=True)
def normal(nbuf, ns, sigma):
    """sigma × the next standard normal of the block nbuf (cursor ns); 0 (nothing drawn) when
    the noise is off or sigma is 0."""
    if ns[NS_ON] == 0 or sigma == 0.0:
        return 0.0
    i = ns[NS_POS]
    if i >= ns[NS_END]:
        raise IndexError("plant noise block used up (refill missed)")
    ns[NS_POS] = i + 1
    return sigma * nbuf[i]


@njit(cache=True, inline="always")
def to_body(qw, qx, qy, qz, x, y, z):
    """Rᵀ(q)·v: a world-NED vector expressed in body FRD."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _dcm(qw, qx, qy, qz)
    return (r00 * x + r10 * y + r20 * z, r01 * x + r11 * y + r21 * z, r02 * x + r12 * y + r22 * z)


@njit(cache=True)
def sample(s, t, ax, ay, az, p, q, r, sn, sp, sc, nbuf, ns):
    """Sample the sensors at time t (µs) from the 13-state s, the frame's mean acceleration minus
    gravity (ax, ay, az; m/s², NED) and mean body rates (p, q, r; rad/s).  Returns the DUE_* bits
    of the slower messages, and NOISE_LOW when the block needs a refill before the next step."""
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    fx, fy, fz = to_body(qw, qx, qy, qz, ax, ay, az)
    sn[SN_AX] = fx + sp[SP_BA_X] + normal(nbuf, ns, sp[SP_ACC_NOISE])
    sn[SN_AY] = fy + sp[SP_BA_Y] + normal(nbuf, ns, sp[SP_ACC_NOISE])
    sn[SN_AZ] = fz + sp[SP_BA_Z] + normal(nbuf, ns, sp[SP_ACC_NOISE])
    if sn[SN_GYRO_STUCK] == 0.0:
        sn[SN_GX] = p + sp[SP_BG_X] + normal(nbuf, ns, sp[SP_GYRO_NOISE])
        sn[SN_GY] = q + sp[SP_BG_Y] + normal(nbuf, ns, sp[SP_GYRO_NOISE])
        sn[SN_GZ] = r + sp[SP_BG_Z] + normal(nbuf, ns, sp[SP_GYRO_NOISE])
    upd = HIL_SENSOR_IMU
    if t >= sc[SC_NEXT_MAG]:
        sc[SC_NEXT_MAG] = t + sc[SC_MAG_US]
        mx, my, mz = to_body(qw, qx, qy, qz, sp[SP_MAG_N], sp[SP_MAG_E], sp[SP_MAG_D])
        sn[SN_MX] = mx + normal(nbuf, ns, sp[SP_MAG_NOISE])
        sn[SN_MY] = my + normal(nbuf, ns, sp[SP_MAG_NOISE])
        sn[SN_MZ] = mz + normal(nbuf, ns, sp[SP_MAG_NOISE])
        upd |= HIL_SENSOR_MAG
    if t >= sc[SC_NEXT_BARO]:
        sc[SC_NEXT_BARO] = t + sc[SC_BARO_US]
        if sn[SN_BARO_FROZEN] == 0.0:
            alt = sp[SP_HOME_ALT] - s[2]
            hpa = _isa_pressure_pa(alt) / 100.0 + sp[SP_B_BARO] + normal(nbuf, ns, sp[SP_BARO_NOISE])
            sn[SN_BARO_HPA] = hpa
            sn[SN_BARO_TEMP] = 15.0 - 0.0065 * alt + 10.0
            sn[SN_BARO_ALT] = 44330.0 * (1.0 - (hpa / 1013.25) ** 0.190284)
        upd |= HIL_SENSOR_BARO
    sn[SN_FIELDS] = upd
    due = 0
    if t >= sc[SC_NEXT_GPS]:
        sc[SC_NEXT_GPS] = t + sc[SC_GPS_US]
        if sn[SN_GPS_LOST] == 0.0:
            due |= DUE_GPS
    if t >= sc[SC_NEXT_BATT]:
        sc[SC_NEXT_BATT] = t + sc[SC_BATT_US]
        due |= DUE_BATT
    if t >= sc[SC_NEXT_ESC]:
        sc[SC_NEXT_ESC] = t + sc[SC_ESC_US]
        due |= DUE_ESC
    if ns[NS_ON] != 0 and ns[NS_END] - ns[NS_POS] < NOISE_RESERVE:
        due |= NOISE_LOW
    return due


@njit(cache=True)
def step(s, rpm, cmd, eff, thrust_n, torque_nm, b, bp, bc, mc, gc, gs, wind, n, h, dt, t,
         sn, sp, sc, nbuf, ns):
    """One frame: ``kernel.advance`` for n substeps of h (s), then the IMU's mean over the frame
    of dt (s) (delta-velocity / dt, summed rates / n) and :func:`sample` at t (µs, the frame's
    end).  Returns what :func:`sample` returns; the motor current (A) goes to sn[SN_CURRENT]."""
    v0x, v0y, v0z = s[3], s[4], s[5]
    gx, gy, gz, current = kernel.advance(s, rpm, cmd, eff, thrust_n, torque_nm, b, bp, bc, mc, gc,
                                         gs, wind, n, h)
    sn[SN_CURRENT] = current
    g = sp[SP_G]
    ax, ay, az = (s[3] - v0x) / dt, (s[4] - v0y) / dt, (s[5] - v0z) / dt - g
    sn[SN_AWX], sn[SN_AWY], sn[SN_AWZ] = ax, ay, az + g
    return sample(s, t, ax, ay, az, gx / n, gy / n, gz / n, sn, sp, sc, nbuf, ns)


@njit(cache=True)
def step_arena(a, wind, n, h, dt, t, sc, nbuf, ns):
    """:func:`step` on the arrays of the arena a (``A_*``): one frame; returns its due bits."""
    return step(a[A_STATE:A_STATE + 13], a[A_RPM:A_RPM + 4], a[A_CMD:A_CMD + 4], a[A_EFF:A_EFF + 4],
                a[A_THRUST:A_THRUST + 4], a[A_TORQUE:A_TORQUE + 4], a[A_BX:A_BX + 8], a[A_BC:A_BC + 7],
                a[A_BODY:A_BODY + 6], a[A_MC:A_MC + 13], a[A_GC:A_GC + 9], a[A_GS:A_GS + 5], wind, n, h, dt, t,
                a[A_SN:A_SN + SN_SIZE], a[A_SP:A_SP + SP_SIZE], sc, nbuf, ns)


@njit(cache=True)
def step_pack(a, wind, n, h, dt, t, sc, nbuf, ns, buf, tq, seq, sysid, compid, pack_ok):
    """:func:`step_arena` (the commands as set in the arena; t: the frame's end, µs), then, with
    ``pack_ok`` and no slower message come due, the next sensor frame packed into buf
    (:func:`pack`: HIL_SENSOR numbered seq, HIL_STATE_QUATERNION seq + 1), in one call.  Returns
    the due bits | the bytes packed << 8 (0 bytes: not packed, the caller builds the frame)."""
    due = step_arena(a, wind, n, h, dt, t, sc, nbuf, ns)
    if not pack_ok or due & DUE_SLOW:
        return due
    end = pack(buf, a[A_STATE:A_STATE + 13], a[A_SN:A_SN + SN_SIZE], a[A_SP:A_SP + SP_SIZE], tq, t, seq,
               (seq + 1) & 0xFF, sysid, compid)
    return due | (end << 8)


@njit(cache=True, inline="always")
def _i16(v):
    """v rounded half to even (as Python's round) and clamped to ±32767."""
    k = int(np.rint(v))
    return -32767 if k < -32767 else (32767 if k > 32767 else k)


@njit(cache=True)
def truth(tq, s, sn, sp):
    """HIL_STATE_QUATERNION's integer fields (TQ_*) from the state s and the frame's mean
    acceleration: position as lat/lon/alt, velocity, acceleration in body axes (mG)."""
    lat, lon = _ned_to_latlon(s[0], s[1], sp[SP_HOME_LAT], sp[SP_HOME_LON])
    g = sp[SP_G]
    fx, fy, fz = to_body(s[6], s[7], s[8], s[9], sn[SN_AWX], sn[SN_AWY], sn[SN_AWZ] - g)
    tq[TQ_LAT] = np.rint(lat * 1e7)
    tq[TQ_LON] = np.rint(lon * 1e7)
    tq[TQ_ALT] = np.rint((sp[SP_HOME_ALT] - s[2]) * 1000)
    tq[TQ_VX] = _i16(s[3] * 100)
    tq[TQ_VY] = _i16(s[4] * 100)
    tq[TQ_VZ] = _i16(s[5] * 100)
    tq[TQ_XACC] = _i16(fx / g * 1000)
    tq[TQ_YACC] = _i16(fy / g * 1000)
    tq[TQ_ZACC] = _i16(fz / g * 1000)


@njit(cache=True)
def pack(buf, s, sn, sp, tq, t, seq_sensor, seq_truth, sysid, compid):
    """HIL_SENSOR (sequence seq_sensor) at buf[0:] and right after it HIL_STATE_QUATERNION
    (seq_truth), unsigned MAVLink 2, time_usec t (µs).  Returns the end of the second frame;
    the first ends at 12 + buf[1] (the slower messages go between the two)."""
    p = HEADER
    put_u64(buf, p, t)
    for k in range(SN_AX, SN_MZ + 1):
        put_f32(buf, p + 8 + 4 * (k - SN_AX), sn[k])
    put_f32(buf, p + 44, sn[SN_BARO_HPA])
    put_f32(buf, p + 48, 0.0)  # diff_pressure
    put_f32(buf, p + 52, sn[SN_BARO_ALT])
    put_f32(buf, p + 56, sn[SN_BARO_TEMP])
    put_u32(buf, p + 60, int(sn[SN_FIELDS]))
    put_u8(buf, p + 64, 0)  # id
    at = finish(buf, 0, _HS_ID, _HS_EXTRA, _HS_LEN, seq_sensor, sysid, compid)
    truth(tq, s, sn, sp)
    p = at + HEADER
    put_u64(buf, p, t)
    for k in range(7):  # attitude quaternion (w, x, y, z), body rates
        put_f32(buf, p + 8 + 4 * k, s[6 + k])
    for k in range(3):  # lat, lon, alt
        put_u32(buf, p + 36 + 4 * k, int(tq[TQ_LAT + k]))
    for k in range(3):  # vx, vy, vz
        put_u16(buf, p + 48 + 2 * k, int(tq[TQ_VX + k]))
    put_u16(buf, p + 54, 0)  # ind_airspeed
    put_u16(buf, p + 56, 0)  # true_airspeed
    for k in range(3):  # xacc, yacc, zacc
        put_u16(buf, p + 58 + 2 * k, int(tq[TQ_XACC + k]))
    return finish(buf, at, _HQ_ID, _HQ_EXTRA, _HQ_LEN, seq_truth, sysid, compid)



@njit(cache=True)
def pack_rpm(buf, at, rpm, seq, sysid, compid):
    """ESC telemetry: one RAW_RPM per motor (index 0..3 = motors 1..4, frequency rpm[i] in RPM)
    at buf[at:], sequence numbers seq, seq + 1, ... (mod 256).  Returns the end of the last."""
    for i in range(4):
        p = at + HEADER
        put_f32(buf, p, rpm[i])  # wire order: frequency (float), index (uint8)
        put_u8(buf, p + 4, i)
        at = finish(buf, at, _RR_ID, _RR_EXTRA, _RR_LEN, (seq + i) & 0xFF, sysid, compid)
    return at


@njit(cache=True, inline="always")
def _round(v):
    """v rounded to the nearest integer, halves to even (Python's ``round``), as int64."""
    return np.int64(np.rint(v))


@njit(cache=True)
def gps_sample(go, arena, ge, t, nbuf, ns):
    """A GPS fix at time t (µs) of the true state (in the arena) into go (HIL_GPS's fields):
    position with a slowly wandering error (first-order Gauss–Markov, its state ge: m NED) plus
    white noise, velocity with white noise (cm/s NED), ground speed and course over ground; fix
    3D, 12 satellites.  Draws 9 normals (fewer when a σ is 0)."""
    s, sp = arena[A_STATE:A_STATE + 13], arena[A_SP:A_SP + SP_SIZE]
    a = sp[SP_GPS_A]
    b = math.sqrt(1.0 - a * a)
    pos, white = sp[SP_GPS_POS], sp[SP_GPS_WHITE]
    ge[0] = a * ge[0] + b * normal(nbuf, ns, pos)
    ge[1] = a * ge[1] + b * normal(nbuf, ns, pos)
    ge[2] = a * ge[2] + b * normal(nbuf, ns, 1.5 * pos)
    x = s[0] + ge[0] + normal(nbuf, ns, white)
    y = s[1] + ge[1] + normal(nbuf, ns, white)
    lat, lon = _ned_to_latlon(x, y, sp[SP_HOME_LAT], sp[SP_HOME_LON])
    alt = sp[SP_HOME_ALT] - s[2] + ge[2] + normal(nbuf, ns, 1.5 * white)
    vs = sp[SP_GPS_VEL]
    vn = s[3] + normal(nbuf, ns, vs)
    ve = s[4] + normal(nbuf, ns, vs)
    vd = s[5] + normal(nbuf, ns, vs)
    vel = math.hypot(vn, ve)
    cog = (math.degrees(math.atan2(ve, vn)) % 360.0) if vel > 0.2 else 0.0
    go[0], go[1], go[2], go[3], go[4] = t, 3, _round(lat * 1e7), _round(lon * 1e7), _round(alt * 1000)
    go[5], go[6], go[7], go[8], go[9] = 80, 120, _round(vel * 100), _round(vn * 100), _round(ve * 100)
    go[10], go[11], go[12], go[13], go[14] = _round(vd * 100), _round(cog * 100) % 36000, 12, 0, 0


@njit(cache=True)
def battery_sample(bo, arena, nbuf, ns):
    """The battery's voltage and current sensor: the pack's terminal voltage (V) and current (A)
    (its state in the arena) with white noise, not below 0, into bo (cell mV, cA, over-current
    flag).  Draws 2 normals."""
    sp = arena[A_SP:A_SP + SP_SIZE]
    v = max(0.0, arena[A_BX + kernel.B_VOLT] + normal(nbuf, ns, sp[SP_VOLT_NOISE]))
    i = max(0.0, arena[A_BX + kernel.B_CUR] + normal(nbuf, ns, sp[SP_CURR_NOISE]))
    bo[BO_MV] = min(65534, _round(v * 1000.0 / sp[SP_CELLS]))
    bo[BO_CA] = min(32767, _round(i * 100))
    bo[BO_OC] = 1 if arena[A_BX + kernel.B_OC] != 0.0 else 0


@njit(cache=True)
def pack_gps(buf, at, go, seq, sysid, compid):
    """HIL_GPS of the fix go at buf[at:], sequence seq; returns the end."""
    # wire order: time_usec, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog, fix_type,
    # satellites_visible, id, yaw (an extension)
    p = at + HEADER
    put_u64(buf, p, go[0])
    for k in range(3):
        put_u32(buf, p + 8 + 4 * k, go[2 + k])
    for k in range(7):
        put_u16(buf, p + 20 + 2 * k, go[5 + k])
    put_u8(buf, p + 34, go[1])
    put_u8(buf, p + 35, go[12])
    put_u8(buf, p + 36, go[13])
    put_u16(buf, p + 37, go[14])
    return finish(buf, at, _GP_ID, _GP_EXTRA, _GP_LEN, seq & 0xFF, sysid, compid)


@njit(cache=True)
def pack_battery(buf, at, bo, cells, seq, sysid, compid):
    """BATTERY_STATUS of the reading bo (cells cells, the rest of the 10 unused: 65535; id 0,
    function all, type LiPo, temperature unknown, consumption unknown, fault flag over-current) at
    buf[at:], sequence seq; returns the end."""
    # wire order: current_consumed, energy_consumed, temperature, voltages[10], current_battery,
    # id, battery_function, type, battery_remaining, then the extensions: time_remaining,
    # charge_state, voltages_ext[4], mode, fault_bitmask
    p = at + HEADER
    put_u32(buf, p, -1)
    put_u32(buf, p + 4, -1)
    put_u16(buf, p + 8, 32767)
    for k in range(10):
        put_u16(buf, p + 10 + 2 * k, bo[BO_MV] if k < cells else 65535)
    put_u16(buf, p + 30, bo[BO_CA])
    put_u8(buf, p + 32, 0)
    put_u8(buf, p + 33, 1)
    put_u8(buf, p + 34, 3)
    put_u8(buf, p + 35, -1)
    for k in range(14):  # time_remaining 0, charge_state 0, voltages_ext 0 x 4, mode 0
        put_u8(buf, p + 36 + k, 0)
    put_u32(buf, p + 50, bo[BO_OC])
    return finish(buf, at, _BS_ID, _BS_EXTRA, _BS_LEN, seq & 0xFF, sysid, compid)


@njit(cache=True)
def pack_due(buf, at, due, arena, ge, go, bo, t, cells, seq, sysid, compid, nbuf, ns):
    """The frame's slower messages that came due (``due``: DUE_* bits), sampled in this order
    and packed at buf[at:] numbered from seq: HIL_GPS, BATTERY_STATUS.  Returns the end."""
    if due & DUE_GPS:
        gps_sample(go, arena, ge, t, nbuf, ns)
        at = pack_gps(buf, at, go, seq, sysid, compid)
        seq += 1
    if due & DUE_BATT:
        battery_sample(bo, arena, nbuf, ns)
        at = pack_battery(buf, at, bo, cells, seq, sysid, compid)
    return at


# ---------------------------------------------------------------------- the on-disk cache
# numba checks only this file's time stamp before reusing a cached compilation, but step() and
# pack() compile in code from other files: when one of those changes, this file's cached
# entries are flushed so that the next call recompiles them.
_DEPS = ("plant/frame.py", "plant/kernel.py", "plant/aero.py", "simlink/frames.py", "simlink/mav2.py",
         "simlink/geo.py", "simlink/protocol.py", "simlink/codec.py")


def _flush_stale_cache() -> None:
    import hashlib
    import os

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    h = hashlib.sha256()
    for rel in _DEPS:
        with open(os.path.join(root, rel), "rb") as f:
            h.update(f.read())
    digest = h.hexdigest()
    cache = getattr(step, "_cache", None)  # absent with NUMBA_DISABLE_JIT=1
    path = getattr(cache, "_cache_path", None)
    if path is None:
        return
    stamp = os.path.join(path, "plant-frame-deps.sha256")
    try:
        with open(stamp) as f:
            if f.read() == digest:
                return
    except OSError:
        pass
    for fn in list(globals().values()):  # every kernel of this file: each may inline the others' code
        if hasattr(fn, "_cache"):
            fn._cache.flush()
    try:
        os.makedirs(path, exist_ok=True)
        with open(stamp, "w") as f:
            f.write(digest)
    except OSError:
        pass


_flush_stale_cache()
