"""The plan in a recording: the mission's path and waypoints (``/world/mission/path``,
``/world/mission/waypoints``), the fence (``/world/fence``: inclusion green, exclusion red) and
the true cross-track error to the path (``/navigation/cross_track``, m), all NED m from the
recorder's origin (home: the first truth sample).

Items are MISSION_ITEM_INT-like (``seq, frame, command, ..., x = lat degE7, y = lon degE7, z``):
the client's ``PlanItem``s or the firmware's ``Item``s.  Altitude frames 3/6 are above home,
0/5 AMSL.
"""
from __future__ import annotations

import math

from simlink import mavlink as M
from simlink.geo import latlon_to_ned

POSITION_COMMANDS = frozenset((M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_LOITER_UNLIM,
                               M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_TAKEOFF))
RELATIVE_FRAMES = frozenset((M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
POLYGONS = frozenset((M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION))
INCLUSION = frozenset((M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION))
GREEN, RED, BLUE = (60, 200, 60), (220, 60, 60), (250, 200, 40)
FENCE_DRAW_ALT_M = 2.0  # m above home the fence lines are drawn at


class PlanView:
    """Draws a plan into a :class:`gcs_tools.recording.FlightLog` and measures the cross-track
    error of each truth sample.  ``set_origin`` (lat, lon deg, alt m AMSL) before ``set_plan``
    takes effect; the plan waits for it."""

    def __init__(self, log) -> None:
        self.log = log
        self.origin: tuple[float, float, float] | None = None
        self.path: list[tuple[float, float, float]] = []  # NED m
        self._pending: tuple | None = None

    def set_origin(self, lat: float, lon: float, alt: float) -> None:
        self.origin = (lat, lon, alt)
        if self._pending is not None:
            self.set_plan(*self._pending)

    def _ned(self, it) -> tuple[float, float, float]:
        lat0, lon0, alt0 = self.origin
        n, e = latlon_to_ned(it.x * 1e-7, it.y * 1e-7, lat0, lon0)
        alt = it.z if it.frame in RELATIVE_FRAMES else it.z - alt0
        return n, e, -alt

    def set_plan(self, mission=(), fence=()) -> None:
        """Draw ``mission`` (its position items in order) and ``fence`` items."""
        if self.origin is None:
            self._pending = (tuple(mission), tuple(fence))
            return
        self._pending = None
        pts, labels = [], []
        for it in mission:
            if it.command in POSITION_COMMANDS:
                p = self._ned(it)
                if it.command == M.MAV_CMD_NAV_TAKEOFF and pts:
                    p = (pts[-1][0], pts[-1][1], p[2])
                pts.append(p)
                labels.append(str(it.seq))
        self.path = pts
        if pts:
            self.log.static("/world/mission/path", "strips", strips=[pts], colors=[BLUE])
            self.log.static("/world/mission/waypoints", "points", positions=pts, labels=labels, colors=[BLUE] * len(pts))
        strips, colors = self._fence_strips(list(fence))
        if strips:
            self.log.static("/world/fence", "strips", strips=strips, colors=colors)

    def _fence_strips(self, fence):
        strips, colors = [], []
        z = -FENCE_DRAW_ALT_M
        k = 0
        while k < len(fence):
            it = fence[k]
            if it.command in POLYGONS:
                n = max(int(it.param1), 1)
                ring = [self._ned(v)[:2] + (z,) for v in fence[k:k + n]]
                strips.append(ring + ring[:1])
                k += n
            else:
                c = self._ned(it)
                r = float(it.param1)
                strips.append([(c[0] + r * math.cos(a * math.pi / 32), c[1] + r * math.sin(a * math.pi / 32), z)
                               for a in range(65)])
                k += 1
            colors.append(GREEN if it.command in INCLUSION else RED)
        return strips, colors

    def cross_track(self, t: float, n: float, e: float) -> None:
        """Log the horizontal distance (m) of the true position (n, e) to the path."""
        p = self.path
        if len(p) < 2:
            return
        best = math.inf
        for (ax, ay, _), (bx, by, _) in zip(p[:-1], p[1:]):
            dx, dy = bx - ax, by - ay
            l2 = dx * dx + dy * dy
            u = 0.0 if l2 < 1e-12 else min(1.0, max(0.0, ((n - ax) * dx + (e - ay) * dy) / l2))
            d = math.hypot(n - ax - u * dx, e - ay - u * dy)
            if d < best:
                best = d
        self.log.scalar("/navigation/cross_track", t, best)
