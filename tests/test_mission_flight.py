"""AUTO.MISSION (fc_firmware.navigator.mission) in process: each item does what PX4's does, and a
40 m square at 6 m/s and 15 m is flown within the issue's targets, with and without a crosswind.

Positions are the plant's truth, NED from home; the plan's waypoints are built from home, so
the figures include the GPS's own slowly wandering error (σ 0.3 m per axis).  The measured
figures are in the assertion messages.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from fc_firmware.modes import Mode
from fc_firmware.navigator.plan import Item
from gcs_tools.inproc import InProcessSim
from gcs_tools.nav_metrics import leg_metrics, stop_overshoot
from plant.aero import Wind
from simlink import mavlink as M
from simlink.geo import ned_to_latlon
from simlink.protocol import DEFAULT_HOME

NAN = float("nan")
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def pos_item(seq, cmd, n, e, alt, p1=0.0, p2=0.0, p4=NAN):
    lat, lon = ned_to_latlon(n, e, DEFAULT_HOME[0], DEFAULT_HOME[1])
    return Item(seq, REL, cmd, 0, 1, p1, p2, 0.0, p4, int(round(lat * 1e7)), int(round(lon * 1e7)), alt)


def wp(seq, n, e, alt, hold=0.0, rad=0.0):
    return pos_item(seq, M.MAV_CMD_NAV_WAYPOINT, n, e, alt, hold, rad)


def cmd(seq, command, p1=0.0, p2=0.0, p3=0.0):
    return Item(seq, M.MAV_FRAME_MISSION, command, 0, 1, p1, p2, p3, 0.0, 0, 0, 0.0)


def numbered(items):
    return [Item(k, *[getattr(it, f) for f in ("frame", "command", "current", "autocontinue", "param1", "param2",
                                                 "param3", "param4", "x", "y", "z")]) for k, it in enumerate(items)]


class Flight:
    """A vehicle with a mission, flown in process; records truth, mission events and texts."""

    def __init__(self, items, seed=1, wind=None, params=None):
        self.s = s = InProcessSim(seed=seed, wind=wind, params=params, truth=bool(params and params.get("EKF_USE_TRUTH")))
        s.fw.home_amsl = DEFAULT_HOME[2]
        s.fw.plans.mission.replace(numbered(items))
        s.fw.mission.refresh_state()
        assert s.wait_ready(15.0)
        self.t, self.pos, self.reached, self.modes, self.lag = [], [], [], [], []
        self.current = []

    def start(self, arm_first=False):
        fw = self.s.fw
        if arm_first:
            assert fw.arm()[0]
            assert fw.set_mode(Mode.AUTO_MISSION)[0]
        else:
            assert fw.set_mode(Mode.AUTO_MISSION)[0]
            assert fw.arm()[0]

    def run(self, seconds, until=None):
        s = self.s
        ev = s.fw.mission.events
        for _ in range(int(seconds * 50)):
            s.run_for(0.02)
            st = s.plant.state
            self.t.append(s.t)
            self.pos.append((st[0], st[1], st[2]))
            self.modes.append(s.fw.mode)
            e, ref = s.fw.est.status, s.fw.mission.traj.p
            self.lag.append(math.hypot(e.x - ref[0], e.y - ref[1]))  # estimate to the path's reference
            while ev:
                kind, seq = ev.popleft()
                (self.reached if kind == "reached" else self.current).append((s.t, seq))
            if until is not None and until(self):
                return True
        return False

    @property
    def arrays(self):
        return np.array(self.t), np.array(self.pos)

    def t_reached(self, seq, k=0):
        ts = [t for t, q in self.reached if q == seq]
        return ts[k]

    @property
    def state(self):
        return self.s.fw.mission.state


def square(alt=15.0, side=40.0, speed=6.0):
    """The issue's square: speed, corners (0,0) → (side,0) fly-through → (side,side) stop (hold 1 s)
    → (0,side) fly-through → (0,0) stop (hold 1 s), then RTL."""
    pts = [(0.0, 0.0), (side, 0.0), (side, side), (0.0, side), (0.0, 0.0)]
    holds = [0.0, 0.0, 1.0, 0.0, 1.0]
    items = [cmd(0, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, speed, -1.0)]
    for (n, e), h in zip(pts, holds):
        items.append(wp(0, n, e, alt, hold=h, rad=3.0 if h == 0 else 1.0))
    items.append(cmd(0, M.MAV_CMD_NAV_RETURN_TO_LAUNCH))
    return items, pts


def fly_square(seed=1, wind=None):
    items, pts = square()
    f = Flight(items, seed=seed, wind=wind, params={"RTL_RETURN_ALT": 15.0})
    f.start()
    assert f.run(150.0, until=lambda f: f.s.fw.mode == Mode.AUTO_RTL)
    t, pos = f.arrays
    t0, t1 = f.t_reached(1), f.t_reached(5)  # the first corner (0,0) ... the last (0,0)
    m = leg_metrics(t, pos, np.array(pts), t0, t1, alt_m=15.0)
    m["stop_1"] = stop_overshoot(t, pos, pts[1], pts[2], f.t_reached(3), f.t_reached(3) + 1.0)
    m["legs_s"] = t1 - t0
    m["reference_lag_max_m"] = float(np.array(f.lag)[(t >= t0) & (t <= t1)].max())
    sel = (t >= t0) & (t <= t1)
    v = np.hypot(*np.diff(pos[sel, :2], axis=0).T) / 0.02
    corners = np.array(pts)
    mid = np.min(np.hypot(*(pos[sel][1:, None, :2] - corners[None]).transpose(2, 0, 1)), axis=1) > 12.0
    m["speed_p50_mps"], m["speed_p99_mps"] = (float(x) for x in np.percentile(v[mid], [50, 99]))
    return f, m


@pytest.mark.parametrize("wind", [None, "5 m/s crosswind, turbulence 1 m/s"], ids=["calm", "wind"])
def test_the_square_is_flown_within_the_targets(wind):
    w = Wind(mean_ned=(0.0, 5.0, 0.0), turbulence_sigma=1.0, seed=3) if wind else None
    f, m = fly_square(wind=w)
    rms_lim, max_lim = (1.0, 2.5) if wind else (0.5, 1.5)
    assert m["cross_track_rms_m"] <= rms_lim and m["cross_track_max_m"] <= max_lim, m
    assert m["altitude_error_max_m"] <= 0.5, m
    assert m["stop_1"]["overshoot_settled_m"] <= 0.5, m
    assert m["reference_lag_max_m"] <= 1.0, m  # the feed-forward keeps the vehicle on the moving reference
    # mid-leg at DO_CHANGE_SPEED's 6 m/s; the speed wanders ±0.6 m/s with the attitude estimate's
    # tilt error after each acceleration (exact with EKF_USE_TRUTH: see the next test)
    assert 5.4 <= m["speed_p50_mps"] <= 6.3 and m["speed_p99_mps"] <= 6.9, m
    assert [q for _, q in f.reached] == [0, 1, 2, 3, 4, 5, 6], f.reached
    assert f.s.fw.mode == Mode.AUTO_RTL and f.state == M.MISSION_STATE_COMPLETE


def test_speed_on_a_leg_follows_do_change_speed_exactly_on_the_true_state():
    """With the truth as the estimate the path's speed is flown exactly: the wander seen with
    the filter is the estimate's, not the trajectory's or the controller's."""
    items = [cmd(0, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 3.0, -1.0), wp(0, 0, 0, 10.0, hold=1.0, rad=1.0),
             wp(0, 60, 0, 10.0, hold=1.0, rad=1.0)]
    f = Flight(items, params={"EKF_USE_TRUTH": 1})
    f.start()
    assert f.run(90.0, until=lambda f: f.state == M.MISSION_STATE_COMPLETE)
    t, pos = f.arrays
    sel = (t > f.t_reached(1) + 6.0) & (t < f.t_reached(2) - 6.0)  # the middle of the 60 m leg
    v = np.hypot(*np.diff(pos[sel, :2], axis=0).T) / 0.02
    assert 2.97 <= np.median(v) <= 3.03 and v.max() <= 3.05, (np.median(v), v.max())
    lag = np.array(f.lag)[(t > f.t_reached(1)) & (t < f.t_reached(2))]
    assert lag.max() <= 0.3, lag.max()  # on the reference while it accelerates, cruises and stops
    # after the last item: hold there
    f.run(5.0)
    assert math.hypot(pos[-1][0] - 60, pos[-1][1]) < 1.5 and f.s.fw.mode == Mode.AUTO_MISSION


