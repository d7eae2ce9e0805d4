"""Flying by position and velocity, as PX4 does (/work/shared/design/navigation.md):

- POSCTL from MANUAL_CONTROL: sticks → velocity in the heading frame (full stick MPC_VEL_MANUAL),
  centred: brake and hold the position where it stopped; throttle centred holds the altitude.
- POSCTL.ORBIT from DO_ORBIT (``fc_firmware.navigator.orbit``): approach the nearest point of the
  circle, then round it; radius and speed errors measured over two laps.
- OFFBOARD SET_POSITION_TARGET_LOCAL_NED with MAVSDK's type masks (2552 position + yaw, 2503
  velocity + yaw), position with velocity feed-forward, yaw rate; SET_POSITION_TARGET_GLOBAL_INT
  (frames 5 and 6; others refused, counted).

In process (InProcessSim) first, then over the two real processes with pymavlink (one vehicle
for the module, the tests in order) and with MAVSDK-Python (Offboard and ``do_orbit``).  The
measured figures are printed (``-s``) and in the assertion messages.
"""
from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fc_firmware.modes import Mode, px4_custom_mode
from fc_firmware.navigator import orbit as orbit_mod
from fc_firmware.setpoints import BRAKE_ACC, H_POS, H_VEL, V_ALT, V_VZ
from gcs_tools.client import launch
from gcs_tools.inproc import InProcessSim
from simlink.geo import latlon_to_ned, ned_to_latlon, wrap_pi

NAN = float("nan")
NO_POS = 0x7FFFFFFF
MASK_POS = 2552  # MAVSDK PositionNedYaw: x, y, z, yaw
MASK_VEL = 2503  # MAVSDK VelocityNedYaw: vx, vy, vz, yaw
MASK_POS_VEL = 2496  # x, y, z + vx, vy, vz feed-forward + yaw
MASK_VEL_RATE = 1479  # vx, vy, vz + yaw rate (yaw ignored)
ORBIT_MODE = 16973824  # POSCTL.ORBIT's custom_mode (3 << 16 | 1 << 24)


def _rms(a):
    return math.sqrt(sum(x * x for x in a) / len(a))


def hovering(seed=1, alt=10.0, **params):
    """In process: taken off to ``alt`` m and holding (AUTO.LOITER)."""
    s = InProcessSim(seed=seed, params=params or None)
    s.takeoff(alt)
    assert s.run_until(lambda s: s.fw.mode == Mode.AUTO_LOITER, 30.0)
    s.run_for(1.0)
    return s


# ====================================================================== POSCTL, in process
def test_posctl_full_stick_speed_then_centred_brakes_and_holds():
    s = hovering()
    fw, e = s.fw, s.fw.est.status
    v_man = fw.params["MPC_VEL_MANUAL"]
    assert v_man == 10.0
    fw.manual_control(0, 0, 500, 0)
    assert fw.set_mode(Mode.POSCTL)[0]
    alt0 = s.altitude_m
    s.run_for(3.0)  # centred from the start: hold
    assert fw.sp.h_kind == H_POS and fw.sp.v_kind == V_ALT
    x0, y0 = e.x, e.y
    yaw0 = e.yaw
    alts = []
    for _ in range(400):  # 8 s of full forward stick
        fw.manual_control(1000, 0, 500, 0)
        s.run_for(0.02)
        alts.append(s.altitude_m)
    assert fw.sp.h_kind == H_VEL
    v = math.hypot(e.vx, e.vy)
    heading = math.atan2(e.vy, e.vx)
    print(f"\nPOSCTL full stick: {v:.2f} m/s (MPC_VEL_MANUAL {v_man:g}), course {math.degrees(heading):.1f} deg "
          f"vs heading {math.degrees(yaw0):.1f} deg; altitude {min(alts):.2f}..{max(alts):.2f} m (from {alt0:.2f})")
    assert abs(v - v_man) < 0.1 * v_man, v
    assert abs(wrap_pi(heading - yaw0)) < math.radians(5.0)
    assert max(abs(a - alt0) for a in alts) < 1.0
    # centred: brake within v²/(2 BRAKE_ACC), then hold
    xb, yb = e.x, e.y
    d_brake = v * v / (2.0 * BRAKE_ACC)
    travelled, worst, t_hold = 0.0, 0.0, None
    for _ in range(600):  # 12 s
        fw.manual_control(0, 0, 500, 0)
        s.run_for(0.02)
        travelled = max(travelled, math.hypot(e.x - xb, e.y - yb))
        if fw.sp.h_kind == H_POS:
            t_hold = t_hold or s.t
            worst = max(worst, math.hypot(e.x - fw.sp.x, e.y - fw.sp.y))
    print(f"POSCTL centred: stopped after {travelled:.2f} m (braking distance {d_brake:.2f} m), worst "
          f"{worst:.2f} m from the hold point, altitude {s.altitude_m:.2f} m")
    assert t_hold is not None and travelled < d_brake
    assert worst < 0.5
    assert abs(s.altitude_m - alt0) < 0.3
    assert math.hypot(x0 - e.x, y0 - e.y) > 30.0  # it did fly away first


