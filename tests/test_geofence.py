"""The geofence (fc_firmware.navigator.geofence), as PX4 keeps it: polygon and circle inclusion
and exclusion areas from the fence store, GF_MAX_HOR_DIST / GF_MAX_VER_DIST around home, a
breach acted on once per GF_ACTION (warn, hold, RTL, terminate, land) with a STATUSTEXT, the
stop point predicted (GF_PREDICT), targets outside refused.

In process (InProcessSim): the point test, then flights at the fence in OFFBOARD at cruise speed
(5 m/s), each checking that the vehicle never gets further outside than its braking distance
v²/(2·2.5 m/s²) at the speed of the breach, plus 0.5 m.  Over the two processes (pymavlink): a
circle inclusion fence uploaded, DO_REPOSITION outside DENIED, a mission with a waypoint outside
refused (MAV_MISSION_DENIED, the old one kept), the SYS_STATUS fence bit.  MAVProxy: ``fence
load`` and ``fence list``.  The measured figures are in the assertion messages (and printed).
"""
from __future__ import annotations

import math
import time
from importlib.metadata import entry_points

import pytest
from test_gcs_compat import mavproxy  # noqa: F401  (the MAVProxy fixture)
from test_mission_protocol import HOME_E7, MISSION, VehicleGcs, assert_plan, upload, wp
from test_reposition import _errors, repos_int, target_e7

from fc_firmware.firmware import Firmware
from fc_firmware.modes import Mode
from fc_firmware.navigator import geofence as gf
from fc_firmware.navigator.plan import FENCE, Item
from fc_firmware.params import ParamError
from fc_firmware.setpoints import BRAKE_ACC
from gcs_tools.inproc import InProcessSim
from simlink import mavlink as M
from simlink.geo import latlon_to_ned, ned_to_latlon
from simlink.protocol import DEFAULT_HOME

if not any(ep.name == "quad_sitl" for ep in entry_points(group="pytest11")):
    pytest_plugins = ["gcs_tools.pytest_plugin"]

POS_XYZ = 0b111111111000  # SET_POSITION_TARGET_LOCAL_NED: x, y, z only
HOME = (DEFAULT_HOME[0], DEFAULT_HOME[1])
NAN = float("nan")


# ====================================================================== fences
def _e7(n: float, e: float) -> tuple[int, int]:
    lat, lon = ned_to_latlon(n, e, HOME[0], HOME[1])
    return round(lat * 1e7), round(lon * 1e7)


def circle(seq: int, r: float, n: float = 0.0, e: float = 0.0, inclusion: bool = True) -> Item:
    x, y = _e7(n, e)
    return Item(seq, 0, 5003 if inclusion else 5004, param1=r, x=x, y=y)


def polygon(first: int, pts, inclusion: bool = True) -> list[Item]:
    return [Item(first + k, 0, 5001 if inclusion else 5002, param1=float(len(pts)), x=_e7(n, e)[0], y=_e7(n, e)[1])
            for k, (n, e) in enumerate(pts)]


SQUARE = [(-25.0, -25.0), (25.0, -25.0), (25.0, 25.0), (-25.0, 25.0)]  # m N, E: a 50 m square around home


def brake(v: float) -> float:
    """The braking distance (m) at v m/s: v²/(2·BRAKE_ACC)."""
    return v * v / (2.0 * BRAKE_ACC)