def test_takeoff_item_climbs_where_it_is_then_the_hold_time_is_kept():
    items = [pos_item(0, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 8.0), wp(0, 10, 0, 8.0, hold=3.0, rad=1.0),
             wp(0, 10, 10, 8.0, hold=0.0, rad=1.0)]
    f = Flight(items)
    f.start()
    assert f.run(60.0, until=lambda f: f.state == M.MISSION_STATE_COMPLETE)
    t, pos = f.arrays
    climb = (t < f.t_reached(0))
    assert np.abs(pos[climb, :2]).max() < 0.8  # straight up
    assert abs(-pos[t <= f.t_reached(0)][-1][2] - 8.0) <= 0.8
    # the hold at item 1: still there 3 s after it was reached, then on
    i = np.searchsorted(t, f.t_reached(1) + 2.9)
    assert math.hypot(pos[i][0] - 10, pos[i][1]) < 1.0
    assert f.t_reached(2) - f.t_reached(1) >= 3.0 + 10 / 5.0


def test_do_jump_repeats_and_loiter_time_and_delay_wait():
    items = [wp(0, 0, 0, 6.0, hold=0.0, rad=1.0),                 # 0
             pos_item(0, M.MAV_CMD_NAV_LOITER_TIME, 8, 0, 6.0, p1=2.0),  # 1
             cmd(0, M.MAV_CMD_NAV_DELAY, 1.5),                    # 2
             cmd(0, M.MAV_CMD_DO_JUMP, 1, 2),                     # 3: back to 1, twice
             wp(0, 0, 0, 6.0, hold=0.5, rad=1.0)]                 # 4
    f = Flight(items)
    f.start()
    assert f.run(120.0, until=lambda f: f.state == M.MISSION_STATE_COMPLETE)
    seqs = [q for _, q in f.reached]
    assert seqs == [0, 1, 2, 3, 1, 2, 3, 1, 2, 3, 4], seqs
    for k in range(3):  # loiter 2 s at item 1 then the delay of 1.5 s before the jump
        assert f.t_reached(2, k) - f.t_reached(1, k) >= 1.5 - 1e-6
        assert f.t_reached(3, k) - f.t_reached(2, k) < 0.05


