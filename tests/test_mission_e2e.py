"""AUTO.MISSION end to end over the two real processes: a raw pymavlink mission started by
MISSION_START and by arming in AUTO.MISSION (DO_SET_MODE 4/4), its MISSION_ITEM_REACHED and
MISSION_CURRENT, and MAVSDK-Python's own mission example (health_all_ok → arm at once → upload →
start → is_mission_finished → return to launch → disarmed at home).

The pymavlink vehicle is the client library's, in lockstep (it holds the clock and runs it in
chunks); its timeouts are simulated seconds.  MAVSDK's vehicle runs free; its limits are wall
hang guards.
"""
from __future__ import annotations

import math

import pytest

from gcs_tools.client import launch
from simlink import mavlink as M
from simlink.geo import latlon_to_ned, ned_to_latlon
from test_gcs_compat import Sitl, _mavsdk4, _wait, mavsdk_system
from test_mission_protocol import MISSION, VehicleGcs, upload

NAN = float("nan")
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
PX4_MISSION = (4 << 16) | (4 << 24)
PX4_LOITER = (4 << 16) | (3 << 24)


def waypoint(v, seq, north, east, alt, hold=0.0, radius=1.0):
    lat0, lon0 = v.home_deg()[:2]
    lat, lon = ned_to_latlon(north, east, lat0, lon0)
    return (seq, REL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, hold, radius, 0.0, NAN, round(lat * 1e7), round(lon * 1e7), alt)


def ne(v):
    """North, east (m from home) as GLOBAL_POSITION_INT says."""
    lat0, lon0 = v.home_deg()[:2]
    return latlon_to_ned(v.lat, v.lon, lat0, lon0)


class Progress:
    """MISSION_ITEM_REACHED seqs and MISSION_CURRENT (seq, state) as they arrive."""

    def __init__(self, v) -> None:
        self.reached: list[int] = []
        self.current: list[tuple[int, int]] = []
        v.add_listener(self)

    def __call__(self, m) -> None:
        t = m.get_type()
        if t == "MISSION_ITEM_REACHED":
            self.reached.append(m.seq)
        elif t == "MISSION_CURRENT" and (not self.current or self.current[-1] != (m.seq, m.mission_state)):
            self.current.append((m.seq, m.mission_state))

    @property
    def complete(self) -> bool:
        return bool(self.current) and self.current[-1][1] == M.MISSION_STATE_COMPLETE


@pytest.fixture(scope="module")
def vehicle():
    v = launch(seed=5)
    try:
        v.run_until(10.0)
        v.request_message("HOME_POSITION")
        yield v
    finally:
        v.shutdown()


def test_mission_start_flies_the_mission_and_reports_each_item(vehicle):
    v = vehicle
    items = [waypoint(v, 0, 0.0, 0.0, 8.0), waypoint(v, 1, 20.0, 0.0, 8.0, radius=3.0),
             waypoint(v, 2, 20.0, 15.0, 8.0, hold=1.0)]
    assert upload(VehicleGcs(v), MISSION, items) == M.MAV_MISSION_ACCEPTED
    prog = Progress(v)
    v.arm_when_ready()
    v._send(M.MAVLink_command_long_message(v.target_system, v.target_component, M.MAV_CMD_MISSION_START, 0,
                                           0, 0, 0, 0, 0, 0, 0))
    ack = v.pump(5.0, until=lambda m: m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_MISSION_START)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
    v.wait_until(lambda vv: vv.custom_mode == PX4_MISSION, 5.0, what="AUTO.MISSION")
    v.wait_until(lambda vv: prog.complete, 90.0, what=f"mission complete ({prog.reached}, {prog.current})")
    assert prog.reached == [0, 1, 2], prog.reached
    seqs = [s for s, _ in prog.current]
    assert seqs[-1] == 2 and sorted(set(seqs)) == [0, 1, 2], prog.current
    assert M.MISSION_STATE_ACTIVE in [st for _, st in prog.current]
    v.run_for(3.0)  # after the last item: hold there, still in AUTO.MISSION
    n, e = ne(v)
    assert math.hypot(n - 20.0, e - 15.0) < 1.0 and abs(v.altitude - 8.0) < 0.5, (n, e, v.altitude)
    assert v.custom_mode == PX4_MISSION
    v.remove_listener(prog)