def test_posctl_throttle_and_yaw_sticks():
    s = hovering(seed=2)
    fw, e = s.fw, s.fw.est.status
    assert fw.set_mode(Mode.POSCTL)[0]  # no MANUAL_CONTROL yet: centred sticks, hold
    alt0 = s.altitude_m
    s.run_for(2.0)
    assert abs(s.altitude_m - alt0) < 0.3 and fw.sp.h_kind == H_POS
    for _ in range(100):  # 2 s full throttle: ALT_VEL_UP
        fw.manual_control(0, 0, 1000, 0)
        s.run_for(0.02)
    assert fw.sp.v_kind == V_VZ and s.altitude_m > alt0 + 3.0, s.altitude_m
    yaw0 = e.yaw
    for _ in range(50):  # 1 s half right yaw stick: ~MAN_YAW_MAX / 2
        fw.manual_control(0, 0, 500, 500)
        s.run_for(0.02)
    fw.manual_control(0, 0, 500, 0)  # centred: the heading stays
    s.run_for(1.5)
    turned = math.degrees(wrap_pi(e.yaw - yaw0))
    assert 60.0 < turned < 90.0, turned  # 150 deg/s × 0.5 × 1 s = 75 deg
    assert fw.sp.v_kind == V_ALT  # centred throttle: hold again


# ====================================================================== ORBIT, in process
def _orbit_laps(s, cx, cy, laps=2.0):
    """Run until the orbit is at speed, then ``laps`` more; returns the radius errors (m), the
    speed errors (m/s) of the estimate, and the signed bearing swept (rad)."""
    o, e = s.fw.orbit_nav, s.fw.est.status
    assert s.run_until(lambda s: o.phase == orbit_mod.CIRCLE and abs(o.u - o.v_eff) < 1e-6, 60.0)
    s.run_for(2.0)
    rerr, verr, swept = [], [], 0.0
    b = math.atan2(e.y - cy, e.x - cx)
    while abs(swept) < laps * 2.0 * math.pi:
        s.run_for(0.02)
        rerr.append(math.hypot(e.x - cx, e.y - cy) - o.r)
        verr.append(math.hypot(e.vx, e.vy) - abs(o.v_eff))
        b2 = math.atan2(e.y - cy, e.x - cx)
        swept += wrap_pi(b2 - b)
        b = b2
        assert len(rerr) < 5000, "not going round"
    return rerr, verr, swept