def test_loiter_unlimited_holds_until_told():
    items = [wp(0, 0, 0, 6.0, rad=1.0), pos_item(0, M.MAV_CMD_NAV_LOITER_UNLIM, 10, 5, 6.0), wp(0, 0, 0, 6.0)]
    f = Flight(items)
    f.start()
    f.run(60.0)
    assert f.state == M.MISSION_STATE_ACTIVE and f.s.fw.plans.mission.current == 1
    t, pos = f.arrays
    assert math.hypot(pos[-1][0] - 10, pos[-1][1] - 5) < 1.0


def test_land_item_lands_there_disarms_and_completes():
    items = [wp(0, 0, 0, 6.0, rad=1.0), pos_item(0, M.MAV_CMD_NAV_LAND, 12, -6, 0.0)]
    f = Flight(items)
    f.start()
    assert f.run(90.0, until=lambda f: not f.s.fw.armed)
    t, pos = f.arrays
    assert math.hypot(pos[-1][0] - 12, pos[-1][1] + 6) < 1.0 and -pos[-1][2] < 0.2
    assert f.state == M.MISSION_STATE_COMPLETE and f.reached[-1][1] == 1
    texts = f.s.texts()
    assert "Mission: landing" in texts and any(x.startswith("Disarmed") for x in texts)