def test_do_set_mode_mission_in_the_air_restarts_a_completed_mission(vehicle):
    v = vehicle
    v.set_mode("AUTO.LOITER")
    v.wait_until(lambda vv: vv.custom_mode == PX4_LOITER, 5.0, what="AUTO.LOITER")
    prog = Progress(v)
    v.set_mode("AUTO.MISSION")  # DO_SET_MODE 4/4, as MAVSDK's start_mission sends it
    t_mode = v.clock_time_s
    v.run_for(0.05)  # MISSION_CURRENT at once on the change, not at the next 1 Hz one
    assert prog.current and prog.current[-1] == (0, M.MISSION_STATE_ACTIVE), (t_mode, prog.current)
    v.run_for(2.0)
    v.set_mode("AUTO.LOITER")  # paused: said at once too
    v.run_for(0.05)
    assert prog.current[-1][1] == M.MISSION_STATE_PAUSED, prog.current
    v.set_mode("AUTO.MISSION")
    v.wait_until(lambda vv: prog.complete and prog.reached, 90.0, what=f"mission again ({prog.reached})")
    assert prog.reached == [0, 1, 2], prog.reached  # completed before: from item 0 again
    v.remove_listener(prog)


def test_arming_in_auto_mission_takes_off_and_flies_it():
    v = launch(seed=6)
    try:
        v.run_until(10.0)
        v.request_message("HOME_POSITION")
        items = [waypoint(v, 0, 10.0, 0.0, 6.0, hold=0.5)]
        assert upload(VehicleGcs(v), MISSION, items) == M.MAV_MISSION_ACCEPTED
        prog = Progress(v)
        v.set_mode("AUTO.MISSION")  # disarmed: selected, not started
        v.run_for(2.0)
        assert v.landed and not prog.reached
        v.arm_when_ready()
        v.wait_until(lambda vv: prog.complete, 60.0, what=f"mission complete ({prog.reached})")
        assert prog.reached == [0]
        n, e = ne(v)
        assert math.hypot(n - 10.0, e) < 1.0 and abs(v.altitude - 6.0) < 0.5, (n, e, v.altitude)
        assert any("taking off" in t for t in v.texts()), v.texts()
    finally:
        v.shutdown()


def test_mavsdk_mission_example_to_rtl_and_disarmed_at_home(tmp_path):
    """MAVSDK-Python's examples/mission.py, in its own order: wait for health_all_ok, arm at once,
    upload, start, wait for is_mission_finished, return to launch, wait until disarmed."""
    _mavsdk4()
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import Telemetry

    sitl = Sitl(str(tmp_path))
    with mavsdk_system(sitl, 240.0) as system:
        tel, act, mis = Telemetry(system), Action(system), Mission(system)
        texts: list[str] = []
        tel.subscribe_status_text(lambda st, _ud: texts.append(st.text))

        def state() -> str:
            p = tel.position()
            return (f"mode {tel.flight_mode().name}, armed {tel.armed()}, in_air {tel.in_air()}, "
                    f"rel alt {p.relative_altitude_m:.2f}; texts {texts[-10:]}; log:\n{sitl.log_tail(1500)}")

        Param(system).set_param_float("RTL_RETURN_ALT", 12.0)
        _wait(tel.health_all_ok, 60.0, "health_all_ok", state)
        act.arm()  # at once, as the example does
        home = tel.home()
        lat0, lon0 = home.latitude_deg, home.longitude_deg

        def item(n, e, fly_through):
            lat, lon = ned_to_latlon(n, e, lat0, lon0)
            return MissionItem(lat, lon, 10.0, speed_m_s=5.0, is_fly_through=fly_through, gimbal_pitch_deg=NAN,
                               gimbal_yaw_deg=NAN, camera_action=MissionItem.CameraAction.NONE, loiter_time_s=NAN,
                               camera_photo_interval_s=NAN, acceptance_radius_m=NAN, yaw_deg=NAN,
                               camera_photo_distance_m=NAN, vehicle_action=MissionItem.VehicleAction.NONE)
        plan = MissionPlan([item(15.0, 0.0, True), item(15.0, 15.0, True), item(0.0, 15.0, False)])
        mis.set_return_to_launch_after_mission(False)
        mis.upload_mission(plan)
        mis.start_mission()
        _wait(mis.is_mission_finished, 150.0, "is_mission_finished", state)
        prog = mis.mission_progress()
        assert prog.current == prog.total, vars(prog)
        act.return_to_launch()
        _wait(lambda: not tel.armed(), 150.0, "disarmed after RTL", state)
        p = tel.position()
        n, e = latlon_to_ned(p.latitude_deg, p.longitude_deg, lat0, lon0)
        assert math.hypot(n, e) < 1.5 and abs(p.relative_altitude_m) < 0.5, (n, e, p.relative_altitude_m)
        assert any(t.startswith("RTL: landing") for t in texts), texts
