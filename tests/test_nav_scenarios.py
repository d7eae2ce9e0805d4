"""The navigation scenarios end to end (``quad-sitl scenario NAME``: the client, the recorder):
each passes its own self-checks (the issue's targets), gives the README's figures within ±10 %
(seed 1, deterministic), and writes the track PNG and a recording with the plan, the fence and
the cross-track error in it.  ``mission-square`` and ``link-loss`` (wall-clock link loss) fly
the two-process vehicle; the others fly in process (``--transport inproc``: the same code, the
same flight, about half the wall time)."""

import numpy as np
import pytest

from test_scenarios import _fly as _fly_scenario
from test_scenarios import _load_rrd

# README "Navigation" table, seed 1: the figures each scenario gives
README = {
    "mission-square": {"cross_track_rms_m": 0.44, "cross_track_max_m": 0.93, "altitude_error_max_m": 0.31},
    "mission-square-wind": {"cross_track_rms_m": 0.42, "cross_track_max_m": 0.76, "altitude_error_max_m": 0.30},
    "rtl": {"rtl_to_disarm_s": 74.2},
    "geofence": {"max_distance_from_home_m": 28.4},
}


TWO_PROCESS = {"mission-square", "link-loss"}


def _fly(tmp_path, name):
    transport = "mavlink" if name in TWO_PROCESS else "inproc"
    m = _fly_scenario(tmp_path, name, transport)
    assert m["pass"] and m["error"] is None and not m["crashed"] and m["transport"] == transport
    assert (tmp_path / f"{name}-track.png").stat().st_size > 10000
    return m


@pytest.mark.parametrize("name", ["mission-square", "mission-square-wind"])
def test_mission_square_meets_the_targets_and_the_readme_figures(tmp_path, name):
    m = _fly(tmp_path, name)
    n = m["navigation"]
    for k, fig in README[name].items():
        assert abs(n[k] - fig) <= 0.1 * fig + 0.01, (k, n[k], fig)
    assert n["stop_overshoot"]["overshoot_settled_m"] <= 0.5
    rows, _ = _load_rrd(tmp_path / f"{name}.rrd")
    assert rows.get("/world/mission/path") == 1 and rows.get("/world/mission/waypoints") == 1
    assert rows["/navigation/cross_track"] > 50 * n["square_time_s"]  # 50 Hz from the first truth sample with a plan
    assert rows["/world/setpoint"] > 0 and rows["/navigation/mission_seq"] > 0


def test_rtl_scenario(tmp_path):
    m = _fly(tmp_path, "rtl")
    n = m["navigation"]
    assert abs(n["rtl_to_disarm_s"] - README["rtl"]["rtl_to_disarm_s"]) <= 0.1 * README["rtl"]["rtl_to_disarm_s"]
    assert n["landing_error_m"] <= 1.5 and abs(n["rtl_max_altitude_m"] - 60.0) <= 1.0
    phases = [e for e in m["events"] if " RTL: " in e]
    assert [p.split("RTL: ")[1].split()[0] for p in phases] == ["climbing", "returning", "descending", "landing"], phases


def test_geofence_scenario_holds_inside(tmp_path):
    m = _fly(tmp_path, "geofence")
    n = m["navigation"]
    assert abs(n["max_distance_from_home_m"] - 28.4) <= 0.1 * 28.4 and n["max_outside_m"] == 0.0, n
    assert any("Geofence: predicted outside the inclusion fence, holding" in e for e in m["events"])
    rows, _ = _load_rrd(tmp_path / "geofence.rrd")
    assert rows.get("/world/fence") == 1


def test_link_loss_scenario_returns_after_com_dl_loss_t_wall_seconds(tmp_path):
    m = _fly(tmp_path, "link-loss")
    n = m["navigation"]
    # COM_DL_LOSS_T 5 s of wall time with the clock running; the client's clock chunks add a little
    assert 5.0 <= n["silence_to_rtl_wall_s"] <= 7.0 and n["landing_error_m"] <= 1.5, n
    assert any("GCS link lost" in e for e in m["events"]), m["events"]


def test_the_cross_track_the_recorder_logs_is_the_distance_to_the_path():
    from gcs_tools.nav_view import PlanView
    from gcs_tools.plan_files import PlanItem
    from gcs_tools.recording import FlightLog
    from simlink.geo import ned_to_latlon

    home = (47.397742, 8.545594, 488.0)

    def at(n, e):
        lat, lon = ned_to_latlon(n, e, home[0], home[1])
        return round(lat * 1e7), round(lon * 1e7)
    log = FlightLog()
    pv = PlanView(log)
    pv.set_plan([PlanItem(k, 3, 16, 0, 1, 0, 0, 0, 0, *at(n, e), 10.0) for k, (n, e) in enumerate([(0, 0), (40, 0),
                                                                                                     (40, 40)])])
    assert not pv.path  # waits for the origin
    pv.set_origin(*home)
    assert len(pv.path) == 3 and abs(pv.path[1][0] - 40.0) < 0.02 and abs(pv.path[0][2] + 10.0) < 1e-9
    for t, (n, e) in enumerate([(20, 1.5), (41, 20), (45, 45), (-3, -4)]):
        pv.cross_track(float(t), n, e)
    _, v = log.scalars["/navigation/cross_track"]
    assert np.allclose(v, [1.5, 1.0, np.hypot(5, 5), 5.0], atol=0.03)