# ====================================================================== the point test
def test_point_test_areas_distances_and_bad_input():
    fw = Firmware()
    g = fw.geofence
    assert not g.exists and g.check_point(1e4, 0.0, 500.0, HOME) is None  # no fence: everything inside
    fw.plans[FENCE].replace(polygon(0, SQUARE) + [circle(4, 8.0, 15.0, 0.0, inclusion=False),
                                                  circle(5, 10.0, 40.0, 0.0)])
    assert g.exists
    assert g.check_point(0.0, 0.0, 10.0, HOME) is None
    assert g.check_point(32.0, 0.0, 10.0, HOME) is None  # outside the square but in the second inclusion: a union
    assert g.check_point(0.0, 30.0, 10.0, HOME) == "outside the inclusion fence"
    assert g.check_point(60.0, 0.0, 10.0, HOME) == "outside the inclusion fence"
    assert g.check_point(15.0, 5.0, 10.0, HOME) == "inside exclusion circle (item 4)"
    assert len(g.polygons) == 1 and len(g.circles) == 2
    for bad in ((NAN, 0.0, 10.0), (0.0, math.inf, 10.0), (0.0, 0.0, NAN)):
        assert g.check_point(*bad, HOME) == "position not finite", bad
    # the store changes: rebuilt (an exclusion polygon now)
    fw.plans[FENCE].replace(polygon(0, [(10.0, -5.0), (20.0, -5.0), (20.0, 5.0), (10.0, 5.0)], inclusion=False))
    assert g.check_point(15.0, 0.0, 10.0, HOME) == "inside exclusion polygon (item 0)"
    assert g.check_point(0.0, 30.0, 10.0, HOME) is None and len(g.polygons) == 1 and not g.circles
    # the distances around home
    fw.plans[FENCE].clear()
    fw.params.update({"GF_MAX_HOR_DIST": 50.0, "GF_MAX_VER_DIST": 30.0})
    assert g.exists
    assert g.check_point(30.0, 39.0, 29.0, HOME) is None
    assert g.check_point(30.0, 41.0, 10.0, HOME) == "50.8 m from home, max 50 m"
    assert g.check_point(0.0, 0.0, 31.0, HOME) == "31.0 m above home, max 30 m"
    fw.params.update({"GF_MAX_HOR_DIST": 0.0, "GF_MAX_VER_DIST": 0.0})
    assert not g.exists
    for name, bad in (("GF_ACTION", 6), ("GF_ACTION", 1.5), ("GF_MAX_HOR_DIST", -1.0), ("GF_MAX_VER_DIST", NAN),
                      ("GF_PREDICT", 2)):
        with pytest.raises(ParamError):  # refused (counted by the registry), the value kept
            fw.params.set(name, bad)
    assert (g.action, g.max_hor, g.max_ver, g.predict) == (2, 0.0, 0.0, True)


def test_targets_outside_are_refused_unless_the_action_is_none_or_warn():
    fw = Firmware(home_amsl=DEFAULT_HOME[2])
    g = fw.geofence
    fw.plans[FENCE].replace([circle(0, 40.0)])
    why = g.check_target(50.0, 0.0, 10.0, HOME)
    assert why == "target outside the geofence (outside the inclusion fence)", why
    assert g.check_target(20.0, 0.0, 10.0, HOME) is None
    assert g.check_target(20.0, 0.0, None, HOME) is None  # the altitude kept
    fw.params.set("GF_MAX_VER_DIST", 30.0)
    assert "31.0 m above home" in g.check_target(None, None, 31.0)  # the position kept (the stop point)
    # a mission: frames 3 (above home) and 0 (AMSL); a takeoff counts by its altitude, a landing by its position
    lat, lon = _e7(60.0, 0.0)
    ok = [Item(0, 3, 22, z=10.0), Item(1, 0, 16, x=_e7(20.0, 0.0)[0], y=_e7(20.0, 0.0)[1], z=DEFAULT_HOME[2] + 25.0),
          Item(2, 3, 21, x=_e7(-30.0, 0.0)[0], y=_e7(-30.0, 0.0)[1], z=0.0), Item(3, 2, 20)]
    assert g.check_mission(ok, HOME) is None
    assert g.check_mission(ok[:1] + [Item(1, 3, 16, x=lat, y=lon, z=10.0)], HOME) == "item 1 outside geofence"
    home = _e7(0.0, 0.0)
    assert g.check_mission([Item(0, 0, 16, x=home[0], y=home[1], z=DEFAULT_HOME[2] + 35.0)], HOME) \
        == "item 0 outside geofence"
    assert g.check_mission([Item(0, 0, 16, x=home[0], y=home[1], z=DEFAULT_HOME[2] + 29.0)], HOME) is None
    assert g.check_mission([Item(0, 3, 22, z=35.0)], HOME) == "item 0 outside geofence"
    assert g.check_mission([Item(0, 3, 21, x=lat, y=lon, z=0.0)], HOME) == "item 0 outside geofence"
    assert g.check_mission([Item(0, 3, 16, z=NAN)], HOME) == "item 0 altitude not finite"
    for action in (0, 1):  # as PX4's navigator: none and warn refuse nothing
        fw.params.set("GF_ACTION", action)
        assert g.check_target(50.0, 0.0, 10.0, HOME) is None
        assert g.check_mission([Item(0, 3, 16, x=lat, y=lon, z=10.0)], HOME) is None


