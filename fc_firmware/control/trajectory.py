"""The mission trajectory: a reference point that moves along the planned path, its speed along
the path limited in velocity, acceleration and jerk; the position controller follows it with
its velocity and acceleration as feed-forward.

The path is a chain of pieces, straight lines (3-D) and, at a fly-through waypoint between two
level legs, a horizontal circular arc tangent to both legs (its tangent points at most the
waypoint's acceptance radius, :data:`FILLET_MAX_M` and half of either leg from the corner, and its
middle within half the acceptance radius of the waypoint), so the
reference turns the corner at a speed its lateral acceleration allows instead of stopping.  A
stop waypoint ends the chain at rest.

Speed along the path, each update (``update(dt)``):

* the wanted speed is the lowest of the current piece's limit and, for every later piece and the
  chain's end, the speed from which the reference can still slow down to that piece's limit
  (to rest at the end) over the distance left, with the jerk-limited stopping distance
  d(v) = v²/(2A) + v·A/(2J) at A = :data:`BRAKE_FRAC` × MPC_ACC_HOR;
* the acceleration along the path follows that speed (feed-forward of its change plus a gain),
  limited to ±MPC_ACC_HOR, and changes at most MPC_JERK_AUTO per second.

A line's speed limit is the cruise speed for its horizontal part and MPC_Z_V_AUTO_UP/DN for its
vertical part; an arc's is sqrt(MPC_ACC_HOR × ARC_ACC_FRAC × radius).  Units: m, m/s, m/s², NED.
Pure: no clock, no allocation after set-up but the pieces of a new leg.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from fc_firmware.params import ParamDef, ParamFields, RegistryParams

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("MPC_XY_CRUISE", 5.0, 0.5, 20.0, "m/s", "AUTO.MISSION: horizontal cruise speed"),
    ParamDef("MPC_XY_VEL_MAX", 12.0, 1.0, 20.0, "m/s", "AUTO.MISSION: horizontal speed at most (DO_CHANGE_SPEED cap)"),
    ParamDef("MPC_ACC_HOR", 3.0, 0.5, 15.0, "m/s^2", "AUTO.MISSION: acceleration along the path at most"),
    ParamDef("MPC_JERK_AUTO", 4.0, 1.0, 80.0, "m/s^3", "AUTO.MISSION: jerk along the path at most"),
    ParamDef("MPC_Z_V_AUTO_UP", 3.0, 0.5, 8.0, "m/s", "AUTO.MISSION: climb speed at most"),
    ParamDef("MPC_Z_V_AUTO_DN", 1.5, 0.5, 4.0, "m/s", "AUTO.MISSION: descent speed at most"),
    ParamDef("MPC_YAWRAUTO_MAX", 45.0, 5.0, 360.0, "deg/s", "AUTO.MISSION: yaw rate at most"),
)

BRAKE_FRAC = 0.7  # of MPC_ACC_HOR, the deceleration the braking curve plans with (margin for the jerk lag)
ARC_ACC_FRAC = 0.7  # of MPC_ACC_HOR, the lateral acceleration on a corner's arc
FILLET_MAX_M = 1.0  # m, a corner's tangent points at most this far from the waypoint
SPEED_GAIN = 2.0  # 1/s, acceleration per m/s of speed error
STOP_GAIN = 1.2  # 1/s, the last metres: speed at most this × the distance left
END_EPS_M = 0.005  # m, at the end within this and ...
END_EPS_V = 0.02  # m/s, ... this slow: arrived
LEVEL_SLOPE = 0.05  # |vertical| / length at most for a leg to be level (corners get arcs between level legs)

_P = ParamFields(PARAMS)


@dataclass(frozen=True, slots=True)
class TrajectoryParams(RegistryParams):
    """Cruise and speed caps (m/s), acceleration (m/s²), jerk (m/s³), climb/descent (m/s), yaw rate (rad/s)."""

    cruise: float = _P("MPC_XY_CRUISE")
    vel_max: float = _P("MPC_XY_VEL_MAX")
    acc: float = _P("MPC_ACC_HOR")
    jerk: float = _P("MPC_JERK_AUTO")
    vz_up: float = _P("MPC_Z_V_AUTO_UP")
    vz_dn: float = _P("MPC_Z_V_AUTO_DN")
    yaw_rate: float = _P("MPC_YAWRAUTO_MAX", math.radians)


class Line:
    """A straight piece from a to b (NED m); ``vmax`` its speed limit along it."""

    __slots__ = ("a", "b", "u", "length", "vmax", "corner")

    def __init__(self, a: tuple[float, float, float], b: tuple[float, float, float], vmax: float) -> None:
        self.a, self.b = a, b
        d = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
        n = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        self.length = n
        self.u = (d[0] / n, d[1] / n, d[2] / n) if n > 1e-9 else (0.0, 0.0, 0.0)
        self.vmax = vmax
        self.corner = None

    def at(self, s: float, v: float, a: float):
        u = self.u
        p = (self.a[0] + u[0] * s, self.a[1] + u[1] * s, self.a[2] + u[2] * s)
        return p, (u[0] * v, u[1] * v, u[2] * v), (u[0] * a, u[1] * a)

    def end(self) -> tuple[float, float, float]:
        return self.b


class Arc:
    """A level circular piece: centre (x, y) and radius (m) at NED z, from heading angle ``phi0``
    (rad, of the radius vector) swept by ``sweep`` rad (+ clockwise seen from above, NED);
    ``corner`` the waypoint it rounds."""

    __slots__ = ("cx", "cy", "z", "r", "phi0", "sweep", "length", "vmax", "corner")

    def __init__(self, cx: float, cy: float, z: float, r: float, phi0: float, sweep: float, vmax: float,
                 corner: tuple[float, float, float]) -> None:
        self.cx, self.cy, self.z, self.r, self.phi0, self.sweep = cx, cy, z, r, phi0, sweep
        self.length = abs(sweep) * r
        self.vmax = vmax
        self.corner = corner

    def at(self, s: float, v: float, a: float):
        sg = 1.0 if self.sweep > 0 else -1.0
        phi = self.phi0 + sg * s / self.r
        c, sn = math.cos(phi), math.sin(phi)
        tx, ty = -sn * sg, c * sg  # unit tangent
        ac = v * v / self.r  # centripetal, toward the centre
        return ((self.cx + self.r * c, self.cy + self.r * sn, self.z), (tx * v, ty * v, 0.0),
                (tx * a - c * ac, ty * a - sn * ac))

    def end(self) -> tuple[float, float, float]:
        phi = self.phi0 + self.sweep
        return self.cx + self.r * math.cos(phi), self.cy + self.r * math.sin(phi), self.z


def _sub(a, b):
    return a[0] - b[0], a[1] - b[1], a[2] - b[2]


def _level(d) -> bool:
    h = math.hypot(d[0], d[1])
    return h > 1e-6 and abs(d[2]) <= LEVEL_SLOPE * h


class Trajectory:
    """The reference: ``reset(p)`` at rest at p; ``go(target, after, acc_rad, cruise)`` plans the
    path to ``target`` (a stop there when ``after`` is None, else a fly-through corner toward
    ``after``); ``update(dt)`` moves it.  Read ``p``, ``v`` (NED m, m/s), ``a_xy`` (m/s²),
    ``heading`` (rad, of the path's horizontal direction, None on a vertical piece) and ``done``
    (at rest at the end of the chain)."""

    __slots__ = ("params", "pieces", "k", "s", "speed", "acc", "p", "v", "a_xy", "heading", "done", "target",
                 "after")

    def __init__(self, params: TrajectoryParams | None = None) -> None:
        self.params = params or TrajectoryParams()
        self.reset((0.0, 0.0, 0.0))

    def set_params(self, params: TrajectoryParams) -> None:
        self.params = params

    def reset(self, p: tuple[float, float, float]) -> None:
        """At rest at p (NED m), no path."""
        self.pieces: list = []
        self.k = 0
        self.s = self.speed = self.acc = 0.0
        self.p = (float(p[0]), float(p[1]), float(p[2]))
        self.v = (0.0, 0.0, 0.0)
        self.a_xy = (0.0, 0.0)
        self.heading = None
        self.done = True
        self.target = self.after = None

    # ------------------------------------------------------------------ planning
    def _line_vmax(self, d, cruise: float) -> float:
        pr = self.params
        n = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        if n < 1e-9:
            return cruise
        h, z = math.hypot(d[0], d[1]) / n, d[2] / n
        lim = cruise / h if h > 1e-6 else math.inf
        vz = pr.vz_dn if z > 0 else pr.vz_up
        if abs(z) > 1e-6:
            lim = min(lim, vz / abs(z))
        return lim

    def _corner(self, a, b, c, acc_rad: float, cruise: float):
        """The pieces from a to the corner b, rounded toward c: [Line, Arc] (or [Line] if the legs
        are not both level or do not turn)."""
        d1, d2 = _sub(b, a), _sub(c, b)
        l1, l2 = math.hypot(d1[0], d1[1]), math.hypot(d2[0], d2[1])
        if not (_level(d1) and _level(d2)):
            return [Line(a, b, self._line_vmax(d1, cruise))]
        u1 = (d1[0] / l1, d1[1] / l1)
        u2 = (d2[0] / l2, d2[1] / l2)
        cross = u1[0] * u2[1] - u1[1] * u2[0]
        dot = max(-1.0, min(1.0, u1[0] * u2[0] + u1[1] * u2[1]))
        theta = math.acos(dot)  # turn angle
        if theta < 1e-3 or theta > math.pi - 1e-3:
            return [Line(a, b, self._line_vmax(d1, cruise))]
        # the arc's middle is t·tan(θ/4) from the corner: at most half the acceptance radius
        t = min(acc_rad, FILLET_MAX_M, 0.5 * l1, 0.5 * l2, 0.5 * acc_rad / math.tan(0.25 * theta))
        r = t / math.tan(0.5 * theta)
        z = b[2]
        p1 = (b[0] - u1[0] * t, b[1] - u1[1] * t, z)
        sg = 1.0 if cross > 0 else -1.0  # + : turning clockwise seen from above (NED: x north, y east)
        nx, ny = -u1[1] * sg, u1[0] * sg  # unit normal toward the centre
        cx, cy = p1[0] + nx * r, p1[1] + ny * r
        phi0 = math.atan2(p1[1] - cy, p1[0] - cx)
        pr = self.params
        vmax = min(cruise, math.sqrt(pr.acc * ARC_ACC_FRAC * r))
        return [Line(a, p1, self._line_vmax(_sub(p1, a), cruise)),
                Arc(cx, cy, z, r, phi0, sg * theta, vmax, b)]

    def go(self, target, after=None, acc_rad: float = 2.0, cruise: float | None = None) -> None:
        """Plan to ``target`` (NED m): stop there, or round the corner toward ``after`` if given.
        A target that the chain already rounds as a corner (the next leg of a fly-through) keeps
        the pieces up to that corner's arc, so the turn goes on smoothly."""
        pr = self.params
        cruise = min(pr.vel_max, pr.cruise if cruise is None else cruise)
        target = (float(target[0]), float(target[1]), float(target[2]))
        after = None if after is None else (float(after[0]), float(after[1]), float(after[2]))
        keep = None
        for i in range(self.k, len(self.pieces)):
            pc = self.pieces[i]
            if isinstance(pc, Arc) and self.after is not None and _close(self.after, target):
                keep = i
                break
        if keep is not None:
            start = self.pieces[keep].end()
            pieces = self.pieces[:keep + 1]
        else:
            start = self.p
            pieces = []
            self.k, self.s = 0, 0.0
            # keep the speed only along the new direction
            d = _sub(target, start)
            n = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
            if n > 1e-6:
                along = (self.v[0] * d[0] + self.v[1] * d[1] + self.v[2] * d[2]) / n
                self.speed = max(0.0, along)
            else:
                self.speed = 0.0
            self.acc = 0.0 if self.speed == 0.0 else min(self.acc, 0.0)
        if after is not None:
            new = self._corner(start, target, after, acc_rad, cruise)
            tail = new[-1].end()
            if isinstance(new[-1], Arc):  # until the next leg is planned, go on toward after
                new.append(Line(tail, after, self._line_vmax(_sub(after, tail), cruise)))
        else:
            new = [Line(start, target, self._line_vmax(_sub(target, start), cruise))]
        if keep is None:
            self.pieces = new
        else:
            self.pieces = pieces + new
        self.target, self.after = target, after
        self.done = False

    # ------------------------------------------------------------------ motion
    def _brake_speed(self, d: float, v_end: float) -> float:
        """The speed (m/s) from which the reference stops (slows to v_end) within d metres."""
        pr = self.params
        a = BRAKE_FRAC * pr.acc
        j = pr.jerk
        # d = (v² − v_end²)/(2a) + v·a/(2j): solve for v
        q = a * a / (2.0 * j)
        v = -q + math.sqrt(q * q + 2.0 * a * max(d, 0.0) + v_end * v_end + 2.0 * q * v_end)
        return max(v, v_end)

    def _wanted(self, k: int, s: float) -> float:
        pcs = self.pieces
        pc = pcs[k]
        want = pc.vmax
        d = pc.length - s
        for i in range(k + 1, len(pcs)):
            want = min(want, self._brake_speed(d, pcs[i].vmax))
            d += pcs[i].length
        return min(want, self._brake_speed(d, 0.0), STOP_GAIN * d + END_EPS_V)

    def update(self, dt: float) -> None:
        """Move the reference by dt s."""
        pcs = self.pieces
        if self.done or not pcs:
            self.v = (0.0, 0.0, 0.0)
            self.a_xy = (0.0, 0.0)
            self.speed = self.acc = 0.0
            return
        pr = self.params
        v0 = self.speed
        want = self._wanted(self.k, self.s)
        # the wanted speed's change ahead (feed-forward), from where the reference will be
        s_next, k_next = self.s + v0 * dt, self.k
        while k_next < len(pcs) - 1 and s_next > pcs[k_next].length:
            s_next -= pcs[k_next].length
            k_next += 1
        want_next = self._wanted(k_next, min(s_next, pcs[k_next].length))
        a_cmd = (want_next - want) / dt + SPEED_GAIN * (want - v0)
        a_cmd = max(-pr.acc, min(pr.acc, a_cmd))
        da = pr.jerk * dt
        acc = self.acc + max(-da, min(da, a_cmd - self.acc))
        v = max(0.0, v0 + acc * dt)
        if v == 0.0 and acc < 0.0:
            acc = 0.0
        self.s += 0.5 * (v0 + v) * dt
        self.speed, self.acc = v, acc
        while self.k < len(pcs) - 1 and self.s > pcs[self.k].length:
            self.s -= pcs[self.k].length
            self.k += 1
        pc = pcs[self.k]
        if self.k == len(pcs) - 1 and (self.s >= pc.length or (pc.length - self.s < END_EPS_M and v < END_EPS_V)):
            self.s = pc.length
            self.speed = self.acc = 0.0
            self.done = True
        self.p, self.v, self.a_xy = pc.at(self.s, self.speed, self.acc)
        h = math.hypot(self.v[0], self.v[1])
        if isinstance(pc, Arc) or (isinstance(pc, Line) and math.hypot(pc.u[0], pc.u[1]) > 0.5):
            vx, vy = (self.v[0], self.v[1]) if h > 1e-3 else _tangent(pc, self.s)
            self.heading = math.atan2(vy, vx)
        else:
            self.heading = None

    def past_corner(self, corner) -> bool:
        """The reference has rounded the fly-through corner at ``corner`` (NED m)."""
        for i, pc in enumerate(self.pieces):
            if pc.corner is not None and _close(pc.corner, corner):
                return i < self.k or (i == self.k and self.s >= pc.length)
        return False


def _tangent(pc, s: float) -> tuple[float, float]:
    if isinstance(pc, Line):
        return pc.u[0], pc.u[1]
    _, v, _ = pc.at(s, 1.0, 0.0)
    return v[0], v[1]


def _close(a, b, eps: float = 1e-6) -> bool:
    return abs(a[0] - b[0]) < eps and abs(a[1] - b[1]) < eps and abs(a[2] - b[2]) < eps