def test_started_in_the_air_resumes_at_the_current_item_and_restarts_after_completion():
    items = [wp(0, 5, 0, 5.0, hold=0.5, rad=1.0), wp(0, 5, 5, 5.0, hold=0.5, rad=1.0)]
    f = Flight(items)
    fw = f.s.fw
    assert fw.arm()[0] and fw.takeoff(5.0)[0]
    assert f.run(20.0, until=lambda f: fw.mode == Mode.AUTO_LOITER)
    fw.plans.mission.set_current(1)
    assert fw.set_mode(Mode.AUTO_MISSION)[0]
    assert f.run(30.0, until=lambda f: f.state == M.MISSION_STATE_COMPLETE)
    assert [q for _, q in f.reached] == [1]
    assert fw.set_mode(Mode.AUTO_LOITER)[0] and fw.set_mode(Mode.AUTO_MISSION)[0]
    assert f.run(30.0, until=lambda f: f.state == M.MISSION_STATE_COMPLETE)
    assert [q for _, q in f.reached] == [1, 0, 1]


def test_mission_mode_needs_a_mission():
    f = Flight([wp(0, 5, 0, 5.0)])
    fw = f.s.fw
    fw.plans.mission.clear()
    fw.mission.refresh_state()
    ok, why = fw.set_mode(Mode.AUTO_MISSION)
    assert not ok and "no mission" in why
    assert fw.mission.state == M.MISSION_STATE_NO_MISSION


def test_a_wpl_home_row_as_item_0_is_taken_as_reached_not_flown_to():
    lat, lon = DEFAULT_HOME[0], DEFAULT_HOME[1]
    home_row = Item(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 1, 1, 0.0, 0.0, 0.0, 0.0, int(lat * 1e7),
                    int(lon * 1e7), DEFAULT_HOME[2])
    items = [home_row, pos_item(0, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 7.0), wp(0, 10, 0, 7.0, hold=0.5, rad=1.0)]
    f = Flight(items)
    f.start()
    assert f.run(60.0, until=lambda f: f.state == M.MISSION_STATE_COMPLETE)
    assert [q for _, q in f.reached] == [0, 1, 2]
    t, pos = f.arrays
    alt = -pos[:, 2]
    up = np.argmax(alt > 2.0)
    assert alt[up:].min() > 1.5  # once off the ground never back down to the home row's altitude
    assert not any("taking off" in x for x in f.s.texts())  # item 1, the takeoff, is the first flown


def test_nav_delay_until_a_time_of_day_is_refused_at_upload():
    from fc_firmware.navigator.plan import check_item
    assert check_item(0, cmd(0, M.MAV_CMD_NAV_DELAY, -1.0), 1) == M.MAV_MISSION_INVALID_PARAM1
    assert check_item(0, cmd(0, M.MAV_CMD_NAV_DELAY, 2.0), 1) == M.MAV_MISSION_ACCEPTED


@pytest.mark.parametrize("turn_deg", [30, 90, 143, 170])
def test_a_rounded_corner_passes_within_half_the_acceptance_radius(turn_deg):
    from fc_firmware.control.trajectory import Arc, Trajectory
    tr = Trajectory()
    tr.reset((0.0, 0.0, -8.0))
    a = math.radians(180 - turn_deg)
    tr.go((20.0, 0.0, -8.0), after=(20.0 - 20 * math.cos(a), 20 * math.sin(a), -8.0), acc_rad=1.0)
    arc = next(p for p in tr.pieces if isinstance(p, Arc))
    mid, _, _ = arc.at(0.5 * arc.length, 0.0, 0.0)
    assert math.hypot(mid[0] - 20.0, mid[1]) <= 0.5 + 1e-9


def test_a_sharp_fly_through_corner_is_reached():
    items = [wp(0, 20, 15, 8.0, hold=0.5, rad=1.0), wp(0, 0, 0, 8.0, hold=0.0, rad=1.0),
             wp(0, 20, 0, 8.0, hold=0.5, rad=1.0)]
    f = Flight(items)
    f.start()
    assert f.run(90.0, until=lambda f: f.state == M.MISSION_STATE_COMPLETE), f.reached
    assert [q for _, q in f.reached] == [0, 1, 2]
    t, pos = f.arrays
    # within the 1 m acceptance radius of the estimate, plus the GPS's own error in the truth
    assert np.hypot(pos[:, 0], pos[:, 1])[t > f.t_reached(0)].min() <= 2.0