def test_orbit_in_process_radius_speed_direction_and_yaw():
    s = hovering()
    fw, e = s.fw, s.fw.est.status
    cx, cy = e.x + 25.0, e.y  # the circle's nearest point 15 m north
    ok, why = fw.orbit(cx, cy, 10.0, 5.0, orbit_mod.YAW_CENTRE, 12.0)
    assert ok, why
    assert fw.mode == Mode.POSCTL_ORBIT and px4_custom_mode(fw.mode) == ORBIT_MODE
    rerr, verr, swept = _orbit_laps(s, cx, cy)
    yaw_err = math.degrees(abs(wrap_pi(e.yaw - math.atan2(cy - e.y, cx - e.x))))
    print(f"\nORBIT r 10 m, 5 m/s clockwise, 2 laps: radius error RMS {_rms(rerr):.2f} m, max "
          f"{max(map(abs, rerr)):.2f} m; speed error RMS {_rms(verr):.2f} m/s, max {max(map(abs, verr)):.2f} m/s; "
          f"yaw off the centre {yaw_err:.1f} deg; altitude {s.altitude_m:.2f} m")
    assert swept > 0  # clockwise seen from above: the bearing from north towards east grows
    # the target's feed-forward, as the position controller gets it: tangential velocity u,
    # centripetal acceleration u²/r towards the centre
    o, sp = fw.orbit_nav, fw.sp
    ux, uy = (o.x - cx) / math.hypot(o.x - cx, o.y - cy), (o.y - cy) / math.hypot(o.x - cx, o.y - cy)
    assert (sp.vx_ff, sp.vy_ff, sp.ax_ff, sp.ay_ff) == (o.vx, o.vy, o.ax, o.ay)
    assert math.hypot(o.vx, o.vy) == pytest.approx(5.0) and abs(o.vx * ux + o.vy * uy) < 1e-9
    assert o.ax * ux + o.ay * uy == pytest.approx(-25.0 / 10.0)
    # the README's figures (seed 3, in process): 0.18 m RMS, 0.56 m max, 0.11 m/s RMS, within 10 %
    assert _rms(rerr) <= 0.2 and max(map(abs, rerr)) <= 0.62
    assert _rms(verr) <= 0.125
    assert yaw_err < 15.0
    assert abs(s.altitude_m - 12.0) < 0.5
    # a new DO_ORBIT while orbiting: negative speed = counter-clockwise, front along the tangent;
    # NaN (None) radius and centre keep the orbit's
    ok, why = fw.orbit(None, None, None, -3.0, orbit_mod.YAW_TANGENT, None)
    assert ok, why
    assert (fw.orbit_nav.cx, fw.orbit_nav.cy, fw.orbit_nav.r) == (cx, cy, 10.0)
    rerr, verr, swept = _orbit_laps(s, cx, cy, laps=1.0)
    course = math.atan2(e.vy, e.vx)
    print(f"ORBIT 3 m/s counter-clockwise, 1 lap: radius error RMS {_rms(rerr):.2f} m, max "
          f"{max(map(abs, rerr)):.2f} m; speed error RMS {_rms(verr):.2f} m/s; heading off the course "
          f"{math.degrees(abs(wrap_pi(e.yaw - course))):.1f} deg")
    assert swept < 0
    assert _rms(rerr) < 0.35 and _rms(verr) < 0.3
    assert abs(wrap_pi(e.yaw - course)) < math.radians(15.0)


