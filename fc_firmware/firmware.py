"""The flight-controller firmware core: one ``tick`` per sensor frame.

Inputs are the MAVLink HIL messages the plant sends (pymavlink message objects, the same in
process and over UDP): HIL_SENSOR drives the loop (its time_usec, µs, is the firmware's clock),
HIL_GPS, BATTERY_STATUS and HIL_STATE_QUATERNION (truth, used only with EKF_USE_TRUTH = 1)
are taken by :meth:`Firmware.handle_sim_message`.  The output of a tick is a
HIL_ACTUATOR_CONTROLS message with motors 1..4 in controls[0..3] and the same time_usec.

Task table (simulated time; main loop = the sensor frame rate SYS_LOOP_HZ, 500 Hz by default):

| task      | rate              | what                                                          |
|-----------|-------------------|---------------------------------------------------------------|
| estimator | every tick        | attitude, altitude, GPS horizontal (``fc_firmware.estimator``) |
| battery   | 10 Hz             | battery monitor, its failsafe                                  |
| commander | 50 Hz             | land and crash detectors, arming, failsafe timers, setpoints   |
| altitude  | ALT_RATE_HZ (100) | position → attitude setpoint, altitude → collective            |
| attitude  | ATT_RATE_HZ (250) | attitude → body-rate setpoint (run by ``control`` on this tick) |
| control   | every tick        | [attitude →] body-rate PIDs → torque → mixer → motors (blind    |
|           |                   | descent, disarmed: fixed): one compiled call                   |

``control`` is ``fc_firmware.control.chain``: the attitude controller, the rate PIDs and the mixer
stepped by one compiled function on the blocks' records, reading the estimator's status record.

Where the rest lives: arming, modes, takeoff, landing and the land detector in
``fc_firmware.commander``; the failsafes in ``fc_firmware.failsafe`` (the crash detector in
``fc_firmware.crash_detector``); the navigator (AUTO.MISSION, AUTO.RTL, the orbit, the geofence)
in ``fc_firmware.navigator``; mode → setpoints and the setpoint inputs in ``fc_firmware.setpoints``;
the entry points the shell calls (commands, setpoints, views) in ``fc_firmware.firmware_api``.
Frames: NED world, FRD body, quaternions (w, x, y, z) body to world; SI units.
"""
from __future__ import annotations

import math
from collections import deque

from fc_firmware import commander as cmd_mod
from fc_firmware import crash_detector as cd_mod
from fc_firmware import estimator as est_mod
from fc_firmware import failsafe as fs_mod
from fc_firmware import setpoints as sp_mod
from fc_firmware.battery_monitor import PARAMS as BAT_PARAMS
from fc_firmware.battery_monitor import BatteryMonitor
from fc_firmware.commander import Commander, LandDetector, LandParams
from fc_firmware.control import altitude as alt_mod
from fc_firmware.control import attitude as att_mod
from fc_firmware.control.chain import X_MOTOR, X_RATES, X_TORQUE, ControlChain
from fc_firmware.control import mixer as mix_mod
from fc_firmware.control import position as pos_mod
from fc_firmware.control import rate as rate_mod
from fc_firmware.control import trajectory as traj_mod
from fc_firmware.control.quat import from_euler
from fc_firmware.failsafe import Failsafe
from fc_firmware.firmware_api import FirmwareApi
from fc_firmware.modes import Mode
from fc_firmware.navigator import geofence as gf_mod
from fc_firmware.navigator import mission as mis_mod
from fc_firmware.navigator import orbit as orbit_mod
from fc_firmware.navigator import rtl as rtl_mod
from fc_firmware.navigator.plan import PlanSet
from fc_firmware.params import ParamDef, ParamRegistry
from fc_firmware.scheduler import Scheduler
from fc_firmware.setpoints import (
    H_ANGLES,
    H_ATTITUDE,
    H_POS,
    H_RATES,
    H_VEL,
    V_ALT,
    V_VZ,
    Setpoints,
)
from simlink import mavlink
from simlink.geo import latlon_to_ned
from simlink.protocol import HIL_SENSOR_BARO, HIL_SENSOR_IMU, HIL_SENSOR_MAG

