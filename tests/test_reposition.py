"""DO_REPOSITION (go-to) end to end over the two real processes, as PX4 does it
(/work/shared/design/navigation.md): armed only; COMMAND_INT (x, y degE7, both INT32_MAX = no
position) and COMMAND_LONG (p5/p6 degrees, NaN = keep the position); NaN altitude keeps it; frames
0/5 AMSL, 3/6 above home, others refused and counted; p1 > 0 a ground speed limit; p4 yaw rad;
the mode becomes AUTO.LOITER and the vehicle flies to the target and holds there.

The raw-message tests share one vehicle and run in order (each starts where the last one left
it); MAVSDK's ``goto_location`` and MAVProxy's ``guided`` each fly their own vehicle."""
import math
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.client import launch
from simlink.geo import latlon_to_ned, ned_to_latlon

NAN = float("nan")
NO_POS = 0x7FFFFFFF
F_GLOBAL, F_REL, F_REL_INT, F_LOCAL = 0, 3, 6, 1
HOLD_S = 5.0  # simulated s the vehicle must stay at a target once there


@pytest.fixture(scope="module")
def vehicle():
    v = launch(seed=21)
    try:
        v.run_until(10.0)
        v.set_message_interval("HIL_STATE_QUATERNION", 25.0)  # the truth, to measure the real error
        v.request_message("HOME_POSITION")
        yield v
    finally:
        v.shutdown()


def _ack(v, since_cmd=mavlink.MAV_CMD_DO_REPOSITION):
    ack = v.pump(5.0, until=lambda m: m.get_type() == "COMMAND_ACK" and m.command == since_cmd)
    assert ack is not None, "no COMMAND_ACK for DO_REPOSITION"
    return ack.result


def repos_int(v, frame, x, y, z, speed=-1.0, yaw=NAN):
    v._send(mavlink.MAVLink_command_int_message(v.target_system, v.target_component, frame,
                                                mavlink.MAV_CMD_DO_REPOSITION, 0, 0, speed, 1, 0, yaw,
                                                x, y, z))
    return _ack(v)


def repos_long(v, lat, lon, alt_amsl, speed=-1.0, yaw=NAN):
    v._send(mavlink.MAVLink_command_long_message(v.target_system, v.target_component,
                                                 mavlink.MAV_CMD_DO_REPOSITION, 0, speed, 1, 0, yaw,
                                                 lat, lon, alt_amsl))
    return _ack(v)


def target_e7(v, north, east):
    lat0, lon0, _ = v.home_deg()
    lat, lon = ned_to_latlon(north, east, lat0, lon0)
    return round(lat * 1e7), round(lon * 1e7)


def ne_seen(v):
    """North, east m from home as GLOBAL_POSITION_INT says (what a GCS sees)."""
    lat0, lon0, _ = v.home_deg()
    return latlon_to_ned(v.lat, v.lon, lat0, lon0)


def ne_true(v):
    lat0, lon0, _ = v.home_deg()
    t = v.truth
    return latlon_to_ned(t.lat * 1e-7, t.lon * 1e-7, lat0, lon0)


def alt_true(v):
    return v.truth.alt / 1000.0 - v.home_deg()[2]


def _errors(v):
    v.request_message("SYS_STATUS")
    return v.messages["SYS_STATUS"].errors_count1


def fly_and_hold(v, north, east, alt, timeout=40.0, t0=None):
    """Wait until within 1 m horizontally, 0.5 m vertically (telemetry), then hold there
    HOLD_S s; returns (time to arrive s since t0 (default now), (horizontal, vertical) truth
    error at the end, worst horizontal error while holding)."""
    t0 = v.clock_time_s if t0 is None else t0

    def there(vv):
        n, e = ne_seen(vv)
        return math.hypot(n - north, e - east) < 1.0 and abs(vv.altitude - alt) < 0.5
    v.wait_until(there, timeout, what=f"at {north:g} N {east:g} E {alt:g} m")
    t_arrive = v.clock_time_s - t0
    worst = 0.0
    t_end = v.clock_time_s + HOLD_S
    while v.clock_time_s < t_end - 1e-6:
        v.run_for(0.5)
        n, e = ne_seen(v)
        worst = max(worst, math.hypot(n - north, e - east))
        assert there(v), f"left the target while holding: {n:.2f} N {e:.2f} E {v.altitude:.2f} m"
    n, e = ne_true(v)
    return t_arrive, (math.hypot(n - north, e - east), abs(alt_true(v) - alt)), worst