# ====================================================================== flights, in process
class Flight:
    """Take off to ``alt`` m with the fence ``items`` stored and the parameters ``params``, then
    fly in OFFBOARD to (x, y, alt_to) m (NED from home); ``rec`` has a row per commander tick:
    (t s, x, y m NED, altitude m above home, horizontal speed, climb rate m/s, mode, breach)."""

    def __init__(self, items=(), alt: float = 10.0, **params) -> None:
        self.s = s = InProcessSim(seed=1, params=params)
        s.fw.home_amsl = DEFAULT_HOME[2]
        s.fw.plans[FENCE].replace(list(items))
        s.takeoff(alt)
        assert s.run_until(lambda s: s.fw.mode == Mode.AUTO_LOITER, 30.0)
        self.alt = alt
        self.rec: list[tuple] = []

    def go(self, x: float, y: float, alt_to: float | None = None, seconds: float = 20.0, until=None) -> Flight:
        s = self.s
        assert s.fw.set_position_target(POS_XYZ, x, y, -(alt_to if alt_to is not None else self.alt), 0, 0, 0)
        assert s.fw.set_mode(Mode.OFFBOARD)[0]
        self.run(seconds, until)
        return self

    def run(self, seconds: float, until=None) -> None:
        s = self.s
        e = s.fw.est.status
        for _ in range(int(seconds * 50)):
            s.run_for(0.02)
            self.rec.append((s.t, e.x, e.y, -e.z, math.hypot(e.vx, e.vy), -e.vz, s.fw.mode, s.fw.geofence.breach))
            if until is not None and until(s):
                break

    def at_breach(self, k: int = 0) -> tuple:
        """The row at which breach ``k`` (0: the first) began."""
        starts = [r for i, r in enumerate(self.rec) if r[7] and (i == 0 or not self.rec[i - 1][7])]
        assert len(starts) > k, "no breach"
        return starts[k]

    def gf_texts(self) -> list[str]:
        return [t for t in self.s.texts() if t.startswith("Geofence")]


def outside_circle(r_fence: float, cx: float = 0.0, cy: float = 0.0):
    return lambda row: math.hypot(row[1] - cx, row[2] - cy) - r_fence


def outside_square(row) -> float:
    """m outside SQUARE (0 inside)."""
    dx = max(abs(row[1]) - 25.0, 0.0)
    dy = max(abs(row[2]) - 25.0, 0.0)
    return math.hypot(dx, dy)


def _bounded(f: Flight, outside, what: str, k: int = 0) -> str:
    """Assert the most outside stays within the braking distance at the breach + 0.5 m; the figures."""
    b = f.at_breach(k)
    worst = max(outside(r) for r in f.rec)
    lim = brake(b[4]) + 0.5
    figs = (f"{what}: breach at {b[4]:.2f} m/s ({b[7]}), most outside {worst:.2f} m, "
            f"braking distance {brake(b[4]):.2f} m (+0.5 m limit {lim:.2f} m)")
    print(figs)
    assert worst <= lim, figs
    return figs


def test_hold_at_a_circle_inclusion_stays_inside_and_acts_once_per_breach():
    f = Flight([circle(0, 30.0)]).go(80.0, 0.0, seconds=12.0)
    figs = _bounded(f, outside_circle(30.0), "hold, circle r 30 m")
    s = f.s
    assert s.fw.mode == Mode.AUTO_LOITER, figs
    assert f.gf_texts() == ["Geofence: predicted outside the inclusion fence, holding"], s.texts()
    assert "Mode AUTO.LOITER (geofence)" in s.texts()
    assert math.hypot(s.fw.sp.x, s.fw.sp.y) < 30.0, (s.fw.sp.x, s.fw.sp.y)  # the hold point is inside
    assert f.rec[-1][7] is None and f.rec[-1][4] < 0.3, f.rec[-1]  # stopped inside: the breach cleared
    assert max(math.hypot(r[1], r[2]) for r in f.rec) < 30.0, figs  # at cruise, predicted: never left
    # a second excursion is a second breach: acted on again
    f.go(80.0, 0.0, seconds=12.0)
    _bounded(f, outside_circle(30.0), "hold, second breach", k=1)
    assert f.gf_texts() == ["Geofence: predicted outside the inclusion fence, holding"] * 2, s.texts()


