"""AUTO.RTL (fc_firmware.navigator.rtl) as PX4 flies it: climb to RTL_RETURN_ALT if lower, fly
home, descend to RTL_DESCEND_ALT, wait RTL_LAND_DELAY (−1: hover), land, disarm.

In process (InProcessSim) with RTL_RETURN_ALT 20 m and RTL_DESCEND_ALT 10 m to keep the flights
short; then over the two processes with the client library (DO_SET_MODE 4/5 by name and
COMMAND_LONG NAV_RETURN_TO_LAUNCH).  The measured figures are in the assertion messages.
"""
from __future__ import annotations

import math
from importlib.metadata import entry_points

import pytest

from fc_firmware.commander import mode_denied
from fc_firmware.modes import Mode, mode_from_name, mode_from_px4, px4_custom_mode
from fc_firmware.navigator import rtl
from gcs_tools.client import CommandDenied
from gcs_tools.inproc import InProcessSim
from simlink import mavlink

if not any(ep.name == "quad_sitl" for ep in entry_points(group="pytest11")):
    pytest_plugins = ["gcs_tools.pytest_plugin"]

SHORT = {"RTL_RETURN_ALT": 20.0, "RTL_DESCEND_ALT": 10.0}
POS_XYZ = 0b111111111000  # SET_POSITION_TARGET_LOCAL_NED: x, y, z only


def flown_out(alt=10.0, x=40.0, y=30.0, **params):
    """Take off to ``alt`` m, fly (OFFBOARD position setpoint) to ``x`` m north, ``y`` m east and
    stop there."""
    s = InProcessSim(seed=1, params={**SHORT, **params})
    s.takeoff(alt)
    assert s.run_until(lambda s: s.fw.mode == Mode.AUTO_LOITER, 30.0)
    assert s.fw.set_position_target(POS_XYZ, x, y, -alt, 0, 0, 0)
    assert s.fw.set_mode(Mode.OFFBOARD)[0]
    e = s.fw.est.status
    assert s.run_until(lambda s: math.hypot(e.x - x, e.y - y) < 0.5 and math.hypot(e.vx, e.vy) < 0.3, 60.0)
    return s


def fly_rtl(s, timeout_s=120.0, until=None):
    """AUTO.RTL from where ``s`` is; returns a record per commander tick of (t from the switch,
    phase, estimated x, y (m NED from home), true altitude (m), horizontal speed (m/s))."""
    ok, why = s.fw.set_mode(Mode.AUTO_RTL)
    assert ok, why
    t0 = s.t
    rec = []
    e = s.fw.est.status

    def log(s):
        rec.append((s.t - t0, s.fw.rtl.phase, e.x, e.y, s.altitude_m, math.hypot(e.vx, e.vy)))

    stop = until or (lambda s: not s.fw.armed)
    n = int(timeout_s * 50)
    for _ in range(n):
        s.run_for(0.02)
        log(s)
        if stop(s):
            break
    return rec


def _phase_end(rec, phase):
    return [r for r in rec if r[1] == phase][-1]


def test_mode_encoding_and_names():
    assert px4_custom_mode(Mode.AUTO_RTL) == 84148224 == (4 << 16) | (5 << 24)
    assert mode_from_px4(84148224) == Mode.AUTO_RTL
    assert mode_from_name("AUTO.RTL") == Mode.AUTO_RTL == mode_from_name("rtl")
    assert mode_from_px4(3 << 16) == Mode.POSCTL


def test_mode_rules():
    kw = {"alt_ok": True, "have_offboard_sp": False, "landed": False, "battery_emergency": False}
    assert mode_denied(Mode.AUTO_RTL, armed=True, pos_ok=True, **kw) is None
    assert "armed" in mode_denied(Mode.AUTO_RTL, armed=False, pos_ok=True, **kw)
    assert "position" in mode_denied(Mode.AUTO_RTL, armed=True, pos_ok=False, **kw)
    # in the firmware: disarmed on the ground, refused with a STATUSTEXT
    s = InProcessSim(seed=1)
    assert s.wait_ready(10.0)
    ok, why = s.fw.set_mode(Mode.AUTO_RTL)
    assert not ok and "not armed" in why
    assert s.fw.mode == Mode.MANUAL
    # armed and flying but without a horizontal position estimate (so no home): refused
    s.takeoff(3.0)
    assert s.run_until(lambda s: s.fw.mode == Mode.AUTO_LOITER, 20.0)
    s.fw.est.status.xy_valid = False  # as after a GPS loss, until the estimator's next tick
    ok, why = s.fw.set_mode(Mode.AUTO_RTL)
    assert not ok and "no position estimate" in why, why
    s.step()
    assert s.fw.est.status.xy_valid and s.fw.set_mode(Mode.AUTO_RTL)[0]