def test_disarmed_is_denied_with_a_reason(vehicle):
    v = vehicle
    assert not v.armed
    since = len(v.statustexts)
    x, y = target_e7(v, 30.0, 0.0)
    assert repos_int(v, F_REL_INT, x, y, 15.0) == mavlink.MAV_RESULT_DENIED
    v.pump(0.3)
    assert any("disarmed" in t for t in v.texts(since)), v.texts(since)


def test_go_30m_north_relative_altitude_arrives_and_holds(vehicle):
    v = vehicle
    v.arm_when_ready()
    v.takeoff(10.0)
    v.wait_until(lambda vv: vv.mode_name == "AUTO.LOITER", 30.0)
    v.run_for(3.0)
    # from OFFBOARD: the command itself switches to AUTO.LOITER, as PX4's does
    v.send_position_target(z=-10.0)
    v.set_mode("OFFBOARD")
    v.run_for(1.0)
    v.clear_setpoints()
    x, y = target_e7(v, 30.0, 0.0)
    top = [0.0]

    def speed(m):
        if m.get_type() == "VFR_HUD":
            top[0] = max(top[0], m.groundspeed)
    v.add_listener(speed)
    try:
        t0 = v.clock_time_s  # the clock is held: the command is taken at t0
        assert repos_int(v, F_REL_INT, x, y, 15.0) == mavlink.MAV_RESULT_ACCEPTED
        v.wait_mode("AUTO.LOITER", 1.5)
        t, (eh, ev), worst = fly_and_hold(v, 30.0, 0.0, 15.0, t0=t0)
    finally:
        v.remove_listener(speed)
    print(f"\n30 m north, 10 -> 15 m: arrived in {t:.1f} s simulated; top ground speed {top[0]:.2f} m/s; "
          f"worst while holding {worst:.2f} m; truth error at the end {eh:.2f} m horizontal, {ev:.2f} m vertical")
    assert eh < 1.0 and ev < 0.5
    assert top[0] > 4.0  # cruise (POS_VEL_MAX 5 m/s) when p1 <= 0


def test_nan_lat_lon_with_an_altitude_only_climbs(vehicle):
    v = vehicle
    n0, e0 = ne_seen(v)
    amsl = v.home_deg()[2] + 20.0
    assert repos_long(v, NAN, NAN, amsl) == mavlink.MAV_RESULT_ACCEPTED
    t, _, worst = fly_and_hold(v, n0, e0, 20.0)
    print(f"\nclimb 15 -> 20 m in place: {t:.1f} s, moved at most {worst:.2f} m")
    assert worst < 1.0


def test_int32_max_keeps_the_position(vehicle):
    v = vehicle
    n0, e0 = ne_seen(v)
    assert repos_int(v, F_REL, NO_POS, NO_POS, 12.0) == mavlink.MAV_RESULT_ACCEPTED
    _, _, worst = fly_and_hold(v, n0, e0, 12.0)
    assert worst < 1.0


def test_nan_altitude_keeps_the_altitude(vehicle):
    v = vehicle
    n0, e0 = ne_seen(v)
    x, y = target_e7(v, n0, e0 + 15.0)
    low = [99.0, -99.0]

    def alt(m):
        if m.get_type() == "GLOBAL_POSITION_INT":
            low[0], low[1] = min(low[0], m.relative_alt / 1000.0), max(low[1], m.relative_alt / 1000.0)
    v.add_listener(alt)
    try:
        assert repos_int(v, F_REL_INT, x, y, NAN) == mavlink.MAV_RESULT_ACCEPTED
        fly_and_hold(v, n0, e0 + 15.0, 12.0)
    finally:
        v.remove_listener(alt)
    assert 11.5 < low[0] and low[1] < 12.5, low