def test_without_prediction_it_holds_back_inside_within_the_braking_distance():
    f = Flight([circle(0, 30.0)], GF_PREDICT=0).go(80.0, 0.0, seconds=12.0)
    b = f.at_breach()
    assert b[7] == "outside the inclusion fence" and math.hypot(b[1], b[2]) > 30.0, b
    _bounded(f, outside_circle(30.0), "hold without prediction")
    s = f.s
    assert f.gf_texts() == ["Geofence: outside the inclusion fence, holding"], s.texts()
    assert math.hypot(s.fw.sp.x, s.fw.sp.y) <= 30.0 and math.hypot(f.rec[-1][1], f.rec[-1][2]) < 30.0


def test_polygon_inclusion_hold():
    f = Flight(polygon(0, SQUARE)).go(20.0, 80.0, seconds=12.0)  # east, slightly north of centre
    _bounded(f, outside_square, "hold, 50 m square")
    assert f.s.fw.mode == Mode.AUTO_LOITER
    assert f.gf_texts() == ["Geofence: predicted outside the inclusion fence, holding"], f.s.texts()
    assert outside_square(f.rec[-1]) == 0.0


def test_circle_exclusion_is_not_entered_further_than_the_braking_distance():
    f = Flight([circle(0, 10.0, 40.0, 0.0, inclusion=False)]).go(80.0, 0.0, seconds=12.0)
    _bounded(f, lambda r: 10.0 - math.hypot(r[1] - 40.0, r[2]), "hold, exclusion circle r 10 m at 40 m N")
    assert f.gf_texts() == ["Geofence: predicted inside exclusion circle (item 0), holding"], f.s.texts()
    assert f.rec[-1][1] < 30.0 and f.s.fw.mode == Mode.AUTO_LOITER


def test_max_horizontal_distance():
    f = Flight(GF_MAX_HOR_DIST=30.0).go(0.0, -80.0, seconds=12.0)
    figs = _bounded(f, outside_circle(30.0), "hold, GF_MAX_HOR_DIST 30 m")
    texts = f.gf_texts()
    assert len(texts) == 1 and texts[0].startswith("Geofence: predicted "), (texts, figs)
    assert texts[0].endswith(" m from home, max 30 m, holding"), (texts, figs)
    assert f.s.fw.mode == Mode.AUTO_LOITER


def test_max_vertical_distance_hold():
    f = Flight(GF_MAX_VER_DIST=15.0).go(0.0, 0.0, alt_to=40.0, seconds=12.0)
    b = f.at_breach()
    top = max(r[3] for r in f.rec)
    lim = brake(b[5]) + 0.5
    figs = f"GF_MAX_VER_DIST 15 m: breach climbing at {b[5]:.2f} m/s, top {top:.2f} m (limit 15 + {lim:.2f} m)"
    print(figs)
    assert top <= 15.0 + lim, figs
    assert f.s.fw.mode == Mode.AUTO_LOITER and f.rec[-1][3] <= 15.0, figs
    assert len(f.gf_texts()) == 1 and "m above home, max 15 m, holding" in f.gf_texts()[0], f.s.texts()


def test_rtl_returns_below_the_ceiling_and_lands_at_home():
    f = Flight([circle(0, 30.0)], GF_ACTION=gf.RTL, GF_MAX_VER_DIST=25.0).go(80.0, 0.0, seconds=60.0,
                                                                        until=lambda s: not s.fw.armed)
    figs = _bounded(f, outside_circle(30.0), "RTL")
    s = f.s
    top = max(r[3] for r in f.rec)
    assert f.gf_texts() == ["Geofence: predicted outside the inclusion fence, returning",
                            "Geofence: RTL altitude limited to 23 m"], s.texts()
    assert "Mode AUTO.RTL (geofence)" in s.texts()
    assert 22.0 <= top <= 24.0, f"top {top:.2f} m; {figs}"  # RTL_RETURN_ALT 60 m, limited below GF_MAX_VER_DIST
    e = s.fw.est.status
    assert not s.fw.armed and math.hypot(e.x, e.y) < 1.5, (e.x, e.y, figs)


def test_terminate_disarms_at_once():
    f = Flight([circle(0, 30.0)], GF_ACTION=gf.TERMINATE).go(80.0, 0.0, seconds=10.0, until=lambda s: not s.fw.armed)
    b = f.at_breach()
    assert not f.s.fw.armed and f.rec[-1][0] - b[0] <= 0.03, (b, f.rec[-1])
    assert f.gf_texts() == ["Geofence: predicted outside the inclusion fence, terminating"], f.s.texts()
    assert "Disarmed: geofence: flight termination" in f.s.texts()


