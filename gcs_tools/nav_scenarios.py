"""Navigation scenarios, flown through the client like the report's (``gcs_tools.scenarios``):

* ``mission-square``: the issue's 40 m square at 6 m/s and 15 m (two fly-through corners, two
  stops with a 1 s hold), then RTL; cross-track error, overshoot at the stops, altitude on the
  legs, speed mid-leg, checked against the targets (≤ 0.5 m RMS, ≤ 1.5 m max, ≤ 0.5 m, ±0.5 m);
* ``mission-square-wind``: the same in a 5 m/s wind from the west plus turbulence σ 1 m/s
  (targets ≤ 1.0 m RMS, ≤ 2.5 m max);
* ``rtl``: out 60 m at 20 m, AUTO.RTL: climb, return, descend, land, disarm at home;
* ``geofence``: a 30 m circle inclusion fence, an OFFBOARD velocity toward it: the breach holds the
  vehicle within its braking distance of the fence;
* ``link-loss``: the ground station goes silent at 30 m out; NAV_DLL_ACT 2 (RTL) after
  COM_DL_LOSS_T; the time from the last heartbeat to AUTO.RTL, and the landing at home.

Each writes NAME-track.png (top-down, true track and plan) beside the usual NAME.png/.json/.rrd.
Positions are NED m from home (the recorder's origin).
"""
from __future__ import annotations

import math

import numpy as np

from gcs_tools.nav_metrics import leg_metrics, stop_overshoot
from gcs_tools.plan_files import PlanItem
from gcs_tools.scenario_kit import Scenario
from simlink import mavlink as M
from simlink.geo import latlon_to_ned, ned_to_latlon

REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
SQUARE_SIDE_M, SQUARE_ALT_M, SQUARE_SPEED = 40.0, 15.0, 6.0
SQUARE = [(0.0, 0.0), (SQUARE_SIDE_M, 0.0), (SQUARE_SIDE_M, SQUARE_SIDE_M), (0.0, SQUARE_SIDE_M), (0.0, 0.0)]
SQUARE_HOLDS = [0.0, 0.0, 1.0, 0.0, 1.0]  # s: corners 1 and 3 fly through, 2 and 4 stop
SQUARE_FIRST, SQUARE_STOP, SQUARE_LAST = 1, 3, 5  # item seqs: the first corner, the first stop, the last corner
FENCE_RADIUS_M = 30.0
SPEED_WINDOW = 10  # track samples (50 Hz) a speed is measured over


def _at(home, north: float, east: float) -> tuple[int, int]:
    lat, lon = ned_to_latlon(north, east, home[0], home[1])
    return round(lat * 1e7), round(lon * 1e7)


def square_items(home) -> list[PlanItem]:
    """DO_CHANGE_SPEED 6 m/s, the five corners (0,0) … (0,0) at 15 m above home, RTL."""
    items = [PlanItem(0, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 1.0, SQUARE_SPEED, -1.0)]
    for (n, e), hold in zip(SQUARE, SQUARE_HOLDS):
        x, y = _at(home, n, e)
        items.append(PlanItem(len(items), REL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, hold, 3.0 if hold == 0 else 1.0,
                              0.0, float("nan"), x, y, SQUARE_ALT_M))
    items.append(PlanItem(len(items), M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_RETURN_TO_LAUNCH))
    return items


def _track(log):
    ts, ps, _ = log.poses["/world/vehicle"]
    return np.asarray(ts), np.asarray(ps)


def _reached(log) -> dict[int, float]:
    """Mission item seq → the first time (s) it was reached, from the recorder's events."""
    out: dict[int, float] = {}
    for t, text, _ in log.events:
        if text.startswith("Mission item ") and text.endswith(" reached"):
            out.setdefault(int(text.split()[2]), t)
    return out


# ---------------------------------------------------------------------- mission-square
def _fly_square(v, ctx) -> None:
    v.run_until(10.0)
    home = v.home_deg()
    items = square_items(home)
    v.set_param("RTL_RETURN_ALT", SQUARE_ALT_M)
    v.upload_mission(items)
    ctx.recorder.set_plan(items)
    ctx.info["plan_ned"] = [(n, e, SQUARE_ALT_M) for n, e in SQUARE]
    v.arm_when_ready(sim_timeout_s=20.0)
    v.start_mission()
    ctx.mark(v, "mission")
    v.wait_mission_done(sim_timeout_s=150.0)
    ctx.mark(v, "mission_done")
    v.wait_until(lambda vv: not vv.armed, 120.0, what="landed and disarmed after the RTL")
    ctx.mark(v, "end")


