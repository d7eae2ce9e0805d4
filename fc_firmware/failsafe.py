"""Failsafes: what the firmware does when a sensor, the battery, the OFFBOARD, GCS or RC link fails.

Times are simulated (the sensor clock) except the OFFBOARD, GCS and RC loss detection, which the
shell times in wall seconds while the simulated clock runs (:meth:`Firmware.offboard_lost`,
``gcs_link_lost``, ``rc_link_lost``).

* IMU stale: no good IMU data (IMU fields present and finite, gyro not stuck) for FS_SENS_TO s,
  whether frames come without it or stop (:meth:`Firmware.tick_stale`), or at once when the
  simulator link is silent on the wall clock (:meth:`Firmware.sim_link_lost`).  Landed → disarm;
  in the air → blind descent (all motors at FS_SENS_THR × ALT_THR_HOVER collective, no attitude
  control), disarm after FS_SENS_DISARM s; IMU data back in the air → AUTO.LAND.
* Gyro stuck: in flight, a gyro output unchanged (all three axes, bit for bit) for FS_GYRO_STUCK_T
  s → the IMU counts as stale (a real gyro is never noise-free).
* Baro stuck: in flight, a baro altitude unchanged for FS_BARO_STUCK_T s → baro ignored, each new
  3-D GPS fix's altitude stands in for it (on the baro's home datum), AUTO.LAND; cleared when the
  output changes again.
* GPS lost (the estimator's horizontal position invalid): position hold off (level attitude,
  altitude still held), said by STATUSTEXT; back → hold at the stop point.
* Battery: LOW → STATUSTEXT warning; CRITICAL → COM_LOW_BAT_ACT in the air (0 warn only, 2
  AUTO.LAND, 3 AUTO.RTL; 1, PX4's old "return", as 3; the pilot may switch away; 2 is this
  firmware's former fixed behaviour); EMERGENCY → AUTO.LAND whatever COM_LOW_BAT_ACT, no other mode
  accepted (``commander.mode_denied``; PX4 only warns there with COM_LOW_BAT_ACT 0).
* OFFBOARD setpoints lost: AUTO.LOITER for COM_OBL_HOLD s, then AUTO.LAND.
* GCS link lost (no GCS HEARTBEAT for COM_DL_LOSS_T s, timed by the shell,
  ``fc_firmware.mavlink.link_loss``): "Connection to ground station lost", then NAV_DLL_ACT once
  armed and in the air (0 off, 1 AUTO.LOITER, 2 AUTO.RTL, 3 AUTO.LAND; none in AUTO.LAND, as
  PX4); back: "GCS connection regained", the mode stays.
* RC lost (no MANUAL_CONTROL for COM_RC_LOSS_T s, once sticks were seen): "Manual control lost",
  then NAV_RCL_ACT while armed and in the air in a stick mode (MANUAL, ACRO, STABILIZED, ALTCTL,
  POSCTL); same values.  Link actions that cannot be entered (RTL or hold without the estimate
  they need) fall back to AUTO.LAND, as PX4 does.
* Crash (an inverted or a fast ground impact): disarm, in ``fc_firmware.crash_detector``.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from fc_firmware import imu_checks
from fc_firmware.battery_monitor import BatteryLevel
from fc_firmware.commander import mode_denied
from fc_firmware.compiled import struct
from fc_firmware.modes import MODE_NAMES, Mode
from fc_firmware.params import ParamDef
from fc_firmware.setpoints import stop_point
from simlink import mavlink

if TYPE_CHECKING:
    from fc_firmware.firmware import Firmware

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("FS_SENS_TO", 0.2, 0.02, 5.0, "s", "IMU data older than this is stale"),
    ParamDef("FS_SENS_THR", 0.85, 0.0, 1.0, "", "Blind descent collective (fraction of hover) on IMU loss"),
    ParamDef("FS_SENS_DISARM", 5.0, 0.5, 60.0, "s", "Disarm after this long without IMU data"),
    ParamDef("FS_GYRO_STUCK_T", 0.2, 0.02, 5.0, "s", "Gyro output unchanged this long in flight: IMU failed"),
    ParamDef("FS_BARO_STUCK_T", 1.0, 0.1, 10.0, "s", "Baro output unchanged this long in flight: baro failed"),
    ParamDef("COM_LOW_BAT_ACT", 0, 0, 3, "", "Battery CRITICAL: 0 warn, 2 land, 3 RTL (EMERGENCY always lands)", "int"),
    ParamDef("NAV_DLL_ACT", 0, 0, 3, "", "GCS link loss: 0 off, 1 hold, 2 RTL, 3 land", "int"),
    ParamDef("COM_DL_LOSS_T", 10.0, 1.0, 300.0, "s", "GCS link lost after this long without a GCS HEARTBEAT"),
    ParamDef("NAV_RCL_ACT", 2, 0, 3, "", "RC loss in a stick mode: 0 off, 1 hold, 2 RTL, 3 land", "int"),
    ParamDef("COM_RC_LOSS_T", 0.5, 0.1, 35.0, "s", "RC lost after this long without MANUAL_CONTROL"),
)

# the modes flown from MANUAL_CONTROL, where an RC loss is acted on
STICK_MODES = (Mode.MANUAL, Mode.ACRO, Mode.STABILIZED, Mode.ALTCTL, Mode.POSCTL)
# NAV_DLL_ACT / NAV_RCL_ACT value → mode (0: none)
LINK_ACTIONS = {1: Mode.AUTO_LOITER, 2: Mode.AUTO_RTL, 3: Mode.AUTO_LAND}
# COM_LOW_BAT_ACT value → mode at CRITICAL (0: warn only; 1, PX4's old "return", as 3)
BATTERY_ACTIONS = {1: Mode.AUTO_RTL, 2: Mode.AUTO_LAND, 3: Mode.AUTO_RTL}


class Failsafe:
    """The failsafes' state and reactions; see the module docstring.  Called by the tick and the
    tasks at the points named in each method."""

    __slots__ = ("fw", "sensor_stale", "blind_descent", "blind_t", "checks", "_checks", "baro_failed",
                 "gps_alt", "gps_alt_new", "xy_valid",
                 "offboard_hold_t", "bat_level", "gcs_down", "gcs_acted", "rc_down", "rc_acted")

    def __init__(self, fw: Firmware) -> None:
        self.fw = fw
        self.sensor_stale = False
        self.blind_descent = False
        self.blind_t = 0.0  # s in blind descent
        # the gyro and baro checks' state (fc_firmware.imu_checks): the record, and its fields by name
        self._checks = imu_checks.new_checks()
        self.checks = struct(self._checks)
        # the baro counts as failed (frozen FS_BARO_STUCK_T s in flight, until it changes): the
        # record's flag, which changes only in baro_ok (the compiled frame takes no frozen baro)
        self.baro_failed = False
        self.gps_alt = 0.0  # m AMSL, the last 3-D fix's altitude (stands in for a failed baro)
        self.gps_alt_new = False
        self.xy_valid = False  # the estimator's horizontal position, as last seen
        self.offboard_hold_t = -1.0  # s held since OFFBOARD loss (< 0: not holding)
        self.bat_level = BatteryLevel.OK  # the level last reported
        self.gcs_down = False  # the GCS link is lost (said once)
        self.gcs_acted = False  # NAV_DLL_ACT taken for this loss (until regained or disarmed)
        self.rc_down = False  # the RC link is lost (said once)
        self.rc_acted = False  # NAV_RCL_ACT taken in the current stick mode

    # ------------------------------------------------------------------ IMU
    def gyro_ok(self, g: tuple[float, float, float], dt: float) -> bool:
        """Every tick in flight with IMU data: False once the gyro output ``g`` (rad/s FRD) has
        not changed for FS_GYRO_STUCK_T s."""
        res = imu_checks._gyro_check(self._checks, g[0], g[1], g[2], dt)
        if res == imu_checks.GYRO_FAILED_NOW:
            self.fw.say(mavlink.MAV_SEVERITY_CRITICAL, "Gyro output stuck: IMU failed")
        return res == imu_checks.GYRO_OK

    @property
    def gyro_failed(self) -> bool:
        """The gyro output has been stuck for FS_GYRO_STUCK_T s (until it changes)."""
        return self.checks.gyro_failed

    def imu_lost(self, why: str) -> None:
        """The IMU failsafe: disarm on the ground, blind descent in the air."""
        fw = self.fw
        self.sensor_stale = True
        fw.say(mavlink.MAV_SEVERITY_CRITICAL, why)
        if fw.armed:
            if fw.land.status.landed:
                fw.commander.disarm_now("IMU lost on the ground")
            else:
                self.blind_descent = True
                self.blind_t = 0.0
                fw.say(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: blind descent")

    def update_stale(self, dt: float) -> None:
        """Every tick: IMU data age against FS_SENS_TO; the blind descent's disarm timer."""
        fw = self.fw
        age = (fw.time_us - fw.last_imu_us) * 1e-6 if fw.last_imu_us >= 0 else 1e9
        stale = age > fw.params["FS_SENS_TO"]
        if stale and not self.sensor_stale:
            self.imu_lost("Sensor data stale: IMU time-out")
        elif not stale and self.sensor_stale:
            self.sensor_stale = False
            fw.say(mavlink.MAV_SEVERITY_NOTICE, "Sensor data back")
            if self.blind_descent:
                self.blind_descent = False
                if fw.armed:
                    fw.commander.enter_mode(Mode.AUTO_LAND, "sensor recovery")
        if self.blind_descent:
            self.blind_t += dt
            if self.blind_t >= fw.params["FS_SENS_DISARM"]:
                self.blind_descent = False
                fw.commander.disarm_now("no IMU data")

    def disarmed(self) -> None:
        """The vehicle was disarmed: no blind descent, no OFFBOARD-loss hold; a link still lost
        is acted on again after the next takeoff."""
        self.blind_descent = False
        self.offboard_hold_t = -1.0
        self.gcs_acted = self.rc_acted = False

    # ------------------------------------------------------------------ baro and GPS
    def baro_ok(self, alt: float) -> bool:
        """Each new baro sample (altitude m): False (sample not used) once the output has not
        changed for FS_BARO_STUCK_T s in flight (``fc_firmware.imu_checks.baro_check``)."""
        fw = self.fw
        res = imu_checks._baro_check(self._checks, alt, fw.time_us * 1e-6, fw.armed and not fw.land.status.landed)
        if res == imu_checks.BARO_BACK:
            self.baro_failed = False
            fw.say(mavlink.MAV_SEVERITY_NOTICE, "Baro output changing again")
        elif res == imu_checks.BARO_FROZEN_NOW:
            self.baro_failed = True
            fw.say(mavlink.MAV_SEVERITY_CRITICAL, "Baro output frozen: GPS altitude instead, landing")
            if fw.mode != Mode.AUTO_LAND:
                fw.commander.enter_mode(Mode.AUTO_LAND, "baro failure")
        return res == imu_checks.BARO_OK or res == imu_checks.BARO_BACK

    def baro_stand_in(self, baro_alt: float) -> tuple[bool, float]:
        """With the baro failed: (new sample?, altitude m) from the last 3-D GPS fix, on the
        baro's home datum; each fix is used once."""
        new = self.gps_alt_new
        if new:
            st = self.fw.est.status
            baro_alt = self.gps_alt - st.origin_alt_m + st.home_baro_alt_m
        self.gps_alt_new = False
        return new, baro_alt

    def xy_changed(self, xy: bool) -> None:
        """The estimator's horizontal position became valid (GPS back) or invalid (GPS lost)."""
        fw = self.fw
        self.xy_valid = xy
        if not xy and fw.armed:
            fw.say(mavlink.MAV_SEVERITY_CRITICAL, "GPS lost: position hold off, altitude held")
        elif xy and fw.armed:
            fw.say(mavlink.MAV_SEVERITY_NOTICE, "GPS back: position hold on")
            sp = fw.sp
            sp.x, sp.y = stop_point(fw.est.status)

    # ------------------------------------------------------------------ battery
    def battery_level(self, lvl: BatteryLevel) -> None:
        """The battery monitor's level changed: report it, and act when it rose (CRITICAL:
        COM_LOW_BAT_ACT, in the air and not already landing; EMERGENCY: AUTO.LAND)."""
        fw = self.fw
        prev = self.bat_level
        self.bat_level = lvl
        if lvl <= prev:
            fw.say(mavlink.MAV_SEVERITY_INFO, f"Battery level {lvl.name}")
            return
        pct = fw.batt.status.remaining * 100.0
        if lvl == BatteryLevel.LOW:
            fw.say(mavlink.MAV_SEVERITY_WARNING, f"Low battery: {pct:.0f}% remaining")
        elif lvl == BatteryLevel.CRITICAL:
            target = BATTERY_ACTIONS.get(int(fw.params["COM_LOW_BAT_ACT"]))
            what = {None: "warning only", Mode.AUTO_LAND: "landing", Mode.AUTO_RTL: "returning"}[target]
            fw.say(mavlink.MAV_SEVERITY_CRITICAL, f"Critical battery: {pct:.0f}%, {what}")
            if target is not None and fw.armed and not fw.land.status.landed and fw.mode != Mode.AUTO_LAND:
                self._link_action(target, "battery critical")
        elif lvl == BatteryLevel.EMERGENCY:
            fw.say(mavlink.MAV_SEVERITY_EMERGENCY, f"Emergency battery: {pct:.0f}%, landing now")
            if fw.armed and fw.mode != Mode.AUTO_LAND:
                fw.commander.enter_mode(Mode.AUTO_LAND, "battery emergency")

    # ------------------------------------------------------------------ OFFBOARD
    def offboard_lost(self) -> None:
        """The shell saw OFFBOARD setpoints stop (wall clock): hold, then land."""
        fw = self.fw
        fw.sp.ob_have_sp = False
        if fw.mode == Mode.OFFBOARD:
            fw.say(mavlink.MAV_SEVERITY_CRITICAL, "Offboard setpoints lost: holding")
            fw.commander.enter_mode(Mode.AUTO_LOITER, "offboard lost")
            self.offboard_hold_t = 0.0

    def offboard_hold(self, dt: float) -> None:
        """At the commander rate: after an OFFBOARD loss, AUTO.LAND once held COM_OBL_HOLD s."""
        if self.offboard_hold_t < 0.0:
            return
        fw = self.fw
        if fw.mode != Mode.AUTO_LOITER:
            self.offboard_hold_t = -1.0
        else:
            self.offboard_hold_t += dt
            if self.offboard_hold_t >= fw.params["COM_OBL_HOLD"]:
                self.offboard_hold_t = -1.0
                fw.commander.enter_mode(Mode.AUTO_LAND, "offboard lost")

    # ------------------------------------------------------------------ GCS and RC links
    def gcs_lost(self) -> None:
        """The shell sees no GCS HEARTBEAT (called on every wall pass while it is so): say it
        once; NAV_DLL_ACT once per loss, when armed and in the air and not in AUTO.LAND."""
        fw = self.fw
        if not self.gcs_down:
            self.gcs_down = True
            fw.say(mavlink.MAV_SEVERITY_CRITICAL, "Connection to ground station lost")
        if self.gcs_acted or not fw.armed or fw.land.status.landed or fw.mode == Mode.AUTO_LAND:
            return
        target = LINK_ACTIONS.get(int(fw.params["NAV_DLL_ACT"]))
        if target is not None:
            self.gcs_acted = True
            self._link_action(target, "GCS link lost")

    def gcs_regained(self) -> None:
        """GCS HEARTBEATs again: said; the mode stays (the pilot switches back)."""
        if self.gcs_down:
            self.gcs_down = self.gcs_acted = False
            self.fw.say(mavlink.MAV_SEVERITY_INFO, "GCS connection regained")

    def rc_lost(self) -> None:
        """The shell sees no MANUAL_CONTROL (every wall pass while so): say it once; NAV_RCL_ACT
        when armed and in the air in a stick mode (again if the vehicle is put back in one)."""
        fw = self.fw
        if not self.rc_down:
            self.rc_down = True
            fw.say(mavlink.MAV_SEVERITY_CRITICAL, "Manual control lost")
        if fw.mode not in STICK_MODES:
            self.rc_acted = False
            return
        if self.rc_acted or not fw.armed or fw.land.status.landed:
            return
        target = LINK_ACTIONS.get(int(fw.params["NAV_RCL_ACT"]))
        if target is not None:
            self.rc_acted = True
            self._link_action(target, "RC lost")

    def rc_regained(self) -> None:
        """MANUAL_CONTROL again: said; the mode stays."""
        if self.rc_down:
            self.rc_down = self.rc_acted = False
            self.fw.say(mavlink.MAV_SEVERITY_INFO, "Manual control regained")

    def _link_action(self, target: Mode, why: str) -> None:
        """Enter ``target`` (AUTO.LOITER, AUTO.RTL or AUTO.LAND) for a failsafe, said as
        "Failsafe: <why>: <mode>"; AUTO.LAND if ``target`` is refused (no position estimate)."""
        fw = self.fw
        e = fw.est.status
        emergency = fw.batt.status.level >= BatteryLevel.EMERGENCY

        def denied(m: Mode) -> str | None:
            return mode_denied(m, alt_ok=e.alt_valid, have_offboard_sp=fw.sp.ob_have_sp, armed=fw.armed,
                               landed=fw.land.status.landed, battery_emergency=emergency, pos_ok=e.xy_valid,
                               have_mission=bool(fw.plans.mission.items))
        no = denied(target) if target != fw.mode else None
        if no is not None and target != Mode.AUTO_LAND:
            fw.say(mavlink.MAV_SEVERITY_WARNING, f"Failsafe {MODE_NAMES[target]} refused ({no}): landing")
            target = Mode.AUTO_LAND
            no = denied(target) if target != fw.mode else None
        if no is not None:
            fw.say(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: {why}: {MODE_NAMES[target]} refused ({no})")
            return
        fw.say(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: {why}: {MODE_NAMES[target]}")
        if fw.mode != target:
            fw.commander.enter_mode(target, why)
