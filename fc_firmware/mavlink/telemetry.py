"""Telemetry of the FC: HEARTBEAT and the messages of the streams and of REQUEST_MESSAGE, built
from the firmware's state as of now (times in simulated ms/µs; positions NED from home).

Health means armable (what MAVSDK's ``health_all_ok`` reads: the SYS_STATUS gyro, accel, mag and
GPS bits and a HOME_POSITION).  A sensor's health bit is set when the sensor works and, while
disarmed, no pre-arm check that names that bit fails (``fc_firmware.commander.prearm_checks``:
IMU data → gyro and accel, the attitude estimate's convergence → mag and AHRS, the battery →
battery, the altitude estimate → baro); GPS is healthy with a 3-D fix the estimator's horizontal
position uses; HOME_POSITION is sent (streamed or requested) only once home is set: the
estimator's first GPS fix set its origin (as PX4 sets home on the first valid global position).
MAV_SYS_STATUS_PREARM_CHECK is set exactly when ARM would be accepted."""
from __future__ import annotations

import math
import time

from fc_firmware.battery_monitor import BatteryLevel
from fc_firmware.modes import Mode, px4_custom_mode
from simlink import mavlink
from simlink.codec import HIL_STATE_QUATERNION, unsigned_whole
from simlink.geo import latlon_to_ned, ned_to_latlon
from simlink.protocol import FLIGHT_ARRAY_ID, FLIGHT_ARRAY_NAME, PID_VECT_NAMES, PRODUCT_ID, VENDOR_ID


# as PX4 says it (PARAM_FLOAT and PARAM_ENCODE_BYTEWISE both: integers travel bytewise in param_value)
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)

_CHARGE_STATE = {0: mavlink.MAV_BATTERY_CHARGE_STATE_OK, 1: mavlink.MAV_BATTERY_CHARGE_STATE_LOW,  # by BatteryLevel
                 2: mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL, 3: mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY}

_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
            | mavlink.MAV_SYS_STATUS_AHRS)