def test_rtl_climbs_returns_descends_lands_and_disarms():
    s = flown_out()
    rec = fly_rtl(s)
    phases = [p for i, (_, p, *_r) in enumerate(rec) if i == 0 or rec[i - 1][1] != p]
    assert phases == [rtl.CLIMB, rtl.RETURN, rtl.DESCEND, rtl.LAND], phases
    texts = s.texts()
    for t in ("RTL: climbing to 20 m", "RTL: returning at 20 m", "RTL: descending to 10 m", "RTL: landing",
              "Disarmed: auto disarm: landed"):
        assert t in texts, texts
    max_alt = max(r[4] for r in rec)
    climb_end = _phase_end(rec, rtl.CLIMB)
    ret = [r for r in rec if r[1] == rtl.RETURN]
    ret_end = ret[-1]
    d_home_ret = math.hypot(ret_end[2], ret_end[3])
    t_home = ret_end[0]
    v_max = max(r[5] for r in ret)
    desc_end = _phase_end(rec, rtl.DESCEND)
    e = s.fw.est.status
    d_final = math.hypot(e.x, e.y)
    figs = (f"time to home {t_home:.1f} s, at the end of RETURN {d_home_ret:.2f} m from home, max altitude "
            f"{max_alt:.2f} m, return speed max {v_max:.2f} m/s, descend ended at {desc_end[4]:.2f} m, "
            f"final {d_final:.2f} m from home, disarmed {rec[-1][0]:.1f} s after the switch")
    print(figs)
    assert climb_end[4] >= 19.0 and max_alt <= 20.6, figs  # climbed to RTL_RETURN_ALT, no overshoot
    assert all(r[4] >= 18.5 for r in ret), figs  # returned at the return altitude
    assert d_home_ret < 1.0, figs
    assert v_max <= 5.5, figs  # cruise 5 m/s (POS_VEL_MAX)
    assert abs(desc_end[4] - 10.0) <= 1.0, figs
    assert d_final < 1.0 and s.altitude_m < 0.2, figs
    assert not s.fw.armed and s.fw.mode == Mode.AUTO_LOITER, figs
    assert rec[-1][0] < 60.0, figs


def test_land_delay_minus_one_hovers_at_the_descend_altitude():
    s = flown_out(RTL_LAND_DELAY=-1.0)
    rec = fly_rtl(s, timeout_s=60.0, until=lambda s: s.fw.rtl.phase == rtl.LOITER)
    assert s.fw.rtl.phase == rtl.LOITER, rec[-1]
    assert "RTL: hovering until told otherwise" in s.texts()
    alts = []
    s.run_for(30.0, lambda s: alts.append(s.altitude_m))
    e = s.fw.est.status
    figs = f"30 s in LOITER: altitude {min(alts):.2f}..{max(alts):.2f} m, {math.hypot(e.x, e.y):.2f} m from home"
    print(figs)
    assert s.fw.armed and s.fw.mode == Mode.AUTO_RTL and s.fw.rtl.phase == rtl.LOITER, figs
    assert all(abs(a - 10.0) < 1.0 for a in alts), figs
    assert math.hypot(e.x, e.y) < 1.0, figs


def test_rtl_above_the_return_altitude_does_not_climb():
    s = flown_out(alt=25.0, x=20.0, y=-15.0)
    alt0 = s.altitude_m
    rec = fly_rtl(s)
    assert rec[0][1] == rtl.RETURN, rec[0]
    assert "RTL: returning at 25 m" in s.texts(), s.texts()
    max_alt = max(r[4] for r in rec)
    ret_end = _phase_end(rec, rtl.RETURN)
    figs = (f"entered at {alt0:.2f} m, max altitude {max_alt:.2f} m, home after {ret_end[0]:.1f} s "
            f"({math.hypot(ret_end[2], ret_end[3]):.2f} m), disarmed after {rec[-1][0]:.1f} s")
    print(figs)
    assert max_alt <= alt0 + 0.5, figs
    assert all(r[4] >= alt0 - 0.8 for r in rec if r[1] == rtl.RETURN), figs  # returned at that altitude
    assert math.hypot(ret_end[2], ret_end[3]) < 1.0, figs
    assert not s.fw.armed, figs


def test_rtl_armed_on_the_ground_does_not_take_off():
    s = InProcessSim(seed=1, params=SHORT)
    assert s.wait_ready(10.0)
    assert s.fw.arm()[0]
    ok, why = s.fw.set_mode(Mode.AUTO_RTL)
    assert ok, why
    s.step()  # (the STATUSTEXTs are collected by the step)
    assert s.fw.rtl.phase == rtl.LAND and "RTL: already landed, not taking off" in s.texts(), s.texts()
    alts = []
    assert s.run_until(lambda s: (alts.append(s.altitude_m), not s.fw.armed)[1], 30.0)
    assert max(alts) < 0.2, f"max altitude {max(alts):.2f} m"


def _wait_home_disarmed(v, figs_what):
    v.wait_until(lambda v: not v.armed, sim_timeout_s=90.0, what=f"{figs_what}: disarmed after RTL")
    x, y = v.local_position[0], v.local_position[1]
    return math.hypot(x, y)