def test_orbit_refusals_and_limits_in_process():
    s = InProcessSim(seed=3)
    assert s.wait_ready()
    fw = s.fw
    assert fw.orbit(None, None, 10.0, 2.0, 0, 10.0) == (False, "Orbit denied: disarmed")
    s.takeoff(8.0)
    assert s.run_until(lambda s: s.fw.mode == Mode.AUTO_LOITER, 30.0)
    for args, what in (((0.5, 2.0, 0), "radius"), ((2000.0, 2.0, 0), "radius"), ((10.0, 6.0, 0), "POS_VEL_MAX"),
                       ((10.0, 2.0, 2), "yaw behaviour"), ((10.0, 2.0, 4), "yaw behaviour")):
        ok, why = fw.orbit(None, None, *args, None)
        assert not ok and what in why, (args, why)
    assert fw.mode == Mode.AUTO_LOITER
    ok, why = fw.set_mode(Mode.POSCTL_ORBIT)  # DO_SET_MODE 3/1: an orbit needs its centre, radius and speed
    assert not ok and "DO_ORBIT" in why and fw.mode == Mode.AUTO_LOITER
    # a tight circle: the speed is limited to sqrt(MPC_ACC_HOR r)
    ok, _ = fw.orbit(None, None, 2.0, 5.0, 0, None)
    assert ok and fw.mode == Mode.POSCTL_ORBIT
    assert fw.orbit_nav.v_eff == pytest.approx(math.sqrt(fw.params["MPC_ACC_HOR"] * 2.0))
    s.run_for(0.02)  # the texts come out with the next step
    assert any("speed limited to 2.4 m/s" in t for t in s.texts()), s.texts()
    # left for AUTO.LOITER, the orbit cannot be re-entered by a mode change, only by DO_ORBIT
    assert fw.set_mode(Mode.AUTO_LOITER)[0] and not fw.set_mode(Mode.POSCTL_ORBIT)[0]
    assert fw.mode == Mode.AUTO_LOITER


# ====================================================================== OFFBOARD, in process
def test_offboard_velocity_yaw_rate_and_position_feed_forward_in_process():
    s = hovering(seed=2)
    fw, sp, e = s.fw, s.fw.sp, s.fw.est.status
    assert sp.set_position_target(MASK_VEL, 0, 0, 0, 3.0, -2.0, 0.0, yaw=1.0)
    assert fw.set_mode(Mode.OFFBOARD)[0]
    s.run_for(6.0)
    errs = []
    for _ in range(200):
        s.run_for(0.02)
        errs.append(math.hypot(e.vx - 3.0, e.vy + 2.0))
    print(f"\nOFFBOARD velocity (3, -2) m/s: error max {max(errs):.2f} m/s, yaw {e.yaw:.3f} rad (1.0)")
    assert sp.h_kind == H_VEL and max(errs) < 0.3
    assert abs(wrap_pi(e.yaw - 1.0)) < math.radians(3.0)
    # yaw rate (yaw ignored): 0.5 rad/s for 2 s
    yaw0 = sp.yaw
    assert sp.set_position_target(MASK_VEL_RATE, 0, 0, 0, 0.0, 0.0, 0.0, yaw_rate=0.5)
    s.run_for(2.0)
    assert abs(wrap_pi(sp.yaw - yaw0) - 1.0) < 0.03, sp.yaw - yaw0
    assert abs(wrap_pi(e.yaw - sp.yaw)) < 0.25  # the heading follows, a little behind
    # position + velocity feed-forward + yaw: there, then held
    tx, ty = e.x + 10.0, e.y - 5.0
    assert sp.set_position_target(MASK_POS_VEL, tx, ty, -12.0, 0.0, 0.0, 0.0, yaw=0.0)
    assert s.run_until(lambda s: math.hypot(e.x - tx, e.y - ty) < 0.5 and abs(s.altitude_m - 12.0) < 0.3, 20.0)
    assert sp.h_kind == H_POS and abs(wrap_pi(e.yaw)) < math.radians(3.0)
    # refused (counted): non-finite, too fast, yaw out of range; nothing changes
    n = fw.rejected_setpoints
    assert not sp.set_position_target(MASK_VEL, 0, 0, 0, NAN, 0, 0)
    assert not sp.set_position_target(MASK_VEL, 0, 0, 0, 25.0, 0, 0)
    assert not sp.set_position_target(MASK_POS, 0, 0, -5, 0, 0, 0, yaw=NAN)
    assert not sp.set_position_target(0xFFF, 0, 0, 0, 0, 0, 0)  # nothing used
    assert fw.rejected_setpoints == n + 4
    assert sp.ob_xy == (tx, ty)


