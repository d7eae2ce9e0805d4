"""Commander pieces: pre-arm checks, mode transition rules, land detector.

Arming (``Firmware.arm``): every pre-arm check must pass unless forced (MAVLink's magic
21196 in ARM_DISARM param2).  Checks, each failing with a readable reason:
  battery voltage at or above BAT_ARM_V per cell · cells (and a battery reading present);
  battery level not CRITICAL or EMERGENCY;
  attitude estimate converged (and the altitude estimate for ALTCTL/AUTO/OFFBOARD);
  IMU data fresh (a sensor frame with IMU fields in the last FS_SENS_TO s);
  throttle low (below 10 %) in MANUAL, ACRO and STABILIZED;
  not in AUTO.LAND.
Disarming in the air is refused unless forced.

Mode transitions (``mode_denied``): a mode needing an altitude estimate (ALTCTL, OFFBOARD,
AUTO.*) is refused without one; OFFBOARD is refused unless a setpoint arrived (PX4 rule: stream
setpoints before switching); AUTO.TAKEOFF is entered only by the takeoff command while armed and
landed; any mode but AUTO.LAND is refused while the battery is at EMERGENCY.

Land detector (PX4-like): landed when, for LND_TIME s continuously, the collective is low (at
or below thr_min + 0.3·(hover − thr_min)), |vz| < LND_VZ_MAX and all body rates < 20 deg/s.
Airborne again when the collective rises above hover·0.9 while the vehicle climbs or the
altitude is above 0.5 m.  Landed → auto-disarm after COM_DISARM_LAND s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from fc_firmware.modes import Mode
from fc_firmware.params import ParamDef

FORCE_MAGIC = 21196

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
    ParamDef("MPC_TKO_SPEED", 3.0, 0.3, 10.0, "m/s", "Takeoff climb speed"),
    ParamDef("FS_SENS_TO", 0.2, 0.02, 5.0, "s", "IMU data older than this is stale"),
    ParamDef("FS_SENS_THR", 0.85, 0.0, 1.0, "", "Blind descent collective (fraction of hover) on IMU loss"),
    ParamDef("FS_SENS_DISARM", 5.0, 0.5, 60.0, "s", "Disarm after this long without IMU data"),
    ParamDef("FS_GYRO_STUCK_T", 0.2, 0.02, 5.0, "s", "Gyro output unchanged this long in flight: IMU failed"),
    ParamDef("FS_BARO_STUCK_T", 1.0, 0.1, 10.0, "s", "Baro output unchanged this long in flight: baro failed"),
    ParamDef("ALT_RATE_HZ", 100.0, 20.0, 250.0, "Hz", "Altitude / position controller rate"),
    ParamDef("ATT_RATE_HZ", 250.0, 50.0, 1000.0, "Hz", "Attitude controller rate"),
)

MODES_NEED_ALT = (Mode.ALTCTL, Mode.OFFBOARD, Mode.AUTO_TAKEOFF, Mode.AUTO_LOITER, Mode.AUTO_LAND)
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


def prearm_failures(c: ArmContext) -> list[str]:
    """Readable reasons why arming is refused (empty: all checks pass)."""
    out = []
    if not c.battery_present:
        out.append("no battery reading")
    elif not c.battery_v >= c.arm_cell_v * c.n_cells:
        out.append(f"battery {c.battery_v:.2f} V below arming voltage {c.arm_cell_v * c.n_cells:.2f} V")
    if c.battery_level >= 2:
        out.append("battery level critical")
    if not c.imu_fresh:
        out.append("IMU data stale")
    if not c.att_converged:
        out.append("attitude estimate not converged")
    if c.mode in MODES_NEED_ALT and not c.alt_converged:
        out.append("altitude estimate not converged")
    if c.mode in MANUAL_THROTTLE_MODES and c.throttle > 0.1:
        out.append(f"throttle not low ({c.throttle * 100:.0f} %)")
    if c.mode == Mode.AUTO_LAND:
        out.append("mode AUTO.LAND")
    return out


def mode_denied(target: Mode, *, alt_ok: bool, have_offboard_sp: bool, armed: bool, landed: bool,
                battery_emergency: bool, via_command: bool = False) -> str | None:
    """None if the transition to ``target`` is allowed, else the reason."""
    if battery_emergency and target != Mode.AUTO_LAND:
        return "battery emergency: only AUTO.LAND"
    if target in MODES_NEED_ALT and not alt_ok:
        return "no altitude estimate"
    if target == Mode.OFFBOARD and not have_offboard_sp:
        return "no offboard setpoint received"
    if target == Mode.AUTO_TAKEOFF and not via_command:
        if not armed:
            return "takeoff needs the vehicle armed"
        if not landed:
            return "already flying"
    return None


@dataclass(slots=True)
class LandDetectorStatus:
    landed: bool = True
    maybe_landed: bool = True
    low_thrust: bool = True
    t_cond: float = 0.0
    t_landed: float = 0.0  # s landed while armed


class LandDetector:
    """See the module docstring; ``update(dt, ...)`` at the commander rate."""

    __slots__ = ("status", "lnd_time", "vz_max")

    def __init__(self) -> None:
        self.status = LandDetectorStatus()
        self.lnd_time = 1.0
        self.vz_max = 0.3

    def reset(self, landed: bool = True) -> None:
        st = self.status
        st.landed = st.maybe_landed = landed
        st.t_cond = 0.0
        st.t_landed = 0.0

    def update(self, dt: float, armed: bool, collective: float, thr_min: float, thr_hover: float,
               vz: float, rate_max: float, alt: float, climbing: bool) -> bool:
        st = self.status
        low = collective <= thr_min + 0.3 * (thr_hover - thr_min)
        st.low_thrust = low
        if not armed:
            st.landed = True
            st.maybe_landed = True
            st.t_cond = 0.0
            st.t_landed = 0.0
            return True
        still = abs(vz) < self.vz_max and rate_max < math.radians(20.0)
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
            if st.t_cond >= self.lnd_time:
                st.landed = True
                st.t_landed = 0.0
        else:
            st.maybe_landed = False
            st.t_cond = 0.0
        return st.landed
