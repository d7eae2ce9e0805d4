"""POSCTL.ORBIT (DO_ORBIT): circle a centre as a moving position target, as PX4 flies it.

The target first runs along the straight line from where the vehicle is to the nearest point of
the circle (cruise MPC_XY_CRUISE, acceleration MPC_ACC_HOR, at rest on arrival), then goes round
the circle, its tangential speed ramped at MPC_ACC_HOR / 2 up to the commanded speed, which is
at most sqrt(MPC_ACC_HOR · r) (the centripetal acceleration within MPC_ACC_HOR) and POS_VEL_MAX.
The position controller follows the target (``x``, ``y`` m NED) with the feed-forward velocity
``vx``, ``vy`` m/s and acceleration ``ax``, ``ay`` m/s² NED (centripetal plus tangential).  Going
round, the target sits at the vehicle's own bearing (one step ahead), so no along-track lag builds
up; two slow integrators trim what the follower leaves in a turn: the radial error (the target
circle up to R_CORR_MAX wider or narrower) and the along-track speed (a tangential acceleration).

Speed sign: + clockwise seen from above (north → east), as PX4; a negative radius also reverses
(MAVLink), so the direction is sign(radius) · sign(speed).  Yaw behaviour (ORBIT_YAW_BEHAVIOUR):
0 front to the centre, 1 hold the heading the command found, 3 front along the tangent; the
heading setpoint turns at most MPC_YAWRAUTO_MAX.  2 (uncontrolled) and 4 (RC) are refused.
Runs at the commander rate (``update``); pure, no clock.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

from fc_firmware.modes import Mode
from fc_firmware.params import ParamDef
from simlink import mavlink
from simlink.geo import wrap_pi

if TYPE_CHECKING:
    from fc_firmware.firmware import Firmware

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("MC_ORBIT_RAD_MAX", 1000.0, 1.0, 10000.0, "m", "POSCTL.ORBIT: largest radius accepted"),
    ParamDef("MC_ORBIT_YAW_MOD", 0, 0, 3, "", "POSCTL.ORBIT: yaw behaviour when DO_ORBIT gives none", "int"),
)

RADIUS_MIN = 1.0  # m, the smallest radius accepted (PX4's)
RADIUS_DEFAULT = 1.0  # m, a first orbit without a radius (PX4's)
FENCE_CHECK_POINTS = 16  # points of the circle checked against the geofence
SPEED_DEFAULT = 1.0  # m/s, a first orbit without a speed (PX4's)
YAW_CENTRE, YAW_INITIAL, YAW_UNCONTROLLED, YAW_TANGENT, YAW_RC, YAW_UNCHANGED = 0, 1, 2, 3, 4, 5
YAW_MODES = (YAW_CENTRE, YAW_INITIAL, YAW_TANGENT)
R_CORR_I = 0.4  # 1/s, integral gain on the radial error (the target circle widened or narrowed)
R_CORR_MAX = 0.1  # the target circle at most this fraction of the radius wider or narrower
A_CORR_I = 0.6  # 1/s², integral gain on the along-track speed error (tangential acceleration)
A_CORR_MAX = 1.5  # m/s², that tangential trim at most
ON_CIRCLE_M = 0.5  # m: this close to the circle, go round at once (no approach line)
IDLE, APPROACH, CIRCLE = "IDLE", "APPROACH", "CIRCLE"


def check(radius: float, speed: float, yaw_mode: float, r_max: float, v_max: float) -> str | None:
    """Why DO_ORBIT's p1 radius (m), p2 speed (m/s) and p3 yaw behaviour cannot be flown (None:
    they can).  NaN keeps (or defaults) a value; ±inf never does."""
    if math.isinf(radius) or math.isinf(speed) or math.isinf(yaw_mode):
        return "Orbit denied: infinite radius, speed or yaw behaviour"
    if not math.isnan(radius) and not RADIUS_MIN <= abs(radius) <= r_max:
        return f"Orbit denied: radius {abs(radius):g} m outside {RADIUS_MIN:g}..{r_max:g} m"
    if not math.isnan(speed) and abs(speed) > v_max:
        return f"Orbit denied: speed {abs(speed):g} m/s above POS_VEL_MAX {v_max:g} m/s"
    if not math.isnan(yaw_mode) and yaw_mode not in YAW_MODES + (YAW_UNCHANGED,):
        return f"Orbit denied: yaw behaviour {yaw_mode:g} not supported (0 centre, 1 initial, 3 tangent)"
    return None


class Orbit:
    """The orbit: ``start(...)`` on an accepted DO_ORBIT, ``update(dt)`` at the commander rate
    in POSCTL.ORBIT; its target ``x``, ``y``, ``z`` (m NED), feed-forward ``vx``, ``vy`` (m/s),
    ``ax``, ``ay`` (m/s²) and heading ``yaw`` (rad)."""

    __slots__ = ("fw", "phase", "cx", "cy", "r", "v", "v_eff", "yaw_mode", "yaw0", "z", "theta", "u",
                 "line", "s", "sd", "x", "y", "vx", "vy", "ax", "ay", "yaw", "turned", "r_corr", "a_corr")

    def __init__(self, fw: Firmware) -> None:
        self.fw = fw
        self.phase = IDLE
        self.cx = self.cy = 0.0  # m NED, the centre
        self.r = RADIUS_DEFAULT  # m
        self.v = SPEED_DEFAULT  # m/s, signed: + clockwise from above
        self.v_eff = SPEED_DEFAULT  # m/s, signed, v within sqrt(a r)
        self.yaw_mode = YAW_CENTRE
        self.yaw0 = 0.0  # rad, the heading when commanded
        self.z = 0.0  # m NED
        self.theta = 0.0  # rad, the target's bearing from the centre (0 north, + east)
        self.u = 0.0  # m/s, signed tangential speed of the target
        self.line = (0.0, 0.0, 0.0, 0.0, 0.0)  # approach: x0, y0 (m), unit ux, uy, length (m)
        self.s = self.sd = 0.0  # m, m/s along the approach line
        self.x = self.y = self.vx = self.vy = self.ax = self.ay = self.yaw = 0.0
        self.turned = 0.0  # rad gone round since the circle was reached
        self.r_corr = 0.0  # m, the target circle's radius minus r (R_CORR_I)
        self.a_corr = 0.0  # m/s², the tangential acceleration trim (A_CORR_I)

    @property
    def active(self) -> bool:
        return self.phase != IDLE

    def stop(self) -> None:
        self.phase = IDLE

    def command(self, x_m: float | None, y_m: float | None, radius: float | None, speed: float | None,
                yaw_mode: int | None, alt_m: float | None) -> tuple[bool, str]:
        """DO_ORBIT (``Firmware.orbit``): centre NED (x_m, y_m) m, radius m (sign: + clockwise),
        speed m/s (a negative one reverses), yaw_mode 0/1/3 (5: unchanged), alt_m m above home.
        None keeps the value of the orbit being flown, else: the centre at the vehicle's position
        (MAVLink's rule), PX4's 1 m and 1 m/s, MC_ORBIT_YAW_MOD, the current altitude.  Armed, in
        the air, with a position estimate; enters POSCTL.ORBIT.  (accepted, reason)."""
        fw = self.fw
        e = fw.est.status
        if not fw.armed:
            return False, "Orbit denied: disarmed"
        if fw.land.status.landed:
            return False, "Orbit denied: on the ground"
        if not e.xy_valid:
            return False, "Orbit denied: no position estimate"
        nan = math.nan
        why = check(nan if radius is None else radius, nan if speed is None else speed,
                    nan if yaw_mode is None else yaw_mode, fw.params["MC_ORBIT_RAD_MAX"], fw.params["POS_VEL_MAX"])
        if why is not None:
            return False, why
        going = fw.mode == Mode.POSCTL_ORBIT and self.active
        cw = (radius > 0) if radius is not None else (self.v >= 0 if going else True)
        r = abs(radius) if radius is not None else (self.r if going else RADIUS_DEFAULT)
        v = speed if speed is not None else (abs(self.v) if going else SPEED_DEFAULT)
        if yaw_mode is None or yaw_mode == YAW_UNCHANGED:
            yaw_mode = self.yaw_mode if going else int(fw.params["MC_ORBIT_YAW_MOD"])
            yaw_mode = yaw_mode if yaw_mode in YAW_MODES else YAW_CENTRE
        if x_m is None or y_m is None:
            x_m, y_m = (self.cx, self.cy) if going else (e.x, e.y)
        z = -float(alt_m) if alt_m is not None else (self.z if going else min(e.z, 0.0))
        for k in range(FENCE_CHECK_POINTS):  # the circle inside the geofence, as DO_REPOSITION's target
            a = 2.0 * math.pi * k / FENCE_CHECK_POINTS
            why = fw.geofence.check_target(x_m + r * math.cos(a), y_m + r * math.sin(a), -z)
            if why is not None:
                return False, f"Orbit denied: circle {why}"
        if fw.mode != Mode.POSCTL_ORBIT:
            ok, why = fw.commander.set_mode(Mode.POSCTL_ORBIT, via_command=True)
            if not ok:
                return False, why
        v = v if cw else -v
        note = self.start(float(x_m), float(y_m), r, v, int(yaw_mode), z)
        fw.say(mavlink.MAV_SEVERITY_INFO, f"Orbit: radius {r:g} m at {abs(v):g} m/s "
               f"{'clockwise' if v >= 0 else 'counter-clockwise'}, yaw behaviour {int(yaw_mode)}")
        if note:
            fw.say(mavlink.MAV_SEVERITY_INFO, note)
        return True, ""

    def start(self, cx: float, cy: float, r: float, v: float, yaw_mode: int, z: float) -> str:
        """Orbit centre (cx, cy) m NED at radius r m, signed speed v m/s (+ clockwise), yaw
        behaviour yaw_mode, altitude z m NED; plans the way onto the circle from the vehicle.
        Returns a note for the ground ('' or the speed limit that applies)."""
        fw = self.fw
        e = fw.est.status
        p = fw.params
        self.cx, self.cy, self.r, self.v, self.z = cx, cy, r, v, z
        self.yaw_mode = yaw_mode
        self.yaw0 = e.yaw
        if self.phase == IDLE:
            self.yaw = e.yaw
        v_lim = min(math.sqrt(p["MPC_ACC_HOR"] * r), p["POS_VEL_MAX"])
        self.v_eff = math.copysign(min(abs(v), v_lim), v)
        dx, dy = e.x - cx, e.y - cy
        d = math.hypot(dx, dy)
        if d < 1e-3:  # at the centre: the circle point ahead
            dx, dy = math.cos(e.yaw), math.sin(e.yaw)
        th = math.atan2(dy, dx)
        self.x, self.y = e.x, e.y
        self.vx = self.vy = self.ax = self.ay = 0.0
        if abs(d - r) < ON_CIRCLE_M:  # on the circle: round at once, at the tangential speed it has
            self._enter_circle(th, (-math.sin(th) * e.vx + math.cos(th) * e.vy))
        else:
            x1, y1 = cx + r * math.cos(th), cy + r * math.sin(th)
            lx, ly = x1 - e.x, y1 - e.y
            ln = math.hypot(lx, ly)
            self.line = (e.x, e.y, lx / ln, ly / ln, ln)
            self.s = 0.0
            self.sd = max(0.0, (lx * e.vx + ly * e.vy) / ln)  # the speed it already has towards it
            self.theta = th
            self.phase = APPROACH
        if abs(self.v_eff) < abs(v) - 1e-6:
            return f"Orbit: speed limited to {abs(self.v_eff):.1f} m/s at radius {r:g} m"
        return ""

    def _enter_circle(self, theta: float, u: float) -> None:
        self.phase = CIRCLE
        self.theta = theta
        lim = abs(self.v_eff)
        self.u = max(-lim, min(lim, u))
        self.turned = 0.0
        self.r_corr = self.a_corr = 0.0

    def update(self, dt: float) -> None:
        """Advance the target by dt s."""
        fw = self.fw
        p = fw.params
        a_max = p["MPC_ACC_HOR"]
        if self.phase == APPROACH:
            x0, y0, ux, uy, ln = self.line
            v_app = min(p["MPC_XY_CRUISE"], p["POS_VEL_MAX"])
            left = max(ln - self.s, 0.0)
            sd_old = self.sd
            sd = min(sd_old + a_max * dt, v_app, math.sqrt(2.0 * a_max * left))
            self.s = min(self.s + sd * dt, ln)
            self.sd = sd
            acc = (sd - sd_old) / dt if dt > 0 else 0.0
            self.x, self.y = x0 + ux * self.s, y0 + uy * self.s
            self.vx, self.vy = ux * sd, uy * sd
            self.ax, self.ay = ux * acc, uy * acc
            if ln - self.s < 1e-3:
                self._enter_circle(self.theta, 0.0)
        elif self.phase == CIRCLE:
            a_t = 0.5 * a_max
            u_old = self.u
            du = max(-a_t * dt, min(a_t * dt, self.v_eff - u_old))
            self.u = u = u_old + du
            w = u / self.r
            e = fw.est.status
            dx, dy = e.x - self.cx, e.y - self.cy
            d = math.hypot(dx, dy)
            if d > 0.1 * self.r:  # the vehicle's bearing, one step ahead
                th = wrap_pi(math.atan2(dy, dx) + w * dt)
                # the radial error the follower leaves in a turn, integrated out (rotating frame)
                lim = R_CORR_MAX * self.r
                self.r_corr = max(-lim, min(lim, self.r_corr + R_CORR_I * (self.r - d) * dt))
            else:
                th = wrap_pi(self.theta + w * dt)
            self.turned += abs(wrap_pi(th - self.theta))
            self.theta = th
            c, s = math.cos(self.theta), math.sin(self.theta)
            rc = self.r + self.r_corr
            self.x, self.y = self.cx + rc * c, self.cy + rc * s
            self.vx, self.vy = -s * u, c * u
            # the along-track speed the follower loses (drag in a turn), integrated out as thrust
            v_al = -s * e.vx + c * e.vy
            self.a_corr = max(-A_CORR_MAX, min(A_CORR_MAX, self.a_corr + A_CORR_I * (u - v_al) * dt))
            at = (du / dt if dt > 0 else 0.0) + self.a_corr
            ac = u * u / self.r
            self.ax, self.ay = -c * ac - s * at, -s * ac + c * at
        self._update_yaw(dt, p["MPC_YAWRAUTO_MAX"])

    def _update_yaw(self, dt: float, rate_max_deg: float) -> None:
        e = self.fw.est.status
        want = self.yaw
        if self.yaw_mode == YAW_INITIAL:
            want = self.yaw0
        else:
            dx, dy = e.x - self.cx, e.y - self.cy
            if math.hypot(dx, dy) > 0.3:
                th = math.atan2(dy, dx)
                if self.yaw_mode == YAW_CENTRE:
                    want = wrap_pi(th + math.pi)
                elif self.yaw_mode == YAW_TANGENT:
                    want = wrap_pi(th + math.copysign(0.5 * math.pi, self.v if self.v != 0 else 1.0))
        step = math.radians(rate_max_deg) * dt
        self.yaw = wrap_pi(self.yaw + max(-step, min(step, wrap_pi(want - self.yaw))))