def test_frame_0_takes_an_amsl_altitude(vehicle):
    v = vehicle
    n0, e0 = ne_seen(v)
    x, y = target_e7(v, n0 - 10.0, e0)
    assert repos_int(v, F_GLOBAL, x, y, v.home_deg()[2] + 8.0) == mavlink.MAV_RESULT_ACCEPTED
    _, (eh, ev), _ = fly_and_hold(v, n0 - 10.0, e0, 8.0)
    assert eh < 1.0 and ev < 0.5


def test_nan_p5_over_command_long_keeps_the_position_and_turns_to_p4(vehicle):
    v = vehicle
    n0, e0 = ne_seen(v)
    _, lon0, alt0 = v.home_deg()
    assert repos_long(v, NAN, lon0 + 0.001, alt0 + 8.0, yaw=math.pi / 2) == mavlink.MAV_RESULT_ACCEPTED
    _, _, worst = fly_and_hold(v, n0, e0, 8.0)
    assert worst < 1.0
    assert abs(math.degrees(v.yaw) - 90.0) < 5.0, math.degrees(v.yaw)


def test_speed_limit_p1(vehicle):
    v = vehicle
    n0, e0 = ne_seen(v)
    x, y = target_e7(v, n0 + 20.0, e0)
    top = [0.0]

    def speed(m):
        if m.get_type() == "VFR_HUD":
            top[0] = max(top[0], m.groundspeed)
    v.add_listener(speed)
    try:
        assert repos_int(v, F_REL_INT, x, y, 8.0, speed=2.0) == mavlink.MAV_RESULT_ACCEPTED
        t, _, _ = fly_and_hold(v, n0 + 20.0, e0, 8.0)
    finally:
        v.remove_listener(speed)
    print(f"\n20 m at p1 = 2 m/s: {t:.1f} s, top ground speed {top[0]:.2f} m/s")
    assert 1.5 < top[0] < 2.6  # (5 m/s without the limit)


@pytest.mark.parametrize("frame,lat_e7,what", [(F_LOCAL, None, "frame 1"), (F_REL_INT, 950000000, "latitude 95")])
def test_bad_frame_and_latitude_are_denied_and_counted(vehicle, frame, lat_e7, what):
    v = vehicle
    n0, e0 = ne_seen(v)
    before = _errors(v)
    since = len(v.statustexts)
    x, y = target_e7(v, n0 + 25.0, e0)
    assert repos_int(v, frame, lat_e7 if lat_e7 is not None else x, y, 8.0) == mavlink.MAV_RESULT_DENIED, what
    v.pump(0.3)
    assert _errors(v) == before + 1, what
    assert any("Reposition denied" in t for t in v.texts(since)), what
    v.run_for(3.0)
    n, e = ne_seen(v)
    assert math.hypot(n - n0, e - e0) < 1.0 and v.mode_name == "AUTO.LOITER", what


