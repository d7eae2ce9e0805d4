"""The flight-controller firmware core: one ``tick`` per sensor frame.

Inputs are the MAVLink HIL messages the plant sends (pymavlink message objects, the same in
process and over UDP): HIL_SENSOR drives the loop (its time_usec is the firmware's clock),
HIL_GPS, BATTERY_STATUS and HIL_STATE_QUATERNION (truth, used only with EKF_USE_TRUTH = 1)
are taken by :meth:`Firmware.handle_sim_message`.  The output of a tick is a
HIL_ACTUATOR_CONTROLS message with motors 1..4 in controls[0..3] and the same time_usec.

Task table (simulated time; main loop = the sensor frame rate, 500 Hz by default):
  estimator every tick · battery 10 Hz · commander (modes, arming, land detector, failsafes)
  50 Hz · altitude + position ALT_RATE_HZ (100) · attitude ATT_RATE_HZ (250) · rate every tick
  · mixer every tick.

Failsafes (documented behaviour):
  battery LOW → STATUSTEXT warning; CRITICAL → AUTO.LAND (the pilot may switch away);
  EMERGENCY → AUTO.LAND, no other mode accepted.
  IMU stale (a tick whose HIL_SENSOR carries no IMU fields, or :meth:`tick_stale` called by the
  shell when frames stop for FS_SENS_TO): landed → disarm; in the air → blind descent (all motors
  at FS_SENS_THR·hover collective, no attitude control), disarm after FS_SENS_DISARM s or when
  landed; if IMU data returns in the air → AUTO.LAND.
  OFFBOARD setpoints lost (:meth:`offboard_lost`, timed by the shell on the wall clock) →
  AUTO.LOITER for COM_OBL_HOLD s, then AUTO.LAND.
  Sensor failures in flight (a real sensor is never noise-free, so an output that does not
  change at all has failed): gyro unchanged for FS_GYRO_STUCK_T → the IMU counts as stale (the
  failsafe above); baro unchanged for FS_BARO_STUCK_T → baro ignored, GPS altitude in its
  place (the accelerometer alone without GPS), AUTO.LAND; GPS samples stop → position hold is dropped (level attitude,
  altitude still held), said by STATUSTEXT.
"""
from __future__ import annotations

import math
import os
from collections import deque

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from fc_firmware import commander  # noqa: E402
from fc_firmware import estimator as est_mod  # noqa: E402
from fc_firmware.battery_monitor import PARAMS as BAT_PARAMS  # noqa: E402
from fc_firmware.battery_monitor import BatteryLevel, BatteryMonitor  # noqa: E402
from fc_firmware.commander import ArmContext, LandDetector, mode_denied, prearm_failures  # noqa: E402
from fc_firmware.control import altitude as alt_mod  # noqa: E402
from fc_firmware.control import attitude as att_mod  # noqa: E402
from fc_firmware.control import mixer as mix_mod  # noqa: E402
from fc_firmware.control import position as pos_mod  # noqa: E402
from fc_firmware.control import rate as rate_mod  # noqa: E402
from fc_firmware.control.quat import from_euler  # noqa: E402
from fc_firmware.modes import MODE_NAMES, Mode  # noqa: E402
from fc_firmware.params import ParamDef, ParamRegistry  # noqa: E402
from fc_firmware.scheduler import Scheduler  # noqa: E402

SYS_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("SYS_LOOP_HZ", 500, 250, 1000, "Hz", "Main loop (sensor frame) rate", "int"),
    ParamDef("MAN_RATE_MAX", 220.0, 10.0, 1000.0, "deg/s", "Full-stick body rate in MANUAL/ACRO"),
    ParamDef("MAN_TILT_MAX", 35.0, 5.0, 70.0, "deg", "Full-stick tilt in STABILIZED/ALTCTL"),
    ParamDef("MAN_YAW_MAX", 150.0, 10.0, 400.0, "deg/s", "Full-stick yaw rate"),
)

SEV_EMERGENCY, SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 0, 2, 4, 5, 6
LANDED_UNDEFINED, LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = range(5)
_IMU_BITS = 0x3F
_MAG_BITS = 0x1C0
_BARO_BITS = 0x200 | 0x800

# vertical setpoint kinds
V_ALT, V_VZ, V_THRUST = 0, 1, 2
# horizontal / attitude setpoint kinds
H_LEVEL, H_POS, H_ANGLES, H_RATES, H_ATTITUDE = 0, 1, 2, 3, 4

ALL_PARAMS: tuple[ParamDef, ...] = (SYS_PARAMS + rate_mod.PARAMS + att_mod.PARAMS + alt_mod.PARAMS
                                    + pos_mod.PARAMS + mix_mod.PARAMS + est_mod.PARAMS + BAT_PARAMS
                                    + commander.PARAMS)


def make_registry() -> ParamRegistry:
    """A registry holding every firmware parameter at its default."""
    return ParamRegistry(ALL_PARAMS)


