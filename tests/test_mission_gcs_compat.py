"""The mission protocol with real ground software: MAVSDK-Python 4 (its mission, geofence and
raw rally plugins) and MAVProxy (``wp load``, ``wp list``, ``wp set``), on the harness of
tests/test_gcs_compat.py (``quad-sitl up`` free-running on free ports; MAVSDK on the API link,
MAVProxy on the GCS link).  Wall-clock limits are hang guards."""
from __future__ import annotations

import time

import pytest

from test_gcs_compat import Sitl, _mavsdk4, mavproxy, mavsdk_system  # noqa: F401  (mavproxy: the module's MAVProxy fixture)

RALLY = 2


# ====================================================================== MAVSDK-Python 4
def test_mavsdk_mission_geofence_and_rally_upload_and_download(tmp_path):
    """MAVSDK's own mission, geofence and raw rally plugins against the vehicle (the harness of
    tests/test_gcs_compat.py: ``quad-sitl up`` free-running, MAVSDK on the API link)."""
    _mavsdk4()
    from mavsdk.plugins import mission_raw
    from mavsdk.plugins.geofence import Circle, FenceType, Geofence, GeofenceData, Point, Polygon
    from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.mission_raw import MissionRaw

    sitl = Sitl(str(tmp_path))
    with mavsdk_system(sitl, 120.0) as system:
        lat0, lon0 = 47.397742, 8.545594
        wps = [MissionItem(lat0 + 1e-4 * k, lon0 + 2e-4 * k, 10.0 + k, speed_m_s=(4.0 if k == 2 else float("nan")),
                           is_fly_through=(k % 2 == 0), loiter_time_s=(2.0 if k == 3 else float("nan")),
                           acceptance_radius_m=(1.5 if k == 1 else float("nan")),
                           camera_action=MissionItem.CameraAction.NONE, vehicle_action=MissionItem.VehicleAction.NONE)
               for k in range(4)]
        mis = Mission(system)
        mis.upload_mission(MissionPlan(wps))  # raises MissionError unless SUCCESS
        got = mis.download_mission().mission_items
        assert len(got) == 4, [str(x) for x in got]
        for a, b in zip(got, wps):
            assert a.latitude_deg == pytest.approx(b.latitude_deg, abs=1e-7)
            assert a.longitude_deg == pytest.approx(b.longitude_deg, abs=1e-7)
            assert a.relative_altitude_m == pytest.approx(b.relative_altitude_m, abs=1e-4)
            assert a.is_fly_through == b.is_fly_through, (str(a), str(b))
        assert got[2].speed_m_s == pytest.approx(4.0)  # through the DO_CHANGE_SPEED after it
        assert got[3].loiter_time_s == pytest.approx(2.0)
        assert got[1].acceptance_radius_m == pytest.approx(1.5)
        raw = MissionRaw(system).download_mission()
        # a speed adds DO_CHANGE_SPEED after its waypoint, a loiter time a NAV_DELAY
        assert [r.command for r in raw] == [16, 16, 16, 178, 16, 93], [str(r) for r in raw]
        assert all(r.frame == 3 for r in raw if r.command == 16)

        # the fence store through MAVSDK's geofence plugin
        d = 5e-4
        poly = Polygon([Point(lat0 - d, lon0 - d), Point(lat0 + d, lon0 - d), Point(lat0 + d, lon0 + d),
                        Point(lat0 - d, lon0 + d)], FenceType.INCLUSION)
        circle = Circle(Point(lat0 + 1e-4, lon0), 20.0, FenceType.EXCLUSION)
        fence = Geofence(system)
        fence.upload_geofence(GeofenceData([poly], [circle]))
        back = fence.download_geofence()
        assert len(back.polygons) == 1 and len(back.circles) == 1, str(back)
        flat = [c for p in back.polygons[0].points for c in (p.latitude_deg, p.longitude_deg)]
        assert flat == pytest.approx([c for p in poly.points for c in (p.latitude_deg, p.longitude_deg)], abs=1e-7)
        assert back.polygons[0].fence_type == FenceType.INCLUSION
        assert back.circles[0].radius == pytest.approx(20.0) and back.circles[0].fence_type == FenceType.EXCLUSION

        # rally points through mission_raw
        rp = [mission_raw.MissionItem(k, 3, 5100, 0, 1, 0.0, 0.0, 0.0, 0.0, int((lat0 + 3e-4 * k) * 1e7),
                                      int(lon0 * 1e7), 20.0, RALLY) for k in range(2)]
        raw_plugin = MissionRaw(system)
        raw_plugin.upload_rally_points(rp)
        back = raw_plugin.download_rallypoints()
        assert [(r.x, r.y, r.z, r.command) for r in back] == [(r.x, r.y, r.z, r.command) for r in rp]
        # and the mission is still there: three stores
        assert len(mis.download_mission().mission_items) == 4
        mis.clear_mission()
        assert mis.download_mission().mission_items == []


