"""The geofence, as PX4 keeps it: the fence store's areas and two distances around home, a breach
check at the commander rate, and the check that refuses targets outside.

Areas: the fence store's polygons (items 5001 inclusion / 5002 exclusion, one item per vertex,
p1 = vertex count) and circles (5003 inclusion / 5004 exclusion, p1 = radius m), latitude and
longitude (degE7) turned into NED x, y m from the navigation origin (``Firmware.nav_origin``,
home); rebuilt when the store or the origin changes.  GF_MAX_HOR_DIST (m from home) and
GF_MAX_VER_DIST (m above home) add a cylinder; 0 turns each off.  A point is inside when it is
in an inclusion area (if there is any: their union), in no exclusion area and within both
distances (PX4's rule).

Breach (:meth:`Geofence.update`, armed and airborne, horizontal position valid): the position,
and with GF_PREDICT its stop point (braking at ``setpoints.BRAKE_ACC`` m/s², horizontally
``setpoints.stop_point``, vertically the same deceleration), outside.  Acted on once per
breach, as GF_ACTION says (1 warn, 2 hold = AUTO.LOITER, 3 AUTO.RTL, 4 terminate = disarm,
5 AUTO.LAND), with a STATUSTEXT; the breach clears once both are inside again.  The hold point
(also where AUTO.LAND descends and AUTO.RTL climbs) is the stop point if inside, else the
position if inside, else the last position from which the stop point was inside too (so not on
the edge, where the estimate's noise would breach again).  In AUTO.RTL the return altitude is
kept below GF_MAX_VER_DIST.  A landing (AUTO.LAND) is not interrupted by hold or RTL; under a
battery emergency only terminate and land act.

Targets (:meth:`Geofence.check_target`, DO_REPOSITION; :meth:`Geofence.check_mission`, a mission
upload): refused outside the fence unless GF_ACTION is 0 or 1 (as PX4's navigator).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

from fc_firmware.battery_monitor import BatteryLevel
from fc_firmware.modes import Mode
from fc_firmware.navigator import rtl as rtl_mod
from fc_firmware.navigator.plan import CIRCLES, FENCE, GLOBAL_FRAMES, POLYGONS
from fc_firmware.params import ParamDef
from fc_firmware.setpoints import BRAKE_ACC, BRAKE_D_MAX, stop_point
from simlink import mavlink
from simlink.geo import latlon_to_ned

if TYPE_CHECKING:
    from fc_firmware.firmware import Firmware

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("GF_ACTION", 2, 0, 5, "", "Geofence breach: 0 none 1 warn 2 hold 3 RTL 4 terminate 5 land", "int"),
    ParamDef("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "m", "Geofence: max horizontal distance from home (0: off)"),
    ParamDef("GF_MAX_VER_DIST", 0.0, 0.0, 1000.0, "m", "Geofence: max height above home (0: off)"),
    ParamDef("GF_PREDICT", 1, 0, 1, "", "Geofence: act on the predicted stop point too", "int"),
)
NONE, WARN, HOLD, RTL, TERMINATE, LAND = 0, 1, 2, 3, 4, 5
_SAYS = {WARN: "", HOLD: ", holding", RTL: ", returning", TERMINATE: ", terminating", LAND: ", landing"}
RTL_MARGIN_M = 2.0  # m: AUTO.RTL returns at least this far below GF_MAX_VER_DIST
_C = mavlink
_POSITION_ITEMS = frozenset((_C.MAV_CMD_NAV_WAYPOINT, _C.MAV_CMD_NAV_LOITER_TIME, _C.MAV_CMD_NAV_LOITER_UNLIM,
                             _C.MAV_CMD_NAV_LAND, _C.MAV_CMD_NAV_TAKEOFF))
_RELATIVE = frozenset((_C.MAV_FRAME_GLOBAL_RELATIVE_ALT, _C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))


def in_polygon(x: float, y: float, xs: tuple[float, ...], ys: tuple[float, ...]) -> bool:
    """Whether (x, y) is inside the polygon of vertices (xs[k], ys[k]) (even-odd rule)."""
    inside = False
    n = len(xs)
    j = n - 1
    for i in range(n):
        yi, yj = ys[i], ys[j]
        if (yi > y) != (yj > y) and x < (xs[j] - xs[i]) * (y - yi) / (yj - yi) + xs[i]:
            inside = not inside
        j = i
    return inside


class Geofence:
    """The fence of ``fw.plans[FENCE]`` and GF_*; see the module docstring.  ``update(dt)`` at the
    commander rate; ``breach`` is the reason of the breach in progress (None: inside)."""

    __slots__ = ("_acted", "_items", "_last_inside", "_origin", "_rtl_said", "action", "breach", "circles", "fw",
                 "max_hor", "max_ver", "polygons", "predict")

    def __init__(self, fw: Firmware) -> None:
        self.fw = fw
        self.polygons: list[tuple[bool, int, tuple[float, ...], tuple[float, ...]]] = []  # (inclusion, seq, xs, ys)
        self.circles: list[tuple[bool, int, float, float, float]] = []  # (inclusion, seq, x, y, radius m)
        self.breach: str | None = None
        self._acted = False
        self._items: tuple = ()
        self._origin: tuple[float, float] | None = None
        self._last_inside: tuple[float, float, float] | None = None  # (x, y m NED, m above home), stop point inside too
        self._rtl_said = False
        fw.params.subscribe(self.set_params, [d.name for d in PARAMS])

    def set_params(self, reg) -> None:
        self.action = int(reg["GF_ACTION"])
        self.max_hor = float(reg["GF_MAX_HOR_DIST"])
        self.max_ver = float(reg["GF_MAX_VER_DIST"])
        self.predict = bool(reg["GF_PREDICT"])
        self._last_inside = None  # of other distances

    # ------------------------------------------------------------------ the areas
    @property
    def exists(self) -> bool:
        """A fence item is stored or a GF_MAX_* distance is set."""
        return bool(self.fw.plans[FENCE].items) or self.max_hor > 0.0 or self.max_ver > 0.0

    @property
    def enabled(self) -> bool:
        """A fence exists and a breach is acted on (GF_ACTION > 0)."""
        return self.action != NONE and self.exists

    def _build(self, origin: tuple[float, float] | None) -> None:
        """The store's areas in NED m from ``origin`` (lat, lon deg), if they changed since last time."""
        items = self.fw.plans[FENCE].items
        if (items is self._items or items == self._items) and origin == self._origin:
            return
        self._items, self._origin = items, origin
        self.polygons, self.circles = [], []
        self._last_inside = None  # of another fence
        if origin is None:
            return
        lat0, lon0 = origin
        n, k = len(items), 0
        while k < n:
            it = items[k]
            if it.command in POLYGONS:
                m = int(it.param1) if math.isfinite(it.param1) and it.param1 >= 3 else 1
                group = items[k:k + m]
                if m >= 3 and len(group) == m and all(g.command == it.command for g in group):
                    pts = [latlon_to_ned(g.lat_deg, g.lon_deg, lat0, lon0) for g in group]
                    self.polygons.append((it.command == _C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, it.seq,
                                          tuple(p[0] for p in pts), tuple(p[1] for p in pts)))
                k += m
                continue
            if it.command in CIRCLES and math.isfinite(it.param1) and it.param1 > 0.0:
                x, y = latlon_to_ned(it.lat_deg, it.lon_deg, lat0, lon0)
                self.circles.append((it.command == _C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, it.seq, x, y,
                                     float(it.param1)))
            k += 1

    def _vertical(self, alt: float) -> str | None:
        if self.max_ver > 0.0 and alt > self.max_ver:
            return f"{alt:.1f} m above home, max {self.max_ver:g} m"
        return None

    def _horizontal(self, x: float, y: float) -> str | None:
        if self.max_hor > 0.0:
            d = math.hypot(x, y)
            if d > self.max_hor:
                return f"{d:.1f} m from home, max {self.max_hor:g} m"
        had_inclusion = inside_inclusion = False
        for inc, seq, xs, ys in self.polygons:
            inside = in_polygon(x, y, xs, ys)
            if inc:
                had_inclusion = True
                inside_inclusion = inside_inclusion or inside
            elif inside:
                return f"inside exclusion polygon (item {seq})"
        for inc, seq, cx, cy, r in self.circles:
            inside = math.hypot(x - cx, y - cy) <= r
            if inc:
                had_inclusion = True
                inside_inclusion = inside_inclusion or inside
            elif inside:
                return f"inside exclusion circle (item {seq})"
        if had_inclusion and not inside_inclusion:
            return "outside the inclusion fence"
        return None

    def check_point(self, x: float, y: float, alt: float, origin: tuple[float, float] | None = None) -> str | None:
        """None if NED (x, y) m from ``origin`` (lat, lon deg; None: the navigation origin) at
        ``alt`` m above home is inside the fence, else why not."""
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(alt)):
            return "position not finite"
        self._build(origin if origin is not None else self.fw.nav_origin)
        return self._vertical(alt) or self._horizontal(x, y)

    # ------------------------------------------------------------------ targets
    def _refusing(self) -> bool:
        return self.action not in (NONE, WARN) and self.exists

    def check_target(self, x: float | None, y: float | None, alt: float | None,
                     origin: tuple[float, float] | None = None) -> str | None:
        """DO_REPOSITION's target, NED x, y m from ``origin`` (None: the stop point) at ``alt`` m
        above home (None: the present altitude): None if allowed, else why it is refused."""
        if not self._refusing():
            return None
        e = self.fw.est.status
        if x is None or y is None:
            x, y = stop_point(e)
            origin = None
        why = self.check_point(x, y, -min(e.z, 0.0) if alt is None else alt, origin)
        return None if why is None else f"target outside the geofence ({why})"

    def check_mission(self, items, origin: tuple[float, float] | None = None) -> str | None:
        """None if every position item of a mission is inside the fence (altitudes: frames 3/6
        above home, 0/5 AMSL from ``Firmware.home_amsl``; a takeoff's position is where it is
        flown from, so only its altitude counts, a landing's only its position), else why not."""
        if not self._refusing():
            return None
        fw = self.fw
        self._build(origin if origin is not None else fw.nav_origin)
        origin = self._origin
        tko = fw.params["MIS_TAKEOFF_ALT"]
        for it in items:
            c = it.command
            if c not in _POSITION_ITEMS or it.frame not in GLOBAL_FRAMES:
                continue
            alt = it.z if it.frame in _RELATIVE else it.z - fw.home_amsl
            if not math.isfinite(alt):
                return f"item {it.seq} altitude not finite"
            why = None
            if c == _C.MAV_CMD_NAV_TAKEOFF:
                why = self._vertical(max(alt, tko))
            else:
                if c != _C.MAV_CMD_NAV_LAND:
                    why = self._vertical(alt)
                if why is None and origin is not None:
                    why = self._horizontal(*latlon_to_ned(it.lat_deg, it.lon_deg, origin[0], origin[1]))
            if why is not None:
                return f"item {it.seq} outside geofence"
        return None

    # ------------------------------------------------------------------ the breach check
    def update(self, dt: float) -> None:
        """At the commander rate: the breach check and, once per breach, GF_ACTION."""
        fw = self.fw
        e = fw.est.status
        if not self.exists or not e.xy_valid:
            if self.breach is not None:
                self.breach, self._acted = None, False
            return
        alt = -e.z
        why = self.check_point(e.x, e.y, alt)
        sx, sy = stop_point(e)
        s_alt = alt + min(max(-e.vz, 0.0) ** 2 / (2.0 * BRAKE_ACC), BRAKE_D_MAX)
        s_why = self.check_point(sx, sy, s_alt)
        if why is None and s_why is None:  # it could stop inside from here: a hold point off the edge
            self._last_inside = (e.x, e.y, alt)
        if why is None and (s_why is None or not self.predict):
            self.breach, self._acted = None, False
        else:
            self.breach = why or f"predicted {s_why}"
        if fw.armed and fw.mode == Mode.AUTO_RTL:
            self._limit_rtl()
        else:
            self._rtl_said = False
        if not fw.armed:
            self._acted = False
            return
        if self.breach is None or self._acted or fw.land.status.landed or fw.failsafe.blind_descent:
            return
        self._acted = True
        self._act((sx, sy, s_alt) if s_why is None else (e.x, e.y, alt) if why is None else self._last_inside)

    def _act(self, hold: tuple[float, float, float] | None) -> None:
        """GF_ACTION on the breach ``self.breach``; ``hold`` (x, y m NED, altitude m above home) is
        inside the fence (None: no inside point known, hold where the mode puts it)."""
        fw = self.fw
        act = self.action
        if act == NONE:
            return
        keep_landing = fw.mode == Mode.AUTO_LAND and act in (HOLD, RTL)
        emergency = fw.batt.status.level >= BatteryLevel.EMERGENCY and act in (HOLD, RTL)
        if keep_landing or emergency:
            fw.say(mavlink.MAV_SEVERITY_CRITICAL, f"Geofence: {self.breach}, landing continues")
            return
        fw.say(mavlink.MAV_SEVERITY_CRITICAL, f"Geofence: {self.breach}{_SAYS[act]}")
        cmd = fw.commander
        if act == TERMINATE:
            cmd.disarm_now("geofence: flight termination")
        elif act == RTL:
            if fw.mode != Mode.AUTO_RTL:
                cmd.enter_mode(Mode.AUTO_RTL, "geofence")
                if hold is not None and fw.rtl.phase == rtl_mod.CLIMB:  # climb inside, not at the stop point
                    fw.rtl.x, fw.rtl.y = hold[0], hold[1]
                self._limit_rtl()
        elif act in (HOLD, LAND):
            cmd.enter_mode(Mode.AUTO_LOITER if act == HOLD else Mode.AUTO_LAND, "geofence")
            if hold is not None:
                sp = fw.sp
                sp.x, sp.y = hold[0], hold[1]
                if act == HOLD:
                    sp.z = -hold[2]

    def _limit_rtl(self) -> None:
        """AUTO.RTL returns below GF_MAX_VER_DIST (less RTL_MARGIN_M), as PX4 limits its return altitude."""
        r = self.fw.rtl
        if self.max_ver <= 0.0 or r.phase not in (rtl_mod.CLIMB, rtl_mod.RETURN):
            return
        top = max(self.max_ver - RTL_MARGIN_M, 0.5 * self.max_ver)
        if -r.return_z > top:
            r.return_z = -top
            if r.phase == rtl_mod.RETURN or r.z < r.return_z:
                r.z = r.return_z
            if not self._rtl_said:
                self._rtl_said = True
                self.fw.say(mavlink.MAV_SEVERITY_INFO, f"Geofence: RTL altitude limited to {top:.0f} m")