class Firmware:
    """See the module docstring.  ``tick(hil_sensor) -> HIL_ACTUATOR_CONTROLS``."""

    def __init__(self, registry: ParamRegistry | None = None, timer=None) -> None:
        reg = registry if registry is not None else make_registry()
        self.params = reg
        self.est = est_mod.Estimator()
        self.rate = rate_mod.RateController()
        self.att = att_mod.AttitudeController()
        self.alt = alt_mod.AltitudeController()
        self.pos = pos_mod.PositionController()
        self.mixer = mix_mod.Mixer()
        self.batt = BatteryMonitor()
        self.land = LandDetector()
        self.messages: deque[tuple[int, str]] = deque(maxlen=64)
        self.events: deque[tuple[int, str]] = deque(maxlen=256)  # (time_us, text) for recorders
        # state
        self.time_us = 0
        self.last_tick_us = -1
        self.last_imu_us = -1
        self.armed = False
        self.mode = Mode.MANUAL
        self.motor = [0.0, 0.0, 0.0, 0.0]
        self.torque = [0.0, 0.0, 0.0]
        self.collective = 0.0
        self.last_output: mavlink.MAVLink_hil_actuator_controls_message | None = None
        self.ticks = 0
        self.sensor_stale = False
        self.blind_descent = False
        self.blind_t = 0.0
        self.bad_inputs = 0
        self.rejected_setpoints = 0
        self.bat_v = 0.0
        self.bat_i = 0.0
        self.bat_present = False
        self.bat_new = False
        self.bat_level_reported = BatteryLevel.OK
        self.gps = None
        self.last_gps = None  # the last HIL_GPS as it came (GPS_RAW_INT to the ground)
        self.truth = None
        self.home_set = False
        self.takeoff_alt = 0.0
        self.offboard_hold_t = -1.0
        self.t_armed_landed = 0.0
        self.land_seen_airborne = False
        self.gyro_failed = False
        self._gyro_same_t = 0.0
        self._last_gyro = (0.0, 0.0, 0.0)
        self.baro_failed = False
        self._baro_last = float("nan")
        self._baro_changed_t = 0.0
        self._xy_was_valid = False
        self._gps_alt = 0.0  # m AMSL, the last 3-D fix's altitude (stands in for a failed baro)
        self._gps_alt_new = False
        # setpoints
        self.v_kind = V_THRUST
        self.h_kind = H_LEVEL
        self.z_sp = 0.0
        self.vz_sp = 0.0
        self.thrust_sp = 0.0
        self.x_sp = 0.0
        self.y_sp = 0.0
        self.yaw_sp = 0.0
        self.roll_sp = 0.0
        self.pitch_sp = 0.0
        self.rate_sp = [0.0, 0.0, 0.0]
        self.q_sp = (1.0, 0.0, 0.0, 0.0)
        self.q_att_sp = (1.0, 0.0, 0.0, 0.0)
        self.ob_q = None  # offboard attitude (w, x, y, z) or None
        self.ob_rates = None  # offboard body rates (rad/s) or None
        self.ob_thrust = None  # offboard collective or None (altitude hold)
        self.ob_z = None
        self.ob_vz = None
        self.ob_xy = None
        self.ob_have_sp = False
        self.sticks = [0.0, 0.0, 0.0, 0.0]  # roll, pitch, throttle 0..1, yaw  (normalised)
        self.have_sticks = False
        self.landed_state = LANDED_ON_GROUND
        # parameters → blocks
        reg.subscribe(lambda r: self.rate.set_params(rate_mod.RateParams.from_registry(r)),
                      [d.name for d in rate_mod.PARAMS])
        reg.subscribe(lambda r: self.att.set_params(att_mod.AttitudeParams.from_registry(r)),
                      [d.name for d in att_mod.PARAMS] + ["RATE_MAX_RP", "RATE_MAX_Y"])
        reg.subscribe(lambda r: self.alt.set_params(alt_mod.AltitudeParams.from_registry(r)),
                      [d.name for d in alt_mod.PARAMS])
        reg.subscribe(lambda r: self.pos.set_params(pos_mod.PositionParams.from_registry(r)),
                      [d.name for d in pos_mod.PARAMS])
        reg.subscribe(lambda r: self.mixer.set_params(mix_mod.MixerParams.from_registry(r)),
                      [d.name for d in mix_mod.PARAMS])
        self.est.bind(reg)
        self.batt.bind(reg)
        reg.subscribe(self._on_sys_params)
        self.sched = Scheduler(timer)
        s = self.sched
        s.add("estimator", self._task_estimator)
        s.add("battery", self._task_battery, 10.0)
        s.add("commander", self._task_commander, 50.0)
        self._t_alt = s.add("altitude", self._task_outer, reg["ALT_RATE_HZ"])
        self._t_att = s.add("attitude", self._task_attitude, reg["ATT_RATE_HZ"])
        s.add("rate", self._task_rate)
        s.add("mixer", self._task_mixer)
        self._sensor = None

    def reboot(self) -> None:
        """Start again from power-on with the same parameters (the shell calls this when the
        simulated world restarts): every block, estimate and state is new."""
        reg = self.params
        reg.unsubscribe_all()
        self.__init__(reg, timer=self.sched.timer)

    def _on_sys_params(self, reg: ParamRegistry) -> None:
        p = reg
        self.land.lnd_time = p["LND_TIME"]
        self.land.vz_max = p["LND_VZ_MAX"]
        self.man_rate = math.radians(p["MAN_RATE_MAX"])
        self.man_tilt = math.radians(p["MAN_TILT_MAX"])
        self.man_yaw = math.radians(p["MAN_YAW_MAX"])
        if hasattr(self, "sched"):
            self._t_alt.set_rate(p["ALT_RATE_HZ"])
            self._t_att.set_rate(p["ATT_RATE_HZ"])

    # ------------------------------------------------------------------ messages out
    def say(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (the shell sends it) and an event (recorders log it)."""
        self.messages.append((severity, text))
        self.events.append((self.time_us, text))

    # ------------------------------------------------------------------ inputs from the plant
    def handle_sim_message(self, msg) -> None:
        """HIL_GPS, BATTERY_STATUS or HIL_STATE_QUATERNION from the plant."""
        t = msg.get_type()
        if t == "HIL_GPS":
            self.gps = self.last_gps = msg
        elif t == "BATTERY_STATUS":
            cells = [v for v in msg.voltages if v != 65535]
            v = sum(cells) / 1000.0 if cells else float("nan")
            i = msg.current_battery / 100.0 if msg.current_battery >= 0 else 0.0
            self.bat_v, self.bat_i = v, i
            self.bat_present = bool(cells)
            self.bat_new = True
        elif t == "HIL_STATE_QUATERNION":
            self.truth = msg

    # ------------------------------------------------------------------ the loop
    def tick(self, sensor) -> mavlink.MAVLink_hil_actuator_controls_message:
        """One main-loop iteration on a HIL_SENSOR frame; returns HIL_ACTUATOR_CONTROLS.

        A repeated time_usec (a re-sent frame) does not tick again: the last output is returned.
        """
        t = int(sensor.time_usec)
        if t == self.last_tick_us and self.last_output is not None:
            return self.last_output
        if self.last_tick_us >= 0 and t < self.last_tick_us:
            self.bad_inputs += 1  # time going backwards: ignore the frame
            return self.last_output
        dt = (t - self.last_tick_us) * 1e-6 if self.last_tick_us >= 0 else 1.0 / self.params["SYS_LOOP_HZ"]
        self.last_tick_us = t
        self.time_us = t
        self._sensor = sensor
        imu_ok = bool(int(sensor.fields_updated) & _IMU_BITS)
        if imu_ok:
            fin = math.isfinite
            if not (fin(sensor.xacc) and fin(sensor.yacc) and fin(sensor.zacc) and fin(sensor.xgyro)
                    and fin(sensor.ygyro) and fin(sensor.zgyro)):
                imu_ok = False
                self.bad_inputs += 1
        if imu_ok and self.armed and not self.land.status.landed:
            g = (sensor.xgyro, sensor.ygyro, sensor.zgyro)
            if g == self._last_gyro:
                self._gyro_same_t += dt
                if self._gyro_same_t >= self.params["FS_GYRO_STUCK_T"]:
                    imu_ok = False
                    if not self.gyro_failed:
                        self.gyro_failed = True
                        self.say(SEV_CRITICAL, "Gyro output stuck: IMU failed")
            else:
                self._gyro_same_t = 0.0
                self.gyro_failed = False
            self._last_gyro = g
        if imu_ok:
            self.last_imu_us = t
        self._update_stale(dt)
        self.ticks += 1
        self.sched.run(t, dt)
        return self._output(t)

    def tick_stale(self, time_usec: int) -> mavlink.MAVLink_hil_actuator_controls_message:
        """Run the loop without a sensor frame (the shell calls this when frames stop)."""
        t = int(time_usec)
        dt = (t - self.last_tick_us) * 1e-6 if self.last_tick_us >= 0 else 0.002
        if dt <= 0:
            return self.last_output or self._output(t)
        self.last_tick_us = t
        self.time_us = t
        self._sensor = None
        self._update_stale(dt)
        self.sched.run(t, dt)
        return self._output(t)

    def _output(self, t: int):
        m = self.motor
        controls = [m[0], m[1], m[2], m[3]] + [0.0] * 12
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.last_output = mavlink.MAVLink_hil_actuator_controls_message(t, controls, base, 1)
        return self.last_output

    def sim_link_lost(self, quiet_s: float) -> None:
        """Lockstep: the shell saw no sensor frame for quiet_s wall seconds while the clock ran.
        Simulated time stands still, so the IMU is declared stale now and the IMU failsafe is
        entered (disarm on the ground, blind descent in the air); frames coming back in the air
        bring AUTO.LAND, as for any IMU loss."""
        if self.sensor_stale:
            return
        self.last_imu_us = -1
        self._imu_lost(f"Sensor data stale: no frame from the simulator for {quiet_s:.1f} s")

    def _imu_lost(self, why: str) -> None:
        """The IMU failsafe: disarm on the ground, blind descent in the air."""
        self.sensor_stale = True
        self.say(SEV_CRITICAL, why)
        if self.armed:
            if self.land.status.landed:
                self._disarm_now("IMU lost on the ground")
            else:
                self.blind_descent = True
                self.blind_t = 0.0
                self.say(SEV_CRITICAL, "Failsafe: blind descent")

    def _update_stale(self, dt: float) -> None:
        age = (self.time_us - self.last_imu_us) * 1e-6 if self.last_imu_us >= 0 else 1e9
        stale = age > self.params["FS_SENS_TO"]
        if stale and not self.sensor_stale:
            self._imu_lost("Sensor data stale: IMU time-out")
        elif not stale and self.sensor_stale:
            self.sensor_stale = False
            self.say(SEV_NOTICE, "Sensor data back")
            if self.blind_descent:
                self.blind_descent = False
                if self.armed:
                    self._set_mode(Mode.AUTO_LAND, "sensor recovery")
        if self.blind_descent:
            self.blind_t += dt
            if self.blind_t >= self.params["FS_SENS_DISARM"]:
                self.blind_descent = False
                self._disarm_now("no IMU data")

    # ------------------------------------------------------------------ tasks
    def _task_estimator(self, dt: float) -> None:
        s = self._sensor
        e = self.est
        if self.truth is not None and e.params.use_truth:
            tr = self.truth
            q = tr.attitude_quaternion
            if e.status.origin_lat_deg == 0.0 and not self.home_set:
                self._truth_home = (tr.lat, tr.lon, tr.alt)
                self.home_set = True
            lat0, lon0, alt0 = self._truth_home
            x = (tr.lat - lat0) * 1e-7 * math.pi / 180.0 * 6378137.0
            y = (tr.lon - lon0) * 1e-7 * math.pi / 180.0 * 6378137.0 * math.cos(math.radians(lat0 * 1e-7))
            e.set_truth(q, tr.rollspeed, tr.pitchspeed, tr.yawspeed, x, y, -(tr.alt - alt0) / 1000.0,
                        tr.vx / 100.0, tr.vy / 100.0, tr.vz / 100.0)
        if self.gps is not None:
            g = self.gps
            self.gps = None
            e.update_gps(g.lat * 1e-7, g.lon * 1e-7, g.alt / 1000.0, g.vn / 100.0, g.ve / 100.0,
                         g.vd / 100.0, g.fix_type)
            if g.fix_type >= 3:
                self._gps_alt, self._gps_alt_new = g.alt / 1000.0, True
        if s is None or self.sensor_stale:
            return
        fu = int(s.fields_updated)
        if not fu & _IMU_BITS:
            return
        baro_new = bool(fu & _BARO_BITS)
        baro_alt = s.pressure_alt
        if baro_new:
            baro_new = self._check_baro(baro_alt)
        if self.baro_failed:
            # no baro: each new GPS fix stands in for it (its altitude on the baro's home datum)
            baro_new = self._gps_alt_new
            if baro_new:
                st = e.status
                baro_alt = self._gps_alt - st.origin_alt_m + st.home_baro_alt_m
            self._gps_alt_new = False
        e.update(dt, s.xgyro, s.ygyro, s.zgyro, s.xacc, s.yacc, s.zacc, s.xmag, s.ymag, s.zmag,
                 baro_alt, bool(fu & _MAG_BITS), baro_new)
        xy = e.status.xy_valid
        if xy != self._xy_was_valid:
            self._xy_was_valid = xy
            if not xy and self.armed:
                self.say(SEV_CRITICAL, "GPS lost: position hold off, altitude held")
            elif xy and self.armed:
                self.say(SEV_NOTICE, "GPS back: position hold on")
                self.x_sp, self.y_sp = self._stop_point(e.status)

    def _check_baro(self, alt: float) -> bool:
        """False (sample not used) once the baro output has not changed for FS_BARO_STUCK_T in flight."""
        t = self.time_us * 1e-6
        if alt != self._baro_last:
            self._baro_last = alt
            self._baro_changed_t = t
            if self.baro_failed:
                self.baro_failed = False
                self.say(SEV_NOTICE, "Baro output changing again")
            return True
        if self.armed and not self.land.status.landed and t - self._baro_changed_t >= self.params["FS_BARO_STUCK_T"]:
            if not self.baro_failed:
                self.baro_failed = True
                self.say(SEV_CRITICAL, "Baro output frozen: GPS altitude instead, landing")
                if self.mode != Mode.AUTO_LAND:
                    self._set_mode(Mode.AUTO_LAND, "baro failure")
            return False
        return not self.baro_failed

    def _task_battery(self, dt: float) -> None:
        if not self.bat_new:
            return
        self.bat_new = False
        st = self.batt.update(dt, self.bat_v, self.bat_i)
        lvl = st.level
        if lvl != self.bat_level_reported:
            prev = self.bat_level_reported
            self.bat_level_reported = lvl
            if lvl > prev:
                self._battery_failsafe(lvl)
            else:
                self.say(SEV_INFO, f"Battery level {lvl.name}")

    def _battery_failsafe(self, lvl: BatteryLevel) -> None:
        pct = self.batt.status.remaining * 100.0
        if lvl == BatteryLevel.LOW:
            self.say(SEV_WARNING, f"Low battery: {pct:.0f}% remaining")
        elif lvl == BatteryLevel.CRITICAL:
            self.say(SEV_CRITICAL, f"Critical battery: {pct:.0f}%, landing")
            if self.armed and not self.land.status.landed and self.mode != Mode.AUTO_LAND:
                self._set_mode(Mode.AUTO_LAND, "battery critical")
        elif lvl == BatteryLevel.EMERGENCY:
            self.say(SEV_EMERGENCY, f"Emergency battery: {pct:.0f}%, landing now")
            if self.armed and self.mode != Mode.AUTO_LAND:
                self._set_mode(Mode.AUTO_LAND, "battery emergency")

    def _task_commander(self, dt: float) -> None:
        e = self.est.status
        a = self.alt.params
        rmax = max(abs(e.p), abs(e.q), abs(e.r))
        was_landed = self.land.status.landed
        landed = self.land.update(dt, self.armed, self.collective, a.thr_min, a.thr_hover, e.vz, rmax,
                                  e.alt, e.vz < -0.3)
        if self.armed:
            if landed and not was_landed:
                self.say(SEV_INFO, "Landing detected")
            if not landed and was_landed:
                self.say(SEV_INFO, "Takeoff detected")
            p = self.params
            if landed:
                self.t_armed_landed += dt
                lim = p["COM_DISARM_LAND"] if self.land_seen_airborne else p["COM_DISARM_PRFL"]
                if lim > 0 and self.t_armed_landed >= lim and self.mode != Mode.AUTO_TAKEOFF:
                    self._disarm_now("auto disarm: landed" if self.land_seen_airborne else "auto disarm: no takeoff")
            else:
                self.t_armed_landed = 0.0
                self.land_seen_airborne = True
        # landed state for EXTENDED_SYS_STATE
        if not self.armed or landed:
            self.landed_state = LANDED_ON_GROUND if self.mode != Mode.AUTO_TAKEOFF or not self.armed else LANDED_TAKEOFF
        elif self.mode == Mode.AUTO_TAKEOFF:
            self.landed_state = LANDED_TAKEOFF
        elif self.mode == Mode.AUTO_LAND:
            self.landed_state = LANDED_LANDING
        else:
            self.landed_state = LANDED_IN_AIR
        # OFFBOARD-loss hold timer
        if self.offboard_hold_t >= 0.0:
            if self.mode != Mode.AUTO_LOITER:
                self.offboard_hold_t = -1.0
            else:
                self.offboard_hold_t += dt
                if self.offboard_hold_t >= self.params["COM_OBL_HOLD"]:
                    self.offboard_hold_t = -1.0
                    self._set_mode(Mode.AUTO_LAND, "offboard lost")
        self._mode_setpoints(dt)

    def _mode_setpoints(self, dt: float) -> None:
        """Turn the mode and its inputs into the setpoint kinds the controllers follow."""
        e = self.est.status
        m = self.mode
        sx, sy, thr, syaw = self.sticks
        if m in (Mode.MANUAL, Mode.ACRO):
            self.h_kind = H_RATES
            self.rate_sp[0] = sx * self.man_rate
            self.rate_sp[1] = sy * self.man_rate
            self.rate_sp[2] = syaw * self.man_yaw
            self.v_kind = V_THRUST
            self.thrust_sp = self._throttle_curve(thr)
        elif m in (Mode.STABILIZED, Mode.ALTCTL):
            self.h_kind = H_ANGLES
            self.roll_sp = sx * self.man_tilt
            self.pitch_sp = sy * self.man_tilt
            self.yaw_sp = self._wrap(self.yaw_sp + syaw * self.man_yaw * dt)
            if m == Mode.STABILIZED:
                self.v_kind = V_THRUST
                self.thrust_sp = self._throttle_curve(thr)
            else:
                st = (thr - 0.5) * 2.0
                if abs(st) < 0.1:
                    if self.v_kind != V_ALT:
                        self.z_sp = e.z
                    self.v_kind = V_ALT
                else:
                    self.v_kind = V_VZ
                    self.vz_sp = -st * (self.alt.params.vel_up if st > 0 else self.alt.params.vel_dn)
        elif m == Mode.AUTO_TAKEOFF:
            self.h_kind = H_POS
            self.v_kind = V_ALT
            self.z_sp = -self.takeoff_alt
            if e.alt >= self.takeoff_alt - 0.3 or e.alt >= 0.98 * self.takeoff_alt:
                self._set_mode(Mode.AUTO_LOITER, "takeoff complete")
        elif m == Mode.AUTO_LOITER:
            self.h_kind = H_POS
            self.v_kind = V_ALT
        elif m == Mode.AUTO_LAND:
            self.h_kind = H_POS
            self.v_kind = V_VZ
            fast = e.alt > self.params["LND_ALT_SLOW"]
            self.vz_sp = self.alt.params.vel_dn if fast else self.params["LND_SPEED"]
        elif m == Mode.OFFBOARD:
            if self.ob_q is not None:
                self.h_kind = H_ATTITUDE
                self.q_att_sp = self.ob_q
            elif self.ob_rates is not None:
                self.h_kind = H_RATES
                self.rate_sp[0], self.rate_sp[1], self.rate_sp[2] = self.ob_rates
            elif self.ob_xy is not None:
                self.h_kind = H_POS
                self.x_sp, self.y_sp = self.ob_xy
            else:
                self.h_kind = H_POS
            if self.ob_thrust is not None:
                self.v_kind = V_THRUST
                self.thrust_sp = self.ob_thrust
            elif self.ob_vz is not None:
                self.v_kind = V_VZ
                self.vz_sp = self.ob_vz
            else:
                self.v_kind = V_ALT
                if self.ob_z is not None:
                    self.z_sp = self.ob_z

    def _throttle_curve(self, thr: float) -> float:
        """Stick 0..1 → collective, stick centre = hover (PX4's MPC_THR_CURVE default)."""
        h = self.alt.params.thr_hover
        if thr <= 0.5:
            return 2.0 * thr * h
        return h + (thr - 0.5) * 2.0 * (self.alt.params.thr_max - h)

    @staticmethod
    def _wrap(a: float) -> float:
        return (a + math.pi) % (2.0 * math.pi) - math.pi

    def _task_outer(self, dt: float) -> None:
        e = self.est.status
        # horizontal
        if self.h_kind == H_POS:
            if e.xy_valid:
                r, p = self.pos.update(self.x_sp, self.y_sp, e.x, e.y, e.vx, e.vy, e.yaw, dt)
            else:
                r = p = 0.0
            self.q_sp = from_euler(r, p, self.yaw_sp)
        elif self.h_kind == H_ANGLES:
            self.q_sp = from_euler(self.roll_sp, self.pitch_sp, self.yaw_sp)
        elif self.h_kind == H_ATTITUDE:
            self.q_sp = self.q_att_sp
        # vertical
        tilt_cos = 1.0 - 2.0 * (e.qx * e.qx + e.qy * e.qy)
        sat = self.mixer.status
        if self.v_kind == V_ALT:
            self.collective = self.alt.update(self.z_sp, e.z, e.vz, dt, tilt_cos, sat)
        elif self.v_kind == V_VZ:
            self.collective = self.alt.update_vz(self.vz_sp, e.vz, dt, tilt_cos, sat)
        else:
            self.collective = self.thrust_sp

    def _task_attitude(self, dt: float) -> None:
        if self.h_kind == H_RATES:
            return
        e = self.est.status
        rp, rq, rr = self.att.update(self.q_sp, (e.qw, e.qx, e.qy, e.qz))
        self.rate_sp[0], self.rate_sp[1], self.rate_sp[2] = rp, rq, rr

    def _task_rate(self, dt: float) -> None:
        e = self.est.status
        sp = self.rate_sp
        tq = self.rate.update(sp[0], sp[1], sp[2], e.p, e.q, e.r, dt, self.mixer.status)
        self.torque[0], self.torque[1], self.torque[2] = tq

    def _task_mixer(self, dt: float) -> None:
        m = self.motor
        if not self.armed:
            m[0] = m[1] = m[2] = m[3] = 0.0
            self.mixer.update(0.0, 0.0, 0.0, 0.0, armed=False)
            return
        if self.blind_descent:
            u = self.mixer.thrust_to_command(self.params["FS_SENS_THR"] * self.alt.params.thr_hover)
            m[0] = m[1] = m[2] = m[3] = u
            return
        ts = self.batt.status.thrust_scale
        if self.land.status.landed and self.collective <= self.mixer.t_idle:
            tq = (0.0, 0.0, 0.0)  # no torque at idle on the ground
        else:
            tq = self.torque
        out = self.mixer.update(tq[0], tq[1], tq[2], self.collective, True, ts)
        m[0], m[1], m[2], m[3] = out

    # ------------------------------------------------------------------ commands (from the shell)
    def prearm_failures(self) -> list[str]:
        """Why arming would be refused now (empty: ready); see fc_firmware.commander."""
        b = self.batt.status
        e = self.est.status
        ctx = ArmContext(battery_v=b.voltage_filt, battery_present=b.valid,
                         n_cells=self.batt.params.n_cells, arm_cell_v=self.batt.params.arm_v,
                         battery_level=int(b.level), att_converged=e.attitude_converged,
                         alt_converged=e.alt_converged, imu_fresh=not self.sensor_stale and self.last_imu_us >= 0,
                         mode=self.mode, throttle=self.sticks[2] if self.have_sticks else 0.0)
        return prearm_failures(ctx)

    def arm(self, force: bool = False) -> tuple[bool, str]:
        """ARM: returns (accepted, reason)."""
        if self.armed:
            return True, "already armed"
        fails = self.prearm_failures()
        if fails and not force:
            reason = "Preflight Fail: " + fails[0]
            self.say(SEV_CRITICAL, reason)
            return False, reason
        self.armed = True
        self.land_seen_airborne = False
        self.t_armed_landed = 0.0
        self.land.reset(True)
        self._reset_controllers()
        self.z_sp = self.est.status.z
        self.x_sp, self.y_sp = self.est.status.x, self.est.status.y
        self.yaw_sp = self.est.status.yaw
        self.say(SEV_INFO, "Armed" + (" (forced)" if fails else "") + f" in {MODE_NAMES[self.mode]}")
        return True, "armed"

    def disarm(self, force: bool = False) -> tuple[bool, str]:
        if not self.armed:
            return True, "already disarmed"
        if not self.land.status.landed and not force:
            reason = "Disarming denied: not landed"
            self.say(SEV_CRITICAL, reason)
            return False, reason
        self._disarm_now("command" + (" (forced)" if force else ""))
        return True, "disarmed"

    def _disarm_now(self, why: str) -> None:
        self.armed = False
        self.blind_descent = False
        self.offboard_hold_t = -1.0
        self.motor[0] = self.motor[1] = self.motor[2] = self.motor[3] = 0.0
        self.say(SEV_INFO, f"Disarmed: {why}")
        if self.mode in (Mode.AUTO_LAND, Mode.AUTO_TAKEOFF):
            self.mode = Mode.AUTO_LOITER

    def _reset_controllers(self) -> None:
        self.rate.reset()
        self.att.reset()
        self.alt.reset()
        self.pos.reset()

    def set_mode(self, mode: Mode) -> tuple[bool, str]:
        """A mode request from a GCS: (accepted, reason)."""
        if mode == self.mode:
            return True, "mode unchanged"
        e = self.est.status
        why = mode_denied(mode, alt_ok=e.alt_valid, have_offboard_sp=self.ob_have_sp, armed=self.armed,
                          landed=self.land.status.landed,
                          battery_emergency=self.batt.status.level >= BatteryLevel.EMERGENCY and self.armed)
        if why is not None:
            reason = f"Mode {MODE_NAMES[mode]} denied: {why}"
            self.say(SEV_WARNING, reason)
            return False, reason
        if mode == Mode.AUTO_TAKEOFF:
            return self.takeoff(None)
        self._set_mode(mode, "command")
        return True, "ok"

    def _set_mode(self, mode: Mode, why: str) -> None:
        e = self.est.status
        prev = self.mode
        self.mode = mode
        # bumpless: hold where we are
        if mode in (Mode.AUTO_LOITER, Mode.AUTO_LAND, Mode.ALTCTL, Mode.OFFBOARD) and prev != mode:
            if mode != Mode.OFFBOARD or self.ob_z is None:
                self.z_sp = min(e.z, 0.0) if mode != Mode.AUTO_LAND else e.z
            if prev != Mode.AUTO_TAKEOFF or mode != Mode.AUTO_LOITER:
                self.x_sp, self.y_sp = self._stop_point(e)
            self.yaw_sp = e.yaw
        if mode == Mode.AUTO_LOITER and prev == Mode.AUTO_TAKEOFF:
            self.z_sp = -self.takeoff_alt
        if mode in (Mode.STABILIZED, Mode.ALTCTL):
            self.yaw_sp = e.yaw
        if mode == Mode.OFFBOARD:
            self.offboard_hold_t = -1.0
        self.say(SEV_INFO, f"Mode {MODE_NAMES[mode]} ({why})")

    @staticmethod
    def _stop_point(e, a_brake: float = 2.5, d_max: float = 10.0) -> tuple[float, float]:
        """Where the vehicle stops braking at a_brake (m/s²) from its velocity: the hold point, so
        entering a position-hold mode while moving does not snap back to where the switch came."""
        v = math.hypot(e.vx, e.vy)
        d = min(v * v / (2.0 * a_brake), d_max)
        if v < 1e-3:
            return e.x, e.y
        return e.x + e.vx / v * d, e.y + e.vy / v * d

    def takeoff(self, alt_m: float | None) -> tuple[bool, str]:
        """NAV_TAKEOFF to alt_m above home (None/NaN: MIS_TAKEOFF_ALT); disarmed, it selects
        AUTO.TAKEOFF and the climb starts on arming."""
        if alt_m is None or (isinstance(alt_m, float) and math.isnan(alt_m)):
            alt_m = self.params["MIS_TAKEOFF_ALT"]
        d = self.params.definition("MIS_TAKEOFF_ALT")
        if not (math.isfinite(alt_m) and d.min <= alt_m <= d.max):
            self.rejected_setpoints += 1
            reason = f"Takeoff denied: altitude {alt_m:g} m outside {d.min:g}..{d.max:g} m"
            self.say(SEV_WARNING, reason)
            return False, reason
        if not self.armed:
            # as PX4: a takeoff commanded on the ground selects AUTO.TAKEOFF, and the climb starts
            # when the vehicle is armed (QGroundControl sends NAV_TAKEOFF, then ARM)
            fails = self.prearm_failures()
            if fails:
                reason = "Takeoff denied: " + fails[0]
                self.say(SEV_WARNING, reason)
                return False, reason
        why = mode_denied(Mode.AUTO_TAKEOFF, alt_ok=self.est.status.alt_valid, have_offboard_sp=False,
                          armed=True, landed=True, via_command=True,
                          battery_emergency=self.batt.status.level >= BatteryLevel.CRITICAL)
        if why is not None:
            reason = f"Takeoff denied: {why}"
            self.say(SEV_WARNING, reason)
            return False, reason
        self.takeoff_alt = float(alt_m)
        e = self.est.status
        self.x_sp, self.y_sp, self.yaw_sp = e.x, e.y, e.yaw
        self.alt.reset()
        self._set_mode(Mode.AUTO_TAKEOFF, f"takeoff to {alt_m:.1f} m")
        return True, "ok"

    def land_now(self) -> tuple[bool, str]:
        """NAV_LAND: AUTO.LAND here."""
        if not self.armed:
            return False, "Land denied: not armed"
        return self.set_mode(Mode.AUTO_LAND)

    # ------------------------------------------------------------------ setpoints (from the shell)
    def set_attitude_target(self, type_mask: int, q, body_rates, thrust: float) -> bool:
        """SET_ATTITUDE_TARGET: returns False (counted) if rejected.

        type_mask bits: 1/2/4 ignore roll/pitch/yaw rate, 64 ignore thrust, 128 ignore attitude.
        With attitude ignored the body rates are followed; the thrust field is the collective in
        the mixer's thrust space (hover ≈ ALT_THR_HOVER); thrust ignored → altitude hold.
        """
        use_q = not type_mask & 128
        use_rates = (type_mask & 7) != 7
        use_thrust = not type_mask & 64
        ok = True
        qv = None
        if use_q:
            qv = tuple(float(v) for v in q)
            n = math.sqrt(sum(v * v for v in qv)) if all(math.isfinite(v) for v in qv) else float("nan")
            if not (abs(n - 1.0) < 0.05):
                ok = False
            else:
                qv = tuple(v / n for v in qv)
        rates = None
        if use_rates:
            rates = tuple(0.0 if type_mask & (1 << i) else float(body_rates[i]) for i in range(3))
            lim = 4.0 * math.pi
            if not all(math.isfinite(v) and abs(v) <= lim for v in rates):
                ok = False
        if use_thrust and not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            ok = False
        if not ok:
            self.rejected_setpoints += 1
            return False
        if use_q:
            self.ob_q = qv
            self.ob_rates = None
        elif use_rates:
            self.ob_q = None
            self.ob_rates = rates
        self.ob_thrust = float(thrust) if use_thrust else None
        if not use_thrust:
            self.ob_vz = None
        self.ob_have_sp = True
        return True

    def set_position_target(self, type_mask: int, x: float, y: float, z: float, vx: float, vy: float,
                            vz: float) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED frame): z or vz (and x, y) are followed.

        type_mask bits (POSITION_TARGET_TYPEMASK): 1 x, 2 y, 4 z, 8 vx, 16 vy, 32 vz ignored.
        z and x, y in m NED from home; vz m/s NED.
        """
        use_z = not type_mask & 4
        use_vz = not type_mask & 32
        use_xy = not type_mask & 3
        vals = []
        if use_z:
            vals.append(z)
        if use_vz:
            vals.append(vz)
        if use_xy:
            vals += [x, y]
        if not vals or not all(math.isfinite(v) for v in vals) or (use_z and not -1000.0 <= z <= 0.5) \
                or (use_vz and abs(vz) > 20.0) or (use_xy and (abs(x) > 1e5 or abs(y) > 1e5)):
            self.rejected_setpoints += 1
            return False
        if use_z:
            self.ob_z = float(z)
            self.ob_vz = None
        elif use_vz:
            self.ob_vz = float(vz)
        if use_xy:
            self.ob_xy = (float(x), float(y))
        self.ob_thrust = None
        if use_xy:
            self.ob_q = None
            self.ob_rates = None
        self.ob_have_sp = True
        return True

    def manual_control(self, x: float, y: float, z: float, r: float) -> bool:
        """MANUAL_CONTROL sticks: x pitch (forward +), y roll, r yaw in −1000..1000, z throttle
        0..1000.  Out-of-range values are rejected (counted)."""
        vals = (x, y, z, r)
        if not all(math.isfinite(v) for v in vals) or not (abs(x) <= 1000 and abs(y) <= 1000 and abs(r) <= 1000
                                                           and 0 <= z <= 1000):
            self.rejected_setpoints += 1
            return False
        # forward stick = nose down = negative pitch
        self.sticks[0] = y / 1000.0
        self.sticks[1] = -x / 1000.0
        self.sticks[2] = z / 1000.0
        self.sticks[3] = r / 1000.0
        self.have_sticks = True
        return True

    def offboard_lost(self) -> None:
        """The shell saw OFFBOARD setpoints stop (wall clock): hold, then land."""
        self.ob_have_sp = False
        if self.mode == Mode.OFFBOARD:
            self.say(SEV_CRITICAL, "Offboard setpoints lost: holding")
            self._set_mode(Mode.AUTO_LOITER, "offboard lost")
            self.offboard_hold_t = 0.0

    # ------------------------------------------------------------------ views
    @property
    def mode_name(self) -> str:
        return MODE_NAMES[self.mode]

    def drain_messages(self) -> list[tuple[int, str]]:
        out = list(self.messages)
        self.messages.clear()
        return out