def test_land_descends_inside_and_disarms():
    f = Flight([circle(0, 30.0)], GF_ACTION=gf.LAND).go(80.0, 0.0, seconds=30.0, until=lambda s: not s.fw.armed)
    _bounded(f, outside_circle(30.0), "land")
    assert f.gf_texts() == ["Geofence: predicted outside the inclusion fence, landing"], f.s.texts()
    assert "Mode AUTO.LAND (geofence)" in f.s.texts()
    assert not f.s.fw.armed and math.hypot(f.rec[-1][1], f.rec[-1][2]) < 30.0 and f.s.altitude_m < 0.3


@pytest.mark.parametrize("action", [gf.NONE, gf.WARN], ids=["none", "warn"])
def test_none_and_warn_let_it_fly_on(action):
    f = Flight([circle(0, 30.0)], GF_ACTION=action).go(60.0, 0.0, seconds=16.0)
    assert f.s.fw.mode == Mode.OFFBOARD and math.hypot(f.rec[-1][1], f.rec[-1][2]) > 55.0
    assert f.rec[-1][7] == "outside the inclusion fence"  # still in breach: said once only
    want = [] if action == gf.NONE else ["Geofence: predicted outside the inclusion fence"]
    assert f.gf_texts() == want, f.s.texts()


# ====================================================================== over the two processes
def _sys_status(v):
    return v.request_message("SYS_STATUS")


def _fence_bits(m) -> tuple[bool, bool, bool]:
    b = M.MAV_SYS_STATUS_GEOFENCE
    return (bool(m.onboard_control_sensors_present & b), bool(m.onboard_control_sensors_enabled & b),
            bool(m.onboard_control_sensors_health & b))


def test_two_processes_fence_refuses_targets_and_missions_and_sys_status_reports_it(vehicle):
    v = vehicle
    v.run_until(10.0)
    v.request_message("HOME_POSITION")
    g = VehicleGcs(v)
    assert _fence_bits(_sys_status(v)) == (False, False, False)  # no fence
    r = 40.0
    fence = [(0, 0, 5003, 0, 1, r, 0.0, 0.0, 0.0, HOME_E7[0], HOME_E7[1], 0.0)]  # a circle inclusion, 40 m
    assert upload(g, FENCE, fence) == M.MAV_MISSION_ACCEPTED
    assert _fence_bits(_sys_status(v)) == (True, True, True)
    # a mission inside is taken; one with a waypoint outside is refused and the first kept
    good = [wp(0, 1000), wp(1, 2000, 1000)]  # 11 m N; 22 m N 7.5 m E
    assert upload(g, MISSION, good) == M.MAV_MISSION_ACCEPTED
    since = len(v.statustexts)
    bad = [wp(0, 1000), wp(1, 6000)]  # 67 m N
    assert upload(g, MISSION, bad) == M.MAV_MISSION_DENIED
    v.pump(0.3)
    assert "Mission upload refused: item 1 outside geofence" in v.texts(since), v.texts(since)
    assert_plan(g, MISSION, good)
    # DO_REPOSITION outside: DENIED with the reason, counted; inside: accepted
    v.arm_when_ready()
    v.takeoff(10.0)
    v.wait_until(lambda vv: vv.mode_name == "AUTO.LOITER", 30.0)
    before, since = _errors(v), len(v.statustexts)
    x, y = target_e7(v, 60.0, 0.0)
    assert repos_int(v, 6, x, y, 10.0) == M.MAV_RESULT_DENIED
    v.pump(0.3)
    assert _errors(v) == before + 1
    assert any(t.startswith("Reposition denied: target outside the geofence") for t in v.texts(since)), v.texts(since)
    x, y = target_e7(v, 20.0, 0.0)
    assert repos_int(v, 6, x, y, 10.0) == M.MAV_RESULT_ACCEPTED
    # GF_ACTION 1 (warn): the target outside is allowed, the breach is reported unhealthy, then healthy again
    v.set_param("GF_ACTION", 1)
    since = len(v.statustexts)
    x, y = target_e7(v, 55.0, 0.0)
    assert repos_int(v, 6, x, y, 10.0) == M.MAV_RESULT_ACCEPTED
    v.wait_until(lambda vv: not _fence_bits(vv.messages["SYS_STATUS"])[2], 30.0, what="fence unhealthy")
    assert _fence_bits(_sys_status(v)) == (True, True, False)
    assert any(t.startswith("Geofence: ") and "outside the inclusion fence" in t for t in v.texts(since)), \
        v.texts(since)
    x, y = target_e7(v, 0.0, 0.0)
    assert repos_int(v, 6, x, y, 10.0) == M.MAV_RESULT_ACCEPTED
    v.wait_until(lambda vv: _fence_bits(vv.messages["SYS_STATUS"])[2], 30.0, what="fence healthy again")
    lat0, lon0 = v.home.latitude * 1e-7, v.home.longitude * 1e-7
    n, e = latlon_to_ned(v.lat, v.lon, lat0, lon0)
    print(f"\nback inside at {math.hypot(n, e):.1f} m from home: fence bit healthy again")
    v.set_param("GF_ACTION", 0)  # none: not enabled any more, still present
    assert _fence_bits(_sys_status(v))[:2] == (True, False)