def _square_metrics(log, ctx) -> dict:
    t, pos = _track(log)
    r = _reached(log)
    t0, t1, ts = r[SQUARE_FIRST], r[SQUARE_LAST], r[SQUARE_STOP]
    m = leg_metrics(t, pos, np.array(SQUARE), t0, t1, alt_m=SQUARE_ALT_M)
    m["stop_overshoot"] = stop_overshoot(t, pos, SQUARE[1], SQUARE[2], ts, ts + SQUARE_HOLDS[2])
    m["square_time_s"] = t1 - t0
    sel = (t >= t0) & (t <= t1)
    k = SPEED_WINDOW  # differences over k samples: the track's lat/lon come in steps of 1e-7 degree
    p, tt = pos[sel, :2], t[sel]
    v = np.hypot(*(p[k:] - p[:-k]).T) / np.maximum(tt[k:] - tt[:-k], 1e-6)
    mid = 0.5 * (p[k:] + p[:-k])
    far = np.min(np.hypot(*(mid[:, None, :] - np.array(SQUARE)[None]).transpose(2, 0, 1)), axis=1) > 12.0
    if far.any():
        m["mid_leg_speed_p50_mps"], m["mid_leg_speed_p99_mps"] = (float(x) for x in np.percentile(v[far], [50, 99]))
    m["items_reached"] = sorted(r)
    return {"navigation": m}


def _expect_square(rms_lim: float, max_lim: float):
    def expect(m):
        n = m.get("navigation", {})
        g = lambda k, d=99.0: n.get(k, d) if n.get(k) is not None else d  # noqa: E731
        so = n.get("stop_overshoot", {})
        return [(g("cross_track_rms_m") <= rms_lim, f"cross-track RMS ≤ {rms_lim} m"),
                (g("cross_track_max_m") <= max_lim, f"cross-track max ≤ {max_lim} m"),
                (so.get("overshoot_settled_m", 99.0) <= 0.5, "overshoot at the stop ≤ 0.5 m"),
                (g("altitude_error_max_m") <= 0.5, "altitude within ±0.5 m on the legs"),
                (abs(g("mid_leg_speed_p50_mps", 0.0) - SQUARE_SPEED) <= 0.1 * SQUARE_SPEED,
                 "mid-leg speed within 10 % of 6 m/s"),
                (n.get("items_reached") == list(range(7)), "every item reached, in order"),
                (not m.get("crashed"), "no crash")]
    return expect


# ---------------------------------------------------------------------- rtl
def _fly_out(v, ctx, north: float, alt: float) -> tuple:
    v.run_until(10.0)
    home = v.home_deg()
    v.arm_when_ready(sim_timeout_s=20.0)
    v.takeoff(alt)
    v.wait_until(lambda vv: vv.mode_name == "AUTO.LOITER", 40.0, what="takeoff done")
    lat, lon = ned_to_latlon(north, 0.0, home[0], home[1])
    v.goto(lat, lon, alt)
    ctx.mark(v, "goto")
    v.wait_until(lambda vv: _dist(vv, home, north, 0.0) < 1.0, 60.0, what=f"{north:g} m north")
    v.run_for(2.0)
    return home


def _dist(v, home, north, east) -> float:
    n, e = latlon_to_ned(v.lat, v.lon, home[0], home[1])
    return math.hypot(n - north, e - east)


def _fly_rtl(v, ctx) -> None:
    home = _fly_out(v, ctx, 60.0, 20.0)
    ctx.info["plan_ned"] = [(60.0, 0.0, 20.0), (0.0, 0.0, 0.0)]
    v.rtl()
    ctx.mark(v, "rtl")
    v.wait_until(lambda vv: not vv.armed, 180.0, what="landed and disarmed at home")
    ctx.mark(v, "end")
    ctx.info["landing_error_m"] = _dist(v, home, 0.0, 0.0)


def _rtl_metrics(log, ctx) -> dict:
    t, pos = _track(log)
    t0 = ctx.marks["rtl"]
    sel = t >= t0
    alt = -pos[sel, 2]
    return {"navigation": {"rtl_to_disarm_s": ctx.marks["end"] - t0, "rtl_max_altitude_m": float(alt.max()),
                           "landing_error_m": ctx.info.get("landing_error_m")}}


def _expect_rtl(m):
    n = m.get("navigation", {})
    return [(n.get("landing_error_m", 99.0) is not None and n.get("landing_error_m", 99.0) <= 1.5,
             "landed within 1.5 m of home"),
            (abs(n.get("rtl_max_altitude_m", 0.0) - 60.0) <= 1.0, "returned at RTL_RETURN_ALT (60 m)"),
            (not m.get("crashed"), "no crash")]