_MODE_DISARMED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_MODE_ARMED = _MODE_DISARMED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED

SYS_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("SYS_LOOP_HZ", 500, 250, 1000, "Hz", "Main loop (sensor frame) rate", "int"),
)
TASK_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("ALT_RATE_HZ", 100.0, 20.0, 250.0, "Hz", "Altitude / position controller rate"),
    ParamDef("ATT_RATE_HZ", 250.0, 50.0, 1000.0, "Hz", "Attitude controller rate"),
)
# (the order is the parameter protocol's param_index order)
ALL_PARAMS: tuple[ParamDef, ...] = (SYS_PARAMS + sp_mod.PARAMS + rate_mod.PARAMS + att_mod.PARAMS + alt_mod.PARAMS
                                    + pos_mod.PARAMS + mix_mod.PARAMS + est_mod.PARAMS + BAT_PARAMS
                                    + cmd_mod.PARAMS + fs_mod.PARAMS + TASK_PARAMS + cd_mod.PARAMS
                                    + rtl_mod.PARAMS + traj_mod.PARAMS + mis_mod.PARAMS + gf_mod.PARAMS + orbit_mod.PARAMS)


def make_registry() -> ParamRegistry:
    """A registry holding every firmware parameter at its default."""
    return ParamRegistry(ALL_PARAMS)


def _names(defs) -> list[str]:
    return [d.name for d in defs]