# ====================================================================== over the two processes
@pytest.fixture(scope="module")
def vehicle():
    v = launch(seed=23)
    try:
        v.run_until(10.0)
        v.request_message("HOME_POSITION")
        v.arm_when_ready()
        v.takeoff(10.0)
        v.wait_until(lambda vv: vv.mode_name == "AUTO.LOITER", 30.0)
        yield v
    finally:
        v.shutdown()


def _ne(v):
    lat0, lon0, _ = v.home_deg()
    return latlon_to_ned(v.lat, v.lon, lat0, lon0)


def _e7(v, north, east):
    lat0, lon0, _ = v.home_deg()
    lat, lon = ned_to_latlon(north, east, lat0, lon0)
    return round(lat * 1e7), round(lon * 1e7)


def _errors(v):
    v.request_message("SYS_STATUS")
    return v.messages["SYS_STATUS"].errors_count1


def _orbit_cmd(v, r, speed, yaw, north, east, alt_rel, frame=3):
    """DO_ORBIT as MAVSDK sends it: COMMAND_INT frame 3, z AMSL; the COMMAND_ACK's result."""
    x, y = (NO_POS, NO_POS) if north is None else _e7(v, north, east)
    v._send(mavlink.MAVLink_command_int_message(v.target_system, v.target_component, frame, mavlink.MAV_CMD_DO_ORBIT,
                                                0, 0, r, speed, yaw, NAN, x, y, v.home_deg()[2] + alt_rel))
    ack = v.pump(5.0, until=lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_DO_ORBIT)
    assert ack is not None, "no COMMAND_ACK for DO_ORBIT"
    return ack.result


def test_do_orbit_over_the_wire_refuses_bad_values_then_circles(vehicle):
    v = vehicle
    n0, e0 = _ne(v)
    errs0 = _errors(v)
    since = len(v.statustexts)
    for bad in ((0.2, 2.0, 0), (10.0, 9.0, 0), (10.0, 2.0, 2)):
        assert _orbit_cmd(v, *bad, n0 + 18.0, e0, 12.0) == mavlink.MAV_RESULT_DENIED, bad
    assert _orbit_cmd(v, 10.0, 3.0, 0, n0, e0, 12.0, frame=mavlink.MAV_FRAME_LOCAL_NED) == mavlink.MAV_RESULT_DENIED
    v.pump(0.3)
    assert _errors(v) == errs0 + 4
    assert sum("Orbit denied" in t for t in v.texts(since)) >= 4, v.texts(since)
    assert v.mode_name == "AUTO.LOITER"
    cn, ce = n0 + 18.0, e0  # the circle's nearest point 10 m north
    assert _orbit_cmd(v, 8.0, 4.0, 0, cn, ce, 12.0) == mavlink.MAV_RESULT_ACCEPTED
    v.wait_until(lambda vv: vv.messages["HEARTBEAT"].custom_mode == ORBIT_MODE, 2.0, what="POSCTL.ORBIT heartbeat")
    b = [None, 0.0, []]  # last bearing, swept, distances

    def watch(m):
        if m.get_type() == "GLOBAL_POSITION_INT":
            n, e = _ne(v)
            d = math.hypot(n - cn, e - ce)
            bb = math.atan2(e - ce, n - cn)
            if b[0] is not None and d > 6.0:
                b[1] += wrap_pi(bb - b[0])
                b[2].append(d)
            b[0] = bb
    v.wait_until(lambda vv: abs(math.hypot(_ne(vv)[0] - cn, _ne(vv)[1] - ce) - 8.0) < 0.5, 20.0, what="on the circle")
    v.add_listener(watch)
    try:
        v.wait_until(lambda vv: b[1] > math.pi, 25.0, what="half a lap clockwise")
    finally:
        v.remove_listener(watch)
    print(f"\nDO_ORBIT over the wire: half a lap, distance to the centre {min(b[2]):.2f}..{max(b[2]):.2f} m (8), "
          f"altitude {v.altitude:.2f} m")
    assert all(abs(d - 8.0) < 1.0 for d in b[2])
    assert abs(v.altitude - 12.0) < 0.5