# ====================================================================== MAVProxy

WPL = [  # QGC WPL 110: index, current, frame, command, p1..p4, lat, lon, alt, autocontinue (row 0: home)
    (0, 1, 0, 16, 0, 0, 0, 0, 47.397742, 8.545594, 488.0, 1),
    (1, 0, 3, 22, 0, 0, 0, 0, 47.397742, 8.545594, 10.0, 1),
    (2, 0, 3, 16, 0, 3, 0, 0, 47.398742, 8.545594, 12.0, 1),
    (3, 0, 3, 16, 0, 3, 0, 0, 47.398742, 8.547094, 12.0, 1),
    (4, 0, 3, 20, 0, 0, 0, 0, 0, 0, 0, 1),
]


def test_mavproxy_wp_load_list_and_set(mavproxy, tmp_path):  # noqa: F811 (the imported fixture)
    mp = mavproxy
    path = tmp_path / "square.txt"
    path.write_text("QGC WPL 110\n" + "".join("\t".join(str(v) for v in row) + "\n" for row in WPL))
    at = mp.send(f"wp load {path}")
    mp.expect(r"Loaded 5 waypoints? from", 20.0, since=at)
    mp.expect(r"Sent all 5 waypoints?", 30.0, since=at)
    mp.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 30.0, since=at)
    at = mp.send("wp list")
    mp.expect(r"Requesting 5 waypoints", 20.0, since=at)
    rows = [mp.expect(r"^(\d+) (\d+) (-?[\d.]+) (-?[\d.]+) (-?[\d.]+) p1=", 30.0) for _ in WPL]
    for got, want in zip(rows, WPL):
        assert (int(got[1]), int(got[2])) == (want[3], want[2]), (got[0], want)
        assert float(got[3]) == pytest.approx(want[8], abs=1e-6) and float(got[4]) == pytest.approx(want[9], abs=1e-6)
        assert float(got[5]) == pytest.approx(want[10], abs=1e-3)
    # `wp set 2`: DO_SET_MISSION_CURRENT, answered with a COMMAND_ACK
    at = mp.send("wp set 2")
    mp.expect(r"Got COMMAND_ACK: DO_SET_MISSION_CURRENT: ACCEPTED", 20.0, since=at)
    deadline = time.monotonic() + 20.0
    while True:  # MISSION_CURRENT as MAVProxy last saw it
        mc = mp.expect(r"MISSION_CURRENT \{seq : (\d+), total : (\d+)", 10.0, since=mp.send("status MISSION_CURRENT"))
        if (int(mc[1]), int(mc[2])) == (2, 5) or time.monotonic() > deadline:
            break
        time.sleep(0.3)
    assert (int(mc[1]), int(mc[2])) == (2, 5), mp.tail()


RALLY_WPL = [  # QGC WPL 110 rally points (NAV_RALLY_POINT, frame 3: altitude above home)
    (0, 0, 3, 5100, 0, 0, 0, 0, 47.398742, 8.545594, 20.0, 1),
    (1, 0, 3, 5100, 0, 0, 0, 0, 47.397742, 8.547094, 25.0, 1),
]


def test_mavproxy_rally_load_and_list(mavproxy, tmp_path):  # noqa: F811 (the imported fixture)
    """MAVProxy's rally module (the mission protocol with mission_type 2): ``rally load`` of a
    WPL file, then ``rally list`` reads the same points back from the vehicle."""
    mp = mavproxy
    path = tmp_path / "rally.txt"
    path.write_text("QGC WPL 110\n" + "".join("\t".join(str(v) for v in row) + "\n" for row in RALLY_WPL))
    at = mp.send(f"rally load {path}")
    mp.expect(r"Loaded 2 rally items from", 20.0, since=at)
    mp.expect(r"Got MISSION_ACK: TYPE_RALLY: ACCEPTED", 30.0, since=at)
    at = mp.send("rally list")
    mp.expect(r"Requesting 2 rally items", 20.0, since=at)
    rows = [mp.expect(r"^(\d+) (\d+) (-?[\d.]+) (-?[\d.]+) (-?[\d.]+) p1=", 30.0) for _ in RALLY_WPL]
    for got, want in zip(rows, RALLY_WPL):
        assert (int(got[1]), int(got[2])) == (want[3], want[2]), (got[0], want)
        assert float(got[3]) == pytest.approx(want[8], abs=1e-6) and float(got[4]) == pytest.approx(want[9], abs=1e-6)
        assert float(got[5]) == pytest.approx(want[10], abs=1e-3)