# ====================================================================== MAVProxy
FENCE_WPL = [  # QGC WPL 110: index, current, frame, command, p1..p4, lat, lon, alt, autocontinue
    (k, 0, 0, 5001, 4, 0, 0, 0, lat, lon, 0, 1)
    for k, (lat, lon) in enumerate(ned_to_latlon(n, e, HOME[0], HOME[1]) for n, e in SQUARE)
] + [(4, 0, 0, 5004, 8.0, 0, 0, 0, *ned_to_latlon(15.0, 0.0, HOME[0], HOME[1]), 0, 1)]


def test_mavproxy_fence_load_and_list(mavproxy, tmp_path):  # noqa: F811 (the imported fixture)
    mp = mavproxy
    path = tmp_path / "fence.txt"
    path.write_text("QGC WPL 110\n" + "".join("\t".join(str(v) for v in row) + "\n" for row in FENCE_WPL))
    at = mp.send(f"fence load {path}")
    mp.expect(r"Loaded 5 fence items from", 20.0, since=at)
    mp.expect(r"Sent all 5 fence items", 30.0, since=at)
    mp.expect(r"Got MISSION_ACK: TYPE_FENCE: ACCEPTED", 30.0, since=at)
    mp.expect(r"fence present", 30.0, since=at)  # the SYS_STATUS fence bit, as MAVProxy reads it
    at = mp.send("fence list")
    mp.expect(r"Requesting 5 fence items", 20.0, since=at)
    rows = [mp.expect(r"^(\d+) (\d+) (-?[\d.]+) (-?[\d.]+) (-?[\d.]+) p1=(-?[\d.]+)", 30.0) for _ in FENCE_WPL]
    for got, want in zip(rows, FENCE_WPL):
        assert (int(got[1]), int(got[2])) == (want[3], want[2]), (got[0], want)
        assert float(got[3]) == pytest.approx(want[8], abs=1e-6) and float(got[4]) == pytest.approx(want[9], abs=1e-6)
        assert float(got[6]) == pytest.approx(want[4]), (got[0], want)
    deadline = time.monotonic() + 20.0
    while True:  # SYS_STATUS as MAVProxy last saw it: the fence bit present, enabled, healthy
        st = mp.expect(r"SYS_STATUS \{onboard_control_sensors_present : (\d+), onboard_control_sensors_enabled : "
                       r"(\d+), onboard_control_sensors_health : (\d+)", 10.0, since=mp.send("status SYS_STATUS"))
        bits = [int(st[k]) & M.MAV_SYS_STATUS_GEOFENCE for k in (1, 2, 3)]
        if all(bits) or time.monotonic() > deadline:
            break
        time.sleep(0.3)
    assert all(bits), mp.tail()


def test_an_orbit_leaving_the_fence_is_refused():
    s = InProcessSim(seed=2)
    s.fw.home_amsl = DEFAULT_HOME[2]
    s.fw.plans[FENCE].replace([circle(0, 30.0)])
    s.takeoff(8.0)
    assert s.run_until(lambda s: s.fw.mode == Mode.AUTO_LOITER, 30.0)
    ok, why = s.fw.orbit(20.0, 0.0, 15.0, 2.0, 0, 8.0)  # reaches 35 m from the fence's centre
    assert not ok and "outside the geofence" in why and s.fw.mode == Mode.AUTO_LOITER, why
    ok, why = s.fw.orbit(5.0, 0.0, 15.0, 2.0, 0, 8.0)
    assert ok and s.fw.mode == Mode.POSCTL_ORBIT, why
