"""Rerun recording and the demo flight: read the .rrd back and check entities and counts."""
import subprocess
import sys

import pytest
import rerun.chunk as rc

from gcs_tools.recording import FlightLog


def _rows(path):
    rows = {}
    for ch in rc.RrdReader(str(path)).stream():
        rows[str(ch.entity_path)] = rows.get(str(ch.entity_path), 0) + ch.num_rows
    return rows


def test_flightlog_round_trip(tmp_path):
    log = FlightLog()
    for i in range(500):
        log.scalar("/altitude/true", i * 0.01, float(i))
        log.pose("/world/vehicle", i * 0.01, (0, 0, -i * 0.01), (1, 0, 0, 0))
    log.scalar("/altitude/true", 5.0, float("nan"))
    log.event(1.0, "Armed")
    f = tmp_path / "x.rrd"
    log.write(str(f))
    rows = _rows(f)
    assert rows["/altitude/true"] == 500 and log.dropped == 1
    assert rows["/world/vehicle"] == 500 and rows["/events"] == 1
    assert rows["/world/trail"] == 500  # every pose while there are at most ~2000 of them


def test_columns_are_kept_as_arrays_until_read_and_rows_stay_in_order():
    """Columns logged at once wait as their arrays (the recorder's sync in flight converts
    nothing) and are in the lists by any read; a row of the same path logged after them comes
    after them."""
    import numpy as np

    log = FlightLog()
    t = np.arange(4) * 0.02
    log.scalar_columns("/altitude/true", t, np.array([1.0, np.nan, 3.0, 4.0]))
    log.pose_columns("/world/vehicle", t, np.zeros((4, 3)), np.tile([1.0, 0.0, 0.0, 0.0], (4, 1)))
    assert log.dropped == 1 and log._cols and not log._scalars["/altitude/true"][0]  # nothing converted yet
    log.scalar("/altitude/true", 0.5, 5.0)  # after the columns of its path
    log.pose("/world/vehicle", 0.5, (1.0, 2.0, 3.0), (0.0, 1.0, 0.0, 0.0))
    assert log.scalars["/altitude/true"] == ([0.0, 0.04, 0.06, 0.5], [1.0, 3.0, 4.0, 5.0])
    ts, ps, qs = log.poses["/world/vehicle"]
    assert ts == [0.0, 0.02, 0.04, 0.06, 0.5] and ps[-1] == (1.0, 2.0, 3.0) and qs[0] == (0.0, 0.0, 0.0, 1.0)
    assert qs[-1] == (1.0, 0.0, 0.0, 0.0)  # xyzw
    log.scalar_columns("/mixer/saturated", t, np.ones(4))
    assert log.count("/mixer/saturated") == 4 and log.pending == 4 + 5 + 4 and not log._cols


def test_latlon_columns_are_the_scalar_projection_to_the_bit():
    import numpy as np

    from gcs_tools.recorder_rows import latlon_to_ned_columns
    from simlink.geo import latlon_to_ned
    rng = np.random.default_rng(1)
    for lat0, lon0 in ((47.397742, 8.545594), (-33.9, 179.99)):
        lat, lon = lat0 + rng.normal(0.0, 0.01, 2000), lon0 + rng.normal(0.0, 0.01, 2000)
        lon[:6] = (179.9, -179.95, 180.0, -180.0, 539.0, -541.0)  # wrapped or not
        x, y = latlon_to_ned_columns(lat, lon, lat0, lon0)
        assert [(a, b) for a, b in zip(x.tolist(), y.tolist())] == \
            [latlon_to_ned(a, b, lat0, lon0) for a, b in zip(lat.tolist(), lon.tolist())]


def test_trail_thins_long_flights_and_flushes_every_tenth_pose(tmp_path):
    import rerun as rr
    log = FlightLog()
    for i in range(5000):
        log.pose("/world/vehicle", i * 0.01, (0, 0, -i * 0.01), (1, 0, 0, 0))
    f = tmp_path / "long.rrd"
    log.write(str(f))
    assert _rows(f)["/world/trail"] == 2500  # every 2nd of 5000: at most ~2000-4000 points
    # live: three flushes of 25 poses each; the trail takes poses 0, 10, ..., 70 of the flight
    live = FlightLog()
    g = tmp_path / "live.rrd"
    rec = rr.RecordingStream("quad-sitl-test")
    rec.save(str(g))
    for k in range(3):
        for i in range(25 * k, 25 * (k + 1)):
            live.pose("/world/vehicle", i * 0.01, (0, 0, -i * 0.01), (1, 0, 0, 0))
        live.flush(rec)
    rec.flush()
    rec.disconnect()
    rows = _rows(g)
    assert rows["/world/vehicle"] == 75 and rows["/world/trail"] == 8


def test_demo_writes_recording_and_png(tmp_path):
    """The README's first command: two processes in lockstep, the recorder, demo.rrd and demo.png."""
    import json
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "demo", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "rerun" in r.stdout and "landed and disarmed" in r.stdout
    assert (tmp_path / "demo.png").stat().st_size > 10000
    m = json.loads((tmp_path / "demo.json").read_text())
    assert m["pass"], m["fail_reasons"]
    sim_s = m["marks_s"]["end"]
    rows = _rows(tmp_path / "demo.rrd")
    for ent in ["/world/vehicle", "/world/estimate", "/world/trail", "/events", "/mixer/saturated",
                "/battery/voltage", "/battery/current", "/battery/soc", "/altitude/setpoint",
                "/altitude/estimate", "/altitude/true", "/pid/roll/p", "/pid/climb/i"]:
        assert ent in rows, ent
    for axis in ("roll", "pitch", "yaw"):
        for k in ("setpoint", "measured"):
            assert rows[f"/rates/{axis}/{k}"] == pytest.approx(50 * sim_s, rel=0.1)
        for k in ("setpoint", "estimate", "true"):
            assert f"/attitude/{axis}/{k}" in rows
    for mo in range(1, 5):
        assert rows[f"/motors/{mo}/command"] == pytest.approx(50 * sim_s, rel=0.1)
        assert rows[f"/motors/{mo}/rpm"] == pytest.approx(50 * sim_s, rel=0.1)