class Firmware(FirmwareApi):
    """See the module docstring.  ``tick(hil_sensor) -> HIL_ACTUATOR_CONTROLS``."""

    def __init__(self, registry: ParamRegistry | None = None, timer=None, plans: PlanSet | None = None,
                 home_amsl: float = 0.0) -> None:
        reg = registry if registry is not None else make_registry()
        self.params = reg
        self.plans = plans if plans is not None else PlanSet()  # mission, fence, rally (the shell's stores)
        self.home_amsl = float(home_amsl)  # m AMSL of home: the altitude frames 0/5 are relative to
        # blocks
        self.est = est_mod.Estimator()
        self.rate = rate_mod.RateController()
        self.att = att_mod.AttitudeController()
        self.alt = alt_mod.AltitudeController()
        self.pos = pos_mod.PositionController()
        self.mixer = mix_mod.Mixer()
        self.batt = BatteryMonitor()
        self.land = LandDetector()
        self.commander = Commander(self)
        self.failsafe = Failsafe(self)
        self.crash = cd_mod.CrashDetector()
        self.sp = Setpoints(self)
        self.chain = ControlChain(self.est, self.att, self.rate, self.mixer, self.failsafe._checks)  # attitude → rate → mixer
        x = self.chain.x
        self.sp.rates = x[X_RATES:X_RATES + 3]  # rad/s FRD: the attitude controller's output (or H_RATES)
        self._att_due = False  # the attitude task came due on this tick
        self.rtl = rtl_mod.Rtl(self)  # AUTO.RTL's phases
        self.mission = mis_mod.Mission(self)  # AUTO.MISSION's progress
        self.orbit_nav = orbit_mod.Orbit(self)  # POSCTL.ORBIT's circle (DO_ORBIT)
        self.geofence = gf_mod.Geofence(self)  # the fence: breach check, target check
        self.mission.refresh_state()
        self.messages: deque[tuple[int, str]] = deque(maxlen=64)  # (severity, text): STATUSTEXT
        self.events: deque[tuple[int, str]] = deque(maxlen=256)  # (time_us, text) for recorders
        # the loop
        self.time_us = 0  # µs, the current frame's time_usec
        self.last_tick_us = -1
        self.last_imu_us = -1  # µs, the last frame with good IMU data
        self.ticks = 0
        self.bad_inputs = 0  # frames refused (time going backwards, non-finite IMU)
        self.rejected_setpoints = 0  # setpoints and takeoff altitudes refused
        self._repos_limit = None  # (x_sp, y_sp, m/s): a DO_REPOSITION's ground speed limit
        self._sensor = None  # this tick's HIL_SENSOR (None: stale tick)
        # the vehicle
        self.armed = False
        self.mode = Mode.MANUAL
        self.collective = 0.0  # thrust space 0..1
        self.torque = x[X_TORQUE:X_TORQUE + 3]  # normalised roll, pitch, yaw (a view of the chain's array)
        self.motor = x[X_MOTOR:X_MOTOR + 4]  # commands 0..1, motors 1..4 (a view of the chain's array)
        self.last_output: mavlink.MAVLink_hil_actuator_controls_message | None = None
        self._outs = tuple(mavlink.MAVLink_hil_actuator_controls_message(0, [0.0] * 16, _MODE_DISARMED, 1)
                           for _ in range(2))
        self._out_i = 0
        # inputs from the plant
        self.bat_v = 0.0  # V
        self.bat_i = 0.0  # A
        self.bat_present = False
        self.bat_new = False
        self.gps = None  # a HIL_GPS not yet given to the estimator
        self.last_gps = None  # the last HIL_GPS as it came (GPS_RAW_INT to the ground)
        self.truth = None  # the last HIL_STATE_QUATERNION
        self._truth_home = None  # (lat deg, lon deg, alt mm AMSL): the truth's datum
        # parameters → blocks
        reg.subscribe(lambda r: self.rate.set_params(rate_mod.RateParams.from_registry(r)), _names(rate_mod.PARAMS))
        reg.subscribe(lambda r: self.att.set_params(att_mod.AttitudeParams.from_registry(r)),
                      _names(att_mod.PARAMS) + ["RATE_MAX_RP", "RATE_MAX_Y"])
        reg.subscribe(lambda r: self.alt.set_params(self.commander.altitude_params(r)),
                      _names(alt_mod.PARAMS) + ["MPC_TKO_SPEED"])
        reg.subscribe(lambda r: self.pos.set_params(pos_mod.PositionParams.from_registry(r)), _names(pos_mod.PARAMS))
        reg.subscribe(lambda r: self.mixer.set_params(mix_mod.MixerParams.from_registry(r)), _names(mix_mod.PARAMS))
        self.est.bind(reg)
        self.batt.bind(reg)
        reg.subscribe(lambda r: self.land.set_params(LandParams.from_registry(r)), ["LND_TIME", "LND_VZ_MAX"])
        reg.subscribe(self.sp.set_params, _names(sp_mod.PARAMS))
        reg.subscribe(lambda r: self.crash.set_params(cd_mod.CrashParams.from_registry(r)), _names(cd_mod.PARAMS))
        reg.subscribe(self.mission.set_params, _names(traj_mod.PARAMS))
        # the task table, run in this order on every tick
        self.sched = s = Scheduler(timer)
        t_est = s.add("estimator", self._task_estimator)
        t_bat = s.add("battery", self._task_battery, 10.0)
        t_cmd = s.add("commander", self._task_commander, 50.0)
        t_alt = s.add("altitude", self._task_outer, reg["ALT_RATE_HZ"])
        self._t_att = t_att = s.add("attitude", self._task_attitude, reg["ATT_RATE_HZ"])
        t_ctl = s.add("control", self._task_control)
        self._python_tasks = (t_bat, t_cmd, t_alt)  # what the compiled frame cannot do (fast_inputs)
        self._compiled_tasks = (t_est, t_att, t_ctl)  # what it does: the rest of the table, in order
        reg.subscribe(self._set_fast_params, ["SYS_LOOP_HZ", "FS_GYRO_STUCK_T", "FS_BARO_STUCK_T", "EKF_USE_TRUTH"])
        reg.subscribe(lambda r: (t_alt.set_rate(r["ALT_RATE_HZ"]), t_att.set_rate(r["ATT_RATE_HZ"])),
                      _names(TASK_PARAMS))

    def reboot(self) -> None:
        """Start again from power-on with the same parameters (the shell calls this when the
        simulated world restarts): every block, estimate and state is new."""
        reg = self.params
        reg.unsubscribe_all()
        self.__init__(reg, timer=self.sched.timer, plans=self.plans, home_amsl=self.home_amsl)

    # ------------------------------------------------------------------ messages out
    def say(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (MAV_SEVERITY_*; the shell sends it) and an event (recorders log it)."""
        self.messages.append((severity, text))
        self.events.append((self.time_us, text))

    def drain_messages(self) -> list[tuple[int, str]]:
        out = list(self.messages)
        self.messages.clear()
        return out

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

    def sim_link_lost(self, quiet_s: float) -> None:
        """Lockstep: the shell saw no sensor frame for quiet_s wall seconds while the clock ran.
        Simulated time stands still, so the IMU is declared stale now and the IMU failsafe is
        entered (disarm on the ground, blind descent in the air); frames coming back in the air
        bring AUTO.LAND, as for any IMU loss."""
        if self.failsafe.sensor_stale:
            return
        self.last_imu_us = -1
        self.failsafe.imu_lost(f"Sensor data stale: no frame from the simulator for {quiet_s:.1f} s")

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
        imu_ok = bool(int(sensor.fields_updated) & HIL_SENSOR_IMU)
        if imu_ok:
            fin = math.isfinite
            if not (fin(sensor.xacc) and fin(sensor.yacc) and fin(sensor.zacc) and fin(sensor.xgyro)
                    and fin(sensor.ygyro) and fin(sensor.zgyro)):
                imu_ok = False
                self.bad_inputs += 1
        if imu_ok and self.armed and not self.land.status.landed:
            imu_ok = self.failsafe.gyro_ok((sensor.xgyro, sensor.ygyro, sensor.zgyro), dt)
        if imu_ok:
            self.last_imu_us = t
        self.failsafe.update_stale(dt)
        self.ticks += 1
        self.sched.run(t, dt)
        return self._output(t)

    def tick_stale(self, time_usec: int) -> mavlink.MAVLink_hil_actuator_controls_message:
        """Run the loop without a sensor frame (the shell calls this when frames stop)."""
        t = int(time_usec)
        dt = (t - self.last_tick_us) * 1e-6 if self.last_tick_us >= 0 else 1.0 / self.params["SYS_LOOP_HZ"]
        if dt <= 0:
            return self.last_output or self._output(t)
        self.last_tick_us = t
        self.time_us = t
        self._sensor = None
        self.failsafe.update_stale(dt)
        self.sched.run(t, dt)
        return self._output(t)

    # ------------------------------------------------------------------ the compiled frame
    def fast_inputs(self) -> tuple | None:
        """What the FC shell's compiled frame (``fc_firmware.shell.fast_frame``) needs for the
        next tick: the next frame one loop period (SYS_LOOP_HZ) after the last tick, no failsafe
        active, no GPS sample or truth to take in.  (whole: no Python task (battery, commander,
        altitude) is due, so the compiled frame does the whole tick, else the estimator only
        (:meth:`fast_tick_rest`); t µs, dt s, in flight, armed, landed, the attitude controller
        due, the attitude setpoint w, x, y, z, collective, thrust scale, HIL_ACTUATOR_CONTROLS
        mode and flags), or None: :meth:`tick` it."""
        last = self.last_tick_us
        out = self.last_output
        if last < 0 or out is None or self._no_fast:
            return None
        t = last + self._frame_us
        fs = self.failsafe
        if fs.sensor_stale or fs.blind_descent or fs.baro_failed or self.gps is not None:
            return None
        bat, cmd, alt = self._python_tasks
        whole = t < bat.next_us and t < cmd.next_us and t < alt.next_us
        armed = self.armed
        landed = self.land.status.landed
        sp = self.sp
        q = sp.q
        return (whole, t, (t - last) * 1e-6, armed and not landed, armed, landed,
                t >= self._t_att.next_us and sp.h_kind != H_RATES, q[0], q[1], q[2], q[3], self.collective,
                self.batt.status.thrust_scale, _MODE_ARMED if armed else _MODE_DISARMED, out.flags)

    def _set_fast_params(self, r: ParamRegistry) -> None:
        """fast_inputs' loop period (µs) and whether it is off (the estimator takes the truth:
        EKF_USE_TRUTH, or the task table is timed), and FS_GYRO_STUCK_T and FS_BARO_STUCK_T (s)
        in the sensor checks' record (``fc_firmware.imu_checks``)."""
        self._frame_us = int(round(1e6 / r["SYS_LOOP_HZ"]))
        self._no_fast = self.sched.timer is not None or bool(r["EKF_USE_TRUTH"])
        c = self.failsafe.checks
        c.gyro_stuck_t, c.baro_stuck_t = float(r["FS_GYRO_STUCK_T"]), float(r["FS_BARO_STUCK_T"])

    def fast_done(self, t: int, dt: float, xy_valid: bool):
        """The compiled frame did the whole tick at t (µs; dt s) that :meth:`fast_inputs` gave:
        the loop's own bookkeeping (the tasks it ran counted, as :meth:`tick` would), what the
        tick does in Python after the estimator (the GPS validity's change; xy_valid, the
        estimate's after the tick) and the output."""
        self._fast_begin(t, xy_valid)
        self.sched.run(t, dt, tasks=self._compiled_tasks, done=self._compiled_tasks)
        return self._output(t)

    def fast_tick_rest(self, t: int, dt: float, xy_valid: bool):
        """The compiled frame did the tick's estimator at t (µs; dt s): the rest of the tick,
        as :meth:`tick` does it (the task table after the estimator); returns the output."""
        self._fast_begin(t, xy_valid)
        self.sched.run(t, dt, done=self._compiled_tasks[:1])
        return self._output(t)

    def _fast_begin(self, t: int, xy_valid: bool) -> None:
        """The tick at t with good IMU data, its estimator run (xy_valid after it), as in :meth:`tick`."""
        self.last_tick_us = t
        self.time_us = t
        self._sensor = None
        self.last_imu_us = t
        self.ticks += 1
        if xy_valid != self.failsafe.xy_valid:
            self.failsafe.xy_changed(xy_valid)

    def _output(self, t: int):
        """HIL_ACTUATOR_CONTROLS of this tick: one of two message objects, refilled in turn (no
        object per tick; the one before stays as it was, for the pipelined shell's history)."""
        self._out_i ^= 1
        out = self._outs[self._out_i]
        c = out.controls
        c[0], c[1], c[2], c[3] = self.motor.tolist()
        out.time_usec = t
        out.mode = _MODE_ARMED if self.armed else _MODE_DISARMED
        self.last_output = out
        return out

    # ------------------------------------------------------------------ tasks
    def _task_estimator(self, dt: float) -> None:
        s = self._sensor
        e = self.est
        fs = self.failsafe
        if self.truth is not None and e.params.use_truth:
            self._truth_to_estimator()
        if self.gps is not None:
            g = self.gps
            self.gps = None
            e.update_gps(g.lat * 1e-7, g.lon * 1e-7, g.alt / 1000.0, g.vn / 100.0, g.ve / 100.0,
                         g.vd / 100.0, g.fix_type)
            if g.fix_type >= 3:
                fs.gps_alt, fs.gps_alt_new = g.alt / 1000.0, True
        if s is None or fs.sensor_stale:
            return
        fu = int(s.fields_updated)
        if not fu & HIL_SENSOR_IMU:
            return
        baro_new = bool(fu & HIL_SENSOR_BARO)
        baro_alt = s.pressure_alt
        if baro_new:
            baro_new = fs.baro_ok(baro_alt)
        if fs.baro_failed:
            baro_new, baro_alt = fs.baro_stand_in(baro_alt)
        e.update(dt, s.xgyro, s.ygyro, s.zgyro, s.xacc, s.yacc, s.zacc, s.xmag, s.ymag, s.zmag,
                 baro_alt, bool(fu & HIL_SENSOR_MAG), baro_new)
        xy = e.status.xy_valid
        if xy != fs.xy_valid:
            fs.xy_changed(xy)

    def _truth_to_estimator(self) -> None:
        """EKF_USE_TRUTH: the plant's truth as the estimate, NED from a datum: the estimator's GPS
        origin, or before the first fix the first truth sample."""
        tr = self.truth
        if self._truth_home is None:
            st = self.est.status
            if st.origin_lat_deg == 0.0:
                self._truth_home = (tr.lat * 1e-7, tr.lon * 1e-7, tr.alt)
            else:
                self._truth_home = (st.origin_lat_deg, st.origin_lon_deg, st.origin_alt_m * 1000.0)
        lat0, lon0, alt0_mm = self._truth_home
        x, y = latlon_to_ned(tr.lat * 1e-7, tr.lon * 1e-7, lat0, lon0)
        self.est.set_truth(tr.attitude_quaternion, tr.rollspeed, tr.pitchspeed, tr.yawspeed, x, y,
                           -(tr.alt - alt0_mm) / 1000.0, tr.vx / 100.0, tr.vy / 100.0, tr.vz / 100.0)

    def _task_battery(self, dt: float) -> None:
        if not self.bat_new:
            return
        self.bat_new = False
        st = self.batt.update(dt, self.bat_v, self.bat_i)
        if st.level != self.failsafe.bat_level:
            self.failsafe.battery_level(st.level)

    def _task_commander(self, dt: float) -> None:
        self.commander.update(dt)  # land detector, auto-disarm, landed state
        cd_mod.check(self, dt)  # crash detected: disarm
        self.geofence.update(dt)  # geofence breach: GF_ACTION
        self.failsafe.offboard_hold(dt)  # OFFBOARD lost: hold, then land
        self.commander.takeoff_progress()  # AUTO.TAKEOFF → AUTO.LOITER at the takeoff altitude
        self.sp.update(dt)  # mode → setpoints

    def _task_outer(self, dt: float) -> None:
        e = self.est.status
        sp = self.sp
        in_mission = self.mode == Mode.AUTO_MISSION
        if in_mission:
            self.mission.reference(dt)  # the path's reference → sp.x, y, z and feed-forward
        # horizontal
        if sp.h_kind == H_POS:
            if e.xy_valid:
                lim = self._repos_limit  # only while AUTO.LOITER holds that reposition's target
                vmax = lim[2] if lim is not None and self.mode == Mode.AUTO_LOITER and sp.x == lim[0] \
                    and sp.y == lim[1] else None
                r, p = self.pos.update(sp.x, sp.y, e.x, e.y, e.vx, e.vy, sp.yaw, dt, sp.vx_ff, sp.vy_ff,
                                       vel_max=vmax, ax_ff=sp.ax_ff, ay_ff=sp.ay_ff,
                                       vel_limit=self.mission.traj.params.vel_max if in_mission else None)
            else:
                r = p = 0.0
            sp.q = from_euler(r, p, sp.yaw)
        elif sp.h_kind == H_VEL:
            r, p = self.pos.update_velocity(sp.vx, sp.vy, e.vx, e.vy, sp.yaw, dt) if e.xy_valid else (0.0, 0.0)
            sp.q = from_euler(r, p, sp.yaw)
        elif sp.h_kind == H_ANGLES:
            sp.q = from_euler(sp.roll, sp.pitch, sp.yaw)
        elif sp.h_kind == H_ATTITUDE:
            sp.q = sp.q_att
        # vertical
        tilt_cos = 1.0 - 2.0 * (e.qx * e.qx + e.qy * e.qy)
        sat = self.mixer.status_array
        if sp.v_kind == V_ALT:
            self.collective = self.alt.update(sp.z, e.z, e.vz, dt, tilt_cos, sat, sp.vz_ff)
        elif sp.v_kind == V_VZ:
            self.collective = self.alt.update_vz(sp.vz, e.vz, dt, tilt_cos, sat)
            if self.land.status.ground_contact and self.armed:  # descending, stopped: idle (commander)
                self.collective = self.alt.ground_contact()
        else:
            self.collective = sp.thrust

    def _task_attitude(self, dt: float) -> None:
        self._att_due = self.sp.h_kind != H_RATES  # the control task runs the attitude controller

    def _task_control(self, dt: float) -> None:
        """Attitude (when due) → rate PIDs → mixer, one compiled call (fc_firmware.control.chain)."""
        att_due, self._att_due = self._att_due, False
        armed = self.armed
        blind_u = -1.0
        if armed and self.failsafe.blind_descent:
            blind_u = self.mixer.thrust_to_command(self.params["FS_SENS_THR"] * self.alt.params.thr_hover)
        self.chain.step(att_due, self.sp.q, armed, self.land.status.landed, blind_u, self.collective,
                        self.batt.status.thrust_scale, dt)
