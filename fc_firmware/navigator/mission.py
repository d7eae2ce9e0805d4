"""AUTO.MISSION, as PX4 flies it: the stored mission, item by item, from its current item.

| item                 | what the vehicle does                                                      |
|----------------------|----------------------------------------------------------------------------|
| NAV_TAKEOFF          | climb where it is to the item's altitude (at least MIS_TAKEOFF_ALT)        |
| NAV_WAYPOINT         | fly to it; reached within p2 m (0: NAV_ACC_RAD) and NAV_MC_ALT_RAD; hold p1 s; p1 = 0 flies through (the corner is rounded); p4 heading deg (NaN: face the path) |
| NAV_LOITER_TIME      | fly to it, hold p1 s                                                       |
| NAV_LOITER_UNLIM     | fly to it, hold until told otherwise                                        |
| NAV_LAND             | fly to it at the present altitude, land (AUTO.LAND's descent), disarm      |
| NAV_RETURN_TO_LAUNCH | AUTO.RTL                                                                   |
| NAV_DELAY            | hold where it is for p1 s                                                  |
| DO_CHANGE_SPEED      | cruise p2 m/s from now (≤ 0: no change), capped at MPC_XY_VEL_MAX          |
| DO_JUMP              | go to item p1, p2 times (−1: for ever), then on                            |

Started on entering AUTO.MISSION armed (DO_SET_MODE 4/4, MISSION_START, or arming in AUTO.MISSION).
On the ground it first climbs vertically to max(MIS_TAKEOFF_ALT, the first position item's
altitude) unless the current item is a takeoff.  After the last item it holds position (state
COMPLETE), unless that item landed or returned.  A mission started again after it completed
starts from item 0.  Item 0 a waypoint at home's position and altitude (AMSL frame) is the home row
ArduPilot-style tools upload first (MAVProxy's ``wp load``): taken as reached, not flown to.

Positions: item latitude/longitude → NED m from the navigation origin (``Firmware.nav_origin``);
altitude frames 3/6 above home, 0/5 AMSL (home AMSL ``Firmware.home_amsl``).  The path is flown by
:class:`fc_firmware.control.trajectory.Trajectory`; its reference becomes the position setpoint
with feed-forward (:meth:`Mission.reference`, at the outer loop's rate).  ``events`` tells the
MAVLink side what to say: ("reached", seq), ("current", seq) and ("state", seq); each sends
MISSION_CURRENT at once.
"""
from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING

from fc_firmware.control.trajectory import Trajectory, TrajectoryParams
from fc_firmware.params import ParamDef
from simlink import mavlink
from simlink.geo import latlon_to_ned, wrap_pi

if TYPE_CHECKING:
    from fc_firmware.firmware import Firmware

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("NAV_ACC_RAD", 10.0, 0.05, 200.0, "m", "AUTO.MISSION: waypoint reached within this (item p2 = 0)"),
    ParamDef("NAV_MC_ALT_RAD", 0.8, 0.05, 10.0, "m", "AUTO.MISSION: altitude reached within this"),
)

C = mavlink
POSITION_ITEMS = frozenset((C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_NAV_LOITER_UNLIM,
                            C.MAV_CMD_NAV_LAND, C.MAV_CMD_NAV_TAKEOFF))