class Telemetry:
    """Mixin of :class:`fc_firmware.mavlink.services.Services`: the messages the FC sends."""

    _home_set = False  # latched: the estimator's origin was set (first GPS fix) or it runs on truth

    def home_set(self) -> bool:
        """Home is set (HOME_POSITION may be sent): latched at the estimator's first GPS fix."""
        if not self._home_set:
            est = self.fw.est
            if est.state.origin_set or est.status.using_truth:
                self._home_set = True
        return self._home_set

    def heartbeat(self):
        fw = self.fw
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if fw.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if fw.mode in (Mode.STABILIZED, Mode.ALTCTL):
            base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        elif fw.mode in (Mode.MANUAL, Mode.ACRO):
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        else:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            if fw.mode != Mode.OFFBOARD:
                base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        lvl = fw.batt.status.level
        if fw.sensor_stale or fw.blind_descent or (fw.armed and lvl >= BatteryLevel.CRITICAL):
            status = mavlink.MAV_STATE_CRITICAL
        elif fw.armed:
            status = mavlink.MAV_STATE_ACTIVE
        else:
            status = mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                                                 px4_custom_mode(fw.mode), status, 3)

    def truth_ned(self) -> tuple | None:
        """The plant's last truth (HIL_STATE_QUATERNION) as (x, y, z m NED from home, qw, qx, qy,
        qz body → NED), or None: none yet, or its frame not a whole unsigned one with a good CRC."""
        m = self.truth
        if m is not None:
            q, lat, lon, alt = m.attitude_quaternion, m.lat, m.lon, m.alt
        else:
            raw = self.truth_raw
            if raw is None:
                return None
            d = raw.data
            f = HIL_STATE_QUATERNION.payload(d, 0, len(d)) if unsigned_whole(d) else None
            if f is None:
                return None
            q, lat, lon, alt = f[1:5], f[8], f[9], f[10]
        lat0, lon0, alt0 = self.home
        x, y = latlon_to_ned(lat * 1e-7, lon * 1e-7, lat0, lon0)
        return x, y, -(alt / 1000.0 - alt0), q[0], q[1], q[2], q[3]

    def _lat_lon(self, x: float, y: float) -> tuple[int, int]:
        """NED (x, y) in m from home → (lat, lon) in degE7."""
        lat, lon = ned_to_latlon(x, y, self.home[0], self.home[1])
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    def build(self, mid: int):
        """The message with id mid as of now (None if this FC does not provide it; a list where
        one id is several messages)."""
        f = self.fields(mid)
        if f is None or not isinstance(f, (tuple, list)):
            return f  # None, or a message object
        if isinstance(f, list):
            return [cls(*args) for cls, args in f]
        return f[0](*f[1])

    def fields(self, mid: int):
        """What :meth:`build` makes, as ``(message class, constructor arguments)`` (a list of those
        where one id is several messages; arrays at full length, char fields as bytes), which the
        streams pack with ``simlink.codec.encode_args`` and no message object; or a message
        object; or None."""
        fw = self.fw
        e = fw.est.status
        ms = (self.t_us // 1000) & 0xFFFFFFFF
        M = mavlink
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            return M.MAVLink_attitude_message, (ms, e.roll, e.pitch, e.yaw, e.p, e.q, e.r)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return M.MAVLink_attitude_quaternion_message, (ms, e.qw, e.qx, e.qy, e.qz, e.p, e.q, e.r)
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return M.MAVLink_local_position_ned_message, (ms, e.x, e.y, e.z, e.vx, e.vy, e.vz)
        if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon = self._lat_lon(e.x, e.y)
            hdg = int(round(math.degrees(e.yaw) % 360.0 * 100)) % 36000
            return M.MAVLink_global_position_int_message, (
                ms, lat, lon, int(round((self.home[2] + e.alt) * 1000)), int(round(e.alt * 1000)),
                _i16(e.vx * 100), _i16(e.vy * 100), _i16(e.vz * 100), hdg)
        if mid == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            g = fw.last_gps
            if g is None or self.t_us - g.time_usec > 1_500_000:  # none yet, or the receiver went silent
                return M.MAVLink_gps_raw_int_message, (self.t_us, M.GPS_FIX_TYPE_NO_GPS, 0, 0, 0, 65535, 65535,
                                                     65535, 65535, 255)
            return M.MAVLink_gps_raw_int_message, (g.time_usec, g.fix_type, g.lat, g.lon, g.alt, g.eph, g.epv,
                                                 g.vel, g.cog, g.satellites_visible)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            q = fw.q_sp
            r = fw.rate_sp
            return M.MAVLink_attitude_target_message, (ms, 0, list(q), r[0], r[1], r[2], max(0.0, min(1.0, fw.collective)))
        if mid == M.MAVLINK_MSG_ID_VFR_HUD:
            gs = math.hypot(e.vx, e.vy)
            return M.MAVLink_vfr_hud_message, (gs, gs, int(round(math.degrees(e.yaw) % 360.0)) % 360,
                                             int(round(max(0.0, min(1.0, fw.collective)) * 100)),
                                             self.home[2] + e.alt, -e.vz)
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            return self._sys_status()
        if mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return M.MAVLink_extended_sys_state_message, (M.MAV_VTOL_STATE_MC, int(fw.landed_state))
        if mid == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            return self._battery_status()
        if mid == M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            m = fw.motor
            pwm = [int(round(1000 + 1000 * max(0.0, min(1.0, u)))) for u in m.tolist()]  # (floats: numpy's are slow)
            return M.MAVLink_servo_output_raw_message, (self.t_us & 0xFFFFFFFF, 0, pwm[0], pwm[1], pwm[2], pwm[3],
                                                      0, 0, 0, 0)
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            if not self.home_set():
                return None  # no home before the first fix (MAVSDK: is_home_position_ok)
            lat0, lon0, alt0 = self.home
            return M.MAVLink_home_position_message, (int(round(lat0 * 1e7)), int(round(lon0 * 1e7)),
                                                   int(round(alt0 * 1000)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                                   0.0, 0.0, 0.0, self.t_us)
        if mid == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            return M.MAVLink_system_time_message, (int(time.time() * 1e6), ms)
        if mid == M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            if self.truth is None and self.truth_raw is not None:
                self.truth = self.truth_raw.decode()
            return self.truth
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat()
        if mid == M.MAVLINK_MSG_ID_DEBUG_VECT:
            rs = fw.rate.status
            vp = fw.alt.status.vz_pid
            return [(M.MAVLink_debug_vect_message, (name, self.t_us, ps.p, ps.i, ps.d))
                    for name, ps in zip(PID_VECT_NAMES, (rs.roll, rs.pitch, rs.yaw, vp))]
        if mid == M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY:
            return M.MAVLink_debug_float_array_message, (self.t_us, FLIGHT_ARRAY_NAME, FLIGHT_ARRAY_ID,
                                                         self.flight_array.values(self.rpm, self.truth_ned()))
        if mid == M.MAVLINK_MSG_ID_RAW_RPM:
            return [(M.MAVLink_raw_rpm_message, (m.index, m.frequency)) for m in self.rpm if m is not None] or None
        if mid == M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            return M.MAVLink_named_value_float_message, (ms, b"MIXSAT", 1.0 if fw.mixer.status.saturated else 0.0)
        if mid == M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
            a = fw.alt.status
            return M.MAVLink_position_target_local_ned_message, (
                ms, M.MAV_FRAME_LOCAL_NED, 0b110111111000, fw.x_sp, fw.y_sp, -a.alt_sp, 0.0, 0.0, -a.climb_sp,
                0.0, 0.0, 0.0, fw.yaw_sp, 0.0)
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return M.MAVLink_autopilot_version_message, (
                CAPABILITIES, (1 << 24) | (15 << 16) | (0 << 8) | 255, 0, 0, 1, [0] * 8, [0] * 8, [0] * 8,
                VENDOR_ID, PRODUCT_ID, (PRODUCT_ID << 16) + self.sysid)
        return None

    def _sys_status(self):
        fw = self.fw
        e = fw.est.status
        b = fw.batt.status
        health = 0
        if not fw.sensor_stale and fw.last_imu_us >= 0:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        if e.attitude_valid:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_AHRS
        if e.alt_valid:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        if e.gps_fix_type >= 3 and e.xy_valid:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_GPS
        if b.valid and b.level < BatteryLevel.CRITICAL:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        if not fw.armed:
            # health means armable: a failing pre-arm check clears the bits it names
            checks = fw.commander.prearm_checks()
            for bits, _ in checks:
                health &= ~bits
            if not checks:
                health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
        errors = sum(ln.stats.rx_bad for ln in self.links) + self.extra_errors + self.plant_errors
        present = enabled = _SENSORS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
        gf = fw.geofence  # the fence bit: present when one exists, enabled if acted on, healthy unless breached
        if gf.exists:
            present |= mavlink.MAV_SYS_STATUS_GEOFENCE
            if gf.enabled:
                enabled |= mavlink.MAV_SYS_STATUS_GEOFENCE
            if gf.breach is None:
                health |= mavlink.MAV_SYS_STATUS_GEOFENCE
        # errors_count1: setpoints, parameter writes and commands refused for their values
        refused = fw.rejected_setpoints + fw.params.rejected + self.refused_values
        unsigned = sum(ln.stats.rx_unsigned for ln in self.links)  # errors_count2
        return mavlink.MAVLink_sys_status_message, (
            present, enabled, health, 0,
            min(65534, int(round(b.voltage_filt * 1000))) if b.valid else 65535,
            _i16(b.current_filt * 100) if b.valid else -1,
            int(round(max(0.0, min(1.0, b.remaining)) * 100)) if b.valid else -1,
            0, min(65535, errors), min(65535, refused), min(65535, unsigned), 0, 0)

    def _battery_status(self):
        fw = self.fw
        b = fw.batt.status
        n = int(fw.batt.params.n_cells)
        if b.valid:
            cell = min(65534, int(round(b.cell_v * 1000)))
            volts = [cell] * min(n, 10) + [65535] * (10 - min(n, 10))
        else:
            volts = [65535] * 10
        charge = _CHARGE_STATE.get(int(b.level), 0)
        tr = int(b.time_remaining_s) if b.time_remaining_s >= 0 else 0
        return mavlink.MAVLink_battery_status_message, (
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, volts,
            _i16(b.current_filt * 100) if b.valid else -1, int(b.mah_used), -1,
            int(round(max(0.0, min(1.0, b.remaining)) * 100)) if b.valid else -1, tr, charge)


def _i16(v: float) -> int:
    if not math.isfinite(v):
        return 0
    return max(-32767, min(32767, int(round(v))))
