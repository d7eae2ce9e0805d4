"""Flight modes and their PX4 custom_mode encoding.

custom_mode = main_mode << 16 | sub_mode << 24 (PX4's px4_custom_mode union), so QGroundControl
and MAVSDK decode the heartbeat as they do for PX4.

| mode         | sticks / setpoint source                       | thrust                   |
|--------------|-------------------------------------------------|--------------------------|
| MANUAL, ACRO | MANUAL_CONTROL x/y/r → body rates               | MANUAL_CONTROL z direct  |
| STABILIZED   | MANUAL_CONTROL x/y → roll/pitch angles, r → yaw rate | z direct            |
| ALTCTL       | as STABILIZED; z stick → climb rate, centred holds altitude | altitude controller |
| OFFBOARD     | SET_ATTITUDE_TARGET (rates and/or attitude) or SET_POSITION_TARGET_LOCAL_NED | from the message, or the altitude controller when the thrust field is ignored |
| AUTO_TAKEOFF | climb to the takeoff altitude (at most MPC_TKO_SPEED), level, then AUTO_LOITER | altitude controller |
| AUTO_LOITER  | hold altitude and position                      | altitude controller      |
| AUTO_LAND    | descend at ALT_VEL_DN (LND_SPEED below LND_ALT_SLOW), level, disarm when landed | altitude controller |
| AUTO_RTL     | climb to RTL_RETURN_ALT, fly home, descend to RTL_DESCEND_ALT, land (``fc_firmware.navigator.rtl``) | altitude controller |
| AUTO_MISSION | the stored mission, item by item (``fc_firmware.navigator.mission``) | altitude controller |
| POSCTL       | sticks → horizontal velocity (centred: hold position), throttle → climb rate | altitude controller |
| POSCTL_ORBIT | circle a centre (DO_ORBIT)                       | altitude controller      |
"""
from __future__ import annotations

from enum import IntEnum


class Mode(IntEnum):
    MANUAL = 0
    ACRO = 1
    STABILIZED = 2
    ALTCTL = 3
    OFFBOARD = 4
    AUTO_TAKEOFF = 5
    AUTO_LOITER = 6
    AUTO_LAND = 7
    AUTO_RTL = 8
    POSCTL = 9
    POSCTL_ORBIT = 10
    AUTO_MISSION = 11


# PX4 main modes / AUTO sub modes
PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6, "STABILIZED": 7}
PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}
PX4_POSCTL_SUB = {"POSCTL": 0, "ORBIT": 1}

_M, _A = PX4_MAIN, PX4_AUTO_SUB
_ENCODE = {  # Mode -> (main mode, sub mode)
    Mode.MANUAL: (_M["MANUAL"], 0), Mode.ALTCTL: (_M["ALTCTL"], 0), Mode.ACRO: (_M["ACRO"], 0),
    Mode.OFFBOARD: (_M["OFFBOARD"], 0), Mode.STABILIZED: (_M["STABILIZED"], 0),
    Mode.AUTO_TAKEOFF: (_M["AUTO"], _A["TAKEOFF"]), Mode.AUTO_LOITER: (_M["AUTO"], _A["LOITER"]),
    Mode.AUTO_LAND: (_M["AUTO"], _A["LAND"]), Mode.AUTO_RTL: (_M["AUTO"], _A["RTL"]),
    Mode.POSCTL: (_M["POSCTL"], 0), Mode.POSCTL_ORBIT: (_M["POSCTL"], PX4_POSCTL_SUB["ORBIT"]),
    Mode.AUTO_MISSION: (_M["AUTO"], _A["MISSION"]),
}
_DECODE = {v: k for k, v in _ENCODE.items()}

# display names as PX4 / QGC show them
MODE_NAMES = {
    Mode.MANUAL: "MANUAL", Mode.ACRO: "ACRO", Mode.STABILIZED: "STABILIZED", Mode.ALTCTL: "ALTCTL",
    Mode.OFFBOARD: "OFFBOARD", Mode.AUTO_TAKEOFF: "AUTO.TAKEOFF", Mode.AUTO_LOITER: "AUTO.LOITER",
    Mode.AUTO_LAND: "AUTO.LAND", Mode.AUTO_RTL: "AUTO.RTL", Mode.POSCTL: "POSCTL",
    Mode.POSCTL_ORBIT: "POSCTL.ORBIT", Mode.AUTO_MISSION: "AUTO.MISSION",
}


def px4_custom_mode(mode: Mode) -> int:
    main, sub = _ENCODE[mode]
    return (main << 16) | (sub << 24)


def mode_from_px4(custom_mode: int) -> Mode | None:
    """Decode a PX4 custom_mode; None if this firmware does not provide that mode."""
    main = (int(custom_mode) >> 16) & 0xFF
    sub = (int(custom_mode) >> 24) & 0xFF
    if main not in (PX4_MAIN["AUTO"], PX4_MAIN["POSCTL"]):
        sub = 0
    return _DECODE.get((main, sub))


def mode_from_name(name: str) -> Mode | None:
    """'ALTCTL', 'auto.land', 'AUTO_LAND', 'land', 'hold', 'takeoff', ... → Mode (None if unknown)."""
    n = name.strip().upper().replace(".", "_").replace("-", "_")
    aliases = {"LAND": Mode.AUTO_LAND, "TAKEOFF": Mode.AUTO_TAKEOFF, "LOITER": Mode.AUTO_LOITER,
               "HOLD": Mode.AUTO_LOITER, "AUTO_HOLD": Mode.AUTO_LOITER, "STAB": Mode.STABILIZED,
               "ALTITUDE": Mode.ALTCTL, "ALT_HOLD": Mode.ALTCTL, "RTL": Mode.AUTO_RTL,
               "RETURN": Mode.AUTO_RTL, "MISSION": Mode.AUTO_MISSION, "AUTO": Mode.AUTO_MISSION,
               "POSITION": Mode.POSCTL, "ORBIT": Mode.POSCTL_ORBIT}
    if n in aliases:
        return aliases[n]
    try:
        return Mode[n]
    except KeyError:
        return None