def test_rtl_over_the_two_processes(vehicle_factory):
    v = vehicle_factory(params=SHORT)
    v.run_for(1.0)
    # disarmed: both ways in are refused
    with pytest.raises(CommandDenied):
        v.command_long(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, what="RTL disarmed")
    with pytest.raises(CommandDenied):
        v.set_mode("AUTO.RTL")
    # 1: DO_SET_MODE 4/5 by name (MAVSDK's return_to_launch on the wire)
    v.arm_when_ready(sim_timeout_s=15.0)
    v.takeoff(10.0)
    v.wait_mode(Mode.AUTO_LOITER, sim_timeout_s=20.0)
    v.send_position_target(z=-10.0, x=30.0, y=20.0)
    v.set_mode("OFFBOARD")
    v.wait_until(lambda v: v.local_position is not None
                 and math.hypot(v.local_position[0] - 30.0, v.local_position[1] - 20.0) < 1.0,
                 sim_timeout_s=30.0, what="out at 30 m N, 20 m E")
    v.set_mode("AUTO.RTL")
    assert v.mode == Mode.AUTO_RTL
    t0 = v.sim_time_s
    max_alt = [0.0]
    v.add_listener(lambda m: max_alt.__setitem__(0, max(max_alt[0], v.altitude or 0.0)))
    d1 = _wait_home_disarmed(v, "DO_SET_MODE")
    figs = f"DO_SET_MODE 4/5: disarmed {v.sim_time_s - t0:.1f} s after, {d1:.2f} m from home, max alt {max_alt[0]:.2f} m"
    print(figs)
    assert d1 < 1.0, figs
    assert max_alt[0] <= 20.8, figs
    assert "RTL: climbing to 20 m" in v.texts(), v.texts()
    # 2: COMMAND_LONG NAV_RETURN_TO_LAUNCH, accepted
    v.arm_when_ready(sim_timeout_s=15.0)
    v.takeoff(10.0)
    v.wait_mode(Mode.AUTO_LOITER, sim_timeout_s=20.0)
    ack = v.command_long(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, what="RTL")
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    v.wait_mode(Mode.AUTO_RTL, sim_timeout_s=2.0)
    d2 = _wait_home_disarmed(v, "NAV_RETURN_TO_LAUNCH")
    print(f"NAV_RETURN_TO_LAUNCH: {d2:.2f} m from home")
    assert d2 < 1.0, f"NAV_RETURN_TO_LAUNCH: {d2:.2f} m from home ({figs})"


def test_mavsdk_return_to_launch(tmp_path):
    """MAVSDK 4.x: set_return_to_launch_altitude (PARAM_SET RTL_RETURN_ALT), return_to_launch
    (DO_SET_MODE 4/5): RETURN_TO_LAUNCH reported, climbs, lands at home and disarms."""

    from test_gcs_compat import Sitl, _mavsdk4, _wait, mavsdk_system
    _mavsdk4()
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    sitl = Sitl(str(tmp_path))
    with mavsdk_system(sitl, 150.0) as system:
        tel, act, par = Telemetry(system), Action(system), Param(system)
        texts: list[str] = []
        modes: list = []
        alts: list[float] = []
        tel.subscribe_status_text(lambda st, _ud: texts.append(st.text))
        tel.subscribe_flight_mode(lambda fm, _ud: modes.append(fm) if not modes or modes[-1] != fm else None)
        tel.subscribe_position(lambda p, _ud: alts.append(p.relative_altitude_m))

        def state() -> str:
            return (f"mode {tel.flight_mode().name}, armed {tel.armed()}, in_air {tel.in_air()}, "
                    f"rel alt {tel.position().relative_altitude_m:.2f}; texts {texts[-8:]}; log:\n{sitl.log_tail(1500)}")

        _wait(lambda: tel.health_all_ok(), 60.0, "health ok", state)
        act.set_return_to_launch_altitude(15.0)
        assert act.get_return_to_launch_altitude() == pytest.approx(15.0)
        par.set_param_float("RTL_DESCEND_ALT", 8.0)
        act.set_takeoff_altitude(5.0)
        act.arm()
        _wait(tel.armed, 20.0, "armed", state)
        act.takeoff()
        _wait(lambda: tel.flight_mode() == FlightMode.HOLD and tel.in_air(), 60.0, "HOLD after the takeoff", state)
        act.return_to_launch()
        _wait(lambda: FlightMode.RETURN_TO_LAUNCH in modes, 20.0, "RETURN_TO_LAUNCH mode", state)
        _wait(lambda: not tel.armed(), 120.0, "disarmed after RTL", state)
        max_alt = max(alts)
        assert "RTL: climbing to 15 m" in texts and "RTL: landing" in texts, texts
        assert 14.0 <= max_alt <= 15.8, f"max altitude {max_alt:.2f} m; {state()}"
        assert abs(tel.position().relative_altitude_m) < 0.5, state()
        print(f"MAVSDK return_to_launch: max altitude {max_alt:.2f} m, modes {[f.name for f in modes]}")
