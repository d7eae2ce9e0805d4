"""AUTO.RTL, as PX4 flies it: climb to RTL_RETURN_ALT (m above home) if lower, fly home at the
position controller's speed limit (POS_VEL_MAX, PX4's cruise MPC_XY_CRUISE, 5 m/s), descend to
RTL_DESCEND_ALT, wait RTL_LAND_DELAY s (−1: hover there for ever), then land as AUTO.LAND does
(its descent, ``Setpoints``) and disarm after landing (the commander's auto-disarm).

Entered on the ground (armed, landed) it does not take off: straight to LAND, and the
auto-disarm.  Home is the estimator's origin: NED x = y = 0 (the first GPS fix) at z = 0 (the home altitude).
Each phase says itself on entry as a STATUSTEXT ("RTL: climbing to 60 m", ...).  The phase logic
runs at the commander rate (``update``); ``Setpoints`` turns it into setpoints.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

from fc_firmware.params import ParamDef
from simlink import mavlink

if TYPE_CHECKING:
    from fc_firmware.firmware import Firmware

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("RTL_RETURN_ALT", 60.0, 0.0, 150.0, "m", "AUTO.RTL: return at least this high above home"),
    ParamDef("RTL_DESCEND_ALT", 30.0, 2.0, 100.0, "m", "AUTO.RTL: descend to this height above home"),
    ParamDef("RTL_LAND_DELAY", 0.0, -1.0, 300.0, "s", "AUTO.RTL: hover this long before landing (-1: forever)"),
)

CLIMB, RETURN, DESCEND, LOITER, LAND = "CLIMB", "RETURN", "DESCEND", "LOITER", "LAND"
ALT_RAD = 0.8  # m, altitude acceptance (PX4's NAV_MC_ALT_RAD)
HOME_RAD = 0.5  # m, home reached horizontally within this
HOME_V = 0.5  # m/s, and this slow


class Rtl:
    """The RTL state machine: ``start()`` on entering AUTO.RTL, ``update(dt)`` at the commander
    rate; ``phase``, the horizontal target ``x``, ``y`` (m NED) and the altitude target ``z``
    (m NED; in LAND the descent is AUTO.LAND's)."""

    __slots__ = ("fw", "phase", "return_z", "t_loiter", "x", "y", "z")

    def __init__(self, fw: Firmware) -> None:
        self.fw = fw
        self.phase = CLIMB
        self.x = self.y = self.z = 0.0
        self.t_loiter = 0.0
        self.return_z = 0.0

    @property
    def landing(self) -> bool:
        """In the LAND phase: the setpoints are AUTO.LAND's descent."""
        return self.phase == LAND

    def start(self) -> None:
        """Enter AUTO.RTL where the vehicle is (x, y the stop point)."""
        from fc_firmware.setpoints import stop_point
        fw = self.fw
        e = fw.est.status
        ret = fw.params["RTL_RETURN_ALT"]
        self.x, self.y = stop_point(e)
        fw.sp.yaw = e.yaw
        if fw.land.status.landed:  # as PX4: armed on the ground, RTL does not take off
            self.z = e.z
            self._enter(LAND, "already landed, not taking off")
        elif e.alt < ret - ALT_RAD:
            self.return_z = -ret
            self._enter(CLIMB, f"climbing to {ret:.0f} m")
            self.z = self.return_z
        else:
            self.return_z = min(e.z, -ret)
            self._enter_return()

    def _enter(self, phase: str, what: str) -> None:
        self.phase = phase
        self.fw.say(mavlink.MAV_SEVERITY_INFO, f"RTL: {what}")

    def _enter_return(self) -> None:
        self.x = self.y = 0.0
        self.z = self.return_z
        self._enter(RETURN, f"returning at {-self.return_z:.0f} m")

    def update(self, dt: float) -> None:
        fw = self.fw
        e = fw.est.status
        p = fw.params
        if self.phase == CLIMB:
            if e.alt >= -self.return_z - ALT_RAD:
                self._enter_return()
        elif self.phase == RETURN:
            if math.hypot(e.x, e.y) < HOME_RAD and math.hypot(e.vx, e.vy) < HOME_V:
                self.z = -min(p["RTL_DESCEND_ALT"], -self.return_z)
                self._enter(DESCEND, f"descending to {-self.z:.0f} m")
        elif self.phase == DESCEND:
            if e.alt <= -self.z + ALT_RAD:
                delay = p["RTL_LAND_DELAY"]
                if delay == 0.0:
                    self._enter(LAND, "landing")
                else:
                    self.t_loiter = 0.0
                    self._enter(LOITER, "hovering until told otherwise" if delay < 0 else f"waiting {delay:g} s")
        elif self.phase == LOITER:
            delay = p["RTL_LAND_DELAY"]
            self.t_loiter += dt
            if 0.0 <= delay <= self.t_loiter:
                self._enter(LAND, "landing")
