"""Commander: arming and disarming, mode changes, takeoff and landing, the land detector.

Arming (:meth:`Commander.arm`): every pre-arm check must pass unless forced (PX4's magic
``simlink.protocol.FORCE_MAGIC`` in ARM_DISARM param2).  Checks, each failing with a readable
reason:
  battery voltage at or above BAT_ARM_V per cell · cells (and a battery reading present);
  battery level not CRITICAL or EMERGENCY;
  attitude estimate converged (and the altitude estimate for ALTCTL/AUTO/OFFBOARD);
  IMU data fresh (a sensor frame with IMU fields in the last FS_SENS_TO s);
  throttle low (below 10 %) in MANUAL, ACRO and STABILIZED;
  not in AUTO.LAND.
A refused ARM says every failing check as its own STATUSTEXT ("Preflight Fail: <reason>").  Each
check names the SYS_STATUS health bits it clears while disarmed (``prearm_checks``), so that the
health a ground station reads (MAVSDK's ``health_all_ok``: gyro, accel, mag, GPS and a home) is
never shown while ARM would be refused for a sensor or estimator reason.
Disarming in the air is refused unless forced.

Mode transitions (``mode_denied``): a mode needing an altitude estimate (ALTCTL, OFFBOARD,
AUTO.*) is refused without one; OFFBOARD is refused unless a setpoint arrived (PX4 rule: stream
setpoints before switching); AUTO.TAKEOFF is entered only by the takeoff command while armed and
landed; AUTO.RTL needs the vehicle armed and a horizontal position estimate (home is the
estimator's origin); any mode but AUTO.LAND is refused while the battery is at EMERGENCY.  An accepted mode is
entered bumplessly (``Setpoints.mode_entered``).

Takeoff (NAV_TAKEOFF, :meth:`Commander.takeoff`): AUTO.TAKEOFF to MIS_TAKEOFF_ALT (or the commanded
height, m above home), climbing at most MPC_TKO_SPEED (m/s, and ALT_VEL_UP) as PX4 does; within
0.3 m or 2 % of the target → AUTO.LOITER.  Commanded on the ground, the climb starts on arming.

Land detector (PX4-like): landed when, for LND_TIME s continuously, the collective is low (at
or below thr_min + 0.3·(hover − thr_min)), |vz| < LND_VZ_MAX and all body rates < 20 deg/s.
Ground contact first, as PX4's: a climb-rate setpoint descending at 0.9·LND_SPEED or faster
while |vz| < LND_VZ_MAX, for LND_TIME / 3 s; while it lasts the altitude controller holds the
collective at thr_min (``AltitudeController.ground_contact``), so that a climb-rate integrator
held by the mixer's saturation on the ground cannot keep the collective above "low".
Airborne again when the collective rises above hover·0.9 while the vehicle climbs or the
altitude is above 0.5 m.  Landed → auto-disarm after COM_DISARM_LAND s (COM_DISARM_PRFL s if it
never took off).  The landed state for EXTENDED_SYS_STATE is MAV_LANDED_STATE_*.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from fc_firmware.battery_monitor import BatteryLevel
from fc_firmware.control.altitude import AltitudeParams
from fc_firmware.modes import MODE_NAMES, Mode
from fc_firmware.params import ParamDef, ParamFields, ParamRegistry, RegistryParams
from fc_firmware.setpoints import V_VZ
from simlink import mavlink

if TYPE_CHECKING:
    from fc_firmware.firmware import Firmware

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("LND_TIME", 1.0, 0.1, 10.0, "s", "Time the landed conditions must hold"),
    ParamDef("LND_VZ_MAX", 0.3, 0.05, 2.0, "m/s", "Max vertical speed for landed"),
    ParamDef("LND_SPEED", 0.7, 0.1, 3.0, "m/s", "Final landing descent speed"),
    ParamDef("LND_ALT_SLOW", 4.0, 0.5, 50.0, "m", "Below this height AUTO.LAND descends at LND_SPEED"),
    ParamDef("COM_DISARM_LAND", 2.0, 0.0, 20.0, "s", "Auto-disarm this long after landing (0: off)"),
    ParamDef("COM_DISARM_PRFL", 10.0, 0.0, 60.0, "s", "Auto-disarm when armed but not taken off (0: off)"),
    ParamDef("COM_OBL_HOLD", 5.0, 0.0, 60.0, "s", "OFFBOARD loss: hold this long, then land"),
    ParamDef("MIS_TAKEOFF_ALT", 2.5, 0.5, 500.0, "m", "Default takeoff altitude above home"),
    ParamDef("MIS_TKO_AMSL", 0, 0, 1, "", "NAV_TAKEOFF param7: 0 m above home, 1 m AMSL (PX4/QGC)", "int"),
    ParamDef("MPC_TKO_SPEED", 3.0, 0.3, 10.0, "m/s", "Takeoff climb speed (AUTO.TAKEOFF, at most ALT_VEL_UP)"),
)

MODES_NEED_ALT = (Mode.ALTCTL, Mode.OFFBOARD, Mode.AUTO_TAKEOFF, Mode.AUTO_LOITER, Mode.AUTO_LAND, Mode.AUTO_RTL,
                  Mode.POSCTL, Mode.POSCTL_ORBIT, Mode.AUTO_MISSION)
MODES_NEED_POS = (Mode.POSCTL, Mode.POSCTL_ORBIT, Mode.AUTO_MISSION)  # need a horizontal position estimate
MANUAL_THROTTLE_MODES = (Mode.MANUAL, Mode.ACRO, Mode.STABILIZED)


@dataclass(slots=True)
class ArmContext:
    """What the pre-arm checks look at."""

    battery_v: float
    battery_present: bool
    n_cells: int
    arm_cell_v: float
    battery_level: int  # BatteryLevel value
    att_converged: bool
    alt_converged: bool
    imu_fresh: bool
    mode: Mode
    throttle: float  # manual collective stick 0..1


# the SYS_STATUS health bits a failing pre-arm check clears (0: a check that is no sensor's health)
HEALTH_BATTERY = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
HEALTH_IMU = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
HEALTH_ATTITUDE = mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_AHRS
HEALTH_ALTITUDE = mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE


def prearm_checks(c: ArmContext) -> list[tuple[int, str]]:
    """The failing pre-arm checks, each as (SYS_STATUS health bits it clears, readable reason)."""
    out = []
    if not c.battery_present:
        out.append((HEALTH_BATTERY, "no battery reading"))
    elif not c.battery_v >= c.arm_cell_v * c.n_cells:
        out.append((HEALTH_BATTERY,
                    f"battery {c.battery_v:.2f} V below arming voltage {c.arm_cell_v * c.n_cells:.2f} V"))
    if c.battery_level >= BatteryLevel.CRITICAL:
        out.append((HEALTH_BATTERY, "battery level critical"))
    if not c.imu_fresh:
        out.append((HEALTH_IMU, "IMU data stale"))
    if not c.att_converged:
        out.append((HEALTH_ATTITUDE, "attitude estimate not converged"))
    if c.mode in MODES_NEED_ALT and not c.alt_converged:
        out.append((HEALTH_ALTITUDE, "altitude estimate not converged"))
    if c.mode in MANUAL_THROTTLE_MODES and c.throttle > 0.1:
        out.append((0, f"throttle not low ({c.throttle * 100:.0f} %)"))
    if c.mode == Mode.AUTO_LAND:
        out.append((0, "mode AUTO.LAND"))
    return out


def prearm_failures(c: ArmContext) -> list[str]:
    """Readable reasons why arming is refused (empty: all checks pass)."""
    return [why for _, why in prearm_checks(c)]


def mode_denied(target: Mode, *, alt_ok: bool, have_offboard_sp: bool, armed: bool, landed: bool,
                battery_emergency: bool, via_command: bool = False, pos_ok: bool = False,
                have_mission: bool = False) -> str | None:
    """None if the transition to ``target`` is allowed, else the reason.  ``pos_ok``: a horizontal
    position estimate (and so a home, the estimator's origin) exists; ``have_mission``: a mission is stored."""
    if battery_emergency and target != Mode.AUTO_LAND:
        return "battery emergency: only AUTO.LAND"
    if target in MODES_NEED_ALT and not alt_ok:
        return "no altitude estimate"
    if target == Mode.AUTO_RTL:
        if not armed:
            return "not armed"
        if not pos_ok:
            return "no position estimate (no home)"
    if target in MODES_NEED_POS and not pos_ok:
        return "no position estimate"
    if target == Mode.AUTO_MISSION and not have_mission:
        return "no mission uploaded"
    if target == Mode.OFFBOARD and not have_offboard_sp:
        return "no offboard setpoint received"
    if target == Mode.POSCTL_ORBIT and not via_command:
        return "an orbit is started by DO_ORBIT"
    if target == Mode.AUTO_TAKEOFF and not via_command:
        if not armed:
            return "takeoff needs the vehicle armed"
        if not landed:
            return "already flying"
    return None


# ---------------------------------------------------------------------- land detector
_P = ParamFields(PARAMS)


@dataclass(frozen=True, slots=True)
class LandParams(RegistryParams):
    """Land detector: time the conditions must hold (s), max |vz| (m/s)."""

    lnd_time: float = _P("LND_TIME")
    vz_max: float = _P("LND_VZ_MAX")


@dataclass(slots=True)
class LandDetectorStatus:
    landed: bool = True
    maybe_landed: bool = True
    low_thrust: bool = True
    ground_contact: bool = False  # descending commanded, not moving (see the module docstring)
    t_contact: float = 0.0
    t_cond: float = 0.0
    t_landed: float = 0.0  # s landed while armed


class LandDetector:
    """See the module docstring; ``update(dt, ...)`` at the commander rate."""

    __slots__ = ("status", "params")

    def __init__(self, params: LandParams | None = None) -> None:
        self.status = LandDetectorStatus()
        self.params = params if params is not None else LandParams()

    def set_params(self, params: LandParams) -> None:
        self.params = params

    def reset(self, landed: bool = True) -> None:
        st = self.status
        st.landed = st.maybe_landed = landed
        st.ground_contact = False
        st.t_contact = 0.0
        st.t_cond = 0.0
        st.t_landed = 0.0

    def update(self, dt: float, armed: bool, collective: float, thr_min: float, thr_hover: float,
               vz: float, rate_max: float, alt: float, climbing: bool, descending: bool = False) -> bool:
        """Collective and thresholds in thrust space, vz m/s NED, rate_max rad/s, alt m above home;
        ``descending``: a climb-rate setpoint asks for a descent at 0.9·LND_SPEED or more."""
        st = self.status
        low = collective <= thr_min + 0.3 * (thr_hover - thr_min)
        st.low_thrust = low
        if not armed:
            st.landed = True
            st.maybe_landed = True
            st.ground_contact = False
            st.t_contact = 0.0
            st.t_cond = 0.0
            st.t_landed = 0.0
            return True
        still = abs(vz) < self.params.vz_max and rate_max < math.radians(20.0)
        if descending and abs(vz) < self.params.vz_max:
            st.t_contact += dt
            st.ground_contact = st.t_contact >= self.params.lnd_time / 3.0
        else:
            st.t_contact = 0.0
            st.ground_contact = False
        if st.landed:
            if collective > 0.9 * thr_hover and (climbing or alt > 0.5):
                st.landed = False
                st.maybe_landed = False
                st.t_cond = 0.0
                st.t_landed = 0.0
            else:
                st.t_landed += dt
            return st.landed
        if low and still:
            st.maybe_landed = True
            st.t_cond += dt
            if st.t_cond >= self.params.lnd_time:
                st.landed = True
                st.t_landed = 0.0
        else:
            st.maybe_landed = False
            st.t_cond = 0.0
        return st.landed


# ---------------------------------------------------------------------- the commander
class Commander:
    """Arming, modes, takeoff and landing on the Firmware's state; see the module docstring."""

    __slots__ = ("fw", "takeoff_alt", "t_armed_landed", "land_seen_airborne", "landed_state")

    def __init__(self, fw: Firmware) -> None:
        self.fw = fw
        self.takeoff_alt = 0.0  # m above home
        self.t_armed_landed = 0.0  # s landed while armed
        self.land_seen_airborne = False  # airborne since arming
        self.landed_state = mavlink.MAV_LANDED_STATE_ON_GROUND

    def update(self, dt: float) -> None:
        """At the commander rate: the land detector, auto-disarm, the landed state."""
        fw = self.fw
        e = fw.est.status
        a = fw.alt.params
        rmax = max(abs(e.p), abs(e.q), abs(e.r))
        was_landed = fw.land.status.landed
        sp = fw.sp
        descending = sp.v_kind == V_VZ and sp.vz >= 0.9 * fw.params["LND_SPEED"]
        landed = fw.land.update(dt, fw.armed, fw.collective, a.thr_min, a.thr_hover, e.vz, rmax,
                                e.alt, e.vz < -0.3, descending)
        if fw.armed:
            if landed and not was_landed:
                fw.say(mavlink.MAV_SEVERITY_INFO, "Landing detected")
            if not landed and was_landed:
                fw.say(mavlink.MAV_SEVERITY_INFO, "Takeoff detected")
            p = fw.params
            if landed:
                self.t_armed_landed += dt
                lim = p["COM_DISARM_LAND"] if self.land_seen_airborne else p["COM_DISARM_PRFL"]
                if lim > 0 and self.t_armed_landed >= lim and fw.mode != Mode.AUTO_TAKEOFF:
                    self.disarm_now("auto disarm: landed" if self.land_seen_airborne else "auto disarm: no takeoff")
            else:
                self.t_armed_landed = 0.0
                self.land_seen_airborne = True
        # landed state for EXTENDED_SYS_STATE
        if not fw.armed or landed:
            self.landed_state = (mavlink.MAV_LANDED_STATE_ON_GROUND if fw.mode != Mode.AUTO_TAKEOFF or not fw.armed
                                 else mavlink.MAV_LANDED_STATE_TAKEOFF)
        elif fw.mode == Mode.AUTO_TAKEOFF:
            self.landed_state = mavlink.MAV_LANDED_STATE_TAKEOFF
        elif fw.mode == Mode.AUTO_LAND or (fw.mode == Mode.AUTO_RTL and fw.rtl.landing) \
                or (fw.mode == Mode.AUTO_MISSION and fw.mission.landing):
            self.landed_state = mavlink.MAV_LANDED_STATE_LANDING
        else:
            self.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR

    def takeoff_progress(self) -> None:
        """At the commander rate: AUTO.TAKEOFF → AUTO.LOITER at the takeoff altitude."""
        if self.fw.mode == Mode.AUTO_TAKEOFF:
            alt = self.fw.est.status.alt
            if alt >= self.takeoff_alt - 0.3 or alt >= 0.98 * self.takeoff_alt:
                self.enter_mode(Mode.AUTO_LOITER, "takeoff complete")

    # ------------------------------------------------------------------ arming
    def prearm_failures(self) -> list[str]:
        """Why arming would be refused now (empty: ready)."""
        return [why for _, why in self.prearm_checks()]

    def prearm_checks(self) -> list[tuple[int, str]]:
        """The pre-arm checks failing now: (SYS_STATUS health bits each clears, reason)."""
        fw = self.fw
        b = fw.batt.status
        e = fw.est.status
        sp = fw.sp
        ctx = ArmContext(battery_v=b.voltage_filt, battery_present=b.valid,
                         n_cells=fw.batt.params.n_cells, arm_cell_v=fw.batt.params.arm_v,
                         battery_level=int(b.level), att_converged=e.attitude_converged,
                         alt_converged=e.alt_converged, imu_fresh=not fw.failsafe.sensor_stale and fw.last_imu_us >= 0,
                         mode=fw.mode, throttle=sp.sticks[2] if sp.have_sticks else 0.0)
        return prearm_checks(ctx)

    def arm(self, force: bool = False) -> tuple[bool, str]:
        """ARM: returns (accepted, reason)."""
        fw = self.fw
        if fw.armed:
            return True, "already armed"
        fails = self.prearm_failures()
        if fails and not force:
            texts = ["Preflight Fail: " + why for why in fails]
            for text in texts:  # every reason, one STATUSTEXT each (as PX4 says them)
                fw.say(mavlink.MAV_SEVERITY_CRITICAL, text)
            return False, texts[0]
        fw.armed = True
        self.land_seen_airborne = False
        self.t_armed_landed = 0.0
        fw.land.reset(True)
        fw.rate.reset()
        fw.att.reset()
        fw.alt.reset()
        fw.pos.reset()
        e = fw.est.status
        sp = fw.sp
        sp.z = e.z
        sp.x, sp.y = e.x, e.y
        sp.yaw = e.yaw
        fw.say(mavlink.MAV_SEVERITY_INFO, "Armed" + (" (forced)" if fails else "") + f" in {MODE_NAMES[fw.mode]}")
        if fw.mode == Mode.AUTO_MISSION:  # arming in AUTO.MISSION starts the mission
            fw.mission.start()
        return True, "armed"

    def disarm(self, force: bool = False) -> tuple[bool, str]:
        """DISARM: refused in the air unless forced; returns (accepted, reason)."""
        fw = self.fw
        if not fw.armed:
            return True, "already disarmed"
        if not fw.land.status.landed and not force:
            reason = "Disarming denied: not landed"
            fw.say(mavlink.MAV_SEVERITY_CRITICAL, reason)
            return False, reason
        self.disarm_now("command" + (" (forced)" if force else ""))
        return True, "disarmed"

    def disarm_now(self, why: str) -> None:
        """Disarm without checks (motors off); AUTO.LAND and AUTO.TAKEOFF become AUTO.LOITER."""
        fw = self.fw
        fw.armed = False
        fw.failsafe.disarmed()
        m = fw.motor
        m[0] = m[1] = m[2] = m[3] = 0.0
        fw.say(mavlink.MAV_SEVERITY_INFO, f"Disarmed: {why}")
        fw.mission.landed_disarmed()
        prev = fw.mode
        if prev in (Mode.AUTO_LAND, Mode.AUTO_TAKEOFF, Mode.AUTO_RTL):
            fw.mode = Mode.AUTO_LOITER
            self._takeoff_climb(prev, fw.mode)

    # ------------------------------------------------------------------ modes
    def set_mode(self, mode: Mode, via_command: bool = False) -> tuple[bool, str]:
        """A mode request from a GCS (``via_command``: from the command that starts the mode,
        DO_ORBIT): (accepted, reason)."""
        fw = self.fw
        if mode == fw.mode:
            return True, "mode unchanged"
        e = fw.est.status
        why = mode_denied(mode, alt_ok=e.alt_valid, have_offboard_sp=fw.sp.ob_have_sp, armed=fw.armed,
                          via_command=via_command,
                          landed=fw.land.status.landed, pos_ok=e.xy_valid, have_mission=bool(fw.plans.mission.items),
                          battery_emergency=fw.batt.status.level >= BatteryLevel.EMERGENCY and fw.armed)
        if why is not None:
            reason = f"Mode {MODE_NAMES[mode]} denied: {why}"
            fw.say(mavlink.MAV_SEVERITY_WARNING, reason)
            return False, reason
        if mode == Mode.AUTO_TAKEOFF:
            return self.takeoff(None)
        self.enter_mode(mode, "command")
        return True, "ok"

    def enter_mode(self, mode: Mode, why: str) -> None:
        """Switch to ``mode`` without checks (the checks are the caller's), bumplessly."""
        fw = self.fw
        prev = fw.mode
        fw.mode = mode
        fw.sp.mode_entered(prev, mode)
        if mode == Mode.OFFBOARD:
            fw.failsafe.offboard_hold_t = -1.0
        self._takeoff_climb(prev, mode)
        fw.say(mavlink.MAV_SEVERITY_INFO, f"Mode {MODE_NAMES[mode]} ({why})")
        if mode == Mode.AUTO_RTL:
            fw.rtl.start()  # after the mode's own text: "RTL: climbing to 60 m"
        if prev == Mode.AUTO_MISSION and mode != prev:
            fw.mission.pause()
        if mode == Mode.AUTO_MISSION and fw.armed:
            fw.mission.start()

    def altitude_params(self, reg: ParamRegistry) -> AltitudeParams:
        """The altitude controller's parameters: ALT_*, and in AUTO.TAKEOFF the climb limited to
        MPC_TKO_SPEED (m/s) when that is below ALT_VEL_UP (PX4's takeoff speed)."""
        p = AltitudeParams.from_registry(reg)
        tko = reg["MPC_TKO_SPEED"]
        if self.fw.mode == Mode.AUTO_TAKEOFF and tko < p.vel_up:
            p = replace(p, vel_up=tko)
        return p

    def _takeoff_climb(self, prev: Mode, mode: Mode) -> None:
        """Into or out of AUTO.TAKEOFF: the altitude controller's climb limit follows (only when
        MPC_TKO_SPEED is below ALT_VEL_UP is there anything to change)."""
        fw = self.fw
        if (prev == Mode.AUTO_TAKEOFF) != (mode == Mode.AUTO_TAKEOFF) \
                and fw.params["MPC_TKO_SPEED"] < fw.params["ALT_VEL_UP"]:
            fw.alt.set_params(self.altitude_params(fw.params))

    # ------------------------------------------------------------------ takeoff and land
    def takeoff(self, alt_m: float | None) -> tuple[bool, str]:
        """NAV_TAKEOFF to alt_m (m above home; None/NaN: MIS_TAKEOFF_ALT); disarmed, it selects
        AUTO.TAKEOFF and the climb starts on arming."""
        fw = self.fw
        if alt_m is None or (isinstance(alt_m, float) and math.isnan(alt_m)):
            alt_m = fw.params["MIS_TAKEOFF_ALT"]
        d = fw.params.definition("MIS_TAKEOFF_ALT")
        if not (math.isfinite(alt_m) and d.min <= alt_m <= d.max):
            fw.rejected_setpoints += 1
            reason = f"Takeoff denied: altitude {alt_m:g} m outside {d.min:g}..{d.max:g} m"
            fw.say(mavlink.MAV_SEVERITY_WARNING, reason)
            return False, reason
        if not fw.armed:
            # as PX4: a takeoff commanded on the ground selects AUTO.TAKEOFF, and the climb starts
            # when the vehicle is armed (QGroundControl sends NAV_TAKEOFF, then ARM)
            fails = self.prearm_failures()
            if fails:
                texts = ["Takeoff denied: " + why for why in fails]
                for text in texts:
                    fw.say(mavlink.MAV_SEVERITY_WARNING, text)
                return False, texts[0]
        why = mode_denied(Mode.AUTO_TAKEOFF, alt_ok=fw.est.status.alt_valid, have_offboard_sp=False,
                          armed=True, landed=True, via_command=True,
                          battery_emergency=fw.batt.status.level >= BatteryLevel.CRITICAL)
        if why is not None:
            reason = f"Takeoff denied: {why}"
            fw.say(mavlink.MAV_SEVERITY_WARNING, reason)
            return False, reason
        self.takeoff_alt = float(alt_m)
        e = fw.est.status
        sp = fw.sp
        sp.x, sp.y, sp.yaw = e.x, e.y, e.yaw
        fw.alt.reset()
        self.enter_mode(Mode.AUTO_TAKEOFF, f"takeoff to {alt_m:.1f} m")
        return True, "ok"

    def land_now(self) -> tuple[bool, str]:
        """NAV_LAND: AUTO.LAND here."""
        if not self.fw.armed:
            return False, "Land denied: not armed"
        return self.set_mode(Mode.AUTO_LAND)