RELATIVE_FRAMES = frozenset((C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
TAKEOFF_V = 0.5  # m/s, the implicit takeoff is done when the climb has slowed below this ...
LAND_ABOVE_M = 0.5  # m: a LAND item's approach is flown at the present altitude, at least this high
CORNER_SLACK_M = 2.0  # m: a fly-through corner whose reference is past counts as reached this much beyond its radius

# phases of the current item
GOING, HOLDING, CLIMBING, LANDING, DONE = "GOING", "HOLDING", "CLIMBING", "LANDING", "DONE"


class Mission:
    """The mission's progress; see the module docstring.  ``start()`` on entering AUTO.MISSION
    armed (and on arming in it), ``pause()`` on leaving it, ``update(dt)`` at the commander rate,
    ``reference(dt)`` at the outer loop's rate; ``plan_changed()`` after an upload, a clear or a
    new current item from the ground."""

    __slots__ = ("fw", "traj", "state", "phase", "seq", "t_hold", "cruise", "jumps", "events", "yaw_target",
                 "x", "y", "z", "landing", "_climb_z", "_item_yaw")

    def __init__(self, fw: Firmware) -> None:
        self.fw = fw
        self.traj = Trajectory()
        self.state = C.MISSION_STATE_NO_MISSION  # MISSION_STATE_*
        self.phase = DONE
        self.seq = 0  # the item flown
        self.t_hold = 0.0  # s held at the item so far
        self.cruise: float | None = None  # m/s from DO_CHANGE_SPEED (None: MPC_XY_CRUISE)
        self.jumps: dict[int, int] = {}  # DO_JUMP seq → jumps made
        self.events: deque[tuple[str, int]] = deque(maxlen=64)
        self.yaw_target: float | None = None  # rad
        self.x = self.y = self.z = 0.0  # m NED: the hold point when the reference is not moving
        self.landing = False  # the LAND item's descent (and on the ground after it): Setpoints uses AUTO.LAND's
        self._climb_z = 0.0  # m NED, the implicit takeoff's altitude
        self._item_yaw: float | None = None

    def set_params(self, reg) -> None:
        self.traj.set_params(TrajectoryParams.from_registry(reg))

    # ------------------------------------------------------------------ plan access
    @property
    def items(self):
        return self.fw.plans.mission.items

    def _ned(self, it) -> tuple[float, float, float]:
        """An item's position, m NED from the navigation origin (altitude by its frame)."""
        fw = self.fw
        origin = fw.nav_origin or (it.lat_deg, it.lon_deg)
        x, y = latlon_to_ned(it.lat_deg, it.lon_deg, origin[0], origin[1])
        alt = it.z if it.frame in RELATIVE_FRAMES else it.z - fw.home_amsl
        return x, y, -alt

    def _next_position(self, seq: int):
        """The next item after seq that has a position, following no jump (None if a jump, an RTL or the end comes first)."""
        items = self.items
        k = seq + 1
        while k < len(items):
            c = items[k].command
            if c in POSITION_ITEMS:
                return items[k]
            if c not in (C.MAV_CMD_DO_CHANGE_SPEED,):
                return None
            k += 1
        return None

    # ------------------------------------------------------------------ progress
    def _state_changed(self) -> None:
        """MISSION_CURRENT goes out at once (the MAVLink side sends one for any event)."""
        self.events.append(("state", self.seq))

    def _say(self, text: str, severity: int = C.MAV_SEVERITY_INFO) -> None:
        self.fw.say(severity, f"Mission: {text}")

    def _set_current(self, seq: int) -> None:
        plan = self.fw.plans.mission
        plan.current = seq
        self.seq = seq
        self.events.append(("current", seq))

    def refresh_state(self) -> None:
        """The state when not flying: NO_MISSION without items, else NOT_STARTED/PAUSED/COMPLETE as it was."""
        if not self.items:
            self.state = C.MISSION_STATE_NO_MISSION
        elif self.state == C.MISSION_STATE_NO_MISSION:
            self.state = C.MISSION_STATE_NOT_STARTED

    def start(self) -> None:
        """Begin (or resume) the mission at its current item; on the ground, climb first."""
        fw = self.fw
        items = self.items
        if not items:
            self.state = C.MISSION_STATE_NO_MISSION
            return
        if self.state == C.MISSION_STATE_COMPLETE:
            self.jumps.clear()
            self._set_current(0)
        self.state = C.MISSION_STATE_ACTIVE
        self._state_changed()
        self.landing = False
        e = fw.est.status
        self.x, self.y = e.x, e.y
        self.z = min(e.z, 0.0)
        self.traj.reset((self.x, self.y, self.z))
        self.seq = min(fw.plans.mission.current, len(items) - 1)
        if self.seq == 0 and self._is_home_row(items[0]) and len(items) > 1:
            self._reached(0)
            self._set_current(1)
        self.yaw_target = None
        if fw.armed and fw.land.status.landed and items[self.seq].command != C.MAV_CMD_NAV_TAKEOFF:
            alt = fw.params["MIS_TAKEOFF_ALT"]
            nxt = next((it for it in items[self.seq:] if it.command in POSITION_ITEMS), None)
            if nxt is not None:
                alt = max(alt, -self._ned(nxt)[2])
            self._climb_z = -alt
            self.phase = CLIMBING
            self.traj.go((self.x, self.y, self._climb_z))
            self._say(f"taking off to {alt:.1f} m")
        else:
            self._begin(self.seq)

    def pause(self) -> None:
        """Left AUTO.MISSION: the current item is kept (resumed on the next start)."""
        if self.state == C.MISSION_STATE_ACTIVE:
            self.state = C.MISSION_STATE_PAUSED
            self._state_changed()
        self.landing = False

    def plan_changed(self) -> None:
        """The ground changed the mission or its current item: fly from the current item now."""
        self.jumps.clear()
        if not self.items:
            self.state = C.MISSION_STATE_NO_MISSION
            return
        if self.state in (C.MISSION_STATE_NO_MISSION, C.MISSION_STATE_COMPLETE):
            self.state = C.MISSION_STATE_NOT_STARTED
        if self.state == C.MISSION_STATE_ACTIVE and self.phase != CLIMBING:
            self._begin(min(self.fw.plans.mission.current, len(self.items) - 1))

    def _begin(self, seq: int) -> None:
        """Make item seq the one flown, doing at once the items that take no time."""
        items = self.items
        fw = self.fw
        for _ in range(len(items) + 1):  # DO_ items chain; a loop of jumps alone is cut off
            if seq >= len(items):
                self._complete()
                return
            self._set_current(seq)
            it = items[seq]
            c = it.command
            self.t_hold = 0.0
            if c == C.MAV_CMD_DO_CHANGE_SPEED:
                if it.param2 > 0.0:
                    self.cruise = min(it.param2, self.traj.params.vel_max)
                    self._say(f"speed {self.cruise:.1f} m/s")
                self._reached(seq)
                seq += 1
                continue
            if c == C.MAV_CMD_DO_JUMP:
                target, repeat = int(it.param1), int(it.param2)
                done = self.jumps.get(seq, 0)
                self._reached(seq)
                if repeat < 0 or done < repeat:
                    self.jumps[seq] = done + 1
                    seq = target
                else:
                    seq += 1
                continue
            if c == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                self._reached(seq)
                self._complete(quiet=True)
                from fc_firmware.modes import Mode
                fw.commander.enter_mode(Mode.AUTO_RTL, "mission: return to launch")
                return
            if seq == 0 and self._is_home_row(it):  # MAVProxy's `wp load`: row 0 of a WPL file is home
                self._reached(seq)
                seq += 1
                continue
            if c == C.MAV_CMD_NAV_DELAY:
                self.phase = HOLDING
                self.x, self.y, self.z = self.traj.p
                return
            self._fly_to(it)
            return
        self._say("jumps without an end: stopped", C.MAV_SEVERITY_WARNING)
        self._complete()

    def _is_home_row(self, it) -> bool:
        """Item 0 a waypoint at home, AMSL frame, at home's altitude (within 1 m): the home row that
        ArduPilot-style ground stations upload as item 0; it is taken as reached, not flown to."""
        if it.command != C.MAV_CMD_NAV_WAYPOINT or it.frame not in (C.MAV_FRAME_GLOBAL, C.MAV_FRAME_GLOBAL_INT):
            return False
        x, y, z = self._ned(it)
        return math.hypot(x, y) < 1.0 and abs(z) < 1.0

    def _fly_to(self, it) -> None:
        x, y, z = self._ned(it)
        c = it.command
        if c == C.MAV_CMD_NAV_TAKEOFF:
            x, y = self.traj.p[0], self.traj.p[1]
            z = min(z, -self.fw.params["MIS_TAKEOFF_ALT"])
        elif c == C.MAV_CMD_NAV_LAND:
            z = min(self.traj.p[2], -LAND_ABOVE_M)
        after = None
        if c == C.MAV_CMD_NAV_WAYPOINT and it.param1 == 0.0:
            nxt = self._next_position(it.seq)
            if nxt is not None and nxt.command != C.MAV_CMD_NAV_TAKEOFF:
                after = self._ned(nxt)
                if nxt.command == C.MAV_CMD_NAV_LAND:
                    after = (after[0], after[1], z)
        self._item_yaw = math.radians(it.param4) if c == C.MAV_CMD_NAV_WAYPOINT and math.isfinite(it.param4) \
            else None
        self.traj.go((x, y, z), after, self._acc_rad(it), self.cruise)
        self.x, self.y, self.z = x, y, z
        self.phase = GOING

    def _acc_rad(self, it) -> float:
        if it.command == C.MAV_CMD_NAV_WAYPOINT and it.param2 > 0.0:
            return it.param2
        return self.fw.params["NAV_ACC_RAD"]

    def _reached(self, seq: int) -> None:
        self.events.append(("reached", seq))

    def _complete(self, quiet: bool = False) -> None:
        self.state = C.MISSION_STATE_COMPLETE
        self._state_changed()
        self.phase = DONE
        self.x, self.y, self.z = self.traj.p
        if not quiet:
            self._say("finished, holding position")

    # ------------------------------------------------------------------ the loop
    def update(self, dt: float) -> None:
        """At the commander rate in AUTO.MISSION: has the item been reached, held, landed?"""
        fw = self.fw
        if self.state != C.MISSION_STATE_ACTIVE or not fw.armed:
            return
        e = fw.est.status
        items = self.items
        if self.seq >= len(items):
            self._complete()
            return
        it = items[self.seq]
        p = fw.params
        if self.phase == CLIMBING:
            if abs(e.z - self._climb_z) <= p["NAV_MC_ALT_RAD"] and self.traj.done:
                self._say("takeoff done")
                self._begin(self.seq)
            return
        if self.phase == GOING:
            dxy = math.hypot(e.x - self.x, e.y - self.y)
            dz = abs(e.z - self.z)
            c = it.command
            if c == C.MAV_CMD_NAV_TAKEOFF:
                ok = dz <= p["NAV_MC_ALT_RAD"] and self.traj.done
            else:
                rad = self._acc_rad(it)
                if self.traj.after is None:  # a stop: the reference at rest there too
                    ok = dxy <= rad and dz <= p["NAV_MC_ALT_RAD"] and self.traj.done
                else:  # a corner flown through: or its reference past it and the vehicle near
                    ok = dz <= p["NAV_MC_ALT_RAD"] and (
                        dxy <= rad or (dxy <= rad + CORNER_SLACK_M and self.traj.past_corner((self.x, self.y, self.z))))
            if not ok:
                return
            if c == C.MAV_CMD_NAV_LAND:
                self.phase = LANDING
                self.landing = True
                self._say("landing")
                return
            self._reached(self.seq)
            self.phase = HOLDING
            self.t_hold = 0.0
        if self.phase == HOLDING:
            c = it.command
            if c == C.MAV_CMD_NAV_LOITER_UNLIM:
                return
            hold = it.param1 if c in (C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_NAV_DELAY) else 0.0
            self.t_hold += dt
            if self.t_hold + 1e-9 >= hold:
                if c == C.MAV_CMD_NAV_DELAY:
                    self._reached(self.seq)
                self._begin(self.seq + 1)
        elif self.phase == LANDING:
            if fw.land.status.landed:  # the descent goes on (idle on the ground) until the auto-disarm
                self._reached(self.seq)
                self._complete(quiet=True)
                self._say("landed, finished")

    def landed_disarmed(self) -> None:
        """Disarmed: a mission landing ends there."""
        if self.phase == LANDING:
            self._reached(self.seq)
            self._complete(quiet=True)

    def reference(self, dt: float) -> None:
        """At the outer loop's rate: move the reference and make it the position setpoint with its
        feed-forward, and turn the heading toward the path at MPC_YAWRAUTO_MAX."""
        sp = self.fw.sp
        tr = self.traj
        if self.state == C.MISSION_STATE_ACTIVE and self.fw.armed and not self.landing:
            tr.update(dt)
        sp.x, sp.y, sp.z = tr.p
        if not self.landing:
            sp.vx_ff, sp.vy_ff, sp.vz_ff = tr.v
            sp.ax_ff, sp.ay_ff = tr.a_xy
        want = self._item_yaw if self._item_yaw is not None else (tr.heading if tr.speed > 0.3 else None)
        if want is not None:
            self.yaw_target = want
        if self.yaw_target is not None:
            err = wrap_pi(self.yaw_target - sp.yaw)
            step = tr.params.yaw_rate * dt
            sp.yaw = wrap_pi(sp.yaw + max(-step, min(step, err)))