# ---------------------------------------------------------------------- geofence
def _fly_geofence(v, ctx) -> None:
    v.run_until(10.0)
    home = v.home_deg()
    x, y = _at(home, 0.0, 0.0)
    fence = [PlanItem(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 1, FENCE_RADIUS_M, 0, 0, 0,
                      x, y, 0.0)]
    v.upload_fence(fence)
    ctx.recorder.set_plan((), fence)
    ctx.info["plan_ned"] = []
    ctx.info["fence_ned"] = [("circle", 0.0, 0.0, FENCE_RADIUS_M)]
    v.arm_when_ready(sim_timeout_s=20.0)
    v.takeoff(10.0)
    v.wait_until(lambda vv: vv.mode_name == "AUTO.LOITER", 40.0, what="takeoff done")
    v.send_velocity_target(5.0, 0.0, 0.0)  # north at 5 m/s, toward the fence
    v.set_mode("OFFBOARD")
    ctx.mark(v, "toward_fence")
    v.wait_until(lambda vv: vv.mode_name == "AUTO.LOITER", 30.0, what="the fence's hold")
    ctx.mark(v, "breach")
    v.clear_setpoints()
    v.run_for(10.0)
    ctx.mark(v, "end")


def _geofence_metrics(log, ctx) -> dict:
    t, pos = _track(log)
    sel = t >= ctx.marks["toward_fence"]
    d = np.hypot(pos[sel, 0], pos[sel, 1])
    i = np.searchsorted(t, ctx.marks["breach"])
    v_breach = float(np.hypot(*(pos[min(i, len(t) - 1), :2] - pos[max(i - 5, 0), :2])) / max(t[i] - t[i - 5], 1e-6)) \
        if 5 <= i < len(t) else None
    return {"navigation": {"max_distance_from_home_m": float(d.max()), "fence_radius_m": FENCE_RADIUS_M,
                           "max_outside_m": float(max(0.0, d.max() - FENCE_RADIUS_M)),
                           "speed_at_breach_mps": v_breach,
                           "braking_distance_m": v_breach * v_breach / (2 * 2.5) if v_breach else None}}


def _expect_geofence(m):
    n = m.get("navigation", {})
    brake = n.get("braking_distance_m") or 0.0
    return [(n.get("max_outside_m", 99.0) <= brake + 0.5, "never outside the fence by more than the braking distance"),
            (any("Geofence" in e for e in m.get("events", [])), "the breach is said"),
            (not m.get("crashed"), "no crash")]


# ---------------------------------------------------------------------- link-loss
def _fly_link_loss(v, ctx) -> None:
    v.set_param("NAV_DLL_ACT", 2)
    v.set_param("COM_DL_LOSS_T", 5.0)
    v.set_param("RTL_RETURN_ALT", 20.0)
    home = _fly_out(v, ctx, 30.0, 15.0)
    ctx.info["plan_ned"] = [(30.0, 0.0, 15.0), (0.0, 0.0, 0.0)]
    ctx.mark(v, "silent")
    t_wall = v.go_silent()
    # COM_DL_LOSS_T counts wall seconds: the simulated time it takes is that × the lockstep speed
    v.wait_until(lambda vv: vv.mode_name == "AUTO.RTL", 900.0, what="AUTO.RTL after the link loss")
    ctx.mark(v, "rtl")
    ctx.info["silence_to_rtl_wall_s"] = t_wall()
    v.wait_until(lambda vv: not vv.armed, 120.0, what="landed and disarmed at home")
    ctx.mark(v, "end")
    ctx.info["landing_error_m"] = _dist(v, home, 0.0, 0.0)


def _link_loss_metrics(log, ctx) -> dict:
    return {"navigation": {"silence_to_rtl_sim_s": ctx.marks["rtl"] - ctx.marks["silent"],
                           "silence_to_rtl_wall_s": ctx.info.get("silence_to_rtl_wall_s"),
                           "landing_error_m": ctx.info.get("landing_error_m")}}


def _expect_link_loss(m):
    n = m.get("navigation", {})
    return [(n.get("landing_error_m") is not None and n["landing_error_m"] <= 1.5, "landed within 1.5 m of home"),
            (any("GCS" in e or "link" in e.lower() for e in m.get("events", [])), "the link loss is said"),
            (not m.get("crashed"), "no crash")]


NAV_SCENARIOS = [
    Scenario("mission-square", "40 m square mission at 6 m/s and 15 m, then RTL", _fly_square,
             expect=_expect_square(0.5, 1.5), extra_metrics=_square_metrics),
    Scenario("mission-square-wind", "the square in a 5 m/s crosswind plus turbulence σ 1 m/s", _fly_square,
             extra_args=("--wind", "0,5,0", "--turbulence", "1.0"), expect=_expect_square(1.0, 2.5),
             extra_metrics=_square_metrics),
    Scenario("rtl", "60 m out at 20 m, then AUTO.RTL: climb to 60 m, return, descend, land, disarm", _fly_rtl,
             expect=_expect_rtl, extra_metrics=_rtl_metrics),
    Scenario("geofence", "a 30 m circle inclusion fence, flown at from inside at 5 m/s: held at the fence",
             _fly_geofence, expect=_expect_geofence, extra_metrics=_geofence_metrics),
    Scenario("link-loss", "30 m out, the ground station goes silent: RTL after COM_DL_LOSS_T (5 s)",
             _fly_link_loss, expect=_expect_link_loss, extra_metrics=_link_loss_metrics),
]