def test_mavsdk_goto_location_flies_there_and_holds(tmp_path):
    """MAVSDK 4's ``action.goto_location(lat, lon, alt AMSL, yaw deg)``: DO_SET_MODE 4/3, then
    COMMAND_INT DO_REPOSITION frame 0, p4 yaw rad (navigation.md), on a freely running clock."""
    from test_gcs_compat import SPEED, Sitl, _mavsdk4, _wait, mavsdk_system, mavsdk_takeoff_to_hold
    _mavsdk4()
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    sitl = Sitl(str(tmp_path))
    with mavsdk_system(sitl, 150.0) as system:
        tel, act = Telemetry(system), Action(system)

        def state() -> str:
            p = tel.position()
            return (f"mode {tel.flight_mode().name}, armed {tel.armed()}, {p.latitude_deg:.7f} "
                    f"{p.longitude_deg:.7f} rel {p.relative_altitude_m:.2f}; log:\n{sitl.log_tail(1500)}")

        mavsdk_takeoff_to_hold(tel, act, 8.0, state)
        home = tel.home()
        lat, lon = ned_to_latlon(25.0, 0.0, home.latitude_deg, home.longitude_deg)
        act.goto_location(lat, lon, home.absolute_altitude_m + 12.0, 90.0)

        def there() -> bool:
            p = tel.position()
            n, e = latlon_to_ned(p.latitude_deg, p.longitude_deg, home.latitude_deg, home.longitude_deg)
            return math.hypot(n - 25.0, e) < 1.0 and abs(p.relative_altitude_m - 12.0) < 0.5
        _wait(there, 60.0, "at 25 m north, 12 m", state)
        time.sleep(6.0 / float(SPEED))  # ~6 s simulated: still there, in HOLD, facing east
        assert there(), state()
        assert tel.flight_mode() == FlightMode.HOLD, state()
        assert abs(tel.heading().heading_deg - 90.0) < 5.0, tel.heading().heading_deg


def test_mavproxy_guided_lat_lon_alt_is_a_relative_altitude(tmp_path_factory):
    """MAVProxy's ``guided LAT LON ALT``: COMMAND_INT DO_REPOSITION frame 3 (above home), p4 = 0."""
    import importlib.util
    if importlib.util.find_spec("MAVProxy") is None:
        pytest.skip("MAVProxy not installed (pip install MAVProxy)")
    from test_gcs_compat import HOME, MavProxy, Sitl
    tmp = str(tmp_path_factory.mktemp("mavproxy_guided"))
    sitl = Sitl(tmp)
    mp = None
    try:
        mp = MavProxy(sitl.gcs, tmp)
        mp.expect(r"Detected vehicle 1:1", 60.0, since=0)
        deadline = time.monotonic() + 60.0
        while True:  # armable once the estimator has converged
            at = mp.send("arm throttle")
            got = mp.expect(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: (\w+)", 20.0, since=at)
            if got[1] == "ACCEPTED" or time.monotonic() > deadline:
                break
            time.sleep(1.0)
        assert got[1] == "ACCEPTED", mp.tail()
        at = mp.send("long NAV_TAKEOFF 0 0 0 nan nan nan 10")
        mp.expect(r"Got COMMAND_ACK: NAV_TAKEOFF: ACCEPTED", 20.0, since=at)
        mp.expect(r"\bMode LOITER\b", 60.0, since=at)
        lat, lon = ned_to_latlon(30.0, 0.0, HOME[0], HOME[1])
        at = mp.send(f"guided {lat:.7f} {lon:.7f} 15")
        mp.expect(r"Got COMMAND_ACK: DO_REPOSITION: ACCEPTED", 20.0, since=at)
        deadline = time.monotonic() + 60.0
        while True:
            at = mp.send("status GLOBAL_POSITION_INT")
            g = mp.expect(r"GLOBAL_POSITION_INT \{.*lat : (-?\d+), lon : (-?\d+), alt : -?\d+, relative_alt : (-?\d+)",
                          10.0, since=at)
            n, e = latlon_to_ned(int(g[1]) * 1e-7, int(g[2]) * 1e-7, HOME[0], HOME[1])
            rel = int(g[3]) / 1000.0
            if math.hypot(n - 30.0, e) < 1.0 and abs(rel - 15.0) < 0.5:
                break
            assert time.monotonic() < deadline, f"not at 30 m N, 15 m: {n:.1f} N {e:.1f} E {rel:.1f} m\n{mp.tail()}"
            time.sleep(0.5)
    finally:
        if mp is not None:
            mp.stop()
        sitl.stop()