def _global_sp(v, frame, mask, lat_e7, lon_e7, alt, vx=0.0, vy=0.0, vz=0.0, yaw=0.0):
    ts, tc = v._tgt()

    def send():
        v._send(mavlink.MAVLink_set_position_target_global_int_message(
            int(v.sim_time_s * 1000) & 0xFFFFFFFF, ts, tc, frame, mask, lat_e7, lon_e7, alt, vx, vy, vz,
            0, 0, 0, yaw, 0))
    return send


def test_set_position_target_global_int_flies_there(vehicle):
    v = vehicle
    n0, e0 = _ne(v)
    tn, te = n0 - 15.0, e0 + 10.0
    lat, lon = _e7(v, tn, te)
    errs0 = _errors(v)
    # a terrain-relative frame is refused (counted)
    _global_sp(v, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, MASK_POS, lat, lon, 15.0)()
    v.run_for(0.5)
    assert _errors(v) == errs0 + 1
    v._set_setpoint("position", _global_sp(v, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MASK_POS, lat, lon, 15.0))
    v.set_mode("OFFBOARD")
    v.wait_until(lambda vv: math.hypot(_ne(vv)[0] - tn, _ne(vv)[1] - te) < 1.0 and abs(vv.altitude - 15.0) < 0.5,
                 30.0, what="at the GLOBAL_INT target, 15 m above home")
    # the same point, AMSL (frame 5), 3 m lower
    v._set_setpoint("position", _global_sp(v, mavlink.MAV_FRAME_GLOBAL_INT, MASK_POS, lat, lon, v.home_deg()[2] + 12.0))
    v.wait_until(lambda vv: abs(vv.altitude - 12.0) < 0.3 and math.hypot(_ne(vv)[0] - tn, _ne(vv)[1] - te) < 0.5,
                 15.0, what="12 m above home (frame 5, AMSL), on the target")
    v.run_for(2.0)
    n, e = _ne(v)
    print(f"\nGLOBAL_INT: {math.hypot(n - tn, e - te):.2f} m from the target, altitude {v.altitude:.2f} m")
    assert math.hypot(n - tn, e - te) < 0.7 and abs(v.altitude - 12.0) < 0.3 and v.mode_name == "OFFBOARD"


def test_local_ned_velocity_type_mask_2503_flies(vehicle):
    v = vehicle
    ts, tc = v._tgt()

    def send():
        v._send(mavlink.MAVLink_set_position_target_local_ned_message(
            int(v.sim_time_s * 1000) & 0xFFFFFFFF, ts, tc, mavlink.MAV_FRAME_LOCAL_NED, MASK_VEL,
            0, 0, 0, 2.0, 1.5, 0.0, 0, 0, 0, math.radians(30.0), 0))
    v._set_setpoint("position", send)
    if v.mode_name != "OFFBOARD":
        v.set_mode("OFFBOARD")
    v.run_for(5.0)
    errs = []
    for _ in range(6):
        v.run_for(0.5)
        lp = v.local_position
        errs.append(math.hypot(lp[3] - 2.0, lp[4] - 1.5))
    print(f"\nOFFBOARD velocity over the wire (2, 1.5) m/s: error max {max(errs):.2f} m/s, "
          f"heading {math.degrees(v.yaw):.1f} deg (30)")
    assert max(errs) < 0.3
    assert abs(math.degrees(v.yaw) - 30.0) < 5.0
    v.clear_setpoints()


# ====================================================================== MAVSDK-Python
def test_mavsdk_offboard_position_velocity_and_do_orbit(tmp_path):
    from test_gcs_compat import SPEED, Sitl, _mavsdk4, _wait, mavsdk_system, mavsdk_takeoff_to_hold
    _mavsdk4()
    from mavsdk.plugins.action import Action, OrbitYawBehavior
    from mavsdk.plugins.offboard import Offboard, PositionGlobalYaw, PositionNedYaw, VelocityNedYaw
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    sitl = Sitl(str(tmp_path))
    with mavsdk_system(sitl, 100.0) as system:
        tel, act, off = Telemetry(system), Action(system), Offboard(system)

        def state() -> str:
            p = tel.position_velocity_ned()
            return (f"mode {tel.flight_mode().name}, armed {tel.armed()}, NED {p.position.north_m:.2f} "
                    f"{p.position.east_m:.2f} {p.position.down_m:.2f}; log:\n{sitl.log_tail(1500)}")

        mavsdk_takeoff_to_hold(tel, act, 8.0, state)
        home = tel.home()
        # Offboard position (type_mask 2552), then velocity (2503)
        off.set_position_ned(PositionNedYaw(15.0, 5.0, -10.0, 90.0))
        off.start()
        _wait(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 10.0, "OFFBOARD", state)

        def at(n, e, d, tol=0.7) -> bool:
            p = tel.position_velocity_ned().position
            return math.hypot(p.north_m - n, p.east_m - e) < tol and abs(p.down_m - d) < 0.5
        _wait(lambda: at(15.0, 5.0, -10.0), 40.0, "at 15 N 5 E 10 m up", state)
        assert abs(tel.heading().heading_deg - 90.0) < 5.0, tel.heading().heading_deg
        off.set_velocity_ned(VelocityNedYaw(-2.0, 1.0, 0.0, 0.0))

        def vel_ok() -> bool:
            vv = tel.position_velocity_ned().velocity
            return math.hypot(vv.north_m_s + 2.0, vv.east_m_s - 1.0) < 0.3
        _wait(vel_ok, 20.0, "velocity (-2, 1) m/s", state)
        time.sleep(3.0 / float(SPEED))  # ~3 s simulated: still at that velocity
        vv = tel.position_velocity_ned().velocity
        print(f"\nMAVSDK Offboard velocity: ({vv.north_m_s:.2f}, {vv.east_m_s:.2f}) m/s for (-2, 1)")
        assert vel_ok(), state()
        # Offboard global position (SET_POSITION_TARGET_GLOBAL_INT, frame 6 above home)
        g_lat, g_lon = ned_to_latlon(5.0, -5.0, home.latitude_deg, home.longitude_deg)
        off.set_position_global(PositionGlobalYaw(g_lat, g_lon, 9.0, 0.0, PositionGlobalYaw.AltitudeType.REL_HOME))
        _wait(lambda: at(5.0, -5.0, -9.0), 40.0, "at 5 N 5 W 9 m up (global)", state)
        off.stop()
        # do_orbit: COMMAND_INT frame 3, z AMSL; the centre 8 m east of where it is
        p = tel.position()
        c_lat, c_lon = ned_to_latlon(0.0, 8.0, p.latitude_deg, p.longitude_deg)
        act.do_orbit(6.0, 2.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, c_lat, c_lon,
                     home.absolute_altitude_m + 10.0)
        swept = [0.0, None]

        def going_round() -> bool:
            q = tel.position()
            n, e = latlon_to_ned(q.latitude_deg, q.longitude_deg, c_lat, c_lon)
            b = math.atan2(e, n)
            if swept[1] is not None and abs(math.hypot(n, e) - 6.0) < 1.0:
                swept[0] += wrap_pi(b - swept[1])
            swept[1] = b
            return swept[0] > 0.5 * math.pi
        _wait(going_round, 40.0, "a quarter lap of the orbit", state, period=0.1)
        q = tel.position()
        n, e = latlon_to_ned(q.latitude_deg, q.longitude_deg, c_lat, c_lon)
        print(f"MAVSDK do_orbit: {math.hypot(n, e):.2f} m from the centre (6), {q.relative_altitude_m:.2f} m up, "
              f"mode {tel.flight_mode().name}")
        assert abs(math.hypot(n, e) - 6.0) < 1.0 and abs(q.relative_altitude_m - 10.0) < 0.5
